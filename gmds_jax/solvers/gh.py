"""Coupled GMDS for the Gromov-Hausdorff distance (§6.3-6.6, eq. 38-40).

Two embeddings f: S_N → T(Q) and g: Q_M → T(S), coupled by the mixed term
|d_S(s_i, g(q_k)) − d_Q(q_k, f(s_i))|, are refined by alternating sweeps (``embedding.sweep``:
all points' block steps at once under an exact line search, then face hops) inside an IRLS loop
(eq. 37) that reaches L∞ through an increasing p schedule (L_p: from p = 2 down to p), over a
farthest-point multiresolution hierarchy (§6.4; for N = 50 6, 12, 50 samples, the two coarsest
as one loop on padded samples; 6, 12, 24, 50 for the partial problem) started
from the discrete initialisation (§6.5, exhaustive and greedy).  Everything is one pure function of two
``Sampled`` shapes: jit-compiled, vmappable over pairs, with static options.
"""

from __future__ import annotations

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._checks import finite_number, positive_int
from .._ops import batched_like
from ..losses import Loss, as_loss
from ..objective import (
    Parts,
    distortions,
    fuzzy_terms,
    keep_better,
    max_distortion,
    objective,
    out_weights,
)
from ..problems import Sampled
from .embedding import (
    MeshPoints,
    best_placement_vertices,
    field,
    place_at_vertices,
    sweep,
    with_field,
)
from .init import best_discrete_maps, descriptors, gw_maps, init_method

__all__ = [
    "GMDSOptions", "GHSolution", "solve_gh", "irls", "converged_history", "levels_for",
    "skips_levels", "level_groups",
]  # fmt: skip


@dataclasses.dataclass(frozen=True)
class GMDSOptions:
    """Static solver options (hashable; part of the compiled function's identity), validated
    at construction: a bad value raises ``ValueError`` naming the field.

    Attributes:
      loss: a ``gmds_jax.losses.Loss`` (``LInf()``, ``L2()``, ``Lp(p)``, ``Huber(eps)``,
        ``GemanMcClure(eps)``) or its name "linf" (default, the paper's target), "l2", "lp",
        "huber", "geman_mcclure" with the parameter in ``p`` / ``eps``; stored as the object.
      p: exponent of ``GHResult.lp_distance`` (and of a named "lp" loss); eps: scale (shape
        units) of a named "huber" / "geman_mcclure" loss.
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
      hypotheses: initial maps refined together (4, default: per orientation the best, the
        second orientation-preserving map and, with ``gw_start``, the GW map in place of the
        second orientation-reversing one; 2: the best per orientation, or the best preserving
        map and the GW map); the best goes on.
      gw_start: the last of the ``hypotheses`` (when there are at least 2) is the map of an
        entropic Gromov-Wasserstein coupling of the 2 n0 coarsest samples (``init.gw_maps``)
        instead of the discrete search's (default True, the partial problem's part-weighted
        solves included; its robust ranking maps keep the discrete starts).
      hypothesis_levels: how many levels all hypotheses go through before the best one goes on
        alone (default 2: the best after level 12 goes on, of 6, 12, 50 or 6, 12, 24, 50:
        ``levels_for``; None: all but the last).
      tol: convergence tolerance: a solve is ``converged`` when its last IRLS round at full
        resolution lowered the objective by less than ``tol`` (relative).
      early_stop: stop each level's IRLS rounds at the first that improves by less than
        ``tol`` (``rounds`` is then a cap); off by default: for L∞ a later round at a larger p
        can still lower the maximum after a flat one.
    """

    loss: Loss | str = "linf"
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
    gw_start: bool = True
    hypothesis_levels: int | None = 2
    tol: float = 1e-2
    early_stop: bool = False

    def __post_init__(self):
        """Every field checked at construction (``ValueError`` naming it), so an invalid option
        never reaches XLA; numbers are stored as Python int / float (one hash per value)."""
        for f in dataclasses.fields(self):
            value, default = getattr(self, f.name), f.default
            if f.name == "loss":
                continue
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
        # The loss as an object (``gmds_jax.losses``); a name takes its parameter from p / eps.
        # p stays the exponent of ``lp_distance`` (the loss's own for ``Lp``).
        named = isinstance(self.loss, str)
        loss = as_loss(
            self.loss,
            self.p if named and self.loss == "lp" else None,
            self.eps if named and self.loss in ("huber", "geman_mcclure") else None,
        )
        object.__setattr__(self, "loss", loss)
        object.__setattr__(self, "p", getattr(loss, "p", self.p))
        object.__setattr__(self, "eps", getattr(loss, "eps", self.eps))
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
        if not 0 <= self.tol < 1:
            raise ValueError(f"tol is a relative improvement in [0, 1), got {self.tol}")
        if not 1 <= self.hypotheses <= 4:
            raise ValueError(f"hypotheses must be 1 to 4, got {self.hypotheses}")


