"""``load_shape``: image / mask / polygon → triangulated ``Shape`` with geodesics (host)."""

from __future__ import annotations

import functools
import os
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from .._checks import float_dtype
from ..geometry.geodesics import DEFAULT_METHOD, METHODS, geodesic_matrix
from ..geometry.mesh import Shape, face_neighbors, vertex_areas
from .io import binarize, check_binarize_options, read_image
from .mesh_cache import cached_mesh
from .polygon import check_polygon_options, mask_to_polygon, numbers_of, validate_polygon
from .triangulate import check_n_vertices, triangle_angles, triangulate_polygon

__all__ = ["load_shape", "load_mesh", "shape_from_mesh", "source_to_polygon"]

DEFAULT_N_VERTICES = 1000
MIN_IMAGE_SIDE = 4  # pixels; narrower 2-D arrays are polygons or mistakes, not silhouettes

_SOURCE_KINDS = "an image path, an (H, W) mask or grey image, an (H, W, 3|4) colour image, or an (n, 2) polygon of xy vertices"


def _warnings_at_caller(function):
    """Raise the warnings of ``function`` at the line that called it, not inside the library.

    Warnings about library code (deprecations) keep their place."""

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        caught = []
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                return function(*args, **kwargs)
        finally:  # also when it raised: the warnings may explain the error
            for w in caught:
                if issubclass(w.category, (DeprecationWarning, PendingDeprecationWarning)):
                    warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
                else:
                    warnings.warn(w.message, w.category, stacklevel=2)

    return wrapper


def _check_method(method, caller: str) -> None:
    if not isinstance(method, str) or method not in METHODS:
        raise ValueError(
            f"{caller}: geodesic_method must be one of {', '.join(map(repr, METHODS))}, got {method!r}"
        )


def _numeric(a: np.ndarray) -> np.ndarray:
    """``a`` with real numbers or bools (object arrays of numbers converted), or ``ValueError``."""
    what = "source array must hold numbers (an image, a mask or xy vertices)"
    if a.dtype == object:
        a = numbers_of(a, what)
    if a.dtype != bool and a.dtype.kind not in "iuf":
        raise ValueError(f"{what}, got dtype {a.dtype}")
    return a


def _polygon_or_image(source) -> tuple[str, object]:
    """("polygon", rings for ``validate_polygon``) or ("image", array) for a non-path ``source``.

    A 2-D array or list of points with two columns is a polygon (bool arrays are masks); a
    list of rings is a polygon; other 2-D or 3-D arrays are images, which need at least
    ``MIN_IMAGE_SIDE`` pixels each way — narrower ones are mis-shaped polygons."""
    if isinstance(source, (list, tuple)):
        if len(source) == 0:
            raise ValueError(
                f"source is an empty {type(source).__name__}; expected {_SOURCE_KINDS}"
            )
        try:
            source = np.asarray(source)
        except ValueError:  # rings of different lengths
            return "polygon", list(source)
        if source.ndim == 3:  # rings of equal lengths
            return "polygon", list(source)
    elif not isinstance(source, np.ndarray):
        if not hasattr(source, "__array__"):  # numpy-like arrays (JAX, ...) have it
            raise ValueError(f"source must be {_SOURCE_KINDS}; got {type(source).__name__}")
        source = np.asarray(source)
    if source.dtype == object and source.ndim == 1:  # an object array of rings
        return "polygon", list(source)
    a = _numeric(source)
    if a.ndim == 2 and a.dtype != bool:
        if a.shape[1] == 2:
            return "polygon", a
        if min(a.shape) < MIN_IMAGE_SIDE:
            hint = " (pass source.T for an array of xs and ys)" if a.shape[0] == 2 else ""
            raise ValueError(
                f"source of shape {a.shape} is neither a polygon nor an image: polygons are (n, 2) arrays of xy "
                f"vertices{hint}, images have at least {MIN_IMAGE_SIDE} pixels each way"
            )
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (1, 2, 3, 4)):
        raise ValueError(f"source must be {_SOURCE_KINDS}; got an array of shape {a.shape}")
    return "image", a


def _check_image_size(image: np.ndarray) -> None:
    if min(image.shape[:2]) < MIN_IMAGE_SIDE:
        raise ValueError(
            f"image of {image.shape[0]}×{image.shape[1]} pixels is too small: a silhouette needs at least {MIN_IMAGE_SIDE} pixels each way"
        )


@_warnings_at_caller
def source_to_polygon(
    source,
    *,
    threshold: float | None = None,
    foreground: str = "auto",
    simplify_tolerance: float = 1.0,
    min_hole_area: float | None = None,
    on_multiple: str = "warn",
) -> list[np.ndarray]:
    """The validated polygon rings (outer CCW, holes CW) of an image path, array or polygon."""
    threshold = check_binarize_options(threshold, foreground, "source_to_polygon")
    simplify_tolerance, min_hole_area = check_polygon_options(
        simplify_tolerance, min_hole_area, on_multiple, "source_to_polygon"
    )
    if isinstance(source, (str, os.PathLike)):
        image = read_image(source)
    else:
        kind, value = _polygon_or_image(source)
        if kind == "polygon":
            return validate_polygon(value)
        image = value
    _check_image_size(image)
    mask = binarize(image, threshold=threshold, foreground=foreground)
    rings, _ = mask_to_polygon(
        mask,
        simplify_tolerance=simplify_tolerance,
        min_hole_area=min_hole_area,
        on_multiple=on_multiple,
    )
    return rings


