"""``Sampled``: a shape's arrays as the solvers need them (host construction, padding).

A GMDS / Gromov-Hausdorff problem between shapes S and Q needs, for each shape, its mesh
(faces, face neighbours, vertex fans for triangle hopping), its vertex geodesics D (V, V)
for the interpolated distances of eq. 29-30, and its farthest-point samples with their
Voronoi measure (§2.1, §6.1, §6.4).  ``sampled`` builds this once per shape on the host;
``pad_sampled`` pads it to bucketed sizes so that shapes of different sizes share one
compiled solver (padding is never reached: no real face or fan refers to it, and padded
vertices are masked out of every search).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ._checks import positive_int
from .geometry.mesh import Shape

__all__ = [
    "Sampled",
    "StackedGeodesics",
    "sampled",
    "pad_sampled",
    "rescaled",
    "stack_padded",
    "bucket_size",
    "stack",
    "select",
]


class StackedGeodesics(eqx.Module):
    """The (V, V) geodesic matrix of shape ``index`` of a stack (K, V, V), read in place.

    Indexing gathers only the entries asked for: a vmapped ``stack[k]`` would copy the whole
    V×V matrix for every pair of a batch (memory and, on a CPU, most of a solve's time).
    Supports ``D[rows]``, ``D[rows, cols]`` (integer arrays, broadcast) and ``D[:, cols]``.
    """

    stack: Float[Array, "K V V"]
    index: Int[Array, ""]

    @property
    def shape(self) -> tuple[int, int]:
        return self.stack.shape[1:]

    @property
    def dtype(self):
        return self.stack.dtype

    def __getitem__(self, key):
        key = key if isinstance(key, tuple) else (key,)
        if len(key) == 2 and isinstance(key[0], slice):
            if key[0] != slice(None):
                raise IndexError("only D[:, cols] slicing is supported")
            cols = jnp.asarray(key[1])
            rows = jnp.arange(self.shape[0]).reshape((-1,) + (1,) * cols.ndim)
            return self.stack[self.index, rows, cols]
        if any(isinstance(k, slice) for k in key):
            raise IndexError("index a StackedGeodesics with integer arrays or D[:, cols]")
        return self.stack[(self.index, *key)]


class Sampled(eqx.Module):
    """One shape prepared for GMDS (all arrays; vmappable once padded to common sizes).

    Attributes:
      vertices: (V, 2) xy (shape units).
      faces: (F, 3) int32 vertex indices; neighbors: (F, 3) face across edge (f[k], f[k+1]), -1 boundary.
      fan: (V, W) int32 faces incident to each vertex, -1 padded; fan_next: (V, W) int32 the
        vertex after v in face ``fan[v, w]`` (the hop tests' probe into that face), -1 padded.
      geodesics: (V, V) inner distances between vertices (or a ``StackedGeodesics`` view).
      areas: (V,) vertex areas (zero for padding).
      valid: (V,) True for real (unpadded) vertices.
      samples: (N,) farthest-point sample vertices, coarse to fine (prefixes are coverings).
      to_samples: (V, N) geodesic distances from every vertex to each sample (columns of D,
        kept apart because every solver step reads them).
      measure: (N,) Voronoi areas of the samples divided by the area (sums to 1).
      area, diameter: () the shape's area and largest inner distance.
      ball_distances: (N, V) each sample's distances to all vertices in ascending order (inf
        for padding); ball_area, ball_moment: (N, V) cumulative sums over that order of the
        vertices' area fractions a_v / area and of a_v / area · d (padding: never read).  Any
        area-weighted histogram of a sample's distances is then a few differences of these
        at the bin edges (``solvers.init.histograms_from_balls``): no scatter per pair.
    """

    vertices: Float[Array, "*batch V 2"]
    faces: Int[Array, "*batch F 3"]
    neighbors: Int[Array, "*batch F 3"]
    fan: Int[Array, "*batch V W"]
    fan_next: Int[Array, "*batch V W"]
    geodesics: Float[Array, "*batch V V"] | StackedGeodesics
    areas: Float[Array, "*batch V"]
    valid: Bool[Array, "*batch V"]
    samples: Int[Array, "*batch N"]
    to_samples: Float[Array, "*batch V N"]
    measure: Float[Array, "*batch N"]
    area: Float[Array, "*batch"]
    diameter: Float[Array, "*batch"]
    ball_distances: Float[Array, "*batch N V"]
    ball_area: Float[Array, "*batch N V"]
    ball_moment: Float[Array, "*batch N V"]
    # (``*batch``: the leading axes of ``stack``-ed shapes; none for one shape.)

    @property
    def n_samples(self) -> int:
        return self.samples.shape[0]

    def sample_geodesics(self) -> Array:
        """(N, N) geodesic distances between the samples."""
        return self.to_samples[self.samples]

    def voronoi_cells(self) -> Array:
        """(V,) int32: each vertex's geodesically nearest sample (its Voronoi cell, §2.1)."""
        return jnp.argmin(self.to_samples, axis=1).astype(jnp.int32)


def _fans(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """(V, W) faces incident to each vertex, -1 padded."""
    v = faces.ravel()
    f = np.repeat(np.arange(len(faces)), 3)
    order = np.argsort(v, kind="stable")
    v, f = v[order], f[order]
    counts = np.bincount(v, minlength=n_vertices)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    fan = -np.ones((n_vertices, int(counts.max())), np.int64)
    fan[v, np.arange(len(v)) - start[v]] = f
    return fan


def _fan_successors(faces: np.ndarray, fan: np.ndarray) -> np.ndarray:
    """(V, W) ``Sampled.fan_next``: for each vertex v and face f = fan[v, w], the corner of f
    after v (in f's order), -1 where the fan is padded."""
    corners = faces[np.maximum(fan, 0)]  # (V, W, 3)
    at = np.argmax(corners == np.arange(len(fan))[:, None, None], axis=2)
    after = np.take_along_axis(corners, ((at + 1) % 3)[..., None], 2)[..., 0]
    return np.where(fan >= 0, after, -1)


def _farthest_points(D: np.ndarray, n: int, start: int) -> np.ndarray:
    """``farthest_point_sampling`` on the host (the same samples, no compilation per size)."""
    samples = np.zeros(n, np.int32)
    samples[0] = start
    nearest = D[start].copy()
    for k in range(1, n):
        samples[k] = np.argmax(nearest)
        np.minimum(nearest, D[samples[k]], out=nearest)
    return samples


def _balls(to_samples: np.ndarray, area_fractions: np.ndarray, dtype):
    """``Sampled.ball_*``: sorted rows of ``to_samples.T`` and their cumulative sums (float64
    on the host, so the differences taken per pair lose nothing to float32 accumulation)."""
    rows = to_samples.T.astype(np.float64)  # (N, V)
    order = np.argsort(rows, axis=1, kind="stable")
    dist = np.take_along_axis(rows, order, 1)
    w = area_fractions.astype(np.float64)[order]
    return (
        dist.astype(dtype),
        np.cumsum(w, axis=1).astype(dtype),
        np.cumsum(w * dist, axis=1).astype(dtype),
    )


#: rows (and columns) of the blocks a distance matrix is checked in: temporaries of a block, not V × V
_CHECK_ROWS = 256


def check_distance_matrix(D: np.ndarray, V: int | None, what: str) -> None:
    """``ValueError`` unless ``D`` is a (V, V) matrix (any square one for V None) of finite,
    non-negative, symmetric distances with a zero diagonal (the solvers count each pair once).
    Checked by blocks of rows, so that a 50,000-vertex matrix needs no second copy."""
    if D.ndim != 2 or D.shape[0] != D.shape[1] or (V is not None and D.shape != (V, V)):
        expected = "a square (n, n) matrix" if V is None else f"({V}, {V}) for {V} vertices"
        raise ValueError(f"{what} has shape {D.shape}, expected {expected}")
    n, b = D.shape[0], _CHECK_ROWS
    lowest = largest = asymmetry = 0.0
    for r in range(0, n, b):
        rows = D[r : r + b]
        if not np.all(np.isfinite(rows)):
            hint = "" if V is None else " (NaN or inf: is the mesh connected?)"
            raise ValueError(f"{what} has non-finite entries{hint}")
        lowest, largest = min(lowest, float(rows.min())), max(largest, float(rows.max()))
        for c in range(r, n, b):  # square tiles against their mirror: cache-sized reads
            tile = np.abs(D[r : r + b, c : c + b] - D[c : c + b, r : r + b].T)
            asymmetry = max(asymmetry, float(np.max(tile)))
    if lowest < 0:
        raise ValueError(f"{what} has negative entries (min {lowest:.3g}); distances are >= 0")
    # Exact geodesics are symmetric to the bit; others (fast marching) to their accuracy.
    if asymmetry > 1e-5 * largest:
        raise ValueError(
            f"{what} is not symmetric (largest |D - D.T| = {asymmetry:.3g}, "
            f"{asymmetry / largest:.2%} of the largest distance); symmetrise it, e.g. (D + D.T) / 2"
        )
    if D.size and float(np.max(np.abs(np.diagonal(D)))) > 1e-5 * largest:
        raise ValueError(f"{what} has a non-zero diagonal (the distance of a point to itself is 0)")


def vertices_needed(n_samples: int, sampling: int) -> int:
    """Mesh vertices that farthest-point ``sampling`` k of ``n_samples`` samples needs
    (``sampled``: sampling k ≥ 1 starts at position n_samples + k - 1 of sampling 0's
    sequence)."""
    return n_samples + sampling


def check_sampling(sampling, n_samples: int) -> int:
    """``sampling`` as an int in [0, n_samples), or ``ValueError`` naming it."""
    sampling = positive_int(sampling, "sampling", 0)
    if sampling >= n_samples:
        raise ValueError(f"sampling must be below n_samples={n_samples}, got {sampling}")
    return sampling


def sampled(
    shape: Shape, n_samples: int = 50, *, scale: float | None = None, sampling: int = 0
) -> Sampled:
    """Prepare ``shape`` for GMDS with ``n_samples`` farthest-point samples (host).

    The first sample is the vertex of largest eccentricity (an intrinsic choice, so the
    sampling moves with the shape under rigid motions and bendings).  ``sampling`` = k > 0
    starts the farthest-point sequence instead from the k-th vertex that sampling 0 leaves
    out (the vertex its sequence would pick at position ``n_samples + k - 1``): another
    intrinsic sampling of the same shape, never sampling 0's set
    (``pairwise_distances(samplings=...)`` takes the least distance over several).
    ``scale`` multiplies all lengths (e.g. 1/sqrt(area) for unit-area shapes).  Everything
    here runs in numpy: a folder of shapes of many sizes compiles nothing.
    """
    V = shape.n_vertices
    n_samples = positive_int(n_samples, "n_samples", 3)
    if n_samples > V:
        raise ValueError(
            f"n_samples={n_samples} exceeds the shape's {V} mesh vertices; load it with more vertices"
        )
    D = np.asarray(shape.geodesics)
    check_distance_matrix(D, V, "the shape's geodesic matrix")
    s = 1.0 if scale is None else float(scale)
    if not np.isfinite(s) or s <= 0:
        raise ValueError(f"scale must be a positive number, got {scale!r}")
    dtype = D.dtype
    faces = np.asarray(shape.faces)
    areas = np.asarray(shape.areas, dtype)
    sampling = check_sampling(sampling, n_samples)
    first = int(np.argmax(np.max(D, axis=1)))
    if sampling:
        # Not one of sampling 0's own samples: from sample 1 (the farthest vertex from
        # sample 0) the farthest vertex is sample 0 again, so that sampling is sampling 0's
        # set on every shape, and later samples give it back on many.
        if vertices_needed(n_samples, sampling) > V:
            raise ValueError(
                f"sampling={sampling} with n_samples={n_samples} needs n_samples + sampling <= "
                f"the shape's {V} mesh vertices; load it with more vertices"
            )
        first = int(_farthest_points(D, n_samples + sampling, first)[-1])
    samples = _farthest_points(D, int(n_samples), first)
    cells = np.argmin(D[samples], axis=0)  # Voronoi cells (``voronoi_areas``)
    mu = np.bincount(cells, weights=areas, minlength=len(samples))
    scaled = D if s == 1.0 else D * dtype.type(s)
    to_samples = scaled[:, samples]
    ball_distances, ball_area, ball_moment = _balls(
        to_samples, areas / areas.sum(dtype=np.float64), dtype
    )
    fan = _fans(faces, V)
    return Sampled(
        vertices=jax.device_put(np.asarray(shape.vertices, dtype) * dtype.type(s)),
        faces=jax.device_put(faces.astype(np.int32)),
        neighbors=jax.device_put(np.asarray(shape.neighbors, np.int32)),
        fan=jax.device_put(fan.astype(np.int32)),
        fan_next=jax.device_put(_fan_successors(faces, fan).astype(np.int32)),
        geodesics=jax.device_put(scaled),
        areas=jax.device_put(areas * dtype.type(s * s)),
        valid=jax.device_put(np.ones(V, bool)),
        samples=jax.device_put(samples),
        to_samples=jax.device_put(to_samples),
        measure=jax.device_put((mu / mu.sum()).astype(dtype)),
        area=jax.device_put(areas.sum(dtype=dtype) * dtype.type(s * s)),
        diameter=jax.device_put(np.asarray(shape.diameter, dtype) * dtype.type(s)),
        ball_distances=jax.device_put(ball_distances),
        ball_area=jax.device_put(ball_area),
        ball_moment=jax.device_put(ball_moment),
    )


def bucket_size(n: int, step: int, per_octave: int = 8) -> int:
    """``n`` rounded up to a multiple of max(``step``, 2^⌊log₂ n⌋ / ``per_octave``): a few
    sizes per doubling, so padding adds at most 1/``per_octave`` (plus ``step``) to the work."""
    n = int(n)
    unit = max(int(step), (1 << max(n.bit_length() - 1, 0)) // per_octave)
    return -(-n // unit) * unit


#: Padding steps of a solve's sizes (``padded_sizes``).
VERTEX_BUCKET = 64
FACE_BUCKET = 128
FAN_BUCKET = 2
#: The least fan width of a single pair's solve (``padded_sizes``' ``min_fan_width``).
PAIR_FAN_WIDTH = 12


def padded_sizes(
    n_vertices: int, n_faces: int, fan_width: int, min_fan_width: int = 0
) -> tuple[int, int, int]:
    """The (V, F, W) that shapes of these sizes (the largest of a pair or a group) are padded
    to before a solve: each distinct result is one compiled program.

    Vertices are bucketed (a few sizes per doubling: the work grows with V).  Faces are padded
    to twice the padded vertex count, which every planar triangulation fits (F < 2V): no solve
    reads the face list except by index, so the face count costs nothing and then never
    splits programs (it fell in three buckets among real silhouettes meshed at one vertex
    count).  The fan width (the most faces at one vertex: 7-11 there, set by a single vertex)
    goes up in steps of 2, to at least ``min_fan_width``: the face hops probe n × W faces per
    sweep, so W costs time (10 → 12: 3-5 % of a solve), and a matrix pads all its shapes to
    one width anyway; single pairs (``PAIR_FAN_WIDTH``) pay that for one program instead of
    several."""
    V = bucket_size(n_vertices, VERTEX_BUCKET)
    F = max(2 * V, bucket_size(n_faces, FACE_BUCKET))
    return V, F, max(int(min_fan_width), bucket_size(fan_width, FAN_BUCKET))


def _padding(dv: int, df: int, dw: int) -> dict:
    """How each padded field of ``Sampled`` grows: field → (pad widths, fill value)."""
    rows_v, rows_f, cols_v = [(0, dv), (0, 0)], [(0, df), (0, 0)], [(0, 0), (0, dv)]
    fans = ([(0, dv), (0, dw)], -1)
    return {
        "vertices": (rows_v, 0), "faces": (rows_f, 0), "neighbors": (rows_f, -1), "fan": fans, "fan_next": fans,
        "geodesics": ([(0, dv), (0, dv)], 0), "areas": ([(0, dv)], 0), "valid": ([(0, dv)], False), "to_samples": (rows_v, 0),
        "ball_distances": (cols_v, np.inf), "ball_area": (cols_v, 0), "ball_moment": (cols_v, 0),
    }  # fmt: skip


def _sizes(x: Sampled) -> tuple[int, int, int]:
    return x.vertices.shape[0], x.faces.shape[0], x.fan.shape[1]


def _padding_for(x: Sampled, n_vertices: int, n_faces: int, fan_width: int) -> dict:
    V, F, W = _sizes(x)
    if n_vertices < V or n_faces < F or fan_width < W:
        raise ValueError(
            f"cannot pad (V={V}, F={F}, W={W}) down to ({n_vertices}, {n_faces}, {fan_width})"
        )
    return _padding(n_vertices - V, n_faces - F, fan_width - W)


def rescaled(x: Sampled, c) -> Sampled:
    """The shape scaled by ``c`` > 0 (lengths × c, areas × c²; the mesh and the samples
    unchanged): GMDS maps of two shapes scaled alike are the maps of the shapes themselves,
    so a loss with an absolute scale (``GemanMcClure(eps)``) can be used relative to a
    diameter.  Needs plain (V, V) geodesics."""
    if isinstance(x.geodesics, StackedGeodesics):
        raise TypeError("rescaled needs a shape's own (V, V) geodesics, not a stack view")
    lengths = ("vertices", "geodesics", "to_samples", "diameter", "ball_distances", "ball_moment")
    out = {name: getattr(x, name) * c for name in lengths}
    out.update(areas=x.areas * c**2, area=x.area * c**2)
    return eqx.tree_at(lambda s: [getattr(s, k) for k in out], x, list(out.values()))


def pad_sampled(x: Sampled, n_vertices: int, n_faces: int, fan_width: int) -> Sampled:
    """``x`` padded to (n_vertices, n_faces, fan_width); the padding is never reached.

    Traceable (inside a jitted solver); on concrete arrays it pads in numpy (no compilation
    per size)."""
    spec = _padding_for(x, n_vertices, n_faces, fan_width)
    xp = jnp if any(isinstance(a, jax.core.Tracer) for a in jax.tree.leaves(x)) else np
    put = jnp.asarray if xp is jnp else jax.device_put
    padded = {
        k: put(xp.pad(getattr(x, k), widths, constant_values=value))
        for k, (widths, value) in spec.items()
    }
    return dataclasses.replace(x, **padded)


def _to_device(a: np.ndarray) -> jax.Array:
    """A host array as a JAX array; on a CPU without a copy (the array is then owned by JAX
    and must not be written to again)."""
    if jax.default_backend() == "cpu" and a.flags.c_contiguous and a.ctypes.data % 64 == 0:
        return jax.dlpack.from_dlpack(a)
    return jax.device_put(a)


def _stacked_fields(x: Sampled, n: int, sizes: tuple[int, int, int]) -> dict:
    """{field: (shape, dtype)} of ``n`` shapes like ``x`` padded to ``sizes`` and stacked (any
    ``x`` of the same sample count: only the padded sizes matter)."""
    spec = _padding(*(s - t for s, t in zip(sizes, _sizes(x))))
    out = {}
    for field in dataclasses.fields(x):
        a = np.asarray(getattr(x, field.name))
        widths, _ = spec.get(field.name, ([(0, 0)] * a.ndim, 0))
        out[field.name] = ((n,) + tuple(d + w for d, (_, w) in zip(a.shape, widths)), a.dtype)
    return out


def stacked_struct(x: Sampled, n: int, sizes: tuple[int, int, int]) -> Sampled:
    """The ``jax.ShapeDtypeStruct``s of ``n`` shapes like ``x`` padded to ``sizes`` and
    stacked (``stack_padded``'s output, for compiling before the stack exists)."""
    fields = _stacked_fields(x, n, sizes)
    return Sampled(**{name: jax.ShapeDtypeStruct(*sd) for name, sd in fields.items()})


def _stack_row(out: dict, k: int, x: Sampled, sizes: tuple[int, int, int], n: int) -> None:
    """Write ``x`` padded to ``sizes`` = (V, F, W) as row ``k`` of the stacked arrays ``out``
    (allocated for ``n`` rows when empty): the values, then only the padding."""
    spec = _padding_for(x, *sizes)
    if not out:
        out.update({name: _aligned_empty(*sd) for name, sd in _stacked_fields(x, n, sizes).items()})
    for field in dataclasses.fields(x):
        a = np.asarray(getattr(x, field.name))
        _, fill = spec.get(field.name, (None, 0))
        row = out[field.name][k, ...]  # a view, also of a scalar field
        inner = tuple(slice(0, d) for d in a.shape)
        row[inner] = a
        for axis, d in enumerate(a.shape):  # the padding: slabs beyond each axis's extent
            if row.shape[axis] > d:
                row[inner[:axis] + (slice(d, None),)] = fill


def stack_padded(
    xs: list,
    n_vertices: int,
    n_faces: int,
    fan_width: int,
    *,
    release: bool = False,
    rows: int | None = None,
) -> Sampled:
    """The concrete shapes ``xs`` padded alike and stacked (host, numpy): every stacked array
    is allocated once and filled in place.  With ``release`` the entries of the list ``xs`` are
    set to None as they are copied (their arrays are freed unless referenced elsewhere): the
    (K, V, V) geodesics are written into untouched memory row by row and handed to JAX without
    a copy on a CPU, so memory holds about one copy of them at any time, not two.  ``rows``
    (≥ len(xs)): the stack's row count, the rows past the shapes zero (never indexed; one row
    count, hence one compiled program, for blocks of slightly different sizes)."""
    out, sizes, rows = {}, (n_vertices, n_faces, fan_width), rows or len(xs)
    for k, x in enumerate(xs):
        _stack_row(out, k, x, sizes, rows)
        if release:
            xs[k] = None
    return _stacked(out, len(xs))


def stack_loaded(
    load,
    n: int,
    n_vertices: int,
    n_faces: int,
    fan_width: int,
    workers: int = 2,
    rows: int | None = None,
) -> Sampled:
    """``stack_padded`` of the ``n`` shapes ``load(k)`` (k = 0 … n-1, e.g. read from disk),
    loaded and copied by ``workers`` threads (reading, checking and copying release the GIL):
    about one unpadded shape per thread in memory at a time."""
    from concurrent.futures import ThreadPoolExecutor

    out, sizes = {}, (n_vertices, n_faces, fan_width)
    _stack_row(out, 0, load(0), sizes, rows or n)  # allocates the stacked arrays

    def fill(rows):
        for k in rows:
            _stack_row(out, k, load(k), sizes, n)

    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(fill, [range(1 + w, n, workers) for w in range(workers)]))
    return _stacked(out, n)


def _stacked(out: dict, n: int) -> Sampled:
    """The filled stacked arrays ``out`` as a ``Sampled`` (rows from ``n`` on zeroed)."""
    for a in out.values():
        a[n:] = 0
    return Sampled(**{name: _to_device(out.pop(name)) for name in list(out)})


def _aligned_empty(shape, dtype) -> np.ndarray:
    """An uninitialised array at a 64-byte boundary (its pages are committed as written)."""
    dtype = np.dtype(dtype)
    n = int(np.prod(shape)) * dtype.itemsize
    raw = np.empty(n + 64, np.uint8)
    offset = -raw.ctypes.data % 64
    return raw[offset : offset + n].view(dtype).reshape(shape)


def stack(xs):
    """Prepared shapes (or any PyTrees of equal shapes) stacked along a new axis 0, for
    ``jax.vmap``: ``Sampled`` shapes of different sizes are first padded to the largest
    (``pad_sampled``; padding changes no result), and all must have as many samples.  In
    numpy when the arrays are concrete: no compilation per count and size."""
    xs = list(xs)
    if not xs:
        raise ValueError("stack needs at least one shape")
    if all(isinstance(x, Sampled) for x in xs):
        counts = sorted({x.n_samples for x in xs})
        if len(counts) > 1:
            raise ValueError(f"stacked shapes need equal sample counts, got {counts}")
        sizes = [max(size) for size in zip(*map(_sizes, xs))]
        xs = [x if list(_sizes(x)) == sizes else pad_sampled(x, *sizes) for x in xs]
    traced = any(isinstance(a, jax.core.Tracer) for a in jax.tree.leaves(xs))
    return jax.tree.map(lambda *a: jnp.stack(a) if traced else jax.device_put(np.stack(a)), *xs)


def select(xs: Sampled, index) -> Sampled:
    """Shape ``index`` of stacked ``Sampled`` shapes, its geodesics read in place from the
    stack (``StackedGeodesics``): under ``jax.vmap`` over indices nothing V×V is copied."""
    picked = jax.tree.map(lambda a: a[index], eqx.tree_at(lambda x: x.geodesics, xs, None))
    return eqx.tree_at(
        lambda x: x.geodesics,
        picked,
        StackedGeodesics(xs.geodesics, jnp.asarray(index)),
        is_leaf=lambda x: x is None,
    )