# A PyTree with no leaves: options pass through jit, vmap (in_axes None) and grad as static data.
jax.tree_util.register_static(GMDSOptions)


class GHSolution(eqx.Module):
    """The two maps and their distortions.

    f: N points of S mapped onto T(Q); g: M points of Q mapped onto T(S).
    dis_f, dis_g, dis_fg: () max distortions (eq. 38 terms); stress: () Σ μμρ(r) over all terms.
    stats: (levels, max(rounds, coarse_rounds) + 1) the objective the IRLS minimises (the max
      distortion for L∞, else the stress) of the best maps after 0, 1, ... rounds at each
      multiresolution level (of the hypothesis that went on); NaN for rounds not run.
    iterations: () IRLS rounds run over all levels (fewer than the cap with ``early_stop``).
    converged: () True when the last round at full resolution lowered the objective by less
      than ``tol`` (relative): the rounds cap did not cut the descent short.
    """

    f: MeshPoints
    g: MeshPoints
    dis_f: Float[Array, ""]
    dis_g: Float[Array, ""]
    dis_fg: Float[Array, ""]
    stress: Float[Array, ""]
    stats: Float[Array, "levels rounds"]
    iterations: Int[Array, ""]
    converged: Bool[Array, ""]

    @property
    def distance(self):
        """½ max{dis f, dis g, dis(f, g)} (eq. 38)."""
        return 0.5 * jnp.maximum(jnp.maximum(self.dis_f, self.dis_g), self.dis_fg)


def levels_for(n: int, n0: int, step: int = 2) -> tuple[int, ...]:
    """Multiresolution sizes (§6.4): n0 and 2 n0 (the levels every initial hypothesis goes
    through), then ×``step`` while ≤ 3n/4, then n: for n = 50, 6, 12, 24, 50 (step 2) or
    6, 12, 50 (step 4: ``solve_gh``'s plan for the plain problem, ``skips_levels``)."""
    sizes = [min(n0, n)]
    if 2 * sizes[0] <= 0.75 * n:
        sizes.append(2 * sizes[0])
        while sizes[-1] * step <= 0.75 * n:  # no thin last level (e.g. 48 → 50)
            sizes.append(sizes[-1] * step)
    if sizes[-1] != n:
        sizes.append(n)
    return tuple(sizes)


