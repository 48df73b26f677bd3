"""The objective of the GMDS problems (eq. 38-43): residuals of the interpolated distances,
the stress, the max distortion, and the fuzzy parts of the partial problem.

Pure functions of two ``Sampled`` shapes and maps f: A → B, g: B → A (``MeshPoints``,
optionally carrying their distance fields, ``Field``); the solvers (``solvers.gh``,
``solvers.partial``) minimise them and ``distances`` reports them.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .losses import L2, LInf, Loss, Lp
from .problems import Sampled
from .solvers.embedding import Field, MeshPoints, at_points, with_field

__all__ = [
    "residuals", "image_distances", "stress_of", "max_distortion", "keep_better", "distortions",
    "mean_distortion", "correspondence_tables", "Parts", "interpolate", "fuzzy_terms",
    "membership_terms", "weighted_terms", "out_weights", "objective",
]  # fmt: skip


def residuals(A: Sampled, B: Sampled, f: MeshPoints | Field, g: MeshPoints | Field):
    """r_f (n, n), r_g (m, m), r_m (n, m) with zero diagonals; and d_A(s, g), d_B(q, f).

    ``f`` and ``g`` may carry their fields (``Field``, as the solver keeps them); all
    distances are then read from the fields."""
    d_b_ff, d_a_gg, d_a_g, d_b_f = image_distances(A, B, f, g)
    DA, DB = A.sample_geodesics(), B.sample_geodesics()
    n, m = DA.shape[0], DB.shape[0]
    r_f = (d_b_ff - DA) * (1 - jnp.eye(n, dtype=DA.dtype))
    r_g = (d_a_gg - DB) * (1 - jnp.eye(m, dtype=DA.dtype))
    return r_f, r_g, d_a_g - d_b_f.T, d_a_g, d_b_f


def image_distances(A: Sampled, B: Sampled, f: MeshPoints | Field, g: MeshPoints | Field):
    """The interpolated distances the residuals compare with the sample geodesics:
    d_B(f(s_i), f(s_j)) (n, n) and d_A(g(q_k), g(q_l)) (m, m) (diagonals as interpolated),
    d_A(s_i, g(q_k)) (n, m) and d_B(q_k, f(s_i)) (m, n)."""
    f = f if isinstance(f, Field) else with_field(B, f)
    g = g if isinstance(g, Field) else with_field(A, g)
    return (
        at_points(f.values, B, f.points),
        at_points(g.values, A, g.points),
        g.values[A.samples],
        f.values[B.samples],
    )


def stress_of(r_f, r_g, r_m, mu, nu, loss: Loss):
    """Σ μμρ(r) over the three families of terms (eq. 40 with unit weights; symmetric r_f
    and r_g count each pair once)."""

    def total(r, w):
        return jnp.sum(w * loss.rho(r))

    return (
        0.5 * total(r_f, jnp.outer(mu, mu))
        + 0.5 * total(r_g, jnp.outer(nu, nu))
        + total(r_m, jnp.outer(mu, nu))
    )


def max_distortion(r_f, r_g, r_m, outs=()):
    """The largest |term| over the three residual families and the out-of-part terms ``outs``."""
    return jnp.max(jnp.stack([jnp.max(jnp.abs(r)) for r in (r_f, r_g, r_m, *outs)]))


def keep_better(best, candidate):
    """``candidate`` where its score (last element) is lower than ``best``'s, else ``best``."""
    better = candidate[-1] < best[-1]
    return jax.tree.map(lambda new, old: jnp.where(better, new, old), candidate, best)


def distortions(
    A: Sampled,
    B: Sampled,
    f: MeshPoints,
    g: MeshPoints,
    loss: Loss = L2(),
):
    """(dis f, dis g, dis(f, g), stress) of the maps, with interpolated distances (eq. 38, 40)."""
    r_f, r_g, r_m, _, _ = residuals(A, B, f, g)
    stress = stress_of(r_f, r_g, r_m, A.measure, B.measure, loss)
    return jnp.max(jnp.abs(r_f)), jnp.max(jnp.abs(r_g)), jnp.max(jnp.abs(r_m)), stress


def mean_distortion(A: Sampled, B: Sampled, f: MeshPoints, g: MeshPoints, p: float):
    """½ (Σ w |r|^p / Σ w)^{1/p}: the L_p mean of the distortions with the weights of the
    stress that loss="lp" minimises (eq. 40: μ_i μ_j, ν_k ν_l per pair, μ_i ν_k), a GH_p-style
    value (Mémoli).  At most the L∞ distance ½ max |r|, and its limit as p → ∞."""
    r_f, r_g, r_m, _, _ = residuals(A, B, f, g)
    mu, nu = A.measure, B.measure
    # Relative to the largest |r| (no overflow at large p; a zero distortion stays zero).
    scale = max_distortion(r_f, r_g, r_m)
    safe = jnp.where(scale > 0, scale, 1.0)
    stress = stress_of(r_f / safe, r_g / safe, r_m / safe, mu, nu, Lp(p))
    off_n, off_m = (1 - jnp.eye(x.shape[0], dtype=x.dtype) for x in (mu, nu))
    total_weight = stress_of(off_n, off_m, jnp.ones_like(r_m), mu, nu, Lp(p))  # every |r| = 1
    return 0.5 * scale * (stress / total_weight) ** (1.0 / p)


