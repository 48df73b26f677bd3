"""GMDS building blocks: the simplex QP, monotone sweeps, hopping, IRLS weights, initialisation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import gmds_jax as gj
from gmds_jax import objective
from gmds_jax.distances import fingerprint, gmds_options
from gmds_jax.losses import irls_weights, rho
from gmds_jax.problems import pad_sampled
from gmds_jax.solvers import gh
from gmds_jax.solvers.embedding import (
    MeshPoints,
    best_placement_vertices,
    field,
    place_at_vertices,
    points_xy,
    simplex_qp,
    sweep,
    vertex_to_points,
    with_field,
)


def _grid_min(H, h, n=120):
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    m = u + v <= 1
    B = np.stack([u[m], v[m], 1 - u[m] - v[m]], 1)
    c = np.einsum("ni,ij,nj->n", B, H, B) - 2 * B @ h
    return c.min()


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 3))
def test_simplex_qp_is_the_constrained_minimum(seed, rank):
    rng = np.random.default_rng(seed)
    C = rng.normal(size=(3, rank))
    H = C @ C.T  # PSD, possibly singular like a GMDS block with few terms
    h = rng.normal(size=3) * 2
    with jax.enable_x64(True):
        b, cost = simplex_qp(jnp.asarray(H), jnp.asarray(h))
        b, cost = np.asarray(b), float(cost)
    assert np.all(b >= 0) and abs(b.sum() - 1) < 1e-9
    assert abs(cost - (b @ H @ b - 2 * h @ b)) < 1e-8
    assert cost <= _grid_min(H, h) + 1e-9  # never worse than a fine grid of the triangle


@pytest.mark.parametrize(
    "loss,kw", [("lp", {"p": 3.0}), ("huber", {"eps": 0.7}), ("geman_mcclure", {"eps": 0.7})]
)
def test_irls_weights_are_rho_prime_over_2r(loss, kw):
    r = jnp.linspace(-3.0, 3.0, 41) + 0.013
    grad = jax.vmap(jax.grad(lambda x: rho(x, loss, **kw)))(r)
    w = irls_weights(r, loss, scale=1.0, **kw)
    # Equal up to one constant factor (which does not change the weighted problem; L_p drops p/2).
    c = 2.0 / kw["p"] if loss == "lp" else 1.0
    np.testing.assert_allclose(w, c * grad / (2 * r), rtol=1e-4, atol=1e-6)


@pytest.fixture(scope="module")
def pair():
    arts = [gj.datasets.articulated_shape("quadruped", seed=s) for s in (1, 2)]
    shapes = [gj.load_shape(a.mask, n_vertices=400) for a in arts]
    return arts, shapes, [gj.sampled(s, 20) for s in shapes]


def _point_to_point(X, p, q):
    """Interpolated distances (eq. 30) from the 3×3 blocks of D, independently of the fields."""
    D, faces = np.asarray(X.geodesics), np.asarray(X.faces)
    blocks = D[
        faces[np.asarray(p.faces)][:, None, :, None], faces[np.asarray(q.faces)][None, :, None, :]
    ]
    return np.einsum("ia,ijab,jb->ij", np.asarray(p.bary), blocks, np.asarray(q.bary))


def _stress(B, f, DA, weights):
    r = _point_to_point(B, f, f) - np.asarray(DA)
    return float(np.sum(weights * r * r))


def test_sweeps_never_increase_the_stress_and_points_stay_on_the_mesh(pair):
    _, _, (A, B) = pair
    n = A.n_samples
    DA = A.sample_geodesics()
    rng = np.random.default_rng(0)
    f = place_at_vertices(B, B.samples[rng.permutation(n)])  # a poor start: lots of moving
    w = np.ones((n, n)) - np.eye(n)
    targets = jnp.concatenate([DA, jnp.zeros((n, 1))], 1)
    weights = jnp.concatenate([jnp.asarray(w, DA.dtype), jnp.zeros((n, 1))], 1)
    run = jax.jit(lambda state: sweep(state, B, B.to_samples[:, :1], targets, weights, 1))
    values = [_stress(B, f, DA, w)]
    faces_seen = set(np.asarray(f.faces).tolist())
    state = with_field(B, f)
    for _ in range(6):
        state = run(state)
        f = state.points
        # The field the sweep keeps is the field of its points (read from D afresh).
        np.testing.assert_allclose(state.values, field(B, f), atol=1e-4 * float(B.diameter))
        values.append(_stress(B, f, DA, w))
        faces_seen |= set(np.asarray(f.faces).tolist())
        bary = np.asarray(f.bary)
        assert np.all(bary >= 0) and np.allclose(bary.sum(1), 1, atol=1e-5)
        assert np.all((np.asarray(f.faces) >= 0) & (np.asarray(f.faces) < B.faces.shape[0]))
    assert all(b <= a * (1 + 1e-5) for a, b in zip(values, values[1:])), values
    assert values[-1] < 0.9 * values[0]  # from a random permutation: a local minimum, but lower
    assert len(faces_seen) > 2 * n  # points hopped between faces


def test_sweeps_with_a_vertex_field_term_never_increase_the_stress(pair):
    """The out-of-part term of the partial problem: a per-vertex field interpolated at the
    points, with a target, enters the block QP and the hop test; the total stress (pair terms
    plus the field term) still never increases, and the field term pulls points to its target."""
    _, _, (A, B) = pair
    n = A.n_samples
    DA = A.sample_geodesics()
    rng = np.random.default_rng(1)
    f = place_at_vertices(B, B.samples[rng.permutation(n)])
    field_values = jnp.asarray(rng.uniform(0, 1, B.vertices.shape[0]), DA.dtype)
    w = np.ones((n, n)) - np.eye(n)
    w_field = float(np.sum(w) / n) * float(B.diameter) ** 2  # comparable to a row of pair terms
    targets = jnp.concatenate([DA, jnp.zeros((n, 1)), jnp.ones((n, 1))], 1)

    def run(f, w_f):
        weights = jnp.concatenate(
            [jnp.asarray(w, DA.dtype), jnp.zeros((n, 1)), jnp.full((n, 1), w_f, DA.dtype)], 1
        )
        columns = jnp.concatenate([B.to_samples[:, :1], field_values[:, None]], 1)
        return sweep(with_field(B, f), B, columns, targets, weights, 1).points

    run = jax.jit(run)

    def total(f):
        # Each pair once (½ of the symmetric sum) plus the field term: what every block step lowers.
        return 0.5 * _stress(B, f, DA, w) + w_field * float(
            jnp.sum((objective.interpolate(field_values, B, f) - 1.0) ** 2)
        )

    values, free = [total(f)], f
    for _ in range(5):
        f, free = run(f, w_field), run(free, 0.0)
        values.append(total(f))
    assert all(b <= a * (1 + 1e-5) for a, b in zip(values, values[1:])), values
    # The same sweeps without the field term end where the field is lower.
    pulled, unpulled = (
        float(jnp.mean(objective.interpolate(field_values, B, x))) for x in (f, free)
    )
    assert pulled > unpulled + 0.05, (pulled, unpulled)


def test_discrete_initialisation_maps_a_shape_onto_itself(pair):
    _, _, (A, _) = pair
    maps, dis = _discrete_maps(A, A, 5, 4)
    assert float(dis[0]) == pytest.approx(0.0, abs=1e-5)
    np.testing.assert_array_equal(np.asarray(maps[0]), np.asarray(A.samples[:5]))


def _gw_energy(DA, DB, T):
    """Σ_ijkl (DA_ik − DB_jl)² T_ij T_kl, the square-loss GW energy of a coupling."""
    return np.einsum("ijkl,ij,kl->", (DA[:, None, :, None] - DB[None, :, None, :]) ** 2, T, T)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000))
def test_gw_coupling_is_a_coupling_below_the_product_couplings_gw_energy(seed):
    from gmds_jax.solvers.init import gw_coupling

    rng = np.random.default_rng(seed)
    n, m = (int(k) for k in rng.integers(3, 16, 2))
    X, Y = rng.normal(size=(n, 2)), rng.normal(size=(m, 2)) * rng.uniform(0.01, 100)
    DA, DB = (np.linalg.norm(Z[:, None] - Z[None], axis=-1) for Z in (X, Y))
    p, q = rng.uniform(0.2, 1.0, n), rng.uniform(0.2, 1.0, m)
    p, q = p / p.sum(), q / q.sum()
    with jax.enable_x64(True):
        T = np.asarray(jax.jit(gw_coupling)(DA, DB, p, q))
    assert np.all(T >= 0)
    # Sinkhorn ends on the column update: columns exact.  The rows are exact to rounding for
    # most of these spaces, not for all within the fixed 20 × 5 iterations: over every seed of
    # this strategy (0-10,000) the L1 row error has median 1e-15, 99th percentile 0.016 and
    # maximum 0.31 (seed 6871; 0.25 × p.min() failed at seed 9528), so the test bounds it by ½.
    np.testing.assert_allclose(T.sum(0), q, rtol=1e-9)
    assert np.abs(T.sum(1) - p).sum() <= 0.5
    assert _gw_energy(DA, DB, T) < _gw_energy(DA, DB, np.outer(p, q))


def test_the_gw_start_maps_a_shape_onto_itself(pair):
    """A shape against itself: the coupling's maps send the coarse samples home (the
    discrete search does too: ``test_discrete_initialisation_maps_a_shape_onto_itself``)."""
    from gmds_jax.solvers.init import gw_maps

    _, _, (A, _) = pair
    f, g = jax.jit(gw_maps, static_argnums=(2, 3))(A, A, 12, 6)
    np.testing.assert_array_equal(np.asarray(f), np.asarray(A.samples[:6]))
    np.testing.assert_array_equal(np.asarray(g), np.asarray(A.samples[:6]))


def test_the_gw_start_is_refined_as_a_hypothesis(pair, monkeypatch):
    """With every discrete start wrong (a shape against itself, its coarse samples sent to
    themselves in reverse order), the solve recovers the isometry only through the GW start."""
    _, _, (A, _) = pair

    def reversed_maps(A_, B_, n0, *args, n_maps, **kwargs):
        return jnp.broadcast_to(B_.samples[:n0][::-1], (n_maps, n0)), jnp.zeros(n_maps)

    monkeypatch.setattr(gh, "_best_maps", reversed_maps)
    solve = jax.jit(gh.solve_gh, static_argnames="opts")
    with_gw = float(solve(A, A, gj.GMDSOptions()).distance)
    without = float(solve(A, A, gj.GMDSOptions(gw_start=False)).distance)
    assert with_gw == pytest.approx(0.0, abs=1e-3 * float(A.diameter))
    assert without > 0.05 * float(A.diameter), without


def _discrete_maps(A, B, n0, k, **kw):
    """``best_discrete_maps`` compiled whole (faster than op by op)."""
    from gmds_jax.solvers.init import best_discrete_maps

    return jax.jit(
        best_discrete_maps, static_argnums=(2, 3, 4, 5), static_argnames=("n_maps", "method")
    )(A, B, n0, k, 1.0, 16, **kw)


def test_histograms_are_the_dense_tent_binning(pair):
    from gmds_jax.solvers.init import histograms

    _, _, (A, _) = pair
    radius, bins = 0.6 * float(A.diameter), 16
    got = np.asarray(histograms(A, A.to_samples.T[:7], radius, bins))
    d = np.asarray(A.geodesics)[np.asarray(A.samples[:7])] / radius * (bins - 1)
    w = np.where(d <= bins - 1, np.asarray(A.areas) / float(A.area), 0.0)
    tent = np.maximum(0.0, 1.0 - np.abs(d[:, :, None] - np.arange(bins)))
    np.testing.assert_allclose(got, np.einsum("pv,pvb->pb", w, tent), atol=1e-5)
    # Every vertex within R' contributes its whole area fraction.
    np.testing.assert_allclose(got.sum(1), w.sum(1), rtol=1e-5)


@pytest.mark.parametrize("method", ["exhaustive", "greedy", "both"])
def test_discrete_maps_report_their_own_distortion(pair, method):
    _, _, (A, B) = pair
    n0 = 5
    maps, dis = _discrete_maps(A, B, n0, 4, n_maps=4, method=method)
    index = {int(v): k for k, v in enumerate(np.asarray(B.samples))}
    DA, DB = np.asarray(A.sample_geodesics())[:n0, :n0], np.asarray(B.sample_geodesics())
    for m, d in zip(np.asarray(maps), np.asarray(dis)):
        pi = [index[int(v)] for v in m]  # images are samples of B
        assert float(d) == pytest.approx(np.abs(DA - DB[np.ix_(pi, pi)]).max(), abs=1e-5)


@pytest.mark.parametrize("n0, k", [(3, 4), (4, 3), (5, 4), (6, 5), (7, 3)])
def test_exhaustive_search_ranks_every_map_by_its_distortion(n0, k):
    """``init._exhaustive`` against brute force over all k^n0 maps, even and odd n0, with and
    without the single (out-of-part) terms: the distortions of its n_top best maps are the
    n_top smallest, each the max over its pairs (and singles) of the tables' terms, and its
    maps are distinct (the grid's factored form covers every map once, in row-major order)."""
    import itertools as it

    from gmds_jax.solvers.init import _exhaustive

    rng = np.random.default_rng(n0 * 10 + k)
    X = rng.random((n0 * k, 2))
    DC = np.linalg.norm(X[:, None] - X[None], axis=-1).reshape(n0, k, n0, k).astype(np.float32)
    DA = rng.random((n0, n0)).astype(np.float32)
    DA = DA + DA.T
    for single in (None, rng.random((n0, k)).astype(np.float32)):
        maps = np.array(list(it.product(range(k), repeat=n0)))
        i, j = np.triu_indices(n0, 1)
        want = np.abs(DA[i, j] - DC[i, maps[:, i], j, maps[:, j]]).max(1)
        if single is not None:
            want = np.maximum(want, single[np.arange(n0), maps].max(1))
        n_top = min(40, len(maps))
        corr, dis = _exhaustive(
            jnp.asarray(DA), jnp.asarray(DC), None if single is None else jnp.asarray(single), n_top
        )
        corr, dis = np.asarray(corr), np.asarray(dis)
        np.testing.assert_array_equal(dis, np.sort(want)[:n_top])
        np.testing.assert_array_equal(want[np.ravel_multi_index(corr.T, (k,) * n0)], dis)
        assert len({tuple(c) for c in corr}) == n_top


def test_fan_successors_are_the_next_corners(pair):
    """``Sampled.fan_next``: for every vertex and face of its fan, the face's corner after the
    vertex; -1 exactly where the fan is padded (also after ``pad_sampled``)."""
    _, _, (A, _) = pair
    faces, fan, nxt = (np.asarray(x) for x in (A.faces, A.fan, A.fan_next))
    for v in range(fan.shape[0]):
        for f, u in zip(fan[v], nxt[v]):
            if f < 0:
                assert u == -1
            else:
                c = list(faces[f])
                assert u == c[(c.index(v) + 1) % 3]
    P = pad_sampled(A, fan.shape[0] + 5, faces.shape[0] + 7, fan.shape[1] + 2)
    assert np.all(np.asarray(P.fan_next)[np.asarray(P.fan) < 0] == -1)
    np.testing.assert_array_equal(np.asarray(P.fan_next)[: fan.shape[0], : fan.shape[1]], nxt)


def test_pooled_search_keeps_the_better_of_both_per_orientation(pair):
    """The best orientation-preserving and -reversing maps of the pool are the better of the
    two searches' — on cases where each search wins somewhere, so dropping either pool fails."""
    _, _, (A, B) = pair
    wins = {"exhaustive": False, "greedy": False}
    for n0 in (5, 6):
        dis = {
            m: np.asarray(_discrete_maps(A, B, n0, 4, method=m)[1])
            for m in ("exhaustive", "greedy", "both")
        }
        np.testing.assert_allclose(
            dis["both"], np.minimum(dis["exhaustive"], dis["greedy"]), atol=1e-6
        )
        wins["exhaustive"] |= bool(np.any(dis["exhaustive"] < dis["greedy"] - 1e-3))
        wins["greedy"] |= bool(np.any(dis["greedy"] < dis["exhaustive"] - 1e-3))
    assert all(wins.values()), wins


def test_greedy_search_handles_many_initial_points(pair):
    """n0 = 10, K = 5: 5^10 ≈ 10^7 maps, beyond the exhaustive search; the greedy pairing and
    merging (§6.5) still finds the identity of a shape onto itself."""
    _, _, (A, _) = pair
    maps, dis = _discrete_maps(A, A, 10, 5, method="greedy")
    assert float(dis[0]) == pytest.approx(0.0, abs=1e-5)
    np.testing.assert_array_equal(np.asarray(maps[0]), np.asarray(A.samples[:10]))


def test_initialisation_options_are_validated():
    from gmds_jax.solvers.init import init_method

    assert gmds_options(init_points=10).init == "auto"
    assert (
        init_method("auto", 10, 5) == "greedy" and init_method("auto", 6, 5) == "both"
    )  # 10^5 maps
    with pytest.raises(ValueError, match="init must be one of"):
        gmds_options(init="random")
    with pytest.raises(ValueError, match="greedy"):
        gmds_options(init="exhaustive", init_points=10)
    with pytest.raises(ValueError, match="hypothesis_levels"):
        gmds_options(hypothesis_levels=0)


@pytest.mark.slow
def test_hypothesis_levels_only_move_the_split_between_parallel_and_serial_levels(pair):
    """With one initial map, refining levels 6 and 12 vmapped or the 12 alone afterwards is the
    same computation (in float64: the two programs round differently, and in float32 a
    near-tie in a discrete step can send them to different local minima on some CPUs).  With
    both vmapped, the two levels run as one loop on samples padded to 12 (``level_groups``),
    so this is also padded levels = unpadded ones."""
    arts, _, _ = pair
    base = dict(rounds=2, coarse_rounds=2, reflections=False)
    solve = jax.jit(gh.solve_gh, static_argnames="opts")
    with jax.enable_x64(True):
        A, B = (
            gj.sampled(gj.load_shape(a.mask, n_vertices=400, dtype="float64"), 20) for a in arts
        )
        d = [
            float(solve(A, B, opts=gj.GMDSOptions(hypothesis_levels=h, **base)).distance)
            for h in (1, None)
        ]
    assert d[0] == pytest.approx(d[1], rel=1e-9), d


def test_levels():
    assert gh.levels_for(50, 6) == (6, 12, 24, 50)
    assert gh.levels_for(50, 6, 4) == (6, 12, 50)
    assert gh.levels_for(100, 6, 4) == (6, 12, 48, 100)
    assert gh.levels_for(20, 6, 4) == gh.levels_for(20, 6) == (6, 12, 20)
    assert gh.levels_for(12, 6, 4) == (6, 12)
    assert gh.levels_for(6, 6, 4) == (6,)
    opts = gj.GMDSOptions()
    parts = objective.Parts(*(jnp.ones(3),) * 4, jnp.float32(1))
    assert gh.skips_levels(opts) and not gh.skips_levels(opts, parts)
    assert gh.skips_levels(gj.GMDSOptions(loss="lp", p=1.0)) and gh.skips_levels(
        gj.GMDSOptions(loss="l2")
    )
    assert gh.level_groups((6, 12, 50), 2) == ((6, 12), (50,))
    assert gh.level_groups((6, 12, 48, 100), 1) == ((6,), (12,), (48,), (100,))
    assert gh.level_groups((6, 12, 24), 2, merge=False) == ((6,), (12,), (24,))


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 40), st.integers(1, 9), st.floats(0.0, 0.9))
def test_best_placement_is_the_first_allowed_weighted_least_squares_vertex(seed, n, k, hidden):
    """§6.4's interpolation: for each new point the allowed vertex v minimising
    Σ_j w_j (d(v, p_j) − want_j)², the first on ties, any vertex when none is allowed."""
    rng = np.random.default_rng(seed)
    V = int(rng.integers(1, 60))
    # Distances on a coarse grid make ties (equal rows) common.
    to_points = np.round(rng.uniform(0, 3, (V, n)), 1)
    to_points[rng.integers(0, V, V // 3)] = to_points[0]
    weights = rng.uniform(0, 1, n) * (rng.uniform(size=n) > 0.2)
    want = np.round(rng.uniform(0, 3, (k, n)), 1)
    allowed = rng.uniform(size=V) >= hidden
    with jax.enable_x64(True):
        got = best_placement_vertices(
            *(jnp.asarray(x, jnp.float64) for x in (to_points, weights, want)),
            jnp.asarray(allowed),
        )
    cost = np.sum(weights * (to_points[None] - want[:, None]) ** 2, axis=-1)  # (k, V)
    cost = np.where(allowed, cost, np.inf)
    np.testing.assert_array_equal(np.asarray(got), np.argmin(cost, axis=1))
    assert got.dtype == jnp.int32


def test_padded_extension_places_what_the_extension_places(pair):
    """``_extend_padded`` (points padded to all samples, traced counts) places samples
    [n_old, n_new) where ``_extend`` does, and leaves every other point where it was."""
    _, _, (A, B) = pair
    n_old, n_new, n = 6, 12, A.n_samples
    a, b = gh._prefix(A, n), gh._prefix(B, n)
    coarse = place_at_vertices(B, B.samples[:n_old])
    grown = gh._extend(coarse, gh._prefix(A, n_new), gh._prefix(B, n_new), n_new)
    padded = gh._padded_points(coarse, n)
    out = gh._extend_padded(padded, a, b, jnp.int32(n_old), jnp.int32(n_new))
    np.testing.assert_array_equal(out.faces[:n_new], grown.faces)
    np.testing.assert_array_equal(out.bary[:n_new], grown.bary)
    np.testing.assert_array_equal(out.faces[n_new:], padded.faces[n_new:])
    same = gh._extend_padded(padded, a, b, jnp.int32(n_old), jnp.int32(n_old))
    np.testing.assert_array_equal(same.faces, padded.faces)


@pytest.mark.slow
def test_padding_does_not_change_the_solution(pair):
    _, _, (A, B) = pair
    opts = gj.GMDSOptions(rounds=3)
    solve = jax.jit(gh.solve_gh, static_argnames="opts")
    base = solve(A, B, opts)
    Ap = pad_sampled(A, A.vertices.shape[0] + 37, A.faces.shape[0] + 50, A.fan.shape[1] + 3)
    Bp = pad_sampled(B, B.vertices.shape[0] + 11, B.faces.shape[0] + 70, B.fan.shape[1] + 1)
    padded = solve(Ap, Bp, opts)
    assert fingerprint(Ap) == fingerprint(A) and fingerprint(Bp) == fingerprint(
        B
    )  # same pair order
    assert float(padded.distance) == pytest.approx(float(base.distance), rel=1e-5)
    np.testing.assert_array_equal(np.asarray(padded.f.faces), np.asarray(base.f.faces))
    np.testing.assert_allclose(points_xy(Bp, padded.f), points_xy(B, base.f), atol=1e-4)


@pytest.mark.slow
def test_vmap_over_pairs_equals_one_by_one(pair):
    _, _, (A, B) = pair
    opts = gj.GMDSOptions(rounds=2)
    size = [
        max(A.vertices.shape[0], B.vertices.shape[0]),
        max(A.faces.shape[0], B.faces.shape[0]),
        max(A.fan.shape[1], B.fan.shape[1]),
    ]
    Ap, Bp = pad_sampled(A, *size), pad_sampled(B, *size)
    stack_a = jax.tree.map(lambda a, b: jnp.stack([a, b]), Ap, Ap)
    stack_b = jax.tree.map(lambda a, b: jnp.stack([a, b]), Bp, Ap)
    batched = jax.jit(jax.vmap(lambda a, b: gh.solve_gh(a, b, opts).distance))(stack_a, stack_b)
    one = jax.jit(gh.solve_gh, static_argnames="opts")
    assert float(batched[0]) == pytest.approx(
        float(one(A, B, opts).distance), rel=1e-4
    )  # float32 sums in another order
    assert float(batched[1]) == pytest.approx(0.0, abs=1e-4)


def _equations(jaxpr):
    """Every equation of a jaxpr, with those of the jaxprs in its parameters (recursively)."""
    for eqn in jaxpr.eqns:
        yield eqn
        for value in eqn.params.values():
            for item in value if isinstance(value, (tuple, list)) else (value,):
                inner = getattr(item, "jaxpr", item)
                if isinstance(inner, jax.extend.core.Jaxpr):
                    yield from _equations(inner)


def test_a_vmapped_solve_traces_one_sweep_per_level_group_and_no_conditional(pair, monkeypatch):
    """The f and g sweeps of a level have the same shapes and share one trace (an inner jit),
    and no sweep is in or holds a conditional (vmap's rule for one traces each branch twice):
    the two costs that made tracing a GH chunk take about twice as long.  The one conditional
    is the merged coarse loop's skip of a level extension that adds no samples (15 equations
    of about 9,500 in a GH chunk)."""
    from gmds_jax.solvers import embedding

    _, _, (A, B) = pair
    # sizes no other test pads to, so that no earlier trace of the sweep is reused
    size = [
        max(A.vertices.shape[0], B.vertices.shape[0]) + 23,
        max(A.faces.shape[0], B.faces.shape[0]) + 41,
        max(A.fan.shape[1], B.fan.shape[1]) + 2,
    ]
    Ap, Bp = pad_sampled(A, *size), pad_sampled(B, *size)
    traced, real = [], embedding._hops
    monkeypatch.setattr(embedding, "_hops", lambda *args: traced.append(1) or real(*args))
    opts = gj.GMDSOptions(rounds=1, coarse_rounds=1)
    solve = jax.vmap(lambda a, b: gh.solve_gh(a, b, opts).distance)
    jaxpr = jax.make_jaxpr(solve)(gj.stack([Ap, Bp]), gj.stack([Bp, Ap])).jaxpr
    sizes = gh.levels_for(A.n_samples, opts.init_points)
    assert len(traced) == len(gh.level_groups(sizes, 2)) == 2  # levels 6 and 12 in one loop

    def conditionals(eqns):  # JAX's own platform-dependent lowerings aside
        return [
            e
            for e in eqns
            if e.primitive.name == "cond" and e.params.get("branches_platforms") is None
        ]

    assert len(conditionals(_equations(jaxpr))) <= 1

    def sweeps(eqns):
        return [
            e for e in eqns if e.primitive.name in ("jit", "pjit") and e.params["name"] == "sweep"
        ]

    for e in conditionals(_equations(jaxpr)):
        assert not any(sweeps(_equations(branch.jaxpr)) for branch in e.params["branches"])
    assert sweeps(_equations(jaxpr))  # the checks below see the sweeps
    for e in sweeps(_equations(jaxpr)):
        assert not conditionals(_equations(e.params["jaxpr"].jaxpr))


def test_mesh_points_helpers(pair):
    _, _, (A, _) = pair
    pts = place_at_vertices(A, A.samples)
    np.testing.assert_allclose(points_xy(A, pts), A.vertices[A.samples])
    d = vertex_to_points(A, A.samples, pts)
    np.testing.assert_allclose(d, A.sample_geodesics(), atol=1e-4)
    assert isinstance(pts, MeshPoints)


@pytest.mark.slow
def test_stacked_geodesics_read_in_place_equal_the_copies(pair):
    """``select`` reads a shape's geodesics from a stack without copying; every indexing form
    the solvers use gives the dense matrix's entries, a solve on views equals the solve on the
    shapes themselves, and vmapped solves on views equal vmapped solves on copies."""
    from gmds_jax.problems import select, stack

    _, _, (A, B) = pair
    size = [
        max(A.vertices.shape[0], B.vertices.shape[0]),
        max(A.faces.shape[0], B.faces.shape[0]),
        max(A.fan.shape[1], B.fan.shape[1]),
    ]
    Ap, Bp = pad_sampled(A, *size), pad_sampled(B, *size)
    stacked = stack([Ap, Bp])
    view = select(stacked, jnp.asarray(1))
    D = np.asarray(Bp.geodesics)
    rows, cols = jnp.asarray([3, 0, 7]), jnp.asarray([[1, 2], [5, 4]])
    np.testing.assert_array_equal(view.geodesics[rows], D[np.asarray(rows)])
    np.testing.assert_array_equal(
        view.geodesics[rows[:, None], rows[None, :]], D[np.ix_(np.asarray(rows), np.asarray(rows))]
    )
    np.testing.assert_array_equal(view.geodesics[:, cols], D[:, np.asarray(cols)])
    assert view.geodesics.shape == D.shape and view.geodesics.dtype == D.dtype
    opts = gj.GMDSOptions(rounds=2, coarse_rounds=2)
    one = jax.jit(gh.solve_gh, static_argnames="opts")
    on_views = jax.jit(
        lambda i, j: gh.solve_gh(select(stacked, i), select(stacked, j), opts).distance
    )
    assert float(on_views(0, 1)) == float(one(A, B, opts).distance)
    ii, jj = jnp.asarray([0, 1]), jnp.asarray([1, 1])
    batched = jax.jit(
        jax.vmap(lambda i, j: gh.solve_gh(select(stacked, i), select(stacked, j), opts).distance)
    )(ii, jj)
    copies = jax.jit(
        jax.vmap(
            lambda i, j: (
                gh.solve_gh(*(jax.tree.map(lambda x: x[k], stacked) for k in (i, j)), opts).distance
            )
        )
    )(ii, jj)
    np.testing.assert_allclose(np.asarray(batched), np.asarray(copies), rtol=1e-5, atol=1e-5)
    assert float(batched[1]) == pytest.approx(0.0, abs=1e-4)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 100_000))