def skips_levels(opts: GMDSOptions, parts: Parts | None = None) -> bool:
    """Whether ``solve_gh`` quadruples the sizes after 2 n0 (6, 12, 50) and runs the two
    coarsest levels as one loop: for the plain problem (no ``parts``), with any loss (``opts``
    no longer decides it; the argument stays for the callers that pass it).

    A solve's compile time grows with its distinct level sizes (about 3 s of XLA each on a
    2-core CPU), so this halves it.  The IRLS exponents start again at p = 2 on every level
    (``Loss.schedule``: L∞ and L_p), so an intermediate level mostly gives the next a start,
    which that level's first rounds also give.  Measured against 6, 12, 24, 50 (N = 50, 600
    vertices; the 16-pair chunk, one process):
    - L∞: compile about 40 % less, the same solve time, distances 0.8-1.7 % higher
      (geometric mean over 4,851 Kimia-99 pairs and 2 × 190 built-in pairs), the same
      retrieval;
    - L_p (p = 1, with ``lp_schedule``'s continuation, against the four levels with p = 1
      from the first round, as before 2026-12-25): compile 7.6-9.3 against 11.6-15.0 s, a
      solve 3-10 % slower, values 1.1 % lower on Kimia-99 and on 200 Tari-1000 shapes
      (−2.5 to +0.9 % on other sets), bull's eye 0.913 against 0.917 and 0.904 against 0.905
      (without the continuation 0.916 and 0.899, values 4-5 % higher);
    - L2: values 1.5 % higher; Huber 1 % lower (16 built-in pairs).
    The partial problem's frontiers were 5 % higher on 24 held-out cases without the
    24-sample level: it keeps every level, each its own loop."""
    return parts is None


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


# The f and g halves of a solve (sweeps, scores, level extensions, initial maps) have the same
# shapes when the two shapes are padded alike (N = M always; a matrix's pairs within one size
# group): as inner ``jit``s each is then traced, and batched under ``vmap``, once per shape
# instead of once per call (a 16-pair GH chunk traces in 3.7-4.1 s instead of 5.5; XLA inlines
# the calls, and the results are bit for bit the same).
_sweep = jax.jit(sweep, static_argnums=5)
_best_maps = jax.jit(
    best_discrete_maps, static_argnums=(2, 3, 4, 5), static_argnames=("n_maps", "method")
)


@functools.partial(jax.jit, static_argnums=5)
def _scored(A: Sampled, B: Sampled, f, g, parts: Parts | None, loss: Loss, active=None):
    """The terms of the maps (``fuzzy_terms``) and the objective the solver minimises; with
    ``active`` (see ``irls``) the terms of samples out of play are zero."""
    terms = fuzzy_terms(A, B, f, g, parts)
    if active is not None:
        in_a, in_b = _in_play(A, active), _in_play(B, active)
        (r_f, r_g, r_m), outs, d_a_g = terms
        pairs = lambda x, y: x[:, None] & y  # noqa: E731
        residuals = tuple(
            jnp.where(pairs(x, y), r, 0.0)
            for r, (x, y) in zip((r_f, r_g, r_m), ((in_a, in_a), (in_b, in_b), (in_a, in_b)))
        )
        terms = residuals, tuple(jnp.where(x, o, 0.0) for o, x in zip(outs, (in_a, in_b))), d_a_g
    (r_f, r_g, r_m), outs, _ = terms
    return terms, objective(r_f, r_g, r_m, A.measure, B.measure, loss, outs, active)


def _in_play(X: Sampled, active):
    """(N,) bool: the first ``active`` samples of X."""
    return jnp.arange(X.n_samples, dtype=jnp.int32) < active


