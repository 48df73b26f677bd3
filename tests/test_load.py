"""Loading silhouettes: binarisation, polarity, components, holes, and bad input."""

import warnings

import numpy as np
import pytest
from PIL import Image

import gmds_jax as gj
from gmds_jax.preprocess import binarize


def _disk_mask(h=60, w=70, r=20, cy=30, cx=35):
    yy, xx = np.mgrid[:h, :w]
    return (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r


def test_horse_mesh_size_and_area(horse_mask):
    shape = gj.load_shape(horse_mask, n_vertices=1200)
    assert abs(shape.n_vertices / 1200 - 1) <= 0.10
    # vertex areas sum to the shape's area (pixel count) within 1 %
    assert abs(float(shape.area) / horse_mask.sum() - 1) < 0.01
    assert shape.min_angle > 5.0
    assert shape.geodesics.shape == (shape.n_vertices,) * 2
    assert float(shape.diameter) == pytest.approx(float(np.max(shape.geodesics)))


@pytest.mark.parametrize(
    "kind",
    [
        "bool",
        "01",
        "uint8",
        "uint16",
        "rgb",
        "rgba",
        "float",
        "antialiased",
        "three_level",
        "inverted",
    ],
)
def test_binarize_encodings_agree(kind):
    mask = _disk_mask()
    grey = np.where(mask, 0, 255).astype(np.uint8)  # black on white
    image = {
        "bool": mask,
        "01": mask.astype(np.int64),
        "uint8": grey,
        "uint16": grey.astype(np.uint16) * 257,
        "rgb": np.repeat(grey[..., None], 3, axis=2),
        "rgba": np.dstack([np.zeros_like(grey)] * 3 + [np.where(mask, 255, 0).astype(np.uint8)]),
        "float": grey / 255.0,
        "inverted": 255 - grey,  # white on black (MPEG-7 style)
    }.get(kind)
    if kind == "antialiased":  # grey ramp across the edge, half coverage at the true boundary
        yy, xx = np.mgrid[:60, :70]
        d = np.sqrt((yy - 30) ** 2 + (xx - 35) ** 2) - 20
        image = (np.clip(d + 0.5, 0, 1) * 255).astype(np.uint8)
    if kind == "three_level":  # background, shape, and a mid-grey outline ring
        image = grey.copy()
        ring = _disk_mask(r=20) & ~_disk_mask(r=18)
        image[ring] = 100
    out = binarize(image)
    assert np.mean(out != mask) < 0.02


def test_palette_and_files(tmp_path):
    mask = _disk_mask()
    img = Image.fromarray(np.where(mask, 0, 255).astype(np.uint8)).convert("P")
    for ext in ("png", "gif", "bmp", "tiff"):
        path = tmp_path / f"disk.{ext}"
        img.save(path)
        shape = gj.load_shape(str(path), n_vertices=200)
        assert abs(float(shape.area) / mask.sum() - 1) < 0.02
    Image.fromarray(np.where(mask, 0, 255).astype(np.uint8)).save(tmp_path / "disk.pgm")
    assert gj.load_shape(tmp_path / "disk.pgm", n_vertices=200).n_vertices > 150


@pytest.mark.parametrize("speck_radius", [2, 4, 6])
def test_largest_component_kept_with_warning(speck_radius):
    """A speck (under 10 % of the shape's area) is dropped with a warning; "error" refuses it."""
    mask = _disk_mask(w=120) | _disk_mask(w=120, r=speck_radius, cx=100)
    with pytest.warns(UserWarning, match="2 connected components"):
        shape = gj.load_shape(mask, n_vertices=200)
    assert float(np.max(shape.vertices[:, 0])) < 60
    with pytest.raises(ValueError, match="connected components"):
        gj.load_shape(mask, n_vertices=200, on_multiple="error")


@pytest.mark.parametrize("second_radius", [7, 12, 20])
def test_comparable_components_are_refused(second_radius):
    """A second component of 10 % or more of the largest's area is no speck: by default the
    mask is refused (which is the shape is ambiguous); on_multiple="ignore" keeps the
    largest, silently, whichever side of the image it is on."""
    for cx_big, cx_other in ((35, 95), (95, 35)):
        mask = _disk_mask(w=130, cx=cx_big) | _disk_mask(w=130, r=second_radius, cx=cx_other)
        with pytest.raises(
            ValueError, match=r"second largest .* not a speck.*on_multiple='ignore'"
        ):
            gj.load_shape(mask, n_vertices=200)
        if second_radius == 20:  # equal halves: no largest to keep
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            shape = gj.load_shape(mask, n_vertices=200, on_multiple="ignore")
        x = np.asarray(shape.vertices[:, 0])
        assert np.all(np.abs(x - cx_big) <= 21)


def test_holes_stay_holes():
    mask = _disk_mask(r=25) & ~_disk_mask(r=10)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        shape = gj.load_shape(mask, n_vertices=400)
    v = np.asarray(shape.vertices)
    assert np.all(np.linalg.norm(v - [35, 30], axis=1) > 9.0)  # no vertex inside the hole
    # opposite points across the hole: the inner distance goes around it
    a = np.argmin(np.linalg.norm(v - [35 - 17, 30], axis=1))
    b = np.argmin(np.linalg.norm(v - [35 + 17, 30], axis=1))
    rho_a, rho_b = np.linalg.norm(v[a] - [35, 30]), np.linalg.norm(v[b] - [35, 30])
    r = 10.5  # the half-coverage contour of the removed pixels (distance <= 10)
    tangents = np.sqrt(rho_a**2 - r**2) + np.sqrt(rho_b**2 - r**2)
    around = tangents + r * (np.pi - np.arccos(r / rho_a) - np.arccos(r / rho_b))
    assert float(shape.geodesics[a, b]) == pytest.approx(around, rel=0.03)
    assert around > 1.15 * np.linalg.norm(v[a] - v[b])


BAD = {
    "missing file": ("/nonexistent/shape.png", "no such image file"),
    "empty mask": (np.zeros((40, 40), bool), "single grey level"),
    "all foreground": (np.ones((40, 40), bool), "single grey level"),
    "too small": (_disk_mask(r=2), "too small to mesh.*minimum is"),
    "two points": (np.array([[0.0, 0], [1, 1]]), "at least 3"),
    "collinear": (np.array([[0.0, 0], [1, 1], [2, 2]]), "zero area"),
    "self-intersecting": (np.array([[0.0, 0], [10, 10], [10, 0], [0, 10]]), "self-intersecting"),
    "nan": (np.array([[0.0, 0], [10, np.nan], [0, 10]]), "NaN"),
    "inf": (np.array([[0.0, 0], [10, np.inf], [0, 10]]), "NaN or infinite"),
    "grey photo": (
        np.random.default_rng(0).integers(0, 256, (50, 50)).astype(np.uint8),
        "not a binary silhouette",
    ),
    "3-d array": (np.zeros((4, 4, 4, 4)), "source must be"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_clear_errors(case):
    source, message = BAD[case]
    with pytest.raises(ValueError, match=message):
        gj.load_shape(source, n_vertices=100)


def test_unreadable_file(tmp_path):
    path = tmp_path / "broken.png"
    path.write_bytes(b"this is not an image")
    with pytest.raises(ValueError, match="cannot read"):
        gj.load_shape(path)


@pytest.mark.parametrize("n", [0, 5, 10**7, 2.5, True])
def test_n_vertices_out_of_range(n):
    with pytest.raises(ValueError, match="n_vertices"):
        gj.load_shape(_disk_mask(), n_vertices=n)


def test_hole_outside_outer_ring():
    square = np.array([[0.0, 0], [10, 0], [10, 10], [0, 10]])
    with pytest.raises(ValueError, match="outside the outer ring"):
        gj.load_shape([square, square + 20], n_vertices=100)


def test_mesh_cache_reuses_meshes_of_unchanged_files(tmp_path, monkeypatch):
    """A second load of the same file with the same options reads the stored mesh (no
    meshing, same Shape, warnings raised again); other options or edited bytes mesh anew;
    a damaged cache file is rewritten; GMDS_JAX_MESH_CACHE=off stores nothing."""
    from gmds_jax.preprocess import mesh_cache, shape

    monkeypatch.setenv(mesh_cache.ENV, str(tmp_path / "meshes"))
    mask = np.zeros((90, 120), bool)
    mask[20:70, 10:50] = True
    mask[30:40, 80:90] = True  # a speck (5 % of the shape): a warning
    path = tmp_path / "two.png"
    Image.fromarray((~mask * 255).astype(np.uint8)).save(path)
    calls = []
    real = shape.triangulate_polygon
    monkeypatch.setattr(shape, "triangulate_polygon", lambda *a: calls.append(1) or real(*a))

    with pytest.warns(UserWarning, match="component"):
        first = gj.load_shape(path, n_vertices=200)
    with pytest.warns(UserWarning, match="component"):
        again = gj.load_shape(path, n_vertices=200)
    assert len(calls) == 1
    np.testing.assert_array_equal(np.asarray(first.vertices), np.asarray(again.vertices))
    np.testing.assert_array_equal(np.asarray(first.geodesics), np.asarray(again.geodesics))

    with pytest.warns(UserWarning):
        gj.load_shape(path, n_vertices=300)  # other options: meshed
    assert len(calls) == 2
    for f in (tmp_path / "meshes").iterdir():
        f.write_bytes(b"damaged")
    with pytest.warns(UserWarning):
        gj.load_shape(path, n_vertices=200)  # unreadable cache file: meshed and rewritten
    assert len(calls) == 3
    with pytest.warns(UserWarning):
        gj.load_shape(path, n_vertices=200)
    assert len(calls) == 3

    mask[75:80, 60:70] = True  # edited image (another speck): meshed anew
    Image.fromarray((~mask * 255).astype(np.uint8)).save(path)
    with pytest.warns(UserWarning):
        gj.load_shape(path, n_vertices=200)
    assert len(calls) == 4

    monkeypatch.setenv(mesh_cache.ENV, "off")
    with pytest.warns(UserWarning):
        gj.load_shape(path, n_vertices=200, cache=True)
    assert len(calls) == 5
    assert mesh_cache.mesh_cache_dir() is None


def test_load_mesh_is_the_mesh_of_load_shape(tmp_path, monkeypatch):
    """``load_mesh`` gives ``load_shape``'s mesh without geodesics, for masks and image files
    (the file's mesh then comes from the mesh cache: ``load_shape`` meshes nothing more), and
    names itself in its errors."""
    from gmds_jax.preprocess import load_mesh, mesh_cache, shape

    monkeypatch.setenv(mesh_cache.ENV, str(tmp_path / "meshes"))
    mask = _disk_mask()
    vertices, faces = load_mesh(mask, n_vertices=150)
    full = gj.load_shape(mask, n_vertices=150)
    np.testing.assert_array_equal(vertices.astype(np.float32), np.asarray(full.vertices))
    np.testing.assert_array_equal(faces, np.asarray(full.faces))
    path = tmp_path / "disk.png"
    Image.fromarray((~mask * 255).astype(np.uint8)).save(path)
    v, f = load_mesh(path, n_vertices=150)
    calls = []
    real = shape.triangulate_polygon
    monkeypatch.setattr(shape, "triangulate_polygon", lambda *a: calls.append(1) or real(*a))
    again = gj.load_shape(path, n_vertices=150)
    assert calls == []
    np.testing.assert_array_equal(np.asarray(again.faces), f)
    with pytest.raises(ValueError, match="load_mesh: n_vertices"):
        load_mesh(mask, n_vertices=10)
