"""Farthest-point sampling and the Voronoi-cell measure of a sample set (paper §2.1, §6.4)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

__all__ = ["farthest_point_sampling", "voronoi_areas", "voronoi_cells"]


@functools.partial(jax.jit, static_argnames=("n",))
def farthest_point_sampling(D: jax.Array, n: int, *, start: int | jax.Array = 0, mask: jax.Array | None = None) -> jax.Array:
    """Indices (n,) of a farthest-point sampling of the vertices under metric D (V, V).

    Each new sample is the vertex farthest (in D) from those already chosen, so the first k
    samples form an r_k-covering with r_k non-increasing (§6.4).  ``start`` is the first
    sample; ``mask`` (V,) marks the real vertices of a padded matrix (padding is never chosen).
    """
    V = D.shape[0]
    if not 1 <= n <= V:
        raise ValueError(f"n must be in [1, {V}] (the number of vertices), got {n}")
    valid = jnp.ones(V, bool) if mask is None else mask
    start = jnp.asarray(start, jnp.int32)
    samples = jnp.zeros(n, jnp.int32).at[0].set(start)
    nearest = jnp.where(valid, D[start], -jnp.inf)

    def body(k, state):
        samples, nearest = state
        nxt = jnp.argmax(nearest).astype(jnp.int32)
        return samples.at[k].set(nxt), jnp.minimum(nearest, jnp.where(valid, D[nxt], -jnp.inf))

    samples, _ = jax.lax.fori_loop(1, n, body, (samples, nearest))
    return samples


@jax.jit
def voronoi_cells(D: jax.Array, samples: jax.Array) -> jax.Array:
    """(V,) index into ``samples`` of the geodesically nearest sample of every vertex."""
    return jnp.argmin(D[samples], axis=0)


@jax.jit
def voronoi_areas(D: jax.Array, samples: jax.Array, areas: jax.Array) -> jax.Array:
    """(n,) area of each sample's geodesic Voronoi cell (§2.1): the vertex areas of the
    vertices nearest to it.  Sums to the shape's area (zero-area padding adds nothing)."""
    cells = voronoi_cells(D, samples)
    return jax.ops.segment_sum(areas, cells, num_segments=samples.shape[0])
