"""``load_shape``: image / mask / polygon → triangulated ``Shape`` with geodesics (host)."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np

from ..geometry.geodesics import DEFAULT_METHOD, geodesic_matrix
from ..geometry.mesh import Shape, face_neighbors, vertex_areas
from .io import binarize, read_image
from .mesh_cache import cached_mesh
from .polygon import mask_to_polygon, validate_polygon
from .triangulate import triangle_angles, triangulate_polygon

__all__ = ["load_shape", "shape_from_mesh", "source_to_polygon"]

DEFAULT_N_VERTICES = 1000


def _as_polygon(source):
    """``source`` as polygon rings for ``validate_polygon``, or None if it is not a polygon.

    (n, 2) arrays and lists of points are one ring (an image two pixels wide is too small to
    mesh anyway); a list of (n, 2) arrays is the outer ring followed by holes."""
    if isinstance(source, np.ndarray):
        return source if source.ndim == 2 and source.shape[1] == 2 else None
    if not isinstance(source, (list, tuple)) or len(source) == 0:
        return None
    if all(isinstance(r, np.ndarray) and r.ndim == 2 and r.shape[1] == 2 for r in source):
        return list(source)
    try:
        arr = np.asarray(source, dtype=np.float64)
    except (ValueError, TypeError):
        return None
    return arr if arr.ndim == 2 and arr.shape[1] == 2 else None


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
    polygon = None if isinstance(source, (str, os.PathLike)) else _as_polygon(source)
    if polygon is not None:
        return validate_polygon(polygon)
    image = read_image(source) if isinstance(source, (str, os.PathLike)) else np.asarray(source)
    if image.ndim not in (2, 3) or image.dtype == object:
        raise ValueError(
            "source must be an image path, a 2-D mask/grey image, an (H, W, 3|4) colour image, "
            f"or an (n, 2) polygon; got an array of shape {image.shape}"
        )
    mask = binarize(image, threshold=threshold, foreground=foreground)
    rings, _ = mask_to_polygon(
        mask, simplify_tolerance=simplify_tolerance, min_hole_area=min_hole_area, on_multiple=on_multiple
    )
    return rings


def shape_from_mesh(vertices, faces, *, geodesic_method: str = DEFAULT_METHOD, dtype=jnp.float32) -> Shape:
    """Build a ``Shape`` (neighbours, areas, boundary, geodesics) from a planar triangle mesh."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    neighbors = face_neighbors(faces)
    boundary = np.zeros(len(vertices), dtype=bool)
    f, k = np.nonzero(neighbors < 0)
    boundary[faces[f, k]] = True
    boundary[faces[f, (k + 1) % 3]] = True
    D = geodesic_matrix((vertices, faces), method=geodesic_method, dtype=dtype)
    return Shape(
        vertices=jax.device_put(vertices.astype(dtype)),  # host arrays: jnp.asarray would compile per size
        faces=jax.device_put(faces.astype(np.int32)),
        neighbors=jax.device_put(neighbors.astype(np.int32)),
        areas=jax.device_put(vertex_areas(vertices, faces).astype(dtype)),
        boundary=jax.device_put(boundary),
        geodesics=D,
        diameter=jax.device_put(np.max(np.asarray(D))),
        min_angle=float(triangle_angles(vertices, faces).min()),
    )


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
        uint8/uint16 grey, float) or (H, W, 3|4) RGB(A) image; or a polygon — an (n, 2)
        array of xy vertices (x = column, y = row, pixel units), or a list of such rings
        (outer boundary first, then holes).
      n_vertices: target mesh size; the mesh has n_vertices ± 10 % vertices.
      threshold, foreground: binarisation (see ``gmds_jax.preprocess.binarize``): default
        mid-grey threshold, foreground polarity detected from the image border.
      simplify_tolerance: boundary simplification in pixels (Douglas-Peucker on the
        half-coverage contour), default 1 px.  Ignored for polygon input.
      min_hole_area: holes smaller than this (pixels) are filled; default max(8, 0.1 % area).
      on_multiple: several components → ``"warn"`` (default; the largest is kept), ``"error"``
        or ``"ignore"``.
      geodesic_method: ``"exact"`` (default) or ``"marching"``, see ``geodesic_matrix``.
      cache: for an image file, keep its mesh on disk and reuse it when the same file is
        loaded with the same options again (``gmds_jax.preprocess.mesh_cache``; the folder and
        an off switch are set by ``GMDS_JAX_MESH_CACHE``).  Geodesics are always computed.

    Raises ``ValueError`` naming the problem for bad input (missing/unreadable file, empty or
    full mask, too small a shape, degenerate or self-intersecting polygon, bad n_vertices).
    """
    if isinstance(n_vertices, bool) or not isinstance(n_vertices, (int, np.integer)):
        raise ValueError(f"n_vertices must be an integer, got {n_vertices!r}")
    meshing = dict(threshold=threshold, foreground=foreground, simplify_tolerance=simplify_tolerance, min_hole_area=min_hole_area, on_multiple=on_multiple)

    def build():
        return triangulate_polygon(source_to_polygon(source, **meshing), int(n_vertices))

    if cache and isinstance(source, (str, os.PathLike)) and os.path.isfile(source):
        vertices, faces = cached_mesh(source, dict(meshing, n_vertices=int(n_vertices)), build)
    else:
        vertices, faces = build()
    return shape_from_mesh(vertices, faces, geodesic_method=geodesic_method, dtype=dtype)
