"""Certified lower bounds on the Gromov-Hausdorff distance of finite metric spaces.

For a correspondence R between X and Y and a pair (x, y) ∈ R, every x' is paired with some y'
and |d_X(x, x') − d_Y(y, y')| ≤ dis R, so the *sets* of distances {d_X(x, ·)} and {d_Y(y, ·)}
are within Hausdorff distance dis R of each other.  Every x must be paired with some y and
every y with some x, hence (Mémoli 2012, "Some properties of Gromov-Hausdorff distances", the
local distance-set bound, which contains the diameter and eccentricity bounds)

    d_GH(X, Y) = ½ min_R dis R ≥ ½ max{ max_x min_y H(x, y), max_y min_x H(x, y) },

with H(x, y) the Hausdorff distance between the two rows of distances, as subsets of ℝ.  The
proof uses nothing but the two tables, so the bound holds for any tables (interpolated
geodesics included) and lies below ½·dis of *every* correspondence computed on them.

H is evaluated on a grid: each distance rounded to the nearest of T values k·s in
[0, max distance] moves it by at most s/2, so H of the rounded rows, computed exactly by a 1-D
distance transform on the grid, is within s of H; subtracting s keeps a lower bound.  Cost
O(|X|² + |Y|² + (|X| + |Y|) T + |X| |Y| T), no sorting; the bound is within s of the exact
distance-set bound (H within 2 s).  The exact eccentricity bound is added, so that the bound
is exact against a one-point space.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["gh_lower_bound", "GRID"]

#: grid values; the bound is within max distance / (GRID − 1) of the exact distance-set
#: bound (0.4 % of the larger diameter).
GRID = 256


def _distance_profiles(table, grid: int):
    """(n, T) grid distance from k to the nearest rounded value of row i, for every row i
    and grid index k (in grid steps); every row holds its diagonal 0."""
    n = table.shape[0]
    occupied = jnp.zeros((n, grid), bool).at[jnp.arange(n)[:, None], table].set(True)
    k = jnp.arange(grid)
    left = jax.lax.cummax(jnp.where(occupied, k, -grid), axis=1)
    right = jax.lax.cummin(jnp.where(occupied, k, 2 * grid), axis=1, reverse=True)
    return jnp.minimum(k - left, right - k)


@functools.partial(jax.jit, static_argnames="grid")  # eager, the grid scan dispatches per step
def gh_lower_bound(
    table_x: Float[Array, "n n"], table_y: Float[Array, "m m"], grid: int = GRID
) -> Float[Array, ""]:
    """A certified lower bound on d_GH between the finite spaces with distance tables
    ``table_x`` (n, n) and ``table_y`` (m, m) (zero diagonals), in their units; pure, jit/vmap-able.

    Below ½·dis R for every correspondence R between the two index sets computed on these
    tables (in floating point too: a rounding allowance of a few ulps of the largest distance
    is subtracted).  Zero for isometric tables, exact for a space against a point (½ diam),
    within one grid step (max distance / (grid − 1)) of the exact distance-set bound.
    """
    scale = jnp.maximum(jnp.max(table_x), jnp.max(table_y))
    step = jnp.maximum(scale, jnp.finfo(table_x.dtype).tiny) / (grid - 1)

    def rounded(table):
        return jnp.clip(jnp.round(table / step), 0, grid - 1).astype(jnp.int32)

    px, py = _distance_profiles(rounded(table_x), grid), _distance_profiles(rounded(table_y), grid)

    # H of the rounded rows, in grid steps (an integer: exact); minus one step for the rounding.
    # A scan over the grid keeps the temporaries at (n, m): no (n, m, T) array to allocate.
    def widest(h, columns):
        x, y = columns
        return jnp.maximum(h, jnp.abs(x[:, None] - y[None, :])), None

    h, _ = jax.lax.scan(widest, jnp.zeros((px.shape[0], py.shape[0]), px.dtype), (px.T, py.T))
    gap = jnp.maximum(jnp.max(jnp.min(h, axis=1)), jnp.max(jnp.min(h, axis=0)))
    bound = 0.5 * (gap.astype(table_x.dtype) - 1) * step
    # The eccentricity bound (max of each row, exactly) is contained in the distance-set
    # bound but not in its grid version: with it the bound is exact against a point.
    eccentricity = jnp.abs(jnp.max(table_x, axis=1)[:, None] - jnp.max(table_y, axis=1)[None, :])
    bound = jnp.maximum(
        bound,
        0.5
        * jnp.maximum(
            jnp.max(jnp.min(eccentricity, axis=1)), jnp.max(jnp.min(eccentricity, axis=0))
        ),
    )
    rounding = 8 * jnp.finfo(table_x.dtype).eps * scale
    return jnp.maximum(bound - rounding, 0.0)
