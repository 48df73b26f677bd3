"""Masks and point lists → validated polygons with holes (host only, numpy).

A polygon is a list of closed rings, each an (n, 2) float64 array of xy vertices
(x = column, y = row, pixel units), without the closing repeat.  Ring 0 is the outer
boundary, counter-clockwise in xy (positive signed area); the others are holes, clockwise.
"""

from __future__ import annotations

import reprlib
import warnings

import numpy as np

from .._checks import finite_number

__all__ = [
    "mask_to_polygon",
    "check_polygon_options",
    "numbers_of",
    "validate_polygon",
    "polygon_area",
    "points_in_polygon",
    "ring_edges",
    "segments_distance",
]

MIN_PIXELS = 30  # below this a silhouette has too little area to mesh
ON_MULTIPLE = ("warn", "error", "ignore")
#: A second component at least this fraction of the largest one's area is no speck: with
#: ``on_multiple="warn"`` the mask is then refused as ambiguous (two shapes, or one broken in
#: pieces) instead of silently losing a part.  In the 1,107 images of Kimia-99, Tari-1000 and
#: myth-tools the largest second component is 3 % of the largest.
SPECK_FRACTION = 0.1


def signed_area(ring: np.ndarray) -> float:
    """Shoelace signed area of a closed ring (positive when counter-clockwise in xy)."""
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def polygon_area(rings: list[np.ndarray]) -> float:
    """Area enclosed by the outer ring minus the holes (units²)."""
    return abs(signed_area(rings[0])) - sum(abs(signed_area(r)) for r in rings[1:])