def correspondence_tables(A: Sampled, B: Sampled, f: MeshPoints, g: MeshPoints):
    """(T_A, T_B), both (n + m, n + m): the distances of the two finite spaces the maps put in
    correspondence, X' = (A's samples, g's images) on A and Y' = (f's images, B's samples) on B,
    paired index by index ((s_i, f(s_i)) and (g(q_k), q_k)).  The same interpolated distances
    as the residuals of eq. 38 (zero diagonals): ½ max |T_B − T_A| is the distance."""
    d_b_ff, d_a_gg, d_a_g, d_b_f = image_distances(A, B, f, g)

    def off_diagonal(x):
        return x * (1 - jnp.eye(x.shape[0], dtype=x.dtype))

    T_A = jnp.block([[off_diagonal(A.sample_geodesics()), d_a_g], [d_a_g.T, off_diagonal(d_a_gg)]])
    T_B = jnp.block([[off_diagonal(d_b_ff), d_b_f.T], [d_b_f, off_diagonal(B.sample_geodesics())]])
    return T_A, T_B


class Parts(eqx.Module):
    """Fixed fuzzy parts for the weighted embedding step of the partial problem (eq. 43).

    m_a (n,), m_b (m,): memberships of the samples; field_a (V_A,), field_b (V_B,): the same
    memberships on the mesh vertices (interpolated at the images, for the D-terms);
    D: () weight of the out-of-part terms (≥ the larger diameter).
    """

    m_a: Float[Array, " n"]
    m_b: Float[Array, " m"]
    field_a: Float[Array, " VA"]
    field_b: Float[Array, " VB"]
    D: Float[Array, ""]

    def swapped(self) -> Parts:
        """The same parts seen from (B, A)."""
        return Parts(self.m_b, self.m_a, self.field_b, self.field_a, self.D)


def interpolate(values, X: Sampled, pts: MeshPoints):
    """(n,) a per-vertex field (V,) of X interpolated at mesh points (barycentric)."""
    return jnp.sum(pts.bary * values[X.faces[pts.faces]], axis=1)


def fuzzy_terms(
    A: Sampled, B: Sampled, f: MeshPoints | Field, g: MeshPoints | Field, parts: Parts | None
):
    """The terms of eq. 19/43 (the plain residuals of eq. 38 when ``parts`` is None):
    membership-weighted residuals (r_f, r_g, r_m) and the out-of-part terms
    D m_a (1 − m_b(f)) (n,) and D m_b (1 − m_a(g)) (m,) (empty without parts); and d_S(s, g)."""
    r_f, r_g, r_m, d_a_g, _ = residuals(A, B, f, g)
    if parts is None:
        return (r_f, r_g, r_m), (), d_a_g
    f, g = (x.points if isinstance(x, Field) else x for x in (f, g))
    return *membership_terms((r_f, r_g, r_m), A, B, f, g, parts), d_a_g


def membership_terms(residuals, A: Sampled, B: Sampled, f: MeshPoints, g: MeshPoints, parts: Parts):
    """Eq. 43's terms from the plain residuals (r_f, r_g, r_m) of maps f, g: the residuals
    weighted by the memberships, and the out-of-part terms (D m_a (1 − m_b(f)), D m_b (1 − m_a(g)))."""
    return weighted_terms(
        residuals,
        parts.m_a,
        parts.m_b,
        interpolate(parts.field_b, B, f),
        interpolate(parts.field_a, A, g),
        parts.D,
    )


def weighted_terms(residuals, m_a, m_b, m_b_at_f, m_a_at_g, D):
    """``membership_terms`` from the memberships (n,), (m,) and their interpolated values at
    the images: m_b at f(s_i) (n,), m_a at g(q_k) (m,)."""
    r_f, r_g, r_m = residuals
    weighted = (m_a[:, None] * m_a * r_f, m_b[:, None] * m_b * r_g, m_a[:, None] * m_b * r_m)
    return weighted, (D * m_a * (1 - m_b_at_f), D * m_b * (1 - m_a_at_g))


def out_weights(mu, count=None):
    """Measure weights of the out-of-part terms: each counts like one pair term.  ``count``:
    the number of samples in play (default all of ``mu``; fewer when ``mu`` is padded)."""
    return mu / (mu.shape[0] if count is None else jnp.asarray(count, mu.dtype))


def objective(r_f, r_g, r_m, mu, nu, loss: Loss, outs=(), count=None):
    """What the solver minimises: the max distortion for L∞, the stress otherwise (with the
    out-of-part terms ``outs`` of the partial problem, if any; ``count`` as ``out_weights``)."""
    if isinstance(loss, LInf):
        return max_distortion(r_f, r_g, r_m, outs)
    stress = stress_of(r_f, r_g, r_m, mu, nu, loss)
    for o, w in zip(outs, (mu, nu)):
        stress = stress + jnp.sum(out_weights(w, count) * loss.rho(o))
    return stress
