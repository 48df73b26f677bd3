"""Initialisation of GMDS (§6.5): local distance histograms, candidates, global discrete search.

The coarsest level maps the first n0 farthest-point samples of S onto samples of Q.  Every
coarse point s_i gets the K samples of Q with the most similar descriptor (the histogram of
geodesic distances within an R'-ball, weighted by area); the reduced space
F_init = C_1 × ... × C_n0 (K^n0 maps) is then searched for the minimum-distortion discrete map:
exhaustively, vmapped (the global minimum on F_init, which the paper's branch and bound
certifies), by the paper's greedy pairing, merging and completion (any n0; the completion may
leave F_init for better images), or both, pooled.  Symmetric shapes make correspondence
ambiguous (§5, Fig. 8), and intrinsic distortion cannot tell a map from its mirror image, so
the best orientation-preserving and the best orientation-reversing maps are both returned;
the caller refines both and keeps the better.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np

from .._ops import batched_like
from ..objective import Parts
from ..problems import Sampled

__all__ = [
    "histograms",
    "histograms_from_balls",
    "descriptors",
    "candidates",
    "best_discrete_maps",
    "gw_coupling",
    "gw_maps",
]

#: the entropic Gromov-Wasserstein start (``gw_maps``): ε relative to the mean cost, outer
#: linearisations, and Sinkhorn iterations per linearisation (warm-started from the last).
#: Chosen on the 2 × 190 built-in pairs of the dev benchmark (ε 0.005-0.2, 5-20 outer steps,
#: 5-50 inner, cold or warm Sinkhorn starts): smaller ε and more outer steps find the better
#: basin more often, up to 0.02 and 20; warm starts make 5 inner iterations as good as 50 cold.
GW_EPSILON = 0.02
GW_OUTER = 20
GW_INNER = 5


def histograms(X: Sampled, distances, radius, bins: int, vertex_weights=None):
    """(P, bins) area-weighted histograms of P rows of distances (P, V) from points of X to its
    vertices, over [0, radius] (tent binning), as fractions of the shape's area;
    ``vertex_weights`` (V,) in [0, 1] (e.g. a part's membership) weight the area further."""
    d = distances / radius * (bins - 1)  # (P, V) continuous bin coordinate
    areas = X.areas if vertex_weights is None else X.areas * vertex_weights
    w = jnp.where(X.valid & (d <= bins - 1), areas / X.area, 0.0)  # (P, V)
    # Tent binning: bins ⌊d⌋ and ⌊d⌋ + 1 get w (1 − frac) and w frac.  A segment sum of the
    # P V weights costs less than the dense (P, V, bins) tent product (2-3× on a CPU).
    d = jnp.minimum(d, bins)  # far (and padded, infinite) vertices carry zero weight
    lower = jnp.floor(d)
    frac = d - lower
    n_rows, width = d.shape[0], bins + 2  # bins ≥ ``bins`` take the zero weights
    index = (jnp.arange(n_rows, dtype=jnp.int32)[:, None] * width + lower.astype(jnp.int32)).ravel()
    size = n_rows * width
    hist = jax.ops.segment_sum((w * (1.0 - frac)).ravel(), index, size) + jax.ops.segment_sum(
        (w * frac).ravel(), index + 1, size
    )
    hist = hist.reshape(n_rows, width)
    return hist[:, :bins]


def histograms_from_balls(X: Sampled, radius, bins: int):
    """(N, bins) ``histograms`` of all of X's samples (no vertex weights) from the sorted
    distances and cumulative sums of ``Sampled.ball_*``: the tent binning is piecewise linear
    in the distance, so each bin is two differences of cumulative sums at the bin edges, found
    by binary search (O(N · bins · log V) per shape instead of a scatter of N · V weights)."""
    s = (bins - 1) / radius  # bin coordinate x = s · d
    edges = jnp.arange(bins, dtype=X.ball_distances.dtype) / s  # x = 0, 1, ..., bins - 1

    def row(dist, area, moment):
        # k_j: entries with x < j (the last edge: x ≤ bins − 1, the ball's closed boundary);
        # sums are read only below k_j ≤ the real vertices, never in the padding.
        k = jnp.concatenate([
            jnp.searchsorted(dist, edges[:-1], side="left", method="scan"),
            jnp.searchsorted(dist, radius[None], side="right", method="scan"),
        ])  # fmt: skip
        below = lambda t: jnp.where(k > 0, t[jnp.maximum(k - 1, 0)], 0.0)  # noqa: E731 - Σ over entries < k_j
        a, m = below(area), s * below(moment)
        mass, mom = a[1:] - a[:-1], m[1:] - m[:-1]  # over x ∈ [j, j + 1), j = 0 .. bins − 2
        b = jnp.arange(bins - 1, dtype=mass.dtype)
        falling = (b + 1) * mass - mom  # Σ w (j + 1 − x): into bin j
        rising = mom - b * mass  # Σ w (x − j): into bin j + 1
        zero = jnp.zeros(1, mass.dtype)
        return jnp.concatenate([falling, zero]) + jnp.concatenate([zero, rising])

    return jax.vmap(row)(X.ball_distances, X.ball_area, X.ball_moment)


def descriptors(A: Sampled, B: Sampled, radius_fraction: float, bins: int, fields=(None, None)):
    """(N_A, bins), (N_B, bins) descriptors of all samples of A and B (§6.5): histograms in the
    R'-ball, R' = ``radius_fraction`` × the larger diameter (of the parts when ``fields``,
    per-vertex memberships of A and B, are given).  Both directions of a pair share them."""
    radius = radius_fraction * jnp.maximum(A.diameter, B.diameter)

    def one(X, field):
        if field is None:
            return histograms_from_balls(X, radius, bins)
        return histograms(X, X.to_samples.T, radius, bins, field)

    return one(A, fields[0]), one(B, fields[1])


def candidates(ha, hb, k: int):
    """(n0, k) indices into B's samples with the descriptors closest to those of A's first
    samples, ``ha`` (n0, bins) against ``hb`` (N_B, bins)."""
    d2 = jnp.sum((ha[:, None, :] - hb[None, :, :]) ** 2, axis=-1)
    return jax.lax.top_k(-d2, k)[1]


def _signed_areas(xy, triples):
    a, b, c = xy[..., triples[:, 0], :], xy[..., triples[:, 1], :], xy[..., triples[:, 2], :]
    u, v = b - a, c - a
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _orientation_choice(A: Sampled, B: Sampled, maps, dis, n_maps: int):
    """(n_maps,) rows of ``maps`` (C, n0) (indices into B's samples, distortions ``dis`` (C,)):
    the best orientation-preserving and orientation-reversing maps, then for each orientation
    the best map that differs from it in at least half of the images (repeats where none does)."""
    n0 = maps.shape[1]
    triples = np.array(list(itertools.combinations(range(n0), 3)), np.int32)
    area_a = _signed_areas(A.vertices[A.samples[:n0]], triples)  # (T,)
    area_b = _signed_areas(B.vertices[B.samples][maps], triples)  # (C, T)
    preserving = jnp.sum(area_b * area_a, axis=1) >= 0
    chosen = []
    for o in (preserving, ~preserving):
        first = jnp.argmin(jnp.where(o, dis, jnp.inf))
        chosen.append(jnp.where(jnp.any(o), first, 0))
    for o, first in zip((preserving, ~preserving), list(chosen)):
        far = jnp.sum(maps != maps[first], axis=1) >= (n0 + 1) // 2
        second = jnp.argmin(jnp.where(o & far, dis, jnp.inf))
        chosen.append(jnp.where(jnp.any(o & far), second, first))
    return jnp.stack(chosen[:n_maps])


def _exhaustive(DA, DC, single, n_top: int):
    """All K^n0 maps of C_1 × ... × C_n0: (n_top, n0) candidate indices of the best, their distortions."""
    n0, k = DC.shape[:2]
    h = n0 // 2

    def terms_max(terms, n_axes):
        """The max of (table, axes) terms, each broadcast along its axes of a (k,)*n_axes grid."""
        out = jnp.zeros((k,) * n_axes, DA.dtype)
        for table, axes in terms:
            shape = [1] * n_axes
            for ax in axes:
                shape[ax] = k
            out = jnp.maximum(out, table.reshape(shape))
        return out

    def pair(i, j):  # (k, k): the distortion of pair (i, j) for every two candidates
        return jnp.abs(DA[i, j] - DC[i, :, j, :])

    def within(points, offset=0):  # the pair and single terms among offset + ``points``
        terms = [
            (pair(offset + i, offset + j), (i, j)) for i, j in itertools.combinations(points, 2)
        ]
        terms += [] if single is None else [(single[offset + i], (i,)) for i in points]
        return terms_max(terms, len(points))

    # The maps are the grid C_1 × ... × C_n0 (row-major), held as (k,)*h × (k^(n0-h),): the
    # first h points' axes, then the other points' grid flattened (the same order).  A pair term
    # is a (k, k) table broadcast along two axes.  Reduced first to small tables (the terms
    # within each half; for each first-half point, the max of its pairs with the second half,
    # (k, k^(n0-h))), the grid is the max of h + 2 broadcasts of contiguous rows instead of
    # n0 (n0 − 1) / 2: XLA would otherwise fuse the tables into it and compute every term again
    # for every map (the search took 0.68 against 0.52 ms per pair and direction at n0 = 6, 16
    # pairs).  The loops (``lax.map``) keep the tables apart (for an odd n0 the halves' tables
    # differ in shape and only the rows are kept apart).
    def with_second_half(a):  # (k, k^(n0-h)): first-half point a's pairs with the second half
        terms = [(pair(a, j), (0, 1 + j - h)) for j in range(h, n0)]
        return terms_max(terms, 1 + n0 - h).reshape(k, -1)

    rows = jax.lax.map(with_second_half, jnp.arange(h))
    if n0 % 2 == 0:  # the two halves' tables alike: one loop over them
        head, rest = jax.lax.map(lambda offset: within(range(h), offset), jnp.asarray([0, h]))
    else:
        head, rest = within(range(h)), within(range(n0 - h), h)
    dis = jnp.maximum(head[..., None], rest.reshape(-1))
    for a in range(h):
        shape = [1] * h + [rows.shape[2]]
        shape[a] = k
        dis = jnp.maximum(dis, rows[a].reshape(shape))
    dis = dis.reshape(-1)
    top = jax.lax.top_k(-dis, min(n_top, dis.shape[0]))[1]
    return jnp.stack(jnp.unravel_index(top, (k,) * n0), axis=1), dis[top]


def _partial_distortions(DA, DC, single, corr):
    """(E,) distortions of partial maps ``corr`` (E, n0), candidate indices with −1 for points
    outside the map's domain: the largest term among the defined points."""
    n0 = DA.shape[0]
    defined = corr >= 0
    c = jnp.maximum(corr, 0)
    points = jnp.arange(n0)
    d = DC[
        points[None, :, None], c[:, :, None], points[None, None, :], c[:, None, :]
    ]  # (E, n0, n0)
    terms = jnp.where(defined[:, :, None] & defined[:, None, :], jnp.abs(DA - d), 0.0)
    out = jnp.max(terms, axis=(1, 2))
    if single is not None:
        out = jnp.maximum(out, jnp.max(jnp.where(defined, single[points, c], 0.0), axis=1))
    return out


def _merge(corr, dis, DA, DC, single):
    """One greedy merging pass (§6.5, step 2): in increasing order of distortion, each
    remaining correspondence joins the remaining one with a disjoint domain that gives the
    smallest distortion of the union; both leave the list.  (E, n0) → (E // 2, n0), with
    distortion inf for unused rows."""
    E, n0 = corr.shape
    order = jnp.argsort(dis)
    corr, dis = corr[order], dis[order]
    defined = corr >= 0

    def step(t, state):
        alive, out, out_dis, n_out = state
        union = jnp.where(defined[t][None, :], corr[t][None, :], corr)  # (E, n0)
        ok = alive & alive[t] & ~jnp.any(defined[t][None, :] & defined, axis=1)
        union_dis = jnp.where(ok, _partial_distortions(DA, DC, single, union), jnp.inf)
        partner = jnp.argmin(union_dis)
        merged = ok[partner]
        slot = jnp.minimum(n_out, E // 2 - 1)
        out = out.at[slot].set(jnp.where(merged, union[partner], out[slot]))
        out_dis = out_dis.at[slot].set(jnp.where(merged, union_dis[partner], out_dis[slot]))
        alive = alive.at[t].set(False).at[partner].set(alive[partner] & ~merged)
        return alive, out, out_dis, n_out + merged.astype(jnp.int32)

    init = batched_like(
        (
            jnp.isfinite(dis),
            jnp.full((E // 2, n0), -1, corr.dtype),
            jnp.full((E // 2,), jnp.inf, dis.dtype),
            jnp.int32(0),
        ),
        dis,
    )
    _, out, out_dis, _ = jax.lax.fori_loop(0, E, step, init)
    return out, out_dis


def _greedy(DA, DC, single, max_size: int = 16):
    """Hierarchical greedy matching on F_init (§6.5): pairing, merging into 4-, 8-, ...
    point correspondences (up to ``max_size`` points and n0).  Returns the last level's
    partial maps (E, n0): candidate indices, −1 outside the domain."""
    n0, k = DC.shape[:2]
    # Pairing (step 1): for every pair of coarse points (i, j) the best images in C_i × C_j.
    pairs = np.array(list(itertools.combinations(range(n0), 2)), np.int32)  # (P, 2)
    i, j = pairs[:, 0], pairs[:, 1]
    table = jnp.abs(DA[i, j][:, None, None] - DC[i, :, j, :])  # (P, k, k)
    if single is not None:
        table = jnp.maximum(table, jnp.maximum(single[i][:, :, None], single[j][:, None, :]))
    best = jnp.argmin(table.reshape(len(pairs), -1), axis=1)
    corr = jnp.full((len(pairs), n0), -1, jnp.int32)
    rows = np.arange(len(pairs))
    corr = (
        corr.at[rows, i]
        .set((best // k).astype(jnp.int32))
        .at[rows, j]
        .set((best % k).astype(jnp.int32))
    )
    dis = jnp.min(table.reshape(len(pairs), -1), axis=1)
    size = 2
    while 2 * size <= min(n0, max_size) and corr.shape[0] >= 2:
        corr, dis = _merge(corr, dis, DA, DC, single)
        size *= 2
    return corr


def _complete(corr, cand, DA, DB, weights, out_b):
    """Completion (§6.5, step 3): every point outside a partial map's domain goes to the
    sample of B minimising its largest distortion against the domain's points.  ``corr``
    (E, n0) candidate indices (−1 outside); DA (n0, n0), DB (M, M) sample distances, weights
    (n0, n0) of the pair terms, out_b (n0, M) out-of-part terms or None.  Returns (E, n0)
    indices into B's samples."""
    n0 = corr.shape[1]
    defined = corr >= 0
    pi = jnp.where(defined, cand[jnp.arange(n0)[None, :], jnp.maximum(corr, 0)], 0)  # (E, n0)
    # cost[e, j, q] = max over defined i of w_ij |d_A(s_i, s_j) − d_B(q_pi_i, q)|
    gap = weights[None, :, :, None] * jnp.abs(
        DA[None, :, :, None] - DB[pi][:, :, None, :]
    )  # (E, i, j, M)
    cost = jnp.max(jnp.where(defined[:, :, None, None], gap, 0.0), axis=1)  # (E, j, M)
    if out_b is not None:
        cost = jnp.maximum(cost, out_b)
    return jnp.where(defined, pi, jnp.argmin(cost, axis=-1).astype(pi.dtype))


def _map_distortions(DA, DB, maps, weights, out_b):
    """(E,) distortions of full maps ``maps`` (E, n0) (indices into B's samples)."""
    dis = jnp.max(weights * jnp.abs(DA - DB[maps[:, :, None], maps[:, None, :]]), axis=(1, 2))
    if out_b is not None:
        dis = jnp.maximum(
            dis, jnp.max(jnp.take_along_axis(out_b[None], maps[:, :, None], axis=2)[..., 0], axis=1)
        )
    return dis


INIT_METHODS = ("auto", "exhaustive", "greedy", "both")
EXHAUSTIVE_LIMIT = 100_000  # "auto" searches the K^n0 maps exhaustively up to this many


def init_method(method: str, n0: int, k: int) -> str:
    """The search used for ``method`` ("auto": both searches pooled up to EXHAUSTIVE_LIMIT
    maps, else greedy alone)."""
    if method not in INIT_METHODS:
        raise ValueError(f"init must be one of {INIT_METHODS}, got {method!r}")
    if method == "auto":
        return "both" if k**n0 <= EXHAUSTIVE_LIMIT else "greedy"
    return method


def best_discrete_maps(
    A: Sampled,
    B: Sampled,
    n0: int,
    k: int,
    radius_fraction: float,
    bins: int,
    n_top: int = 256,
    n_maps: int = 2,
    parts: Parts | None = None,
    hists=None,
    method: str = "exhaustive",
):
    """Minimum-distortion maps of A's first n0 samples into B's samples on F_init.

    ``method``: "exhaustive" (the global minimum over all K^n0 maps, vmapped), "greedy"
    (the paper's pairing, merging and completion, §6.5: O(n0⁴) work, any n0), "both" (pooled)
    or "auto" (``init_method``).
    Returns (n_maps, n0) vertex indices of B (n_maps ≤ 4): the best orientation-preserving and
    orientation-reversing maps (among the ``n_top`` best, or among the greedy completions),
    then for each orientation the best map that differs from it in at least half of the images
    (repeats where none exists), and their (n_maps,) distortions max_ij |d_A(s_i, s_j) − d_B(π_i, π_j)|.

    ``parts`` (``Parts`` of A → B: m_a (≥ n0,), m_b (N_B,), field_a, field_b, D), optional: part
    descriptors and the fuzzy distortion of eq. 19, max{m_i m_j |d_A − d_B|, D m_i (1 − m_b(π_i))}.
    ``hists``: the pair's ``descriptors`` (A's, B's), if already computed.
    """
    if hists is None:
        hists = descriptors(
            A,
            B,
            radius_fraction,
            bins,
            (None, None) if parts is None else (parts.field_a, parts.field_b),
        )
    cand = candidates(hists[0][:n0], hists[1], k)  # (n0, k)
    DA = A.sample_geodesics()[:n0, :n0]
    DB = B.sample_geodesics()
    m_a = jnp.ones(n0, DA.dtype) if parts is None else parts.m_a[:n0]
    weights = m_a[:, None] * m_a
    DC = DB[cand[:, :, None, None], cand[None, None, :, :]]  # (n0, k, n0, k) d_B between candidates
    # Weighted terms m_i m_j |d_A − d_B| = |m_i m_j d_A − m_i m_j d_B|: scale both matrices.
    DA_w, DC_w = weights * DA, weights[:, None, :, None] * DC
    single = out_b = None
    # out-of-part terms D m_i (1 − m_b(q)) over B's samples (n0, M), and at the candidates (n0, k)
    if parts is not None:
        out_b = parts.D * m_a[:, None] * (1 - parts.m_b[None, :])
        single = jnp.take_along_axis(out_b, cand, axis=1)
    method = init_method(method, n0, k)
    pools = []
    if method in ("exhaustive", "both"):
        corr, dis = _exhaustive(DA_w, DC_w, single, n_top)
        pools.append((cand[jnp.arange(n0)[None, :], corr], dis))  # (C, n0) indices into B's samples
    if method in ("greedy", "both"):
        maps = _complete(_greedy(DA_w, DC_w, single), cand, DA, DB, weights, out_b)
        pools.append((maps, _map_distortions(DA, DB, maps, weights, out_b)))
    maps, dis = (jnp.concatenate(x) for x in zip(*pools))
    chosen = _orientation_choice(A, B, maps, dis, n_maps)
    return B.samples[maps[chosen]], dis[chosen]


def gw_coupling(DA, DB, p, q, epsilon=GW_EPSILON, outer=GW_OUTER, inner=GW_INNER):
    """(n, m) entropic Gromov-Wasserstein coupling (square loss) of two finite metric
    spaces: distances DA (n, n), DB (m, m), probability weights p (n,), q (m,).

    Peyré, Cuturi and Solomon (2016): ``outer`` times, linearise the GW energy at the current
    coupling T, C = c(DA, DB) − 2 DA T DBᵀ, and solve the entropic transport of C with
    ``inner`` log-domain Sinkhorn iterations, warm-started from the previous dual potentials;
    ε = ``epsilon`` × the mean of the constant part of C (scale-free).  A fixed number of steps:
    pure, vmappable, no conditionals.  The columns sum to q exactly (Sinkhorn ends on them);
    the rows to p only as far as the iterations converge: to rounding on most inputs, with an
    L1 error up to 0.31 on a few of 10,001 random spaces of 3-15 points (``tests/test_gmds.py``).
    Only the argmax of each row and column is used (``gw_maps``)."""
    log_p, log_q = jnp.log(p), jnp.log(q)
    constant = (DA**2 @ p)[:, None] + (DB**2 @ q)[None, :]
    eps = epsilon * jnp.mean(constant)

    def linearised(_, state):
        T, u, v = state
        K = -(constant - 2.0 * DA @ T @ DB.T) / eps

        def sinkhorn(_, uv):
            u, v = uv
            u = log_p - jax.nn.logsumexp(K + v[None, :], axis=1)
            return u, log_q - jax.nn.logsumexp(K + u[:, None], axis=0)

        u, v = jax.lax.fori_loop(0, inner, sinkhorn, (u, v))
        return jnp.exp(K + u[:, None] + v[None, :]), u, v

    # Batched from the start under vmap (``batched_like``): the loop body is traced once.
    start = batched_like((jnp.outer(p, q), jnp.zeros_like(p), jnp.zeros_like(q)), constant)
    return jax.lax.fori_loop(0, outer, linearised, start)[0]


def gw_maps(A: Sampled, B: Sampled, n: int, n0: int):
    """(n0,) vertex indices of B and (n0,) of A: a start for f (A's first n0 samples into B)
    and for g (B's into A), each sample sent to where the entropic GW coupling (``gw_coupling``)
    of the first n samples of A and of B puts most of its mass.

    The discrete search (``best_discrete_maps``) ranks maps of n0 points by their distortion
    among K descriptor candidates; between shapes of different classes the candidates can
    miss the basin that a coupling of all n samples finds (on 34 of the dev benchmark's 190
    pairs the maps of POT's exact GW coupling had a distortion more than 5 % lower)."""
    DA, DB = A.sample_geodesics()[:n, :n], B.sample_geodesics()[:n, :n]
    # A sample's Voronoi measure can be zero (a degenerate cell): a floor keeps its log finite.
    tiny = jnp.finfo(DA.dtype).tiny
    p = jnp.maximum(A.measure[:n], tiny)
    q = jnp.maximum(B.measure[:n], tiny)
    T = gw_coupling(DA, DB, p / jnp.sum(p), q / jnp.sum(q))
    f = B.samples[jnp.argmax(T[:n0], axis=1)]
    g = A.samples[jnp.argmax(T[:, :n0], axis=0)]
    return f.astype(jnp.int32), g.astype(jnp.int32)