@example(2182)  # the minimum in the first grid cell, Newton slow to reach it
@example(2133)  # φ'(0) > 0 but a narrow dip below 0 inside the first grid cell
@example(1866)  # φ concave at 0: plain Newton from t = 0 never moves
def test_line_search_finds_the_quartic_minimum_on_the_unit_interval(seed):
    """The joint step's t minimises φ(t) = c1 t + … + c4 t⁴ over [0, 1] (up to the full-step
    preference, which keeps ≥ 3/4 of the best decrease) and never increases the stress."""
    from gmds_jax.solvers.embedding import _line_search

    rng = np.random.default_rng(seed)
    c = rng.normal(size=4) * np.array([1.0, 2.0, 2.0, 1.0])
    c[3] = abs(c[3])  # the stress is a sum of squares: its leading coefficient is ≥ 0
    with jax.enable_x64(True):
        t = float(_line_search(*(jnp.asarray(x) for x in c)))
    grid = np.linspace(0, 1, 20001)
    phi = lambda s: s * (c[0] + s * (c[1] + s * (c[2] + s * c[3])))  # noqa: E731
    best = min(phi(grid).min(), 0.0)
    assert 0.0 <= t <= 1.0 and phi(t) <= 1e-12
    if t == 1.0 and phi(1.0) < 0:
        assert phi(1.0) <= 0.75 * best + 1e-9
    else:
        assert phi(t) <= best + 1e-6 * (abs(best) + 1e-9)