def irls(
    A: Sampled,
    B: Sampled,
    f: MeshPoints,
    g: MeshPoints,
    opts: GMDSOptions,
    rounds: int,
    parts: Parts | None = None,
    active=None,
):
    """IRLS rounds (eq. 37) of alternating f and g sweeps on the samples of A and B.

    Returns the best (f, g, score) seen (IRLS for L∞ need not lower the max every round) and
    the round history (rounds + 1,): the best score after 0, 1, ... rounds (NaN for rounds not
    run: with ``opts.early_stop`` the rounds stop once one improves the best by less than
    ``opts.tol``, relative).

    With ``parts`` the terms are those of eq. 43: residuals weighted by the memberships, and
    the out-of-part terms as an interpolated vertex field (target 1) in the sweeps.

    ``active`` (() int, traced; default all): only the first ``active`` samples of A and of B
    are in play.  The others are padding: zero measure (so zero weights: their points never
    move, nothing pulls on them) and zero terms, so the rounds are those of the prefixes, and
    levels of several sizes can run in one compiled loop (``solve_gh``)."""
    if active is not None:
        A, B = (
            eqx.tree_at(lambda x: x.measure, X, jnp.where(_in_play(X, active), X.measure, 0.0))
            for X in (A, B)
        )
    DA, DB = A.sample_geodesics(), B.sample_geodesics()
    mu, nu = A.measure, B.measure
    exponents = opts.loss.schedule(rounds)  # L∞ and L_p: p per round; else None
    schedule = None if exponents is None else jnp.asarray(exponents, DA.dtype)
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

    def one_round(r, f, g, terms):
        (r_f, r_g, r_m), outs, d_a_g = terms
        # One scale for all term families keeps their relative weights (L_p, L∞).
        scale = max_distortion(r_f, r_g, r_m, outs)
        p = None if schedule is None else schedule[r]

        def w(res):
            return opts.loss.weights(res, scale=scale, p=p)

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
                (out_weights(mu, active) * w(outs[0]) * (parts.D * m_a) ** 2)[:, None],
            )
            g_extra = (
                jnp.ones_like(nu)[:, None],
                (out_weights(nu, active) * w(outs[1]) * (parts.D * m_b) ** 2)[:, None],
            )
        f = _sweep(
            f,
            B,
            columns_b,
            jnp.concatenate([DA, d_a_g, *f_extra[:1]], 1),
            jnp.concatenate([w_f, w_m, *f_extra[1:]], 1),
            opts.sweeps,
            bound,
        )
        d_b_f = f.values[B.samples]
        g = _sweep(
            g,
            A,
            columns_a,
            jnp.concatenate([DB, d_b_f, *g_extra[:1]], 1),
            jnp.concatenate([w_g, w_m.T, *g_extra[1:]], 1),
            opts.sweeps,
            bound,
        )
        return f, g

    def scored(f, g):
        return _scored(A, B, f, g, parts, opts.loss, active)

    def running(state):
        r, _, _, _, best, previous, _ = state
        if not opts.early_stop:
            return r < rounds
        return (r < rounds) & ((r == 0) | (best[-1] < previous * (1 - opts.tol)))

    def body(state):
        r, f, g, terms, best, _, history = state
        f, g = one_round(r, f, g, terms)
        terms, score = scored(f, g)
        new_best = keep_better(best, (f.points, g.points, score))
        return r + 1, f, g, terms, new_best, best[-1], history.at[r + 1].set(new_best[-1])

    f, g = with_field(B, f), with_field(A, g)
    terms, score = scored(f, g)
    history = jnp.full(rounds + 1, jnp.nan, DA.dtype).at[0].set(score)
    start = (
        jnp.asarray(0),
        f,
        g,
        terms,
        (f.points, g.points, score),
        batched_like(jnp.asarray(jnp.inf, DA.dtype), score),
        history,
    )
    *_, best, _, history = jax.lax.while_loop(running, body, start)
    return best, history


def converged_history(history, tol: float):
    """Whether the last round run (of a history of ``irls``) lowered the best score by less
    than ``tol``, relative: more rounds would change little."""
    ran = jnp.isfinite(history)
    last = jnp.max(jnp.where(ran, jnp.arange(history.shape[0]), 0))
    before, after = history[jnp.maximum(last - 1, 0)], history[last]
    return (last > 0) & (before - after <= tol * jnp.abs(before))


@functools.partial(jax.jit, static_argnums=3)
def _extend(pts: MeshPoints, A: Sampled, B: Sampled, n_new: int, m=None) -> MeshPoints:
    """Images on B of A's samples [n_old, n_new) by interpolation from the solved coarse
    level: the vertex of B whose distances to the coarse images best match (L2, μ-weighted,
    and by the squared memberships ``m`` of A's samples if given) the distances from the new
    sample to the coarse samples (§6.4)."""
    n_old = pts.faces.shape[0]
    to_old = field(B, pts)  # (V, n_old)
    want = A.to_samples[A.samples[n_old:n_new], :n_old]  # (n_add, n_old)
    mu = A.measure[:n_old] if m is None else A.measure[:n_old] * m[:n_old] ** 2
    new = place_at_vertices(B, best_placement_vertices(to_old, mu, want, B.valid))
    return MeshPoints(
        jnp.concatenate([pts.faces, new.faces]), jnp.concatenate([pts.bary, new.bary])
    )


