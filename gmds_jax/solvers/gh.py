"""Coupled GMDS for the Gromov-Hausdorff distance (§6.3-6.6, eq. 38-40).

Two embeddings f: S_N → T(Q) and g: Q_M → T(S), coupled by the mixed term
|d_S(s_i, g(q_k)) − d_Q(q_k, f(s_i))|, are refined by alternating sweeps (``embedding.sweep``:
all points' block steps at once under an exact line search, then face hops) inside an IRLS loop (eq. 37) that reaches L∞ through an increasing p
schedule, over a farthest-point multiresolution hierarchy (§6.4) started from the
discrete initialisation (§6.5, exhaustive and greedy).  Everything is one pure function of two
``Sampled`` shapes: jit-compiled, vmappable over pairs, with static options.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._checks import finite_number, positive_int
from ..losses import check_loss, irls_weights, linf_schedule, rho
from ..problems import Sampled
from .embedding import Field, MeshPoints, at_points, field, place_at_vertices, sweep, with_field
from .init import best_discrete_maps, descriptors, init_method

__all__ = [
    "GMDSOptions",
    "GHSolution",
    "Parts",
    "solve_gh",
    "distortions",
    "mean_distortion",
    "correspondence_tables",
    "fuzzy_terms",
    "membership_terms",
    "interpolate",
    "keep_better",
    "levels_for",
]


@dataclasses.dataclass(frozen=True)
class GMDSOptions:
    """Static solver options (hashable; part of the compiled function's identity), validated
    at construction: a bad value raises ``ValueError`` naming the field.

    Attributes:
      loss: "linf" (default, the paper's target), "l2", "lp", "huber", "geman_mcclure".
      p: exponent for "lp"; eps: scale (shape units) for "huber" / "geman_mcclure".
      init_points: n0, samples of the coarsest level placed by the discrete search.
      candidates: K descriptor matches per coarse point (the reduced space has K^n0 maps).
      init: the discrete search (§6.5): "exhaustive" (the global minimum over the K^n0 maps),
        "greedy" (the paper's pairing, merging and completion; any n0), "both" (the two pooled:
        the completions reach samples outside the K candidates, the exhaustive search every
        combination of them) or "auto" (default: "both" up to 10⁵ maps, else "greedy").
      descriptor_radius: R' as a fraction of the larger diameter; descriptor_bins: histogram bins.
      rounds: IRLS rounds at full resolution, coarse_rounds at the coarser levels;
        sweeps: sweeps (joint block step + hops) per map per round.
      mixed_weight: weight of the mixed term dis(f, g) relative to dis f and dis g.
      reflections: also refine the best orientation-reversing initial map, keep the better.
      hypotheses: initial maps refined together (4, default: per orientation the best and a
        second, different map; 2: the best per orientation); the best goes on.
      hypothesis_levels: how many levels all hypotheses go through before the best one goes on
        alone (default 2: with levels 6, 12, 24, 50 the best after 12 goes on; None: all but the
        last).
    """

    loss: str = "linf"
    p: float = 2.0
    eps: float = 1.0
    init_points: int = 6
    candidates: int = 5
    init: str = "auto"
    descriptor_radius: float = 1.0
    descriptor_bins: int = 16
    rounds: int = 6
    coarse_rounds: int = 6
    sweeps: int = 2
    mixed_weight: float = 1.0
    reflections: bool = True
    hypotheses: int = 4
    hypothesis_levels: int | None = 2

    def __post_init__(self):
        """Every field checked at construction (``ValueError`` naming it), so an invalid option
        never reaches XLA; numbers are stored as Python int / float (one hash per value)."""
        for f in dataclasses.fields(self):
            value, default = getattr(self, f.name), f.default
            if isinstance(default, bool):
                if not isinstance(value, (bool, np.bool_)):
                    raise ValueError(f"{f.name} must be True or False, got {value!r}")
                value = bool(value)
            elif isinstance(default, int) and not (f.name == "hypothesis_levels" and value is None):
                value = positive_int(value, f.name)
            elif isinstance(default, float):
                value = finite_number(value, f.name)
            elif isinstance(default, str) and not isinstance(value, str):
                raise ValueError(f"{f.name} must be a string, got {value!r}")
            object.__setattr__(self, f.name, value)
        check_loss(self.loss, self.p, self.eps)
        if self.init_points < 3:
            raise ValueError(f"need init_points >= 3, got {self.init_points}")
        method = init_method(
            self.init, self.init_points, self.candidates
        )  # raises on an unknown name
        if method in ("exhaustive", "both") and self.candidates**self.init_points > 2_000_000:
            raise ValueError(
                f"init={self.init!r} searches candidates**init_points = {self.candidates**self.init_points} maps (at most 2e6); "
                "use init='greedy' or fewer points"
            )
        if not self.descriptor_radius > 0:
            raise ValueError(f"need descriptor_radius > 0, got {self.descriptor_radius}")
        if self.descriptor_bins < 2:
            raise ValueError(f"descriptor_bins must be >= 2, got {self.descriptor_bins}")
        if self.mixed_weight < 0:
            raise ValueError(f"mixed_weight must be >= 0, got {self.mixed_weight}")
        if not 1 <= self.hypotheses <= 4:
            raise ValueError(f"hypotheses must be 1 to 4, got {self.hypotheses}")


class GHSolution(eqx.Module):
    """The two maps and their distortions.

    f: N points of S mapped onto T(Q); g: M points of Q mapped onto T(S).
    dis_f, dis_g, dis_fg: () max distortions (eq. 38 terms); stress: () Σ μμρ(r) over all terms.
    """

    f: MeshPoints
    g: MeshPoints
    dis_f: Float[Array, ""]
    dis_g: Float[Array, ""]
    dis_fg: Float[Array, ""]
    stress: Float[Array, ""]

    @property
    def distance(self):
        """½ max{dis f, dis g, dis(f, g)} (eq. 38)."""
        return 0.5 * jnp.maximum(jnp.maximum(self.dis_f, self.dis_g), self.dis_fg)


def levels_for(n: int, n0: int) -> tuple[int, ...]:
    """Multiresolution sizes n0, 2 n0, 4 n0, ... ≤ 3n/4, then n (§6.4)."""
    sizes = [min(n0, n)]
    while sizes[-1] * 2 <= 0.75 * n:  # no thin last level (e.g. 48 → 50)
        sizes.append(sizes[-1] * 2)
    if sizes[-1] != n:
        sizes.append(n)
    return tuple(sizes)


def _prefix(X: Sampled, n: int) -> Sampled:
    fields = lambda x: (
        x.samples,
        x.to_samples,
        x.measure,
        x.ball_distances,
        x.ball_area,
        x.ball_moment,
    )  # noqa: E731
    return eqx.tree_at(
        fields,
        X,
        (
            X.samples[:n],
            X.to_samples[:, :n],
            X.measure[:n],
            X.ball_distances[:n],
            X.ball_area[:n],
            X.ball_moment[:n],
        ),
    )


def _residuals(A: Sampled, B: Sampled, f: MeshPoints | Field, g: MeshPoints | Field):
    """r_f (n, n), r_g (m, m), r_m (n, m) with zero diagonals; and d_A(s, g), d_B(q, f).

    ``f`` and ``g`` may carry their fields (``Field``, as the solver keeps them); all
    distances are then read from the fields."""
    d_b_ff, d_a_gg, d_a_g, d_b_f = _image_distances(A, B, f, g)
    DA, DB = A.sample_geodesics(), B.sample_geodesics()
    n, m = DA.shape[0], DB.shape[0]
    r_f = (d_b_ff - DA) * (1 - jnp.eye(n, dtype=DA.dtype))
    r_g = (d_a_gg - DB) * (1 - jnp.eye(m, dtype=DA.dtype))
    return r_f, r_g, d_a_g - d_b_f.T, d_a_g, d_b_f


def _image_distances(A: Sampled, B: Sampled, f: MeshPoints | Field, g: MeshPoints | Field):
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


def _stress(r_f, r_g, r_m, mu, nu, loss: str, p: float, eps: float):
    """Σ μμρ(r) over the three families of terms (eq. 40 with unit weights; symmetric r_f
    and r_g count each pair once)."""

    def total(r, w):
        return jnp.sum(w * rho(r, loss, p=p, eps=eps))

    return (
        0.5 * total(r_f, jnp.outer(mu, mu))
        + 0.5 * total(r_g, jnp.outer(nu, nu))
        + total(r_m, jnp.outer(mu, nu))
    )


def _max_distortion(r_f, r_g, r_m, outs=()):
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
    loss: str = "l2",
    p: float = 2.0,
    eps: float = 1.0,
):
    """(dis f, dis g, dis(f, g), stress) of the maps, with interpolated distances (eq. 38, 40)."""
    r_f, r_g, r_m, _, _ = _residuals(A, B, f, g)
    stress = _stress(r_f, r_g, r_m, A.measure, B.measure, loss, p, eps)
    return jnp.max(jnp.abs(r_f)), jnp.max(jnp.abs(r_g)), jnp.max(jnp.abs(r_m)), stress


def mean_distortion(A: Sampled, B: Sampled, f: MeshPoints, g: MeshPoints, p: float):
    """½ (Σ w |r|^p / Σ w)^{1/p}: the L_p mean of the distortions with the weights of the
    stress that loss="lp" minimises (eq. 40: μ_i μ_j, ν_k ν_l per pair, μ_i ν_k), a GH_p-style
    value (Mémoli).  At most the L∞ distance ½ max |r|, and its limit as p → ∞."""
    r_f, r_g, r_m, _, _ = _residuals(A, B, f, g)
    mu, nu = A.measure, B.measure
    # Relative to the largest |r| (no overflow at large p; a zero distortion stays zero).
    scale = _max_distortion(r_f, r_g, r_m)
    safe = jnp.where(scale > 0, scale, 1.0)
    stress = _stress(r_f / safe, r_g / safe, r_m / safe, mu, nu, "lp", p, 1.0)
    off_n, off_m = (1 - jnp.eye(x.shape[0], dtype=x.dtype) for x in (mu, nu))
    total_weight = _stress(off_n, off_m, jnp.ones_like(r_m), mu, nu, "lp", p, 1.0)  # every |r| = 1
    return 0.5 * scale * (stress / total_weight) ** (1.0 / p)


def correspondence_tables(A: Sampled, B: Sampled, f: MeshPoints, g: MeshPoints):
    """(T_A, T_B), both (n + m, n + m): the distances of the two finite spaces the maps put in
    correspondence, X' = (A's samples, g's images) on A and Y' = (f's images, B's samples) on B,
    paired index by index ((s_i, f(s_i)) and (g(q_k), q_k)).  The same interpolated distances
    as the residuals of eq. 38 (zero diagonals): ½ max |T_B − T_A| is the distance."""
    d_b_ff, d_a_gg, d_a_g, d_b_f = _image_distances(A, B, f, g)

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


def interpolate(values, X: Sampled, pts: MeshPoints):
    """(n,) a per-vertex field (V,) of X interpolated at mesh points (barycentric)."""
    return jnp.sum(pts.bary * values[X.faces[pts.faces]], axis=1)


def fuzzy_terms(
    A: Sampled, B: Sampled, f: MeshPoints | Field, g: MeshPoints | Field, parts: Parts | None
):
    """The terms of eq. 19/43 (the plain residuals of eq. 38 when ``parts`` is None):
    membership-weighted residuals (r_f, r_g, r_m) and the out-of-part terms
    D m_a (1 − m_b(f)) (n,) and D m_b (1 − m_a(g)) (m,) (empty without parts); and d_S(s, g)."""
    r_f, r_g, r_m, d_a_g, _ = _residuals(A, B, f, g)
    if parts is None:
        return (r_f, r_g, r_m), (), d_a_g
    f, g = (x.points if isinstance(x, Field) else x for x in (f, g))
    return *membership_terms((r_f, r_g, r_m), A, B, f, g, parts), d_a_g


def membership_terms(residuals, A: Sampled, B: Sampled, f: MeshPoints, g: MeshPoints, parts: Parts):
    """Eq. 43's terms from the plain residuals (r_f, r_g, r_m) of maps f, g: the residuals
    weighted by the memberships, and the out-of-part terms (D m_a (1 − m_b(f)), D m_b (1 − m_a(g)))."""
    r_f, r_g, r_m = residuals
    ma, mb = parts.m_a, parts.m_b
    weighted = (ma[:, None] * ma * r_f, mb[:, None] * mb * r_g, ma[:, None] * mb * r_m)
    outs = (
        parts.D * ma * (1 - interpolate(parts.field_b, B, f)),
        parts.D * mb * (1 - interpolate(parts.field_a, A, g)),
    )
    return weighted, outs


def _out_weights(mu):
    """Measure weights of the out-of-part terms: each counts like one pair term."""
    return mu / mu.shape[0]


def _max_or_stress(r_f, r_g, r_m, mu, nu, opts: GMDSOptions, outs=()):
    """What the solver minimises: the max distortion for L∞, the stress otherwise (with the
    out-of-part terms ``outs`` of the partial problem, if any)."""
    if opts.loss == "linf":
        return _max_distortion(r_f, r_g, r_m, outs)
    stress = _stress(r_f, r_g, r_m, mu, nu, opts.loss, opts.p, opts.eps)
    for o, w in zip(outs, (mu, nu)):
        stress = stress + jnp.sum(_out_weights(w) * rho(o, opts.loss, p=opts.p, eps=opts.eps))
    return stress


def _score(A, B, f, g, opts: GMDSOptions, parts: Parts | None = None):
    (r_f, r_g, r_m), outs, _ = fuzzy_terms(A, B, f, g, parts)
    return _max_or_stress(r_f, r_g, r_m, A.measure, B.measure, opts, outs)


def _irls(
    A: Sampled,
    B: Sampled,
    f: MeshPoints,
    g: MeshPoints,
    opts: GMDSOptions,
    rounds: int,
    parts: Parts | None = None,
):
    """IRLS rounds (eq. 37) of alternating f and g sweeps on the active samples of A and B;
    returns the best (f, g, score) seen (IRLS for L∞ need not lower the max every round).

    With ``parts`` the terms are those of eq. 43: residuals weighted by the memberships, and
    the out-of-part terms as an interpolated vertex field (target 1) in the sweeps."""
    DA, DB = A.sample_geodesics(), B.sample_geodesics()
    mu, nu = A.measure, B.measure
    schedule = jnp.asarray(linf_schedule(rounds), DA.dtype)
    eye_n = 1 - jnp.eye(mu.shape[0], dtype=DA.dtype)
    eye_m = 1 - jnp.eye(nu.shape[0], dtype=DA.dtype)
    # The terms that stay fixed while a map moves, as per-vertex columns: distances to the
    # other map's domain (the samples, for the mixed term) and, with parts, the membership field.
    fields_a, fields_b = (
        ((), ()) if parts is None else ((parts.field_a[:, None],), (parts.field_b[:, None],))
    )
    columns_a = jnp.concatenate([A.to_samples, *fields_a], 1)
    columns_b = jnp.concatenate([B.to_samples, *fields_b], 1)
    bound = jnp.maximum(jnp.maximum(A.diameter, B.diameter), 1.0)  # distances, and memberships ≤ 1

    def one_round(r, state):
        f, g, best = state
        (r_f, r_g, r_m), outs, d_a_g = fuzzy_terms(A, B, f, g, parts)
        best = keep_better(
            best, (f.points, g.points, _max_or_stress(r_f, r_g, r_m, mu, nu, opts, outs))
        )
        # One scale for all term families keeps their relative weights (L_p, L∞).
        scale = _max_distortion(r_f, r_g, r_m, outs)
        p = schedule[r] if opts.loss == "linf" else opts.p

        def w(res):
            return irls_weights(res, opts.loss, p=p, eps=opts.eps, scale=scale)

        w_f = jnp.outer(mu, mu) * w(r_f) * eye_n
        w_g = jnp.outer(nu, nu) * w(r_g) * eye_m
        w_m = opts.mixed_weight * jnp.outer(mu, nu) * w(r_m)
        f_extra = g_extra = ()  # the out-of-part columns: (target, weight) (n, 1), (m, 1)
        if parts is not None:
            # Weighted residuals m_i m_j r_ij: the least-squares weight of r_ij is (m_i m_j)² w;
            # D m (1 − b·field) is a column of target 1 on the interpolated membership field.
            m_a, m_b = parts.m_a, parts.m_b
            w_f, w_g, w_m = (
                w_f * jnp.outer(m_a, m_a) ** 2,
                w_g * jnp.outer(m_b, m_b) ** 2,
                w_m * jnp.outer(m_a, m_b) ** 2,
            )
            f_extra = (
                jnp.ones_like(mu)[:, None],
                (_out_weights(mu) * w(outs[0]) * (parts.D * m_a) ** 2)[:, None],
            )
            g_extra = (
                jnp.ones_like(nu)[:, None],
                (_out_weights(nu) * w(outs[1]) * (parts.D * m_b) ** 2)[:, None],
            )
        f = sweep(
            f,
            B,
            columns_b,
            jnp.concatenate([DA, d_a_g, *f_extra[:1]], 1),
            jnp.concatenate([w_f, w_m, *f_extra[1:]], 1),
            opts.sweeps,
            bound,
        )
        d_b_f = f.values[B.samples]
        g = sweep(
            g,
            A,
            columns_a,
            jnp.concatenate([DB, d_b_f, *g_extra[:1]], 1),
            jnp.concatenate([w_g, w_m.T, *g_extra[1:]], 1),
            opts.sweeps,
            bound,
        )
        return f, g, best

    start = (f, g, jnp.asarray(jnp.inf, DA.dtype))
    f, g, best = jax.lax.fori_loop(
        0, rounds, one_round, (with_field(B, f), with_field(A, g), start)
    )
    return keep_better(best, (f.points, g.points, _score(A, B, f, g, opts, parts)))


def _extend(pts: MeshPoints, A: Sampled, B: Sampled, n_new: int, m=None) -> MeshPoints:
    """Images on B of A's samples [n_old, n_new) by interpolation from the solved coarse
    level: the vertex of B whose distances to the coarse images best match (L2, μ-weighted,
    and by the squared memberships ``m`` of A's samples if given) the distances from the new
    sample to the coarse samples (§6.4)."""
    n_old = pts.faces.shape[0]
    to_old = field(B, pts)  # (V, n_old)
    want = A.to_samples[A.samples[n_old:n_new], :n_old]  # (n_add, n_old)
    mu = A.measure[:n_old] if m is None else A.measure[:n_old] * m[:n_old] ** 2
    cost = ((to_old**2) @ mu)[:, None] - 2.0 * to_old @ (
        mu * want
    ).T  # (V, n_add), up to a constant per column
    cost = jnp.where(B.valid[:, None], cost, jnp.inf)
    new = place_at_vertices(B, jnp.argmin(cost, axis=0).astype(jnp.int32))
    return MeshPoints(
        jnp.concatenate([pts.faces, new.faces]), jnp.concatenate([pts.bary, new.bary])
    )


def _prefix_parts(parts: Parts | None, n: int) -> Parts | None:
    return (
        None
        if parts is None
        else eqx.tree_at(lambda x: (x.m_a, x.m_b), parts, (parts.m_a[:n], parts.m_b[:n]))
    )


def solve_gh(
    A: Sampled, B: Sampled, opts: GMDSOptions = GMDSOptions(), parts: Parts | None = None
) -> GHSolution:
    """Minimum-distortion maps f: A → B and g: B → A (eq. 38-40); pure, jit/vmap-able.

    With ``parts`` (fixed fuzzy parts), the maps minimise the fuzzy distortion of eq. 43
    instead, from the initialisation on (the returned distortions are still eq. 38's)."""
    N, M = A.n_samples, B.n_samples
    if N != M:
        raise ValueError(f"both shapes need the same number of samples, got {N} and {M}")
    sizes = levels_for(N, opts.init_points)
    n0 = sizes[0]
    n_hyp = opts.hypotheses if opts.reflections else 1
    # No more candidates than B has samples (n_samples may be as small as 3).
    search = (n0, min(opts.candidates, M), opts.descriptor_radius, opts.descriptor_bins)
    part_ab = part_ba = None
    if parts is not None:
        part_ab = (parts.m_a, parts.m_b, parts.D, parts.field_a, parts.field_b)
        part_ba = (parts.m_b, parts.m_a, parts.D, parts.field_b, parts.field_a)
    h_a, h_b = descriptors(
        A,
        B,
        opts.descriptor_radius,
        opts.descriptor_bins,
        (None, None) if parts is None else (parts.field_a, parts.field_b),
    )
    f_vertices, _ = best_discrete_maps(
        A, B, *search, n_maps=n_hyp, parts=part_ab, hists=(h_a, h_b), method=opts.init
    )
    g_vertices, _ = best_discrete_maps(
        B, A, *search, n_maps=n_hyp, parts=part_ba, hists=(h_b, h_a), method=opts.init
    )

    def level(n, f, g, first):
        a, b = _prefix(A, n), _prefix(B, n)
        if not first:
            m_a, m_b = (None, None) if parts is None else (parts.m_a, parts.m_b)
            f, g = _extend(f, a, b, n, m_a), _extend(g, b, a, n, m_b)
        return _irls(
            a,
            b,
            f,
            g,
            opts,
            opts.rounds if n == sizes[-1] else opts.coarse_rounds,
            _prefix_parts(parts, n),
        )

    # Every initial map goes through the first ``hypothesis_levels`` coarse levels (the only
    # level if there is one); the best continues alone up to full resolution.
    n_coarse = max(len(sizes) - 1, 1)
    n_parallel = (
        n_coarse
        if opts.hypothesis_levels is None
        else max(1, min(opts.hypothesis_levels, n_coarse))
    )

    def coarse(fv, gv):
        f, g, score = place_at_vertices(B, fv), place_at_vertices(A, gv), None
        for k, n in enumerate(sizes[:n_parallel]):
            f, g, score = level(n, f, g, k == 0)
        return f, g, score

    fs, gs, scores = jax.vmap(coarse)(f_vertices, g_vertices)
    k = jnp.argmin(scores)
    f, g = jax.tree.map(lambda x: x[k], (fs, gs))
    for n in sizes[n_parallel:]:
        f, g, _ = level(n, f, g, False)
    dis_f, dis_g, dis_fg, stress = distortions(A, B, f, g)
    return GHSolution(f, g, dis_f, dis_g, dis_fg, stress)