@pytest.mark.parametrize("fraction", [0.3, 0.6, 1.0, 1.5])
def test_histograms_from_balls_are_the_tent_binning(pair, fraction):
    """The sorted-ball histograms (descriptors without vertex weights) equal the tent binning
    of all the samples' distances (float64 reference), padded or not, at radii inside and
    beyond the shape (to float32 rounding of the cumulative sums: bins hold ~1e-2)."""
    from gmds_jax.problems import pad_sampled
    from gmds_jax.solvers.init import histograms_from_balls

    _, _, (A, _) = pair
    radius, bins = fraction * float(A.diameter), 16
    d = np.asarray(A.to_samples, np.float64).T / radius * (bins - 1)
    w = np.where(d <= bins - 1, np.asarray(A.areas, np.float64) / float(A.area), 0.0)
    want = np.einsum(
        "pv,pvb->pb", w, np.maximum(0.0, 1.0 - np.abs(d[:, :, None] - np.arange(bins)))
    )
    V, F, W = A.vertices.shape[0], A.faces.shape[0], A.fan.shape[1]
    for X in (A, pad_sampled(A, V + 37, F + 5, W + 1)):
        got = np.asarray(
            jax.jit(histograms_from_balls, static_argnums=2)(
                X, jnp.asarray(radius, X.ball_distances.dtype), bins
            )
        )
        np.testing.assert_allclose(got, want, atol=4e-6)