def shape_from_mesh(
    vertices, faces, *, geodesic_method: str = DEFAULT_METHOD, dtype=jnp.float32
) -> Shape:
    """Build a ``Shape`` (neighbours, areas, boundary, geodesics) from a planar triangle mesh."""
    dtype = float_dtype(dtype)
    _check_method(geodesic_method, "shape_from_mesh")
    D = geodesic_matrix(
        (vertices, faces), method=geodesic_method, dtype=dtype
    )  # first: it checks the mesh
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    neighbors = face_neighbors(faces)
    boundary = np.zeros(len(vertices), dtype=bool)
    f, k = np.nonzero(neighbors < 0)
    boundary[faces[f, k]] = True
    boundary[faces[f, (k + 1) % 3]] = True
    return Shape(
        vertices=jax.device_put(
            vertices.astype(dtype)
        ),  # host arrays: jnp.asarray would compile per size
        faces=jax.device_put(faces.astype(np.int32)),
        neighbors=jax.device_put(neighbors.astype(np.int32)),
        areas=jax.device_put(vertex_areas(vertices, faces).astype(dtype)),
        boundary=jax.device_put(boundary),
        geodesics=D,
        diameter=jax.device_put(np.max(np.asarray(D))),
        min_angle=float(triangle_angles(vertices, faces).min()),
    )


@_warnings_at_caller
def load_shape(
    source,
    *,
    n_vertices: int = DEFAULT_N_VERTICES,
    threshold: float | None = None,
    foreground: str = "auto",
    simplify_tolerance: float = 1.0,
    min_hole_area: float | None = None,
    on_multiple: str = "warn",
    geodesic_method: str = DEFAULT_METHOD,
    dtype=jnp.float32,
    cache: bool = True,
) -> Shape:
    """Load a silhouette as a triangulated ``Shape`` with its inner geodesic distances.

    Args:
      source: an image path (PNG, GIF, BMP, PGM, TIFF, ...); a 2-D array (bool, 0/1,
        uint8/uint16 grey, float) or (H, W, 2|3|4) grey+alpha / RGB / RGBA image, at least 4
        pixels each way; or a polygon — an (n, 2) array of xy vertices (x = column, y = row,
        pixel units), or a list of such rings (outer boundary first, then holes).
      n_vertices: target mesh size in [30, 50000]; the mesh has n_vertices ± 10 % vertices.
      threshold, foreground: binarisation (see ``gmds_jax.preprocess.binarize``): default
        mid-grey threshold; in a mask (bool, 0/1, or the alpha channel of a one-colour
        image) True / 1 / opaque is the shape unless it covers the whole border; in a grey
        or colour image the border's class is the background (a warning when that makes the
        shape more than half of the image).
      simplify_tolerance: boundary simplification in pixels (Douglas-Peucker on the
        half-coverage contour), >= 0, default 1 px.  Ignored for polygon input.
      min_hole_area: holes smaller than this (pixels) are filled; default max(8, 0.1 % area).
      on_multiple: several components → ``"warn"`` (default: the largest is kept with a
        warning when the others are specks, under 10 % of its area, else ``ValueError``),
        ``"error"`` (any second component) or ``"ignore"`` (keep the largest).
      geodesic_method: ``"exact"`` (default) or ``"marching"``, see ``geodesic_matrix``.
      dtype: float32 (default) or float64 (needs ``jax_enable_x64``).
      cache: for an image file, keep its mesh on disk and reuse it when the same file is
        loaded with the same options again (``gmds_jax.preprocess.mesh_cache``; the folder and
        an off switch are set by ``GMDS_JAX_MESH_CACHE``).  Geodesics are always computed.

    Options are checked before any work.  Raises ``ValueError`` naming the problem for bad
    input (bad option, missing/unreadable file, empty or full mask, too small a shape,
    mis-shaped, degenerate or self-intersecting polygon).  Warnings point at the caller's line.
    """
    _check_method(geodesic_method, "load_shape")
    dtype = float_dtype(dtype)
    vertices, faces = load_mesh(
        source, n_vertices=n_vertices, threshold=threshold, foreground=foreground,
        simplify_tolerance=simplify_tolerance, min_hole_area=min_hole_area,
        on_multiple=on_multiple, cache=cache, caller="load_shape",
    )  # fmt: skip
    return shape_from_mesh(vertices, faces, geodesic_method=geodesic_method, dtype=dtype)


@_warnings_at_caller
def load_mesh(
    source,
    *,
    n_vertices: int = DEFAULT_N_VERTICES,
    threshold: float | None = None,
    foreground: str = "auto",
    simplify_tolerance: float = 1.0,
    min_hole_area: float | None = None,
    on_multiple: str = "warn",
    cache: bool = True,
    caller: str = "load_mesh",
) -> tuple[np.ndarray, np.ndarray]:
    """The triangle mesh of ``load_shape`` (same arguments): vertices (V, 2) float64 and
    counter-clockwise faces (F, 3), without geodesics; an image file's mesh comes from the
    mesh cache when stored (``cache``)."""
    n_vertices = check_n_vertices(n_vertices, caller)
    threshold = check_binarize_options(threshold, foreground, caller)
    simplify_tolerance, min_hole_area = check_polygon_options(
        simplify_tolerance, min_hole_area, on_multiple, caller
    )
    if not isinstance(cache, (bool, np.bool_)):
        raise ValueError(f"{caller}: cache must be True or False, got {cache!r}")
    meshing = dict(
        threshold=threshold,
        foreground=foreground,
        simplify_tolerance=simplify_tolerance,
        min_hole_area=min_hole_area,
        on_multiple=on_multiple,
    )

    def build():
        return triangulate_polygon(source_to_polygon(source, **meshing), n_vertices)

    if cache and isinstance(source, (str, os.PathLike)) and os.path.isfile(source):
        return cached_mesh(source, dict(meshing, n_vertices=n_vertices), build)
    return build()
