"""Reductions for the solvers' hot loops, and loop carries that trace once under ``vmap``.

XLA's CPU backend rewrites every sum, max or min over more than 32 elements into a windowed
pre-reduction followed by a reduction (for accuracy), an extra pass over the data.  Inside
the GMDS loops, where most reductions run over the ~50-100 terms of each point, that pass
costs about half of the reduction; reducing in chunks of at most 32 and combining the
partial results elementwise is exact for max/min and as accurate for sums.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["sum_last", "max_last", "total", "safe_norm", "batched_like"]

_CHUNK = 32


def _chunked(x, reduce, combine):
    length = x.shape[-1]
    if length <= _CHUNK:
        return reduce(x, axis=-1)
    # Whole chunks of ``size`` by a reshape, the remainder as a slice (no padding: a padded
    # operand would keep XLA from fusing the reduction with the product that feeds it).
    n_chunks = -(-length // _CHUNK)
    size = -(-length // n_chunks)
    whole = length // size
    parts = reduce(x[..., : whole * size].reshape(x.shape[:-1] + (whole, size)), axis=-1)
    out = parts[..., 0]
    for k in range(1, whole):
        out = combine(out, parts[..., k])
    if whole * size < length:
        out = combine(out, reduce(x[..., whole * size :], axis=-1))
    return out


def sum_last(x):
    """Sum over the last axis."""
    return _chunked(x, jnp.sum, jnp.add)


def max_last(x):
    """Max over the last axis."""
    return _chunked(x, jnp.max, jnp.maximum)


def total(x):
    """Sum of all elements (rows first, then the row sums)."""
    x = jnp.reshape(x, (-1, x.shape[-1])) if x.ndim > 1 else x[None]
    return sum_last(sum_last(x))


def safe_norm(x, axis: int = -1):
    """Euclidean norm over ``axis`` with a zero (not NaN) gradient where the norm is 0:
    ``jnp.linalg.norm(x - x)`` differentiates to 0/0."""
    squared = jnp.sum(x * x, axis=axis)
    positive = squared > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)


def batched_like(tree, ref):
    """``tree`` (a loop's initial carry) unchanged, but batched under ``vmap`` wherever ``ref``
    is.  A carry that starts as a constant and becomes batched in the loop body makes vmap's
    rule for the loop trace the body again to find which carries are batched, and every loop
    nested inside it again too: the traces multiply with the nesting depth (2 to 3 times the
    tracing of the GMDS and partial solvers).  A select on a false predicate that depends on
    ``ref`` costs nothing once compiled."""
    never = jnp.isnan(jnp.ravel(ref)[0]) & False
    return jax.tree.map(lambda x: jnp.where(never, x, x), tree)
