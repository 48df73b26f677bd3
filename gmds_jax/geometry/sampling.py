"""Farthest-point sampling and the Voronoi-cell measure of a sample set (paper §2.1, §6.4).

The public functions check their arguments and call jit-compiled kernels.  Shapes are
always checked; values (index ranges, NaN or negative distances) only when they are
concrete, not traced under the caller's ``jax.jit`` or ``jax.vmap``.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from .._checks import positive_int

__all__ = ["farthest_point_sampling", "voronoi_areas", "voronoi_cells"]


def _traced(x) -> bool:
    return isinstance(x, jax.core.Tracer)


def _as_array(x):
    """``x`` itself if it is an array (a tracer included), else as a numpy array."""
    return x if isinstance(x, (jax.Array, np.ndarray)) else np.asarray(x)


def _matrix_size(D, name: str) -> int:
    """V of a square distance matrix D (V, V) of real numbers, or ``ValueError``."""
    if D.ndim != 2 or D.shape[0] != D.shape[1] or D.shape[0] == 0:
        raise ValueError(
            f"{name}: D must be a square (V, V) distance matrix with V >= 1, got shape {D.shape}"
        )
    if not (jnp.issubdtype(D.dtype, jnp.floating) or jnp.issubdtype(D.dtype, jnp.integer)):
        raise ValueError(f"{name}: D must hold real distances, got dtype {D.dtype}")
    return D.shape[0]


def _check_distances(block: np.ndarray, name: str, what: str = "D") -> None:
    """``ValueError`` if the host array ``block`` (a part of D) holds NaN or negative values
    (one pass: NaN fails ``>= 0`` too)."""
    if not (block >= 0).all():
        if np.isnan(block).any():
            raise ValueError(f"{name}: {what} contains NaN distances")
        raise ValueError(
            f"{name}: {what} contains negative distances (min {block.min():.6g}); distances must be >= 0"
        )


def _vertex_indices(samples, V: int, name: str):
    """``samples`` as a 1-D array of indices into V vertices, or ``ValueError``."""
    samples = _as_array(samples)
    if samples.ndim != 1 or samples.shape[0] == 0 or not jnp.issubdtype(samples.dtype, jnp.integer):
        raise ValueError(
            f"{name}: samples must be a non-empty 1-D array of vertex indices, got shape {samples.shape} of {samples.dtype}"
        )
    if not _traced(samples):
        host = np.asarray(samples)
        if host.min() < 0 or host.max() >= V:
            bad = host[(host < 0) | (host >= V)][0]
            raise ValueError(f"{name}: samples must be vertex indices in [0, {V - 1}], got {bad}")
    return samples


@functools.partial(jax.jit, static_argnames=("n",))
def _farthest_point_sampling(D: jax.Array, n: int, start: jax.Array, valid: jax.Array) -> jax.Array:
    samples = jnp.zeros(n, jnp.int32).at[0].set(start)
    nearest = jnp.where(valid, D[start], -jnp.inf)

    def body(k, state):
        samples, nearest = state
        nxt = jnp.argmax(nearest).astype(jnp.int32)
        return samples.at[k].set(nxt), jnp.minimum(nearest, jnp.where(valid, D[nxt], -jnp.inf))

    samples, _ = jax.lax.fori_loop(1, n, body, (samples, nearest))
    return samples


def farthest_point_sampling(
    D: jax.Array, n: int, *, start: int | jax.Array = 0, mask: jax.Array | None = None
) -> jax.Array:
    """Indices (n,) of a farthest-point sampling of the vertices under metric D (V, V).

    Each new sample is the vertex farthest (in D) from those already chosen, so the first k
    samples form an r_k-covering with r_k non-increasing (§6.4).  ``n`` is a concrete int
    (the result's length); ``start`` is the first sample; ``mask`` (V,) bool marks the real
    vertices of a padded matrix (padding is never chosen).  Distances must be >= 0 with a
    zero diagonal; inf (vertices in separate pieces) is fine.

    Raises ``ValueError`` for bad arguments, and when fewer than n vertices are at positive
    distance from each other (the samples would repeat).
    """
    name = "farthest_point_sampling"
    if _traced(n):
        raise ValueError(
            f"{name}: n must be a concrete integer (it is the length of the result), not a traced value"
        )
    n = positive_int(n, f"{name}: n")
    D = _as_array(D)
    V = _matrix_size(D, name)
    if n > V:
        raise ValueError(f"{name}: n must be in [1, {V}] (the number of vertices), got {n}")
    start_given, start = start, _as_array(start)
    if start.ndim != 0 or not jnp.issubdtype(start.dtype, jnp.integer):
        raise ValueError(f"{name}: start must be an integer vertex index, got {start_given!r}")
    if not _traced(start) and not 0 <= int(start) < V:
        raise ValueError(f"{name}: start must be a vertex index in [0, {V - 1}], got {int(start)}")
    valid = np.ones(V, bool) if mask is None else _as_array(mask)
    if valid.shape != (V,) or valid.dtype != bool:
        raise ValueError(
            f"{name}: mask must be a ({V},) bool array (one flag per row of D), got shape {valid.shape} of {valid.dtype}"
        )
    concrete = not (_traced(D) or _traced(start) or _traced(valid))
    if not _traced(valid):
        count = int(np.count_nonzero(np.asarray(valid)))
        if count == 0:
            raise ValueError(f"{name}: mask selects no vertex")
        if n > count:
            raise ValueError(
                f"{name}: n must be at most {count}, the number of vertices mask selects, got {n}"
            )
        if not _traced(start) and not np.asarray(valid)[int(start)]:
            raise ValueError(
                f"{name}: start must be a vertex that mask selects; vertex {int(start)} is masked out"
            )
    if concrete:
        host, keep = np.asarray(D), np.asarray(valid)
        _check_distances(host if mask is None else host[np.ix_(keep, keep)], name)
        diagonal = np.diagonal(host)[keep]
        if (diagonal != 0).any():
            i = int(np.flatnonzero(keep)[np.argmax(diagonal != 0)])
            raise ValueError(
                f"{name}: D's diagonal must be 0 (a vertex's distance to itself), got D[{i}, {i}] = {host[i, i]:.6g}"
            )
    samples = _farthest_point_sampling(D, n, start, valid)
    if concrete:
        # With a zero diagonal a sample repeats only once every vertex is at distance 0 from
        # the samples so far: D does not tell n vertices apart.
        distinct = len(np.unique(np.asarray(samples)))
        if distinct < n:
            raise ValueError(
                f"{name}: D puts every vertex at distance 0 from one of only {distinct} "
                f"{'vertex' if distinct == 1 else 'vertices'}, so there are no n={n} distinct samples"
            )
    return samples


@jax.jit
def _voronoi_cells(D: jax.Array, samples: jax.Array) -> jax.Array:
    return jnp.argmin(D[samples], axis=0)


@jax.jit
def _voronoi_areas(D: jax.Array, samples: jax.Array, areas: jax.Array) -> jax.Array:
    return jax.ops.segment_sum(areas, _voronoi_cells(D, samples), num_segments=samples.shape[0])


def _voronoi_arguments(D, samples, name: str):
    """D (V, V) and samples (n,), checked; the sampled rows of D too when both are concrete."""
    D = _as_array(D)
    V = _matrix_size(D, name)
    samples = _vertex_indices(samples, V, name)
    if not (_traced(D) or _traced(samples)):
        _check_distances(np.asarray(D)[np.asarray(samples)], name, "D (in the rows of samples)")
    return D, samples, V


def voronoi_cells(D: jax.Array, samples: jax.Array) -> jax.Array:
    """(V,) index into ``samples`` (n,) of the geodesically nearest sample of every vertex
    under D (V, V)."""
    D, samples, _ = _voronoi_arguments(D, samples, "voronoi_cells")
    return _voronoi_cells(D, samples)


def voronoi_areas(D: jax.Array, samples: jax.Array, areas: jax.Array) -> jax.Array:
    """(n,) area of each sample's geodesic Voronoi cell (§2.1): the vertex areas (V,) of the
    vertices nearest to it.  Sums to the shape's area (zero-area padding adds nothing)."""
    name = "voronoi_areas"
    D, samples, V = _voronoi_arguments(D, samples, name)
    areas = _as_array(areas)
    if areas.shape != (V,) or not (
        jnp.issubdtype(areas.dtype, jnp.floating) or jnp.issubdtype(areas.dtype, jnp.integer)
    ):
        raise ValueError(
            f"{name}: areas must be a ({V},) array of numbers (one area per vertex of D), got shape {areas.shape} of {areas.dtype}"
        )
    if not _traced(areas):
        host = np.asarray(areas)
        if not (np.isfinite(host) & (host >= 0)).all():
            raise ValueError(f"{name}: areas must be finite and >= 0")
    return _voronoi_areas(D, samples, areas)