def ring_edges(rings: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Start and end points (E, 2), (E, 2) of all ring edges."""
    starts = np.concatenate(rings)
    ends = np.concatenate([np.roll(r, -1, axis=0) for r in rings])
    return starts, ends


def points_in_polygon(points: np.ndarray, rings: list[np.ndarray], chunk: int = 2048) -> np.ndarray:
    """Even-odd point-in-polygon test, (n,) bool; holes count as outside."""
    a, b = ring_edges(rings)
    ax, ay, bx, by = a[:, 0], a[:, 1], b[:, 0], b[:, 1]
    out = np.empty(len(points), dtype=bool)
    for s in range(0, len(points), chunk):  # memory ∝ chunk · E
        px, py = points[s : s + chunk, 0:1], points[s : s + chunk, 1:2]
        straddles = (ay > py) != (by > py)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = ax + (py - ay) * (bx - ax) / (by - ay)
        out[s : s + chunk] = (np.sum(straddles & (px < x_cross), axis=1) % 2) == 1
    return out


def segments_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance (n, m) from each point to each segment [a_j, b_j]."""
    ab = b - a
    ap = points[:, None, :] - a[None]
    t = np.clip(np.sum(ap * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(ap - t[..., None] * ab, axis=-1)


def _orient(p, q, r):
    return (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (
        r[..., 0] - p[..., 0]
    )


def _crossings(a: np.ndarray, b: np.ndarray, rows: slice) -> np.ndarray:
    """(len(rows), E) bool: segment i in ``rows`` crosses or overlaps segment j
    (touching at shared endpoints of neighbours does not count)."""
    A, B = a[rows, None], b[rows, None]
    C, D = a[None], b[None]
    d1, d2 = _orient(A, B, C), _orient(A, B, D)
    d3, d4 = _orient(C, D, A), _orient(C, D, B)
    cross = (d1 * d2 < 0) & (d3 * d4 < 0)
    # Collinear overlap: both orientations zero and the projections overlap.
    ab = (B - A)[..., 0, :]
    t_c = np.sum((C - A) * ab[:, None], -1)
    t_d = np.sum((D - A) * ab[:, None], -1)
    len2 = np.sum(ab * ab, -1)[:, None]
    lo, hi = np.minimum(t_c, t_d), np.maximum(t_c, t_d)
    overlap = (d1 == 0) & (d2 == 0) & (hi > 0) & (lo < len2)
    i = np.arange(rows.start, min(rows.stop, len(a)))
    overlap[i - rows.start, i] = False  # a segment trivially overlaps itself
    return cross | overlap


def is_simple(rings: list[np.ndarray], chunk: int = 512) -> bool:
    """True when no two edges of the polygon (any rings) cross or overlap."""
    a, b = ring_edges(rings)
    return not any(_crossings(a, b, slice(s, s + chunk)).any() for s in range(0, len(a), chunk))


def _clean_ring(ring: np.ndarray, scale: float) -> np.ndarray:
    """Drop a repeated closing point and consecutive duplicates."""
    if len(ring) > 1 and np.allclose(ring[0], ring[-1], atol=1e-12 * scale):
        ring = ring[:-1]
    step = np.linalg.norm(ring - np.roll(ring, 1, axis=0), axis=1)
    distinct = ring[step > 1e-12 * scale]
    return distinct if len(distinct) else ring[:1]  # all the same point: one distinct point


def numbers_of(a: np.ndarray, what: str) -> np.ndarray:
    """An object array of real numbers as float64, or ``ValueError`` "{what}, got ..." (numpy
    would turn None into NaN and fail on other objects with its own message)."""
    for v in a.flat:
        if not isinstance(v, (int, float, np.integer, np.floating, np.bool_)):
            raise ValueError(f"{what}, got an object array holding {reprlib.repr(v)}")
    try:
        return a.astype(np.float64)
    except OverflowError:
        raise ValueError(f"{what}, got an integer too large for a float") from None


def _ring_array(ring, k: int) -> np.ndarray:
    """Ring ``k`` as an (n, 2) float64 array, or ``ValueError`` saying what it is instead."""
    try:
        r = np.asarray(ring)
    except ValueError:  # ragged
        raise ValueError(
            f"polygon ring {k} must be an (n, 2) array of xy vertices, got {reprlib.repr(ring)}"
        ) from None
    if r.dtype == object:
        r = numbers_of(r, f"polygon ring {k} must hold xy coordinates (numbers)")
    if r.dtype.kind not in "biuf":
        raise ValueError(f"polygon ring {k} must hold real xy coordinates, got dtype {r.dtype}")
    if r.ndim != 2 or r.shape[1] != 2:
        raise ValueError(
            f"polygon ring {k} must be an (n, 2) array of xy vertices, got shape {r.shape}"
        )
    return r.astype(np.float64)


def _rings(source) -> list:
    """The rings of a polygon given as one ring (array or list of points) or a list of rings."""
    if isinstance(source, (list, tuple)):
        try:
            points = np.asarray(source)
        except ValueError:  # rings of different lengths
            return list(source)
        return list(source) if points.ndim == 3 or len(source) == 0 else [points]
    if isinstance(source, np.ndarray) and source.ndim == 3:
        return list(source)
    return [source]


def validate_polygon(source) -> list[np.ndarray]:
    """Check and orient a user polygon: an (n, 2) array, or a list of them (outer, holes...).

    Raises ``ValueError`` for fewer than 3 points, NaN/inf coordinates, zero area,
    self-intersections, or holes outside the outer ring.
    """
    rings_in = _rings(source)
    if not rings_in:
        raise ValueError(
            "polygon has no rings: expected an (n, 2) array of xy vertices or a list of them"
        )
    rings = []
    for k, r in enumerate(rings_in):
        r = _ring_array(r, k)
        if not np.all(np.isfinite(r)):
            raise ValueError(f"polygon ring {k} has NaN or infinite coordinates")
        scale = max(1.0, float(np.abs(r).max())) if r.size else 1.0
        r = _clean_ring(r, scale)
        if len(r) < 3:
            raise ValueError(
                f"polygon ring {k} has {len(r)} distinct point{'' if len(r) == 1 else 's'}; at least 3 are needed"
            )
        spread = np.linalg.svd(r - r.mean(0), compute_uv=False)
        if spread[1] <= 1e-12 * scale:
            raise ValueError(f"polygon ring {k} has zero area (collinear points)")
        want_ccw = k == 0
        if (signed_area(r) > 0) != want_ccw:
            r = r[::-1].copy()
        # Tested as oriented: the float crossing test can differ on a reversed ring, and the
        # test of all rings below must not blame holes for the outer ring's own touch.
        if not is_simple([r]):
            raise ValueError(f"polygon ring {k} is self-intersecting")
        rings.append(r)
    if not is_simple(rings):
        raise ValueError("polygon rings intersect: holes touch each other or the outer ring")
    for k, hole in enumerate(rings[1:], start=1):
        if not points_in_polygon(hole[:1], rings[:1])[0]:
            raise ValueError(f"hole {k} lies outside the outer ring")
    return rings


def _pixels(value, name: str) -> float:
    """``value`` as a float >= 0, or ``ValueError`` naming ``name``."""
    try:
        number = finite_number(value, name)
    except ValueError:
        number = None
    if number is None or number < 0:
        raise ValueError(f"{name} must be a finite number >= 0 (pixels), got {value!r}")
    return number


def check_polygon_options(
    simplify_tolerance, min_hole_area, on_multiple, caller: str = "mask_to_polygon"
):
    """(simplify_tolerance, min_hole_area) as floats (min_hole_area None stays None), after
    checking ``on_multiple``; ``ValueError`` naming ``caller`` otherwise."""
    if not isinstance(on_multiple, str) or on_multiple not in ON_MULTIPLE:
        raise ValueError(
            f"{caller}: on_multiple must be 'warn', 'error' or 'ignore', got {on_multiple!r}"
        )
    tolerance = _pixels(simplify_tolerance, f"{caller}: simplify_tolerance")
    return tolerance, None if min_hole_area is None else _pixels(
        min_hole_area, f"{caller}: min_hole_area"
    )


def mask_to_polygon(
    mask: np.ndarray,
    *,
    simplify_tolerance: float = 1.0,
    min_hole_area: float | None = None,
    on_multiple: str = "warn",
) -> tuple[list[np.ndarray], np.ndarray]:
    """Boundary polygon of the largest 4-connected component of a binary mask.

    Args:
      mask: (H, W) bool foreground mask.
      simplify_tolerance: Douglas-Peucker tolerance in pixels applied to the
        half-coverage contour (``skimage.measure.find_contours`` at level 0.5); 1 px removes
        the pixel staircase while keeping every feature wider than a pixel.  Lowered
        automatically where simplification would make the polygon self-intersect.
      min_hole_area: holes smaller than this many pixels are filled (default: 8 px or 0.1 %
        of the component's area, whichever is larger) — single-pixel holes are noise.
      on_multiple: what to do when the mask has several components: ``"warn"`` (keep the
        largest and warn, when every other one is under ``SPECK_FRACTION`` of its area: specks
        of noise; a larger second component is a ``ValueError``), ``"error"`` (refuse any
        second component) or ``"ignore"`` (keep the largest, whatever the others' sizes).

    Returns the rings and the kept component's mask.
    """
    from scipy import ndimage
    from skimage import measure

    simplify_tolerance, min_hole_area = check_polygon_options(
        simplify_tolerance, min_hole_area, on_multiple
    )
    mask = np.asarray(mask)
    if mask.ndim != 2 or mask.dtype.kind not in "biuf":
        raise ValueError(
            f"mask_to_polygon: mask must be an (H, W) bool array, got {mask.dtype} of shape {mask.shape}"
        )
    mask = mask.astype(bool)
    labels, n = ndimage.label(mask)  # 4-connectivity: diagonal touches are separate parts
    if n == 0:
        raise ValueError("empty mask: no foreground pixels")
    sizes = np.bincount(labels.ravel())[1:]
    keep = int(np.argmax(sizes)) + 1
    if n > 1:
        ordered = sorted(sizes.tolist(), reverse=True)
        msg = f"mask has {n} connected components (sizes {ordered[:5]}...); keeping the largest"
        if on_multiple == "error":
            raise ValueError(msg.replace("; keeping the largest", ""))
        largest, second = ordered[:2]
        # (a largest component too small to mesh gets that error below instead)
        if on_multiple == "warn" and largest >= MIN_PIXELS and second >= SPECK_FRACTION * largest:
            raise ValueError(
                f"mask has {n} connected components and the second largest ({second} pixels) is "
                f"{second / largest:.0%} of the largest ({largest} pixels): not a speck of noise, so "
                "which one is the shape is ambiguous; crop the image to one shape, or pass "
                "on_multiple='ignore' (gmds-jax: --on-multiple ignore) to keep the largest"
            )
        if on_multiple == "warn":
            warnings.warn(msg, stacklevel=2)
    component = labels == keep
    area = int(component.sum())
    if area < MIN_PIXELS:
        pieces = (
            f" (the largest of {n} 4-connected components of {int(sizes.sum())} foreground "
            "pixels: pixels that touch only at corners are not connected)"
            if n > 1
            else ""
        )
        raise ValueError(
            f"shape too small to mesh: {area} pixels{pieces}, the minimum is {MIN_PIXELS}"
        )
    if min_hole_area is None:
        min_hole_area = max(8.0, 1e-3 * area)
    holes, n_holes = ndimage.label(ndimage.binary_fill_holes(component) & ~component)
    if n_holes:
        hole_sizes = np.bincount(holes.ravel())
        small = np.flatnonzero(hole_sizes < min_hole_area)
        component = component | np.isin(holes, small[small > 0])
    padded = np.pad(component, 1).astype(np.float64)
    contours = measure.find_contours(padded, 0.5, fully_connected="low")
    # (row, col) → (x, y), undo the padding.
    closed = [c[:, ::-1] - 1.0 for c in contours if len(c) > 3]
    closed.sort(key=lambda r: -abs(signed_area(r[:-1])))
    tol = simplify_tolerance
    while True:
        simplified = [
            measure.approximate_polygon(c, tol)[:-1] if tol > 0 else c[:-1] for c in closed
        ]
        simplified = [s if len(s) >= 3 else c[:-1] for s, c in zip(simplified, closed)]
        try:
            return validate_polygon(simplified), component
        except ValueError:
            if tol == 0:
                raise
            tol = tol / 2 if tol > 0.1 else 0.0
