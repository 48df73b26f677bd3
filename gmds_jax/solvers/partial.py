"""Fuzzy partial similarity: Pareto frontier ε(λ) by alternating GMDS and memberships
(§4.3, §6.7, eq. 41-43, Algorithm 3).

For each partiality bound λ (a fraction of μ(S) + μ(Q)), the maps f, g and the memberships
m_S ∈ [0, 1]^N, m_Q ∈ [0, 1]^M are alternated:
  * memberships fixed: the weighted GMDS of eq. 43 (``gh.irls`` / ``gh.solve_gh`` with
    ``Parts``), warm from the current maps and, after a new crisp part, fresh;
  * maps fixed: the membership problem of eq. 42, min over m of the max term under
    0 ≤ m ≤ 1 and the partiality constraint, by turns greedy crisp peeling (``_peel``) and
    projected descent on a smooth L_p approximation of the max (``_membership_step``; the
    projection's shift is found exactly from the kinks of the piecewise-linear constraint).
Each λ also starts from ranked parts (``PartialOptions.ranked_start``): the samples worst
explained by robust maps (one Geman-McClure GMDS per pair; ranked alone, or grown as one
connected region), or whose distance distributions the other shape matches worst (no maps
needed), are left out as far as λ allows.
The λ values are scanned in increasing order with warm starts (``lax.scan``, λ traced: one
compile for the whole frontier).  The previous λ's solution is feasible for the next one and
competes with it, so the frontier is non-increasing by construction.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from .._checks import finite_number, positive_int
from .._ops import batched_like
from ..losses import GemanMcClure
from ..objective import (
    Parts,
    fuzzy_terms,
    interpolate,
    keep_better,
    max_distortion,
    membership_terms,
    residuals,
    weighted_terms,
)
from ..problems import Sampled, pad_sampled, rescaled, stack
from .embedding import MeshPoints, best_placement_vertices, field, place_at_vertices
from .gh import GMDSOptions, irls, solve_gh

__all__ = [
    "PartialOptions",
    "ParetoSolution",
    "solve_partial",
    "solve_partial_both",
    "padded_roles",
    "best_of_roles",
    "salukwadze_scores",
    "partiality_weights",
    "fuzzy_distortion",
    "project_partiality",
]


@dataclasses.dataclass(frozen=True)
class PartialOptions:
    """Static options of the frontier solver.

    Attributes:
      alternations: map / membership alternations per λ (Algorithm 3's repeat loop).
      crispness: D as a multiple of the larger diameter (Theorem 3 needs ≥ 1; larger D gives
        crisper parts, §6.7).
      membership_steps: projected-gradient steps per membership solve.
      membership_p: exponent of the smooth L_p approximation of the max in eq. 42.
      membership_step: largest membership change of the first step (later steps shrink
        geometrically to 1 % of it).
      rounding: let the crisp parts (memberships thresholded at ½) compete with the fuzzy ones.
      ranked_start: scale of the robust (Geman-McClure) GMDS whose per-sample residuals rank
        the samples for the ranked starting parts (``_worst_first``; another ranks them by
        ``_distribution_scores``), as a fraction of the larger diameter (``_ranked_parts``);
        0 turns the ranked starts off.
    """

    alternations: int = 4
    crispness: float = 1.0
    membership_steps: int = 100
    membership_p: float = 16.0
    membership_step: float = 0.2
    rounding: bool = True
    ranked_start: float = 0.05

    def __post_init__(self):
        """Checked at construction (``ValueError`` naming the field); numbers stored as Python
        int / float, so that equal options hash alike (one compiled program)."""
        for name in ("alternations", "membership_steps"):
            object.__setattr__(self, name, positive_int(getattr(self, name), name))
        for name in ("crispness", "membership_p", "membership_step", "ranked_start"):
            object.__setattr__(self, name, finite_number(getattr(self, name), name))
        if not isinstance(self.rounding, (bool, np.bool_)):
            raise ValueError(f"rounding must be True or False, got {self.rounding!r}")
        object.__setattr__(self, "rounding", bool(self.rounding))
        if not self.crispness >= 1.0:
            raise ValueError(
                f"crispness (D / max diameter) must be >= 1 (Theorem 3), got {self.crispness}"
            )
        if not (self.membership_p >= 1.0 and self.membership_step > 0):
            raise ValueError("membership_p must be >= 1 and membership_step > 0")
        if not self.ranked_start >= 0.0:
            raise ValueError(f"ranked_start must be >= 0, got {self.ranked_start}")


jax.tree_util.register_static(PartialOptions)  # static data under jit / vmap, like GMDSOptions


class ParetoSolution(eqx.Module):
    """The frontier at the given λ (L,): ε (½ max of eq. 43's terms, exact), the partiality
    reached (≤ λ), the memberships and the maps at each frontier point."""

    epsilons: Float[Array, " L"]
    partialities: Float[Array, " L"]
    m_a: Float[Array, "L N"]
    m_b: Float[Array, "L M"]
    f: MeshPoints  # faces (L, N), bary (L, N, 3)
    g: MeshPoints
    converged: Bool[Array, " L"]  # the last alternation lowered ε by less than ``opts.tol``


def _parts(m_a, m_b, near_a, near_b, D) -> Parts:
    return Parts(m_a, m_b, m_a[near_a], m_b[near_b], D)


def fuzzy_distortion(
    A: Sampled, B: Sampled, f: MeshPoints, g: MeshPoints, parts: Parts, residuals=None
):
    """½ max of the five term families of eq. 19/43 (the fuzzy GH distortion of the maps);
    ``residuals``: the maps' plain residuals (r_f, r_g, r_m), if already computed."""
    if residuals is None:
        residuals = fuzzy_terms(A, B, f, g, None)[0]
    weighted, outs = membership_terms(residuals, A, B, f, g, parts)
    return 0.5 * max_distortion(*weighted, outs)


def partiality_weights(A: Sampled, B: Sampled):
    """(n + m,) each sample's share of μ(a) + μ(b) (its Voronoi area, eq. 18): the partiality
    of memberships m is 1 − weightsᵀm."""
    return jnp.concatenate([A.area * A.measure, B.area * B.measure]) / (A.area + B.area)


def salukwadze_scores(sol: ParetoSolution, A: Sampled, B: Sampled, popts: PartialOptions):
    """(L,) α ε + β λ (eq. 14, α = 1/max diameter, β = 1/total area) of each frontier point's
    crisp part {m ≥ ½}: its exact ε (eq. 43 with 0/1 memberships, at the point's maps) and its
    partiality.  d_S is their minimum.  Eq. 14 ranges over crisp parts; the fuzzy frontier is
    its relaxation (§4.3), whose optimum can keep a part half in at half the partiality (m ≈ ½
    on a limb's samples): scored fuzzily, such points would win d_S without being parts."""
    dtype = sol.m_a.dtype
    diameter = jnp.maximum(A.diameter, B.diameter)
    near_a, near_b = A.voronoi_cells(), B.voronoi_cells()
    D = jnp.asarray(popts.crispness, dtype) * diameter
    weights = partiality_weights(A, B)

    def score(f, g, m_a, m_b):
        crisp_a, crisp_b = (m_a >= 0.5).astype(dtype), (m_b >= 0.5).astype(dtype)
        eps = fuzzy_distortion(A, B, f, g, _parts(crisp_a, crisp_b, near_a, near_b, D))
        # (the partiality clamped at 0: 1 − Σ weights rounds to −1e-7 with nothing left out)
        return eps / diameter + jnp.maximum(
            1.0 - weights @ jnp.concatenate([crisp_a, crisp_b]), 0.0
        )

    return jax.vmap(score)(sol.f, sol.g, sol.m_a, sol.m_b)


def project_partiality(y, weights, floor):
    """Projection of y onto {0 ≤ m ≤ 1, weightsᵀm ≥ floor} in the metric Σ weights·(m − y)²:
    m = clip(y + τ, 0, 1) with the smallest τ ≥ 0 that meets the constraint.

    g(τ) = weightsᵀ clip(y + τ, 0, 1) is piecewise linear and non-decreasing, with kinks at
    τ = −y_i and 1 − y_i: it is evaluated at all kinks at once, and τ interpolated linearly
    between the last kink below the floor and the first at or above it (exact, and a few
    vectorised operations instead of a sequential root search).  The returned point is
    feasible."""

    def g(t):  # (K,) shifts → (K,) weighted sums
        return jnp.clip(y[None, :] + t[:, None], 0.0, 1.0) @ weights

    kinks = jnp.maximum(jnp.concatenate([jnp.zeros(1, y.dtype), -y, 1.0 - y]), 0.0)  # τ ≥ 0
    values = g(kinks)
    below = values < floor
    lo = jnp.max(jnp.where(below, kinks, 0.0))
    hi = jnp.min(jnp.where(below, jnp.inf, kinks))  # g(max kink) = Σ weights ≥ floor: finite
    g_lo, g_hi = g(jnp.stack([lo, hi]))
    slope_ok = g_hi > g_lo
    tau = jnp.where(
        slope_ok, lo + (floor - g_lo) * (hi - lo) / jnp.where(slope_ok, g_hi - g_lo, 1.0), hi
    )
    tau = jnp.where(values[0] >= floor, 0.0, jnp.clip(tau, lo, hi))
    m = jnp.clip(y + tau, 0.0, 1.0)
    # Rounding can leave the sum a hair below the floor: step up to the feasible side then.
    return jnp.where(weights @ m >= floor, m, jnp.clip(y + tau + 1e-5, 0.0, 1.0))


def _at_images(X: Sampled, pts: MeshPoints, near, n_samples: int):
    """(k, 3, n_samples) the interpolation of a membership m (n_samples,) of X's samples at
    the points: ``interpolate(m[near], X, pts) == jnp.sum(op @ m, axis=1)`` exactly (each
    point's barycentric weights on its face corners' Voronoi samples).  As a dense operator,
    the membership steps read the interpolated memberships without gathers (or, in their
    gradients, scatters)."""
    cells = near[X.faces[pts.faces]]  # (k, 3)
    one_hot = cells[..., None] == jnp.arange(n_samples, dtype=cells.dtype)
    return pts.bary[..., None] * one_hot.astype(pts.bary.dtype)


def _membership_step(
    A, B, f, g, residuals, m_a, m_b, near_a, near_b, D, weights, floor, popts: PartialOptions
):
    """Memberships for eq. 42 with the maps fixed (their plain ``residuals`` given): projected
    descent (in the partiality metric, where the projection onto the box and the partiality
    constraint is a uniform shift) on a smooth L_p max of the terms, with normalised,
    geometrically shrinking steps (from ``membership_step`` to 1 % of it); the iterate with
    the lowest exact max is kept."""
    n, m = m_a.shape[0], m_b.shape[0]
    # An integral exponent as a Python int: t**p and its derivative by repeated
    # multiplication (``lax.integer_pow``), not exp(p log t), which made the steps 2.5×
    # slower (the frontier's membership steps were about half of its time).
    p = popts.membership_p
    p = int(p) if float(p).is_integer() else jnp.asarray(p, m_a.dtype)
    mu, nu = A.measure, B.measure
    family_weights = (
        jnp.outer(mu, mu),
        jnp.outer(nu, nu),
        jnp.outer(mu, nu),
        mu,
        nu,
    )  # each sums to 1
    # The memberships' values at the images are linear in them; the maps stay fixed here.
    b_at_f, a_at_g = _at_images(B, f, near_b, m), _at_images(A, g, near_a, n)

    def terms(x):
        m_a, m_b = x[:n], x[n:]
        weighted, outs = weighted_terms(
            residuals, m_a, m_b, jnp.sum(b_at_f @ m_b, 1), jnp.sum(a_at_g @ m_a, 1), D
        )
        return tuple(jnp.abs(r) for r in weighted) + outs

    def smooth_max(x):
        """The smooth max, and the exact max as the auxiliary output (one evaluation of the
        terms for both)."""
        ts = terms(x)
        exact = max_distortion(*ts[:3], ts[3:])
        # (Σ w t^p)^(1/p) scaled by the current max (a constant) so that t^p cannot underflow.
        s = jax.lax.stop_gradient(jnp.maximum(exact, jnp.finfo(x.dtype).tiny))
        smooth = s * sum(jnp.sum(w * (t / s) ** p) for w, t in zip(family_weights, ts)) ** (1 / p)
        return smooth, exact

    decay = 0.01 ** (1.0 / max(popts.membership_steps - 1, 1))

    def step(k, carry):
        # Each step scores its iterate (the exact max, from the gradient's own evaluation of
        # the terms) before moving on; the last iterate is scored after the loop.
        x, best, best_value = carry
        grad, value = jax.grad(smooth_max, has_aux=True)(x)
        best, best_value = keep_better((best, best_value), (x, value))
        grad = grad / weights
        size = (
            popts.membership_step
            * decay**k
            / jnp.maximum(jnp.max(jnp.abs(grad)), jnp.finfo(x.dtype).tiny)
        )
        return project_partiality(x - size * grad, weights, floor), best, best_value

    x0 = jnp.concatenate([m_a, m_b])
    start = (x0, x0, batched_like(jnp.asarray(jnp.inf, x0.dtype), x0))
    x, best, best_value = jax.lax.fori_loop(0, popts.membership_steps, step, start)
    x, _ = keep_better((best, best_value), (x, smooth_max(x)[1]))
    return x[:n], x[n:]


def _pair_residuals(r_f, r_g, r_m):
    """(n + m, n + m) |residuals| between all samples of A then B: r_f among A's, r_g among
    B's, r_m (n, m) between them (each sample's rows, as ``_peel`` and ``_worst_first`` score
    it)."""
    return jnp.block([[jnp.abs(r_f), jnp.abs(r_m)], [jnp.abs(r_m).T, jnp.abs(r_g)]])


def _peel(residuals, weights, lam):
    """Crisp parts by greedy peeling with the maps fixed (a discrete start for eq. 42; their
    plain ``residuals`` r_f (n, n), r_g, r_m given): while the partiality budget λ allows, drop
    the sample of the worst remaining pair term that has the larger μ-weighted sum of
    residuals to the remaining samples.  Returns (m_a, m_b) ∈ {0, 1}."""
    r_f, r_g, r_m = residuals
    n = r_f.shape[0]
    C = _pair_residuals(r_f, r_g, r_m)

    def drop(_, carry):
        keep, used, done = carry
        Ck = C * keep[:, None] * keep[None, :]
        i, j = jnp.unravel_index(jnp.argmax(Ck), Ck.shape)
        badness = Ck @ weights
        k = jnp.where(badness[i] >= badness[j], i, j)
        ok = ~done & (used + weights[k] <= lam) & (Ck[i, j] > 0)
        return (
            keep.at[k].set(jnp.where(ok, 0.0, keep[k])),
            used + jnp.where(ok, weights[k], 0.0),
            done | ~ok,
        )

    keep0 = jnp.ones_like(weights)
    start = batched_like((keep0, jnp.zeros((), weights.dtype), jnp.zeros((), bool)), C)
    keep, _, _ = jax.lax.fori_loop(0, weights.shape[0], drop, start)
    return keep[:n], keep[n:]


#: a ranking grows its region (``_worst_first``) while a neighbour scores at least this
#: fraction of the worst sample left anywhere, else it jumps there.
RANK_GROWTH = 0.2

#: turns of the ranked start at each λ (``solve_partial``).
START_TURNS = 2


def _cell_adjacency(X: Sampled):
    """(n, n) True where two samples' Voronoi cells share a mesh face (the diagonal too)."""
    near = X.voronoi_cells()
    corners = [
        jax.nn.one_hot(near[X.faces[:, c]], X.n_samples, dtype=X.geodesics.dtype) for c in range(3)
    ]
    touches = jnp.minimum(corners[0] + corners[1] + corners[2], 1.0)  # (F, n): face meets cell
    return touches.T @ touches > 0


def _grown_order(C, weights, adjacent, growth):
    """(n,) a trimmed ranking of n samples by badness, grown as one region: by turns, each
    sample not yet taken scores its ``weights``-weighted sum of ``C`` (n, n) to the samples
    not yet taken, and the next sample is the worst whose cell is ``adjacent`` (n, n) to one
    already taken, unless it scores below ``growth`` × the worst left anywhere, which is taken
    instead.  So the ranking starts at the worst sample and moves to a new region only when
    its own runs out of bad samples (``growth`` = ∞: the plain trimmed ranking)."""

    def take(k, carry):
        left, order = carry  # left: 1 for the samples not yet taken
        score = jnp.where(left > 0, C @ (weights * left), -jnp.inf)
        grows = (adjacent @ (1.0 - left) > 0) & (left > 0)
        neighbour = jnp.where(grows, score, -jnp.inf)
        anywhere, near = jnp.argmax(score), jnp.argmax(neighbour)
        worst = jnp.where(neighbour[near] >= growth * score[anywhere], near, anywhere)
        return left.at[worst].set(0.0), order.at[k].set(worst.astype(order.dtype))

    size = weights.shape[0]
    start = batched_like((jnp.ones_like(weights), jnp.zeros(size, jnp.int32)), C)
    _, order = jax.lax.fori_loop(0, size, take, start)
    return order


def _worst_first(A: Sampled, B: Sampled, f: MeshPoints, g: MeshPoints):
    """Two (n + m,) orders of the samples of A then B (indices into their concatenation),
    worst explained by the maps first (``_grown_order``): plain, and grown as one region.  A
    sample's badness is its μ/ν-weighted sum of |residuals| (its rows of r_f and r_m for A's
    samples, of r_g and r_m for B's) to the samples not yet taken.  Under robust maps (which
    match the shared part and give up on the rest) a part the other shape lacks comes first;
    re-scoring without it keeps its residuals with the samples it is paired with from ranking
    those samples too (a trimmed ranking).  The grown order moves within a shape from Voronoi
    cell to neighbouring cell (``RANK_GROWTH``): a part the other shape lacks is connected,
    and ranked by the scores alone, a shape with twins (a star with a ray cut off, against the
    whole star, whose rays the robust maps explain about equally badly) spreads the budget
    over the tips of all of them, so that no single part is left out."""
    C = _pair_residuals(*residuals(A, B, f, g)[:3])
    n, m = A.n_samples, B.n_samples
    adjacent = jnp.block(
        [
            [_cell_adjacency(A), jnp.zeros((n, m), bool)],
            [jnp.zeros((m, n), bool), _cell_adjacency(B)],
        ]
    ).astype(C.dtype)
    weights = jnp.concatenate([A.measure, B.measure])
    plain = _grown_order(C, weights, adjacent, jnp.inf)
    return plain, _grown_order(C, weights, adjacent, RANK_GROWTH)


def _distance_quantiles(D, weights, levels: int):
    """(n, levels) quantiles of each row's distances D (n, n) under the sample weights (n,):
    row i's distribution of distances to the samples, at levels (k + ½) / levels."""
    order = jnp.argsort(D, axis=1)
    sorted_d = jnp.take_along_axis(D, order, 1)
    cumulative = jnp.cumsum(weights[order], axis=1)  # (n, n), each row ends at Σ weights
    q = (jnp.arange(levels, dtype=D.dtype) + 0.5) / levels
    at = jax.vmap(lambda c: jnp.searchsorted(c, q * c[-1]))(cumulative)
    return jnp.take_along_axis(sorted_d, jnp.clip(at, 0, D.shape[1] - 1), 1)


def _distribution_scores(A: Sampled, B: Sampled, levels: int = 32):
    """(n + m,) for A's then B's samples: how far the sample's distribution of geodesic
    distances to its shape's samples (μ/ν-weighted) lies from the nearest such distribution
    of the other shape (mean |Δ quantile| over ``levels``: the Wasserstein-1 distance of the
    two distributions on a quantile grid, shape units; a per-sample form of Mémoli's
    distribution lower bound).  No map is needed.  The samples of a part the other shape
    lacks (a spear's, a cut limb's) score highest; the other samples' distributions differ
    only by the part's small share of the mass, and the part's foot scores like the body."""
    qa = _distance_quantiles(A.sample_geodesics(), A.measure, levels)
    qb = _distance_quantiles(B.sample_geodesics(), B.measure, levels)
    cost = jnp.mean(jnp.abs(qa[:, None, :] - qb[None, :, :]), axis=-1)  # (n, m)
    return jnp.concatenate([jnp.min(cost, axis=1), jnp.min(cost, axis=0)])


def _ranked_parts(order, weights, lam):
    """(n + m,) crisp memberships ∈ {0, 1} leaving out the samples in ``order`` (n + m,: worst
    explained first) as long as their partiality ``weights`` fit in λ."""
    out = jnp.cumsum(weights[order]) <= lam
    return jnp.ones_like(weights).at[order].set(jnp.where(out, 0.0, 1.0))


def _relocate(pts: MeshPoints, X: Sampled, Y: Sampled, m_x, field_y) -> MeshPoints:
    """Images on Y of X's in-part samples (m_x ≥ ½) that lie outside Y's part (interpolated
    membership < ½) jump to the in-part vertex of Y whose distances to the other in-part
    images best match (μ m²-weighted L2) the sample's distances in X (as new points are
    placed in §6.4).  Deep inside an excluded region the out-of-part term of eq. 43 is flat,
    so the block steps alone would not bring such points back."""
    want = X.sample_geodesics()  # (n, n)
    to_images = field(Y, pts)  # (V, n)
    allowed = Y.valid & (field_y >= 0.5)
    target = place_at_vertices(
        Y, best_placement_vertices(to_images, X.measure * m_x**2, want, allowed)
    )
    # No allowed vertex at all (an empty part): nothing moves.
    move = (m_x >= 0.5) & (interpolate(field_y, Y, pts) < 0.5) & jnp.any(allowed)
    return MeshPoints(
        jnp.where(move, target.faces, pts.faces), jnp.where(move[:, None], target.bary, pts.bary)
    )


def solve_partial(
    A: Sampled,
    B: Sampled,
    lambdas,
    opts: GMDSOptions = GMDSOptions(),
    popts: PartialOptions = PartialOptions(),
) -> ParetoSolution:
    """Frontier points ε(λ) for the increasing partiality bounds ``lambdas`` (L,) (Algorithm 3).

    Each alternation refines the maps for the current memberships warm (relocation and IRLS
    from the previous maps) and, after a peeling, also solves them fresh (the whole
    multiresolution GMDS with the fuzzy terms, from the discrete initialisation), keeps the
    better, then updates the memberships.  The first λ starts from m = 1 (for λ = 0 this is
    the Gromov-Hausdorff problem); each next λ from the previous λ's best, which stays
    feasible and competes, so ε(λ) is non-increasing.  Pure: jit-able, vmappable over pairs,
    λ traced.
    """
    dtype = A.geodesics.dtype
    lambdas = jnp.asarray(lambdas, dtype)
    n = A.n_samples
    # Memberships extend from the samples to the mesh piecewise constantly on the Voronoi
    # cells, then barycentrically inside the faces (the interpolation of §6.7).
    near_a, near_b = A.voronoi_cells(), B.voronoi_cells()
    D = jnp.asarray(popts.crispness, dtype) * jnp.maximum(A.diameter, B.diameter)
    weights = partiality_weights(A, B)

    def parts(m_a, m_b):
        return _parts(m_a, m_b, near_a, near_b, D)

    def candidate(f, g, m_a, m_b):
        """(f, g, m_a, m_b, the maps' plain residuals, ε)."""
        residuals = fuzzy_terms(A, B, f, g, None)[0]
        return f, g, m_a, m_b, residuals, fuzzy_distortion(A, B, f, g, parts(m_a, m_b), residuals)

    def _fresh(P):
        sol = solve_gh(A, B, opts, P)
        return sol.f, sol.g

    if popts.ranked_start > 0:
        # Two rankings of the samples, once per pair (not per λ): by the residuals of robust
        # maps (Geman-McClure at a scale relative to the larger diameter: the shapes are solved
        # at unit diameter), which give up on what the other shape lacks; and map-free, by
        # how badly the other shape matches each sample's distance distribution.
        unit = 1.0 / jnp.maximum(A.diameter, B.diameter)
        # The discrete starts only: the rankings were chosen with them.
        robust_opts = dataclasses.replace(
            opts, loss=GemanMcClure(popts.ranked_start), gw_start=False
        )
        robust = solve_gh(rescaled(A, unit), rescaled(B, unit), robust_opts)
        by_residual, by_region = _worst_first(A, B, robust.f, robust.g)
        by_distribution = jnp.argsort(-_distribution_scores(A, B))

    def frontier_point(best, lam):
        floor = 1.0 - lam
        ranked = popts.ranked_start > 0
        if ranked:
            # Starting parts, each leaving out the worst-ranked samples that fit in λ, in two
            # turns (k = 0, 1) of the loop below.  Turn 0: by residual, with the robust maps
            # refined for it (warm IRLS after relocation), and by distance distribution, solved
            # fresh.  Turn 1: by residual grown as one region (``_worst_first``), refined and
            # fresh: refined from the robust maps alone, a region stays in their local minimum
            # (a star's cut ray on a ray the robust maps doubled), and the plain ranking spreads
            # over twins.  As turns of the loop, the warm IRLS and the fresh GMDS are the
            # alternations' own: one program instance of each (about 40 % less to compile).
            by_residual_keep = _ranked_parts(by_residual, weights, lam)
            by_distribution_keep = _ranked_parts(by_distribution, weights, lam)
            by_region_keep = _ranked_parts(by_region, weights, lam)

        def alternate(k, carry):
            state, best, _ = carry
            f, g, m_a, m_b, _, _ = state
            start = (k < START_TURNS) if ranked else False  # the ranked start's turns
            a = k - START_TURNS if ranked else k  # the alternation's index
            # The warm start's maps and parts and the fresh solve's parts: the current ones, or
            # at the start the robust maps with the turn's ranked parts.
            current = jnp.concatenate([m_a, m_b])
            warm_maps, warm_keep, fresh_keep = (f, g), current, current
            if ranked:
                pick = lambda x, y: jax.tree.map(lambda u, v: jnp.where(start, u, v), x, y)  # noqa: E731
                warm_maps, warm_keep, fresh_keep = pick(
                    (
                        (robust.f, robust.g),
                        jnp.where(k == 0, by_residual_keep, by_region_keep),
                        jnp.where(k == 0, by_distribution_keep, by_region_keep),
                    ),
                    (warm_maps, warm_keep, fresh_keep),
                )
            P_warm = parts(warm_keep[:n], warm_keep[n:])
            P_fresh = parts(fresh_keep[:n], fresh_keep[n:])
            # Maps for the current memberships: warm (relocation and IRLS from the current maps)
            # and, after a peeling (new parts), fresh.  At λ = 0 every ranked part and every
            # peeling keeps the whole shapes, so a fresh solve after the first turn's would
            # repeat it exactly: skipped.  The predicate depends on k and λ alone (shared by the
            # pairs and roles of a batch): under vmap a batched predicate turns the conditional
            # into a select, which would run the fresh solve at every alternation.
            fresh_now = (ranked & (k == 0)) | ((start | (a % 2 == 1)) & (lam > 0))
            fresh_f, fresh_g = jax.lax.cond(fresh_now, lambda: _fresh(P_fresh), lambda: (f, g))
            (warm_f, warm_g, _), _ = irls(
                A,
                B,
                _relocate(warm_maps[0], A, B, warm_keep[:n], P_warm.field_b),
                _relocate(warm_maps[1], B, A, warm_keep[n:], P_warm.field_a),
                opts,
                opts.rounds,
                P_warm,
            )
            fresh = candidate(fresh_f, fresh_g, fresh_keep[:n], fresh_keep[n:])
            warm = candidate(warm_f, warm_g, warm_keep[:n], warm_keep[n:])
            state = keep_better(fresh, warm)  # ties: the fresh maps
            if ranked:  # ties at the start: the refined robust maps
                state = pick(keep_better(warm, fresh), state)
            best = keep_better(best, state)
            if ranked:
                state = pick(best, state)  # the start competes with the previous λ's best

            def update_memberships(state):
                f, g, m_a, m_b, residuals, _ = state
                # Alternations take turns: greedy crisp peeling (a discrete restart of the parts)
                # and the continuous membership step.
                m_a, m_b = jax.lax.cond(
                    a % 2 == 0,
                    lambda: _peel(residuals, weights, lam),
                    lambda: _membership_step(
                        A, B, f, g, residuals, m_a, m_b, near_a, near_b, D, weights, floor, popts
                    ),
                )
                eps = fuzzy_distortion(A, B, f, g, parts(m_a, m_b), residuals)
                if popts.rounding:  # the crisp parts at δ = ½ (made feasible) compete on exact ε
                    crisp = project_partiality(
                        (jnp.concatenate([m_a, m_b]) >= 0.5).astype(dtype), weights, floor
                    )
                    eps_crisp = fuzzy_distortion(A, B, f, g, parts(crisp[:n], crisp[n:]), residuals)
                    use = eps_crisp < eps
                    m_a, m_b, eps = (
                        jnp.where(use, crisp[:n], m_a),
                        jnp.where(use, crisp[n:], m_b),
                        jnp.minimum(eps, eps_crisp),
                    )
                return f, g, m_a, m_b, residuals, eps

            if ranked:  # the start keeps its parts (a predicate on k alone, as above)
                new_state = jax.lax.cond(start, lambda: state, lambda: update_memberships(state))
            else:
                new_state = update_memberships(state)
            return new_state, keep_better(best, new_state), best[-1]

        turns = popts.alternations + (START_TURNS if ranked else 0)
        _, best, before_last = jax.lax.fori_loop(0, turns, alternate, (best, best, best[-1]))
        f, g, m_a, m_b, _, eps = best
        # Converged at this λ: the last alternation lowered ε by less than tol (relative).
        converged = jnp.isfinite(before_last) & (before_last - eps <= opts.tol * before_last)
        partiality = 1.0 - weights @ jnp.concatenate([m_a, m_b])
        return best, (eps, partiality, m_a, m_b, f, g, converged)

    whole_a, whole_b = jnp.ones(n, dtype), jnp.ones(B.n_samples, dtype)
    if popts.ranked_start > 0:
        # The robust maps on the whole shapes (nothing left out, feasible at every λ) with
        # their exact ε: the first λ's candidates compete with them, so that no λ ends above
        # an uncut solution when the grid does not start at λ = 0.
        start = candidate(robust.f, robust.g, whole_a, whole_b)
    else:  # the Gromov-Hausdorff maps (the λ = 0 problem), fresh
        start = candidate(*_fresh(parts(whole_a, whole_b)), whole_a, whole_b)
    start = batched_like(start, A.measure)
    _, (eps, partiality, m_a, m_b, f, g, converged) = jax.lax.scan(frontier_point, start, lambdas)
    return ParetoSolution(eps, jnp.maximum(partiality, 0.0), m_a, m_b, f, g, converged)


def padded_roles(A: Sampled, B: Sampled) -> tuple[Sampled, Sampled]:
    """A and B padded to common sizes: the two role assignments of a pair then share one
    compiled program."""
    size = [
        max(A.vertices.shape[0], B.vertices.shape[0]),
        max(A.faces.shape[0], B.faces.shape[0]),
        max(A.fan.shape[1], B.fan.shape[1]),
    ]
    return pad_sampled(A, *size), pad_sampled(B, *size)


def best_of_roles(ab: ParetoSolution, ba: ParetoSolution) -> ParetoSolution:
    """The frontiers of the roles (A, B) and (B, A) combined, seen from (A, B): at each λ the
    better one.  Non-increasing, as a pointwise minimum of two non-increasing frontiers."""
    ba = ParetoSolution(
        ba.epsilons, ba.partialities, ba.m_b, ba.m_a, ba.g, ba.f, ba.converged
    )  # seen from (A, B)
    take = ba.epsilons < ab.epsilons  # (L,)
    return jax.tree.map(
        lambda x, y: jnp.where(take.reshape((-1,) + (1,) * (x.ndim - 1)), y, x), ab, ba
    )


def solve_partial_both(
    A: Sampled,
    B: Sampled,
    lambdas,
    opts: GMDSOptions = GMDSOptions(),
    popts: PartialOptions = PartialOptions(),
) -> ParetoSolution:
    """``solve_partial`` with both role assignments, (A, B) and (B, A), and at each λ the better
    of the two (``best_of_roles``): the alternation is not symmetric in its roles, and its
    local minima differ by up to ~25 % in ε between them.

    The roles run one after the other (``lax.map``), each as ``solve_partial`` alone would:
    batched arithmetic rounds differently, and the frontier's alternations amplify rounding
    (ε at a λ moves by up to ~60 % between a batched and an unbatched solve of one role), so
    a frontier is the same value whether its roles run in one program, in two programs at
    once on two threads (``partial_similarity``) or inside a matrix's chunks."""
    Ap, Bp = padded_roles(A, B)
    both = jax.lax.map(
        lambda roles: solve_partial(*roles, lambdas, opts, popts),
        (stack([Ap, Bp]), stack([Bp, Ap])),
    )
    ab, ba = jax.tree.map(lambda x: x[0], both), jax.tree.map(lambda x: x[1], both)
    return best_of_roles(ab, ba)