@jax.jit
def _extend_padded(pts: MeshPoints, A: Sampled, B: Sampled, n_old, n_new, m=None) -> MeshPoints:
    """``_extend`` on points padded to all of A's samples, with traced counts: the images of
    samples [n_old, n_new) placed from the first n_old, every other point unchanged (none
    when n_old = n_new).  The same placements: the padded columns have zero weight."""
    index = jnp.arange(pts.faces.shape[0], dtype=jnp.int32)
    mu = A.measure if m is None else A.measure * m[: A.n_samples] ** 2
    mu = jnp.where(index < n_old, mu, 0.0)
    new = place_at_vertices(
        B, best_placement_vertices(field(B, pts), mu, A.sample_geodesics(), B.valid)
    )
    take = (index >= n_old) & (index < n_new)
    return MeshPoints(
        jnp.where(take, new.faces, pts.faces), jnp.where(take[:, None], new.bary, pts.bary)
    )


def _padded_points(pts: MeshPoints, n: int) -> MeshPoints:
    """``pts`` followed by copies of its first point, n in all (placeholders out of play)."""
    extra = n - pts.faces.shape[0]
    return MeshPoints(
        jnp.concatenate([pts.faces, jnp.repeat(pts.faces[:1], extra)]),
        jnp.concatenate([pts.bary, jnp.repeat(pts.bary[:1], extra, axis=0)]),
    )


