"""Loading: every bad input gives a clear ValueError, polarity of masks, alpha-drawn shapes,
warnings at the caller's line, and property-based checks on files, polygons and options."""

import io
import math
import warnings

import numpy as np
import pytest
import skimage.data
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

import gmds_jax as gj
from gmds_jax import _checks, datasets
from gmds_jax.preprocess import binarize, read_image, shape

SQUARE = np.array([[0.0, 0], [10, 0], [10, 10], [0, 10]])


def _disk(h=40, w=40, r=14, cy=20, cx=20):
    yy, xx = np.mgrid[:h, :w]
    return (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r


def _big_block():
    """A shape that touches most of the image border (a tight crop): 86 % of the pixels."""
    mask = np.zeros((50, 50), bool)
    mask[0:45, 0:48] = True
    return mask


# -- 1. polarity ------------------------------------------------------------------------


@pytest.mark.parametrize("encoding", [bool, np.int64, np.uint8, np.float32])
def test_true_or_one_is_the_shape_even_when_it_touches_the_border(encoding):
    mask = _big_block()
    image = mask.astype(encoding)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_array_equal(binarize(image), mask)
        np.testing.assert_array_equal(
            binarize(image, foreground="dark"), ~mask
        )  # explicit choice honoured
        np.testing.assert_array_equal(binarize(image, foreground="light"), mask)


def test_big_tight_crop_mask_loads_as_itself():
    mask = _big_block()
    s = gj.load_shape(mask, n_vertices=200)
    assert float(s.area) == pytest.approx(mask.sum(), rel=0.03)  # not the complement (340 px)


def test_mask_framing_the_image_is_a_background():
    """True covering the whole border can only be a background: skimage's horse is a black
    horse stored as True = white, and a 0/1 float image of black on white reads the same."""
    horse = skimage.data.horse()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_array_equal(binarize(horse), ~horse)
        disk = _disk()
        np.testing.assert_array_equal(binarize(np.where(disk, 0.0, 1.0)), disk)
    np.testing.assert_array_equal(binarize(horse, foreground="light"), horse)


@pytest.mark.parametrize("name", sorted(datasets.CLASSES))
def test_library_datasets_binarize_silently(name):
    mask = datasets.articulated_shape(name, seed=1).mask
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_array_equal(binarize(mask), mask)


def test_grey_image_whose_shape_covers_most_of_it_warns():
    grey = np.where(_big_block(), 255, 0).astype(
        np.uint8
    )  # white shape on black, touching the border
    with pytest.warns(
        UserWarning, match=r"light pixels were taken as the shape.*cover 86%.*foreground='dark'"
    ) as rec:
        out = binarize(grey)
    assert rec[0].filename == __file__
    np.testing.assert_array_equal(out, _big_block())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_array_equal(binarize(grey, foreground="light"), _big_block())
        np.testing.assert_array_equal(binarize(grey, foreground="dark"), ~_big_block())
        for image in (
            np.where(_disk(), 255, 0),
            np.where(_disk(), 0, 255),
        ):  # MPEG-7 style and black on white
            np.testing.assert_array_equal(binarize(image.astype(np.uint8)), _disk())


# -- 2. shapes drawn by the alpha channel ----------------------------------------------


def _alpha_drawn(colour_shape, colour_background, channels=4):
    disk = _disk()
    colour = np.where(disk, colour_shape, colour_background).astype(np.uint8)
    alpha = np.where(disk, 255, 0).astype(np.uint8)
    planes = [colour] * (channels - 1) + [alpha]
    return np.dstack(planes), disk


@pytest.mark.parametrize("channels", [2, 4])
@pytest.mark.parametrize("background_colour", [0, 255])
@pytest.mark.parametrize("shape_colour", [255, 200, 0])
def test_uniform_colour_on_transparent_background_uses_alpha(
    shape_colour, background_colour, channels
):
    image, disk = _alpha_drawn(shape_colour, background_colour, channels)
    np.testing.assert_array_equal(binarize(image), disk)


@pytest.mark.parametrize("mode", ["RGBA", "LA"])
def test_white_shape_on_transparent_png(tmp_path, mode):
    image, disk = _alpha_drawn(255, 0, channels=4 if mode == "RGBA" else 2)
    path = tmp_path / f"white_{mode}.png"
    Image.fromarray(image, mode=mode).save(path)
    assert read_image(path).shape[2] == image.shape[2]
    s = gj.load_shape(path, n_vertices=120)
    assert float(s.area) == pytest.approx(disk.sum(), rel=0.03)


@pytest.mark.parametrize("premultiplied", [False, True])
def test_antialiased_white_shape_on_transparent_background(premultiplied):
    yy, xx = np.mgrid[:60, :70]
    inside = 0.5 - (np.sqrt((yy - 30) ** 2 + (xx - 35) ** 2) - 20)  # > 0 inside the circle
    alpha = np.clip(inside, 0, 1)
    colour = 255 * (alpha if premultiplied else alpha > 0)  # edges darkened, or plain white
    image = np.dstack([colour] * 3 + [255 * alpha]).round().astype(np.uint8)
    np.testing.assert_array_equal(binarize(image), inside >= 0.5)


def test_opaque_colour_still_composites():
    """Alpha constant: the colours carry the shape, as before."""
    image, disk = _alpha_drawn(0, 255)
    image[..., 3] = 255
    np.testing.assert_array_equal(binarize(image), disk)


# -- 3. messages about the source -------------------------------------------------------

BAD_SOURCES = {
    "object array with a string": (
        np.array([[1, "a"]], dtype=object),
        r"source array must hold numbers .*holding 'a'",
    ),
    "object array with None": (
        np.array([[None] * 5] * 5, dtype=object),
        r"must hold numbers .*holding None",
    ),
    "string array": (
        np.array([["a", "b"], ["c", "d"], ["e", "f"]]),
        r"must hold numbers .*dtype <U1",
    ),
    "complex array": (np.zeros((10, 10), complex), r"must hold numbers .*complex128"),
    "(n, 3) vertices": (
        np.random.default_rng(0).random((6, 3)) * 10,
        r"polygons are \(n, 2\) arrays of xy vertices",
    ),
    "(2, n) vertices": (
        np.random.default_rng(0).random((2, 6)) * 10,
        r"\(2, 6\).*polygons are \(n, 2\).*source\.T",
    ),
    "(3, n) ints": (np.arange(30).reshape(3, 10), r"neither a polygon nor an image"),
    "ring of wrong shape": (
        [SQUARE, np.zeros((4, 3))],
        r"polygon ring 1 must be an \(n, 2\) array of xy vertices, got shape \(4, 3\)",
    ),
    "ragged ring": ([SQUARE, [[1, 1], [2]]], r"polygon ring 1 must be an \(n, 2\) array"),
    "ring of strings": (
        [SQUARE, [["a", "b"]] * 3],
        r"polygon ring 1 must hold real xy coordinates",
    ),
    "two vertices": (
        np.array([[0.0, 0], [1, 1]]),
        r"polygon ring 0 has 2 distinct points; at least 3",
    ),
    "one point repeated": (np.ones((5, 2)), r"polygon ring 0 has 1 distinct point; at least 3"),
    "touching itself": (
        np.array([[0, 2], [1, 0], [0, 1], [0, 0], [1e-131, 1]]),
        r"polygon ring 0 is self-intersecting",
    ),
    "NaN vertex": (
        np.array([[0.0, 0], [10, np.nan], [0, 10]]),
        r"polygon ring 0 has NaN or infinite coordinates",
    ),
    "NaN in a hole": (
        [SQUARE * 3, np.array([[1.0, 1], [2, np.nan], [2, 2]])],
        r"polygon ring 1 has NaN",
    ),
    "empty list": ([], r"source is an empty list"),
    "None": (None, r"source must be an image path.*got NoneType"),
    "a number": (5, r"source must be an image path.*got int"),
    "1-d array": (np.arange(5.0), r"source must be an image path.*shape \(5,\)"),
    "4-d array": (np.zeros((4, 4, 4, 4)), r"source must be an image path.*shape \(4, 4, 4, 4\)"),
    "tiny bool mask": (np.ones((3, 40), bool), r"image of 3×40 pixels is too small"),
}


@pytest.mark.parametrize("case", sorted(BAD_SOURCES))
def test_bad_sources_clear_errors(case):
    source, message = BAD_SOURCES[case]
    with pytest.raises(ValueError, match=message):
        gj.load_shape(source, n_vertices=100)


def test_polygons_as_lists_of_rings():
    """Rings given as nested lists (equal or different lengths) are polygons, not an image."""
    outer = (SQUARE * 4).tolist()
    hole = (SQUARE + 15).tolist()
    for rings in ([outer, hole], [outer, hole[:3]]):
        s = gj.load_shape(rings, n_vertices=100)
        assert float(s.area) == pytest.approx(1600 - (100 if len(rings[1]) == 4 else 50), rel=1e-6)


# -- 4. option values, checked before any work -----------------------------------------

BAD_OPTIONS = {
    "simplify_tolerance negative": (
        dict(simplify_tolerance=-1.0),
        r"load_shape: simplify_tolerance must be a finite number >= 0 \(pixels\), got -1.0",
    ),
    "simplify_tolerance nan": (
        dict(simplify_tolerance=math.nan),
        r"simplify_tolerance must be a finite number >= 0 .*got nan",
    ),
    "simplify_tolerance inf": (
        dict(simplify_tolerance=math.inf),
        r"simplify_tolerance must be a finite number >= 0 .*got inf",
    ),
    "simplify_tolerance string": (
        dict(simplify_tolerance="1"),
        r"simplify_tolerance must be a finite number >= 0 .*got '1'",
    ),
    "min_hole_area negative": (
        dict(min_hole_area=-5),
        r"load_shape: min_hole_area must be a finite number >= 0",
    ),
    "min_hole_area nan": (
        dict(min_hole_area=math.nan),
        r"min_hole_area must be a finite number >= 0 .*got nan",
    ),
    "n_vertices float": (
        dict(n_vertices=100.0),
        r"load_shape: n_vertices must be an integer, got 100.0",
    ),
    "n_vertices bool": (
        dict(n_vertices=True),
        r"load_shape: n_vertices must be an integer, got True",
    ),
    "n_vertices 0": (dict(n_vertices=0), r"load_shape: n_vertices must be >= 30, got 0"),
    "n_vertices negative": (
        dict(n_vertices=-100),
        r"load_shape: n_vertices must be >= 30, got -100",
    ),
    "n_vertices 3": (dict(n_vertices=3), r"load_shape: n_vertices must be >= 30, got 3"),
    "n_vertices huge": (
        dict(n_vertices=300_000),
        r"load_shape: n_vertices must be at most 50,000 .*got 300,000",
    ),
    "threshold string": (
        dict(threshold="128"),
        r"load_shape: threshold must be a number, got '128'",
    ),
    "threshold nan": (dict(threshold=math.nan), r"load_shape: threshold must be finite"),
    "foreground": (
        dict(foreground="white"),
        r"load_shape: foreground must be 'auto', 'dark' or 'light', got 'white'",
    ),
    "foreground not a string": (dict(foreground=1), r"load_shape: foreground must be"),
    "on_multiple": (
        dict(on_multiple="largest"),
        r"load_shape: on_multiple must be 'warn', 'error' or 'ignore', got 'largest'",
    ),
    "geodesic_method": (
        dict(geodesic_method="dijkstra"),
        r"load_shape: geodesic_method must be one of 'exact', 'marching', got 'dijkstra'",
    ),
    "dtype float16": (dict(dtype=np.float16), r"dtype must be float32 or float64, got float16"),
    "dtype int": (dict(dtype=np.int32), r"dtype must be float32 or float64, got int32"),
    "dtype junk": (dict(dtype="junk"), r"dtype must be float32 or float64, got 'junk'"),
    "cache": (dict(cache="no"), r"load_shape: cache must be True or False, got 'no'"),
}


@pytest.mark.parametrize("case", sorted(BAD_OPTIONS))
def test_bad_options_refused_before_reading(case, monkeypatch):
    options, message = BAD_OPTIONS[case]
    monkeypatch.setattr(
        shape, "read_image", lambda path: pytest.fail("read before the options were checked")
    )
    monkeypatch.setattr(
        shape,
        "triangulate_polygon",
        lambda *a: pytest.fail("meshed before the options were checked"),
    )
    with pytest.raises(ValueError, match=message):
        gj.load_shape("/nonexistent/shape.png", **options)
    with pytest.raises(ValueError, match=message):
        gj.load_shape(_disk(), **{"n_vertices": 100, **options})


def test_shape_from_mesh_checks_dtype_first(monkeypatch):
    monkeypatch.setattr(
        shape, "geodesic_matrix", lambda *a, **k: pytest.fail("computed before dtype was checked")
    )
    for dtype in (np.float16, np.int64, "junk"):
        with pytest.raises(ValueError, match="dtype must be float32 or float64"):
            gj.shape_from_mesh(np.zeros((3, 2)), np.array([[0, 1, 2]]), dtype=dtype)
    with pytest.raises(ValueError, match="shape_from_mesh: geodesic_method must be one of"):
        gj.shape_from_mesh(np.zeros((3, 2)), np.array([[0, 1, 2]]), geodesic_method="fast")


def test_float64_without_x64_warns_once_at_the_caller(monkeypatch):
    monkeypatch.setattr(_checks, "_warned_x64", False)
    with pytest.warns(UserWarning, match="jax_enable_x64") as rec:
        s = gj.load_shape(_disk(), n_vertices=100, dtype=np.float64)
    assert len(rec) == 1 and rec[0].filename == __file__
    assert s.geodesics.dtype == np.float32


# -- 5. warnings point at the caller's line ---------------------------------------------


def _two_components():
    return _disk(w=80) | _disk(w=80, r=4, cx=65)  # a speck: 8 % of the shape


def test_warnings_point_at_the_caller_for_arrays():
    with pytest.warns(UserWarning, match="2 connected components") as rec:
        gj.load_shape(_two_components(), n_vertices=100)
    assert [w.filename for w in rec] == [__file__]
    with pytest.warns(UserWarning, match="light pixels were taken as the shape") as rec:
        gj.load_shape(np.where(_big_block(), 255, 0).astype(np.uint8), n_vertices=200)
    assert [w.filename for w in rec] == [__file__]


def test_warnings_point_at_the_caller_on_cache_miss_and_hit(tmp_path, monkeypatch):
    from gmds_jax.preprocess import mesh_cache

    monkeypatch.setenv(mesh_cache.ENV, str(tmp_path / "meshes"))
    path = tmp_path / "two.png"
    Image.fromarray(np.where(_two_components(), 0, 255).astype(np.uint8)).save(path)
    for _ in ("miss", "hit"):
        with pytest.warns(UserWarning, match="2 connected components") as rec:
            gj.load_shape(path, n_vertices=100)
        assert [(w.filename, w.category) for w in rec] == [(__file__, UserWarning)]
    assert len(list((tmp_path / "meshes").iterdir())) == 1


def test_warnings_before_an_error_are_kept():
    specks = np.zeros((40, 40), bool)
    specks[5:9, 5:9] = specks[20:23, 20:23] = True  # two components, both too small to mesh
    with pytest.warns(UserWarning, match="2 connected components") as rec:
        with pytest.raises(ValueError, match="too small to mesh.*largest of 2 4-connected"):
            gj.load_shape(specks, n_vertices=100)
    assert [w.filename for w in rec] == [__file__]
    # a line of pixels touching only at corners is many components, and the error says so
    diagonal = np.pad(np.eye(60, dtype=bool), 5)
    with pytest.warns(UserWarning, match="60 connected components"):
        with pytest.raises(ValueError, match="1 pixels .*of 60 foreground pixels.*corners"):
            gj.load_shape(diagonal, n_vertices=100)


# -- 6. properties -----------------------------------------------------------------------

_PNG = io.BytesIO()
Image.fromarray(np.where(_disk(), 0, 255).astype(np.uint8)).save(_PNG, format="PNG")
_PNG = _PNG.getvalue()
_MAGIC = [
    b"",
    b"\x89PNG\r\n\x1a\n",
    b"GIF89a",
    b"BM",
    b"P5\n",
    b"P6\n4 4\n255\n",
    b"II*\x00",
    b"MM\x00*",
    b"\xff\xd8\xff",
]


def _load_quietly(source, **options):
    """load_shape with warnings ignored (damaged files make PIL warn)."""
    from PIL import Image as PILImage

    limit = PILImage.MAX_IMAGE_PIXELS
    PILImage.MAX_IMAGE_PIXELS = 10**6  # random headers can declare huge images
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return gj.load_shape(source, **options)
    finally:
        PILImage.MAX_IMAGE_PIXELS = limit


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    magic=st.sampled_from(_MAGIC),
    body=st.binary(max_size=300),
    suffix=st.sampled_from([".png", ".gif", ".bmp", ".pgm", ".tif", ".jpg"]),
)
def test_random_bytes_files_raise_value_error(tmp_path, magic, body, suffix):
    path = tmp_path / f"random{suffix}"
    path.write_bytes(magic + body)
    with pytest.raises(ValueError):
        _load_quietly(path, n_vertices=100)


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(length=st.integers(0, len(_PNG) - 1))
def test_truncated_png_raises_value_error_or_reads_whole(tmp_path, length):
    path = tmp_path / "truncated.png"
    path.write_bytes(_PNG[:length])
    try:
        pixels = read_image(path)
    except ValueError:
        with pytest.raises(ValueError):
            _load_quietly(path, n_vertices=100)
    else:  # cut in the trailer only: every pixel arrived
        np.testing.assert_array_equal(pixels, np.where(_disk(), 0, 255))