def level_groups(sizes: tuple[int, ...], n_parallel: int, merge: bool = True):
    """The levels ``sizes`` as groups, each run as one compiled loop: with ``merge``, the
    first two together if every hypothesis goes through both (``n_parallel`` ≥ 2, so both
    are coarse levels with ``coarse_rounds``); every other level alone.  A level costs about
    V × n per point and hypothesis, so padding n0 to 2 n0 costs the hypotheses' n0 level its
    time again, and a finer level padded to the next would cost nearly as much as that
    level."""
    first, rest = ((sizes[:2],), sizes[2:]) if merge and n_parallel >= 2 else ((), sizes)
    return first + tuple((n,) for n in rest)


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
    skip = skips_levels(opts, parts)
    sizes = levels_for(N, opts.init_points, 4 if skip else 2)
    n0 = sizes[0]
    n_hyp = opts.hypotheses if opts.reflections else 1
    # No more candidates than B has samples (n_samples may be as small as 3).
    search = (n0, min(opts.candidates, M), opts.descriptor_radius, opts.descriptor_bins)
    part_ab, part_ba = (None, None) if parts is None else (parts, parts.swapped())
    h_a, h_b = descriptors(
        A,
        B,
        opts.descriptor_radius,
        opts.descriptor_bins,
        (None, None) if parts is None else (parts.field_a, parts.field_b),
    )
    f_vertices, _ = _best_maps(
        A, B, *search, n_maps=n_hyp, parts=part_ab, hists=(h_a, h_b), method=opts.init
    )
    g_vertices, _ = _best_maps(
        B, A, *search, n_maps=n_hyp, parts=part_ba, hists=(h_b, h_a), method=opts.init
    )

    if opts.gw_start and n_hyp >= 2:
        # One start from a coupling of the coarse samples in place of the discrete search's
        # last (second orientation-reversing) map: on the dev benchmark's 2 × 190 pairs the GH
        # distortion within 5 % of the better of GMDS and POT's exact GW for 98 and 96 % of
        # the pairs, against 82 and 87 %, at the same number of refined hypotheses.  With
        # parts too (the partial problem's part-weighted solves; the coupling is of the whole
        # coarse samples, and the parts' objective picks the best hypothesis): it took the
        # frontier's ε(0) of myth-tools man1 / horse1 from 194 to 90 px (GH solve: 128).
        f_gw, g_gw = gw_maps(A, B, min(2 * n0, N), n0)
        f_vertices = f_vertices.at[-1].set(f_gw)
        g_vertices = g_vertices.at[-1].set(g_gw)
    width = max(opts.rounds, opts.coarse_rounds) + 1  # one row of ``stats`` per level
    m_a, m_b = (None, None) if parts is None else (parts.m_a, parts.m_b)

    def levels(group, f, g):
        """The levels of ``group`` from maps of the level before it (or the initial maps, of
        n0 points): the maps at the group's last level, their score, the history rows.  A group
        of several levels runs as one loop over them on samples padded to its largest level
        (``irls``'s ``active``): XLA compiles a solve's IRLS and extension code once per group,
        not once per level."""
        n = group[-1]
        a, b, p = _prefix(A, n), _prefix(B, n), _prefix_parts(parts, n)
        rounds = opts.rounds if n == sizes[-1] else opts.coarse_rounds

        def pad(history):
            return jnp.pad(history, (0, width - rounds - 1), constant_values=jnp.nan)

        if len(group) == 1:
            if f.faces.shape[0] < n:
                f, g = _extend(f, a, b, n, m_a), _extend(g, b, a, n, m_b)
            (f, g, score), history = irls(a, b, f, g, opts, rounds, p)
            return f, g, score, pad(history)[None]
        before = jnp.asarray((f.faces.shape[0], *group[:-1]), jnp.int32)
        counts = jnp.asarray(group, jnp.int32)
        f, g = _padded_points(f, n), _padded_points(g, n)

        def extended(k, f, g):
            f = _extend_padded(f, a, b, before[k], counts[k], m_a)
            return f, _extend_padded(g, b, a, before[k], counts[k], m_b)

        def body(k, carry):
            f, g, _, rows = carry
            # A level that adds no samples (the first, when the maps come with its n0 points)
            # skips the placement: the loop index is never batched, so this stays a branch.
            f, g = jax.lax.cond(before[k] < counts[k], extended, lambda k, f, g: (f, g), k, f, g)
            (f, g, score), history = irls(a, b, f, g, opts, rounds, p, active=counts[k])
            return f, g, score, rows.at[k].set(pad(history))

        start = batched_like(
            (
                jnp.asarray(jnp.inf, A.measure.dtype),
                jnp.full((len(group), width), jnp.nan, A.measure.dtype),
            ),
            f.bary,
        )
        return jax.lax.fori_loop(0, len(group), body, (f, g, *start))

    # Every initial map goes through the first ``hypothesis_levels`` coarse levels (the only
    # level if there is one); the best continues alone up to full resolution.
    n_coarse = max(len(sizes) - 1, 1)
    n_parallel = (
        n_coarse
        if opts.hypothesis_levels is None
        else max(1, min(opts.hypothesis_levels, n_coarse))
    )
    groups = level_groups(sizes, n_parallel, merge=skip)
    parallel = [k for k, group in enumerate(groups) if group[-1] <= sizes[n_parallel - 1]]

    def coarse(fv, gv):
        f, g, rows = place_at_vertices(B, fv), place_at_vertices(A, gv), []
        for k in parallel:
            f, g, score, history = levels(groups[k], f, g)
            rows.append(history)
        return f, g, score, jnp.concatenate(rows)

    fs, gs, scores, coarse_stats = jax.vmap(coarse)(f_vertices, g_vertices)
    k = jnp.argmin(scores)
    f, g, rows = jax.tree.map(lambda x: x[k], (fs, gs, coarse_stats))
    rows = [rows]
    for group in groups[len(parallel) :]:
        f, g, _, history = levels(group, f, g)
        rows.append(history)
    stats = jnp.concatenate(rows)
    dis_f, dis_g, dis_fg, stress = distortions(A, B, f, g)
    return GHSolution(
        f, g, dis_f, dis_g, dis_fg, stress,
        stats=stats,
        iterations=jnp.sum(jnp.isfinite(stats[:, 1:])),
        converged=converged_history(stats[-1], opts.tol),
    )  # fmt: skip