_coordinate = st.one_of(st.integers(0, 30), st.floats(0, 30, allow_nan=False))


@settings(max_examples=25, deadline=None)
@given(points=st.lists(st.tuples(_coordinate, _coordinate), min_size=3, max_size=8))
def test_random_polygons_give_a_shape_or_value_error(points):
    try:
        s = _load_quietly(np.array(points, dtype=np.float64), n_vertices=100)
    except ValueError:
        return
    assert np.all(np.isfinite(np.asarray(s.geodesics)))
    assert float(s.area) > 0


_junk = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=4),
    st.sampled_from(["auto", "dark", "light", "warn", "error", "ignore", "exact"]),
)


@st.composite
def _options(draw):
    """Valid load_shape options with up to two of them replaced by junk."""
    options = dict(
        n_vertices=draw(st.sampled_from([100, 120])),
        threshold=draw(st.one_of(st.none(), st.floats(-0.5, 1.5))),
        simplify_tolerance=draw(st.floats(0, 3)),
        foreground=draw(st.sampled_from(["auto", "dark", "light"])),
        min_hole_area=draw(st.one_of(st.none(), st.floats(0, 100))),
    )
    for name in draw(st.sets(st.sampled_from(sorted(options)), max_size=2)):
        options[name] = draw(_junk)
    return options


@settings(max_examples=25, deadline=None)
@given(options=_options())
def test_random_options_give_a_shape_or_value_error(options):
    try:
        s = _load_quietly(_disk(), **options)
    except ValueError:
        return
    assert np.all(np.isfinite(np.asarray(s.geodesics)))
