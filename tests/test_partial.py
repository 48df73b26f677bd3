"""Partial similarity (§4, §6.7): fuzzy parts, Pareto frontiers, the Salukwadze distance."""

import dataclasses

import equinox as eqx
import jax
import jax.extend.core
import jax.numpy as jnp
import numpy as np
import pytest

import gmds_jax as gj
from gmds_jax import datasets
from gmds_jax.objective import fuzzy_terms, interpolate, membership_terms
from gmds_jax.problems import rescaled
from gmds_jax.solvers.embedding import MeshPoints, place_at_vertices
from gmds_jax.solvers.gh import solve_gh
from gmds_jax.solvers.partial import (
    ParetoSolution,
    PartialOptions,
    _at_images,
    _cell_adjacency,
    _distribution_scores,
    _grown_order,
    _membership_step,
    _parts,
    _ranked_parts,
    fuzzy_distortion,
    partiality_weights,
    project_partiality,
    salukwadze_scores,
)

from .conftest import record_program_keys

N_VERTICES = 450


@pytest.fixture(scope="module")
def shapes():
    mask = datasets.articulated_shape("quadruped", seed=10).mask
    barred, bar_row = datasets.with_bar(mask)
    a = gj.load_shape(mask, n_vertices=N_VERTICES)
    b = gj.load_shape(barred, n_vertices=N_VERTICES)
    other = gj.load_shape(datasets.articulated_shape("star", seed=3).mask, n_vertices=N_VERTICES)
    return a, b, other, bar_row


@pytest.fixture(scope="module")
def bar_result(shapes):
    a, b, _, _ = shapes
    return gj.partial_similarity(a, b)


def test_shape_against_itself_has_zero_frontier(shapes):
    a = shapes[0]
    r = gj.partial_similarity(a, a)
    assert float(jnp.max(r.epsilons)) <= 1e-3 * float(a.diameter)
    assert 0.0 <= float(r.salukwadze) <= 1e-3  # a distance: never below 0, even by rounding
    assert np.all(np.asarray(r.membership_a) >= 0.99)  # nothing needs to be cut


def test_salukwadze_score_is_never_negative(small_shapes):
    """With nothing left out the partiality 1 − Σ weights can round below 0 (a negative d_S
    came out of ``gmds-jax compare man1.png man1.png``): it is clamped at 0."""
    A = gj.sampled(small_shapes[0], 12)
    A = eqx.tree_at(lambda x: x.measure, A, A.measure * (1 + 1e-5))  # Σ weights a hair above 1
    ones = jnp.ones((1, 12), A.measure.dtype)
    maps = jax.tree.map(lambda x: x[None], place_at_vertices(A, A.samples))  # the identity
    sol = ParetoSolution(jnp.zeros(1), jnp.zeros(1), ones, ones, maps, maps, jnp.ones(1, bool))
    assert float(salukwadze_scores(sol, A, A, PartialOptions())[0]) == 0.0


@pytest.mark.parametrize("turn", [False, True])
def test_grid_not_starting_at_zero_still_cuts_nothing_from_an_isometric_copy(shapes, turn):
    """Nothing left out is feasible at every λ: a grid that starts above 0 must not force a
    cut (it did: the first λ started from ranked parts only, d_S(a, a) = 0.047)."""
    a = shapes[0]
    b = (
        eqx.tree_at(lambda x: x.vertices, a, a.vertices[:, ::-1] * jnp.array([-1.0, 1.0]))
        if turn
        else a
    )
    r = gj.partial_similarity(a, b, lambdas=np.arange(1, 10) * 0.05)  # the default grid's size
    assert float(jnp.max(r.epsilons)) <= 1e-3 * float(a.diameter)
    assert 0.0 <= float(r.salukwadze) <= 1e-3
    assert np.all(np.asarray(r.membership_a) >= 0.99) and np.all(np.asarray(r.membership_b) >= 0.99)


def test_extra_part_is_cut_off(shapes, bar_result):
    a, b, _, bar_row = shapes
    r = bar_result
    lam, eps = np.asarray(r.lambdas), np.asarray(r.epsilons)
    assert lam[0] == 0.0 and np.all(np.diff(eps) <= 0)  # non-increasing frontier
    assert np.all(np.asarray(r.partialities) <= lam + 1e-4)
    k15 = int(np.argmin(np.abs(lam - 0.15)))
    assert eps[k15] <= 0.3 * eps[0]  # removing the bar makes the shapes nearly isometric
    # Memberships at the Salukwadze point: the bar's samples out, the rest in.
    on_bar = np.asarray(r.points_b)[:, 1] < bar_row
    m_b = np.asarray(r.membership_b)
    assert on_bar.sum() >= 3
    assert m_b[on_bar].mean() <= 0.3 and m_b[~on_bar].mean() >= 0.7
    assert np.asarray(r.membership_a).mean() >= 0.7
    # The partial correspondence (eq. 23-24): a's part maps into b's body, never up the bar.
    pa, fa, pb, gb = r.partial_correspondence()
    assert (
        len(pa) == int(r.part_a.sum()) >= 45
        and fa.shape == pa.shape
        and len(pb) == int(r.part_b.sum())
    )
    bar_top = float(np.min(np.asarray(b.vertices)[:, 1]))  # y grows downwards
    assert np.all(fa[:, 1] >= bar_row - 0.1 * (bar_row - bar_top))  # none beyond the bar's foot


def test_salukwadze_smaller_than_against_unrelated_shape(shapes, bar_result):
    a, _, other, _ = shapes
    unrelated = gj.partial_similarity(a, other)
    assert float(bar_result.salukwadze) < 0.5 * float(unrelated.salukwadze)


def test_partial_similarity_is_symmetric(shapes, bar_result):
    a, b, _, _ = shapes
    r = gj.partial_similarity(b, a)
    np.testing.assert_array_equal(np.asarray(r.epsilons), np.asarray(bar_result.epsilons))
    np.testing.assert_array_equal(np.asarray(r.membership_a), np.asarray(bar_result.membership_b))
    assert float(r.salukwadze) == float(bar_result.salukwadze)


def test_ranked_parts_leave_out_the_worst_scores_within_the_budget():
    rng = np.random.default_rng(1)
    for _ in range(20):
        scores, weights = rng.random(30), rng.random(30)
        weights /= weights.sum()
        lam = rng.uniform(0, 0.5)
        order = jnp.argsort(-jnp.asarray(scores))
        keep = np.asarray(_ranked_parts(order, jnp.asarray(weights), lam))
        out = keep == 0
        assert set(np.unique(keep)) <= {0.0, 1.0} and weights[out].sum() <= lam + 1e-6
        if out.any():
            assert scores[out].min() >= scores[~out].max() if (~out).any() else True
        order = np.argsort(-scores)  # the next sample in line would not fit
        assert out.sum() == 30 or weights[order][: out.sum() + 1].sum() > lam - 1e-6


def test_cell_adjacency_links_neighbouring_samples_only(shapes):
    """Voronoi cells that share a face: symmetric, each cell touching itself, a connected graph
    on a connected shape, and only samples within two cell radii (the farthest any vertex is
    from its sample, plus the longest edge) of each other."""
    for shape in shapes[:3]:
        X = gj.sampled(shape, 30)
        adjacent = np.asarray(_cell_adjacency(X))
        assert np.array_equal(adjacent, adjacent.T) and np.all(np.diag(adjacent))
        reached = np.zeros(30, bool)
        reached[0] = True
        for _ in range(30):
            reached = reached | adjacent[reached].any(0)
        assert reached.all()
        to_samples = np.asarray(X.to_samples)
        radius = to_samples.min(1).max()
        xy, faces = np.asarray(X.vertices), np.asarray(X.faces)
        edge = max(
            np.linalg.norm(xy[faces[:, i]] - xy[faces[:, (i + 1) % 3]], axis=1).max()
            for i in range(3)
        )
        D = np.asarray(X.sample_geodesics())
        assert D[adjacent].max() <= 2 * (radius + edge) + 1e-4
        assert adjacent.sum() < 0.5 * 30 * 30  # a few neighbours each, not everyone


def test_grown_order_takes_one_part_whole_before_its_twin():
    """Two rays of 5 samples (chains) with interleaved scores: the plain ranking alternates
    between them; the grown one takes the first ray whole, then jumps to the other.  A
    neighbour scoring below ``growth`` × the best left anywhere is passed over."""
    chain = np.eye(10, k=1, dtype=bool) | np.eye(10, k=-1, dtype=bool) | np.eye(10, dtype=bool)
    chain[4, 5] = chain[5, 4] = False  # rays 0-4 and 5-9
    scores = np.array([10, 9, 8, 7, 6, 9.5, 8.5, 7.5, 6.5, 5.5])
    C, w = jnp.asarray(np.diag(scores)), jnp.full(10, 0.1)
    grown = np.asarray(_grown_order(C, w, jnp.asarray(chain, C.dtype), 0.2))
    np.testing.assert_array_equal(grown, np.arange(10))
    never = np.asarray(_grown_order(C, w, jnp.asarray(chain, C.dtype), np.inf))
    np.testing.assert_array_equal(never, np.argsort(-scores, kind="stable"))
    scores[1] = 1.0  # ray 0's next sample now explains itself well: jump to ray 1's worst
    grown = np.asarray(
        _grown_order(jnp.asarray(np.diag(scores)), w, jnp.asarray(chain, C.dtype), 0.2)
    )
    assert list(grown[:2]) == [0, 5]
    assert sorted(grown) == list(range(10))


def test_distribution_scores_single_out_the_extra_part(shapes):
    """Map-free ranking: a shape against itself scores 0 everywhere; against the same shape
    with a bar, the bar's samples score highest; scores scale with the shapes and swap with
    their order."""
    a, b, _, bar_row = shapes
    A, B = gj.sampled(a, 30), gj.sampled(b, 30)
    np.testing.assert_allclose(np.asarray(_distribution_scores(A, A)), 0.0, atol=1e-4)
    scores = np.asarray(_distribution_scores(A, B))
    on_bar = np.asarray(B.vertices)[np.asarray(B.samples)][:, 1] < bar_row
    assert on_bar.sum() >= 2
    n = A.n_samples
    # The bar's samples rank first, all but the one at its foot, which lies on the body's edge.
    bar = np.r_[np.zeros(n, bool), on_bar]
    assert np.all(bar[np.argsort(-scores)[: on_bar.sum() - 1]])
    assert scores[bar].max() > 3 * scores[~bar].max()
    swapped = np.asarray(_distribution_scores(B, A))
    np.testing.assert_allclose(swapped, np.r_[scores[n:], scores[:n]], rtol=1e-6)
    half = np.asarray(_distribution_scores(rescaled(A, 0.5), rescaled(B, 0.5)))
    np.testing.assert_allclose(half, 0.5 * scores, rtol=1e-5, atol=1e-6)


def test_salukwadze_is_scored_on_crisp_parts(shapes, bar_result):
    """d_S is eq. 14 on the crisp part {m ≥ ½} of the chosen frontier point: the exact ε of
    that part at the reported maps over the max diameter, plus the part's partiality; and
    never above the λ = 0 point (all samples kept, ε(0) / max diameter)."""
    a, b, _, _ = shapes
    r = bar_result
    A, B = gj.sampled(a, 50), gj.sampled(b, 50)
    diameter = max(float(A.diameter), float(B.diameter))
    assert float(r.salukwadze) <= float(r.epsilons[0]) / diameter + 1e-6
    crisp_a = jnp.asarray(r.membership_a >= 0.5, A.geodesics.dtype)
    crisp_b = jnp.asarray(r.membership_b >= 0.5, A.geodesics.dtype)
    parts = _parts(crisp_a, crisp_b, A.voronoi_cells(), B.voronoi_cells(), diameter)
    f = MeshPoints(r.f_triangles, r.f_barycentric)
    g = MeshPoints(r.g_triangles, r.g_barycentric)
    eps = float(fuzzy_distortion(A, B, f, g, parts))
    left_out = 1.0 - float(partiality_weights(A, B) @ jnp.concatenate([crisp_a, crisp_b]))
    assert float(r.salukwadze) == pytest.approx(eps / diameter + left_out, rel=1e-4, abs=1e-6)


def test_maps_of_rescaled_shapes_are_the_maps_of_the_shapes(shapes):
    """Solving at another scale (how the ranked start uses a relative robust scale) changes
    the distances by the factor and nothing else."""
    a, b, _, _ = shapes
    A, B = gj.sampled(a, 12), gj.sampled(b, 12)
    opts = gj.GMDSOptions(rounds=2, coarse_rounds=2)
    c = 0.5  # a power of two scales every float exactly: the same discrete choices
    As, Bs = rescaled(A, c), rescaled(B, c)
    assert float(As.area) == pytest.approx(c**2 * float(A.area), rel=1e-6)
    assert float(As.diameter) == pytest.approx(c * float(A.diameter), rel=1e-6)
    solve = jax.jit(solve_gh, static_argnames="opts")  # one program for both scales
    plain, scaled = solve(A, B, opts), solve(As, Bs, opts)
    assert float(scaled.distance) == pytest.approx(c * float(plain.distance), rel=1e-5)
    np.testing.assert_array_equal(np.asarray(scaled.f.faces), np.asarray(plain.f.faces))


def test_projection_onto_box_and_partiality():
    rng = np.random.default_rng(0)
    w = jnp.asarray(rng.uniform(0.5, 1.5, 40))
    w = w / w.sum()
    y = jnp.asarray(rng.normal(0.3, 0.6, 40))
    m = project_partiality(y, w, 0.8)
    assert float(jnp.min(m)) >= 0 and float(jnp.max(m)) <= 1
    assert float(w @ m) >= 0.8 - 1e-6
    # Optimality: m = clip(y + τ) for one τ ≥ 0 (the KKT form), so moving mass can't help.
    tau = np.asarray(m - y)[(np.asarray(m) > 1e-6) & (np.asarray(m) < 1 - 1e-6)]
    assert np.ptp(tau) < 1e-5 and tau.min() >= -1e-6
    feasible = jnp.clip(y, 0, 1)
    assert np.allclose(project_partiality(feasible, w, float(w @ feasible) - 0.01), feasible)
    # The smallest shift: an active constraint is met with equality (random cases).
    for seed in range(20):
        r = np.random.default_rng(seed)
        y = jnp.asarray(r.normal(r.uniform(-0.5, 1.0), 0.7, 30))
        w = jnp.asarray(r.uniform(0.1, 2.0, 30))
        w = w / w.sum()
        floor = float(r.uniform(0.2, 0.99))
        m = project_partiality(y, w, floor)
        assert float(w @ m) >= floor - 1e-6
        if float(w @ jnp.clip(y, 0, 1)) < floor:
            assert float(w @ m) <= floor + 2e-5, (seed, float(w @ m), floor)


def _reference_membership_step(A, B, f, g, residuals, m_a, m_b, near_a, near_b, D, w, floor, popts):
    """Eq. 42's projected descent as first written: the memberships' field interpolated at
    the images by gathers, t**p as a float power, the exact max evaluated separately."""
    n, p = m_a.shape[0], jnp.asarray(popts.membership_p, m_a.dtype)
    mu, nu = A.measure, B.measure
    family_weights = (jnp.outer(mu, mu), jnp.outer(nu, nu), jnp.outer(mu, nu), mu, nu)

    def terms(x):
        weighted, outs = membership_terms(
            residuals, A, B, f, g, _parts(x[:n], x[n:], near_a, near_b, D)
        )
        return tuple(jnp.abs(r) for r in weighted) + outs

    def exact_max(x):
        return max(jnp.max(t) for t in terms(x))

    def smooth_max(x):
        ts = terms(x)
        s = jax.lax.stop_gradient(max(jnp.max(t) for t in ts))
        return s * sum(jnp.sum(c * (t / s) ** p) for c, t in zip(family_weights, ts)) ** (1 / p)

    decay = 0.01 ** (1.0 / (popts.membership_steps - 1))
    x = best = jnp.concatenate([m_a, m_b])
    best_value = exact_max(x)
    for k in range(popts.membership_steps):
        grad = jax.grad(smooth_max)(x) / w
        x = project_partiality(
            x - popts.membership_step * decay**k / jnp.max(jnp.abs(grad)) * grad, w, floor
        )
        value = exact_max(x)
        best, best_value = (x, value) if value < best_value else (best, best_value)
    return best[:n], best[n:]


def test_membership_step_is_the_projected_descent_of_eq_42():
    """The membership step (the memberships at the images by dense operators, t**16 by
    repeated multiplication, each step's exact max from its gradient's evaluation) is the
    plain projected descent on eq. 42's smooth max, in float64, on random maps, memberships
    and partiality bounds."""
    mask = datasets.articulated_shape("quadruped", seed=10).mask
    with jax.enable_x64(True):
        A, B = (
            gj.sampled(gj.load_shape(x, n_vertices=300, dtype="float64"), 16)
            for x in (mask, datasets.with_bar(mask)[0])
        )
        near_a, near_b = A.voronoi_cells(), B.voronoi_cells()
        D = jnp.maximum(A.diameter, B.diameter)
        w = partiality_weights(A, B)
        step = jax.jit(_membership_step, static_argnums=12)
        # Large first steps overshoot: for seeds 1 and 2 the best iterate is not the last.
        for seed, first_step in ((0, 0.2), (1, 1.0), (2, 3.0), (3, 0.2)):
            popts = PartialOptions(membership_steps=12, membership_step=first_step)
            rng = np.random.default_rng(seed)
            f, g = (
                place_at_vertices(
                    Y, jnp.asarray(rng.choice(np.flatnonzero(Y.valid), 16), jnp.int32)
                )
                for Y in (B, A)
            )
            # The images inside their faces, not at vertices: the interpolation is exercised.
            f, g = (MeshPoints(x.faces, jnp.asarray(rng.dirichlet(np.ones(3), 16))) for x in (f, g))
            residuals = fuzzy_terms(A, B, f, g, None)[0]
            m_a, m_b = (jnp.asarray(rng.uniform(0.3, 1.0, 16)) for _ in range(2))
            lam = float(rng.uniform(0.05, 0.3))
            args = (A, B, f, g, residuals, m_a, m_b, near_a, near_b, D, w, 1.0 - lam, popts)
            got = np.concatenate(step(*args))
            want = np.concatenate(_reference_membership_step(*args))
            # Not bit for bit: the projection steps up by 1e-5 where rounding leaves the sum a
            # hair below the floor, a branch that one-ulp differences (decay**k traced here,
            # a Python number there) flip.
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-4)
            # The dense operators are the interpolation itself, exactly.
            for X, pts, near, m in ((B, f, near_b, m_b), (A, g, near_a, m_a)):
                np.testing.assert_array_equal(
                    np.sum(np.asarray(_at_images(X, pts, near, 16) @ m), 1),
                    np.asarray(interpolate(m[near], X, pts)),
                )


def test_bad_input(shapes):
    a = shapes[0]
    with pytest.raises(ValueError, match="lambdas"):
        gj.partial_similarity(a, a, lambdas=[0.0, 1.5])
    with pytest.raises(ValueError, match="lambdas"):
        gj.partial_similarity(a, a, lambdas=[])
    with pytest.raises(ValueError, match="crispness"):
        gj.partial_similarity(a, a, crispness=0.5)
    with pytest.raises(ValueError, match="ranked_start"):
        gj.partial_similarity(a, a, ranked_start=-0.1)
    with pytest.raises(ValueError, match="delta"):
        gj.partial_similarity(a, a, delta=0.0)
    with pytest.raises(ValueError, match="unknown GMDS option"):
        gj.partial_similarity(a, a, not_an_option=1)


def test_delta_changes_the_crisp_parts_only(shapes, bar_result):
    a, b, _, _ = shapes
    r = dataclasses.replace(bar_result, delta=0.9)
    np.testing.assert_array_equal(np.asarray(r.part_b), np.asarray(bar_result.membership_b) >= 0.9)
    np.testing.assert_array_equal(
        np.asarray(bar_result.part_b), np.asarray(bar_result.membership_b) >= 0.5
    )
    assert len(r.partial_correspondence()[2]) == int(r.part_b.sum())


@pytest.mark.slow
def test_composite_is_partially_similar_to_both_parts_which_are_not_similar(shapes):
    """Intransitivity (Fig. 5): a snake and a star joined into one silhouette (the 'centaur')
    is partially similar to each (smaller Salukwadze distance than between them), and fully
    similar to neither (relative to the diameters, its Gromov-Hausdorff distance to each is of
    the order of the one between the parts, and well above its partial ε)."""
    snake = datasets.articulated_shape("snake", seed=3).mask
    star = datasets.articulated_shape("star", seed=4).mask
    x, y, c = (
        gj.load_shape(m, n_vertices=N_VERTICES)
        for m in (snake, star, datasets.composite(snake, star))
    )
    xc, yc, xy = (
        gj.partial_similarity(x, c),
        gj.partial_similarity(y, c),
        gj.partial_similarity(x, y),
    )
    d_xc, d_yc, d_xy = (float(r.salukwadze) for r in (xc, yc, xy))
    assert max(d_xc, d_yc) < 0.9 * d_xy

    def relative_gh(r, s, t):
        return float(r.epsilons[0]) / max(float(s.diameter), float(t.diameter))

    for r, part in ((xc, x), (yc, y)):
        assert relative_gh(r, part, c) >= 0.6 * relative_gh(xy, x, y)
        # Leaving the other part out makes them nearly isometric: the frontier falls well
        # below ε(0).  (d_S, scored on crisp parts, may still sit at λ = 0 when the part to
        # leave out is large: eq. 14 charges its whole area.)
        assert float(r.epsilons[0]) >= 1.5 * float(r.epsilons[-1])


@pytest.mark.slow
def test_ranked_start_leaves_out_generated_extra_parts():
    """Cases 0-2 of ``part_cases(seed=0)`` (a spear, a sword, a whip; the benchmark's settings):
    at the Salukwadze point the part's samples are left out and the rest kept.  The whip
    (case 2) keeps a mean membership of 0.68 without the ranked start."""
    for k, case in enumerate(datasets.part_cases(3, seed=0)):
        a = gj.load_shape(case.base, n_vertices=800)
        b = gj.load_shape(case.mask, n_vertices=800)
        s = case.share
        r = gj.partial_similarity(a, b, lambdas=sorted({0.0, s / 2, s, s + 0.02, 0.1, 0.2, 0.3}))
        on_part = datasets.in_part(case, np.asarray(r.points_b))
        m_a, m_b = np.asarray(r.membership_a), np.asarray(r.membership_b)
        assert on_part.sum() >= 2, k
        assert m_b[on_part].mean() <= 0.3, (k, case.kind, m_b[on_part])
        assert np.r_[m_a, m_b[~on_part]].mean() >= 0.8, k


@pytest.mark.slow
def test_ranked_start_finds_a_missing_ray_of_a_star():
    """Case 39 of ``part_cases(seed=0)``: a five-ray star against itself with one ray cut off.
    All five rays are equally good answers (twins).  Left out at λ = share + 0.02: one ray
    (mean membership ≤ 0.3), with ε there ≤ 0.15 ε(0).  Before the start's second turn (the
    residual ranking grown as one region, solved fresh), every ray kept ≥ 0.6 and ε stayed at
    0.43 ε(0)."""
    case = list(datasets.part_cases(40, seed=0))[39]
    assert case.kind == "missing" and len(case.twins) == 4
    a = gj.load_shape(case.base, n_vertices=800)
    b = gj.load_shape(case.mask, n_vertices=800)
    s = case.share
    lambdas = sorted({0.0, s / 2, s, s + 0.02, 0.1, 0.2, 0.3})
    r = gj.partial_similarity(a, b, lambdas=lambdas)
    at = lambdas.index(s + 0.02)
    m_a = np.asarray(r.memberships_a[at])
    rays = [datasets.in_part(case, np.asarray(r.points_a), ray) for ray in (case.part, *case.twins)]
    assert min(m_a[ray].mean() for ray in rays) <= 0.3
    assert float(r.epsilons[at]) <= 0.15 * float(r.epsilons[0])


@pytest.mark.slow
def test_partial_matrix_equals_single_calls_however_batched(small_shapes):
    """``pairwise_distances(kind="partial")`` holds ``partial_similarity``'s d_S of the same
    prepared (unit-area) shapes, bit for bit, in chunks of one pair or of several."""
    settings = dict(n_samples=20, lambdas=(0.0, 0.1, 0.3), alternations=2)
    by_one = gj.pairwise_distances(
        small_shapes, kind="partial", batch_size=1, threads=1, progress=False, **settings
    )
    together = gj.pairwise_distances(small_shapes, kind="partial", progress=False, **settings)
    np.testing.assert_array_equal(by_one, together)
    prepared = gj.pairwise.prepare_shapes(small_shapes, settings["n_samples"])
    for i in range(len(prepared)):
        for j in range(i + 1, len(prepared)):
            one = gj.partial_similarity(prepared[i], prepared[j], **settings)
            assert float(one.salukwadze) == by_one[i, j] == by_one[j, i], (i, j)


@pytest.mark.slow
def test_two_role_threads_give_the_one_program_frontier(small_shapes):
    """``partial_similarity`` on two host threads (one program per role assignment, at once)
    gives the frontier, memberships and maps of the one program that runs both roles, bit for
    bit: the roles are unbatched in both."""
    a, b = small_shapes[0], small_shapes[2]
    settings = dict(n_samples=20, lambdas=(0.0, 0.1, 0.3), alternations=2)
    one = gj.partial_similarity(a, b, threads=1, **settings)
    two = gj.partial_similarity(a, b, threads=2, **settings)
    for name in ("epsilons", "partialities", "memberships_a", "memberships_b", "f_points"):
        np.testing.assert_array_equal(
            np.asarray(getattr(one, name)), np.asarray(getattr(two, name))
        )
    assert float(one.salukwadze) == float(two.salukwadze)
    with pytest.raises(ValueError, match="threads"):
        gj.partial_similarity(a, b, threads=0, **settings)


@pytest.mark.slow
@pytest.mark.parametrize("threads", [1, 2])
def test_prefetch_loads_the_program_the_frontier_calls(small_shapes, monkeypatch, threads):
    """``prefetch_partial`` starts exactly the program that ``partial_similarity`` with the
    same arguments then calls (one key, either order of the shapes), and changes no result."""
    from gmds_jax import _jit, distances

    if _jit.exported_folder() is None:
        pytest.skip("programs are loaded ahead only with the compilation cache on")
    a, b = small_shapes[0], small_shapes[2]
    settings = dict(n_samples=20, lambdas=(0.0, 0.1, 0.3), alternations=2, threads=threads)
    before = gj.partial_similarity(a, b, **settings)
    entry = distances._role_frontier if threads == 2 else distances._solve_partial_fields
    cache = entry._exported
    cache.clear()  # programs in memory from the call above: the prefetch loads them again
    keys = record_program_keys(cache, monkeypatch)
    distances.prefetch_partial(b, a, **settings)  # the other order: the same program
    assert len(keys["warm"]) == 1 and cache.n_warmed() == 1
    after = gj.partial_similarity(a, b, **settings)
    assert keys["call"] and keys["call"] <= keys["warm"], keys
    assert cache.n_warmed() == 1  # the call waited for the prefetched program
    np.testing.assert_array_equal(np.asarray(before.epsilons), np.asarray(after.epsilons))
    assert float(before.salukwadze) == float(after.salukwadze)


def _subjaxprs(eqn):
    """The jaxprs in an equation's parameters (loop bodies, branches, ...)."""
    for value in eqn.params.values():
        for item in value if isinstance(value, (tuple, list)) else (value,):
            if isinstance(item, jax.extend.core.ClosedJaxpr):
                yield item.jaxpr
            elif isinstance(item, jax.extend.core.Jaxpr):
                yield item


def _loop_depth(jaxpr) -> int:
    """The deepest nesting of loops (while, scan) in a jaxpr."""
    return max(
        (
            _loop_depth(j) + (e.primitive.name in ("while", "scan"))
            for e in jaxpr.eqns
            for j in _subjaxprs(e)
        ),
        default=0,
    )


def _cond_loop_depths(jaxpr) -> list[int]:
    """For every ``cond`` in a jaxpr (recursively), the loop depth of its deepest branch."""
    found = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "cond":
            found.append(max(_loop_depth(b.jaxpr) for b in eqn.params["branches"]))
        for sub in _subjaxprs(eqn):
            found += _cond_loop_depths(sub)
    return found


def test_fresh_solves_stay_conditional_under_vmap(shapes):
    """The frontier's fresh GMDS (nested IRLS and sweep loops) runs only after a peeling: its
    conditional must survive vmap over pairs (a predicate on batched values would turn it into
    a select that runs the fresh solve at every alternation)."""
    a, b, _, _ = shapes
    A, B = gj.sampled(a, 12), gj.sampled(b, 12)
    opts = gj.GMDSOptions(rounds=1, coarse_rounds=1)
    solve = jax.vmap(
        lambda X, Y: gj.solve_partial(X, Y, jnp.array([0.0, 0.1]), opts, gj.PartialOptions())
    )
    jaxpr = jax.make_jaxpr(solve)(gj.stack([A, A]), gj.stack([B, B])).jaxpr
    assert max(_cond_loop_depths(jaxpr), default=0) >= 2


def _loops_batched_late(fun, *args):
    """Loops written in gmds_jax whose carries, traced under ``vmap`` by ``fun(*args)``, start
    unbatched and become batched in their body ("file:line" of each loop call).  Each one makes
    JAX's batching rule trace the loop body again, and every loop nested in it again too."""
    import linecache

    batching = pytest.importorskip("jax._src.interpreters.batching")
    loops = pytest.importorskip("jax._src.lax.control_flow.loops")
    from jax._src import source_info_util

    rules = batching.fancy_primitive_batchers
    if loops.while_p not in rules or loops.scan_p not in rules:
        pytest.skip("this JAX batches loops elsewhere")
    carries = {  # (first, last) carry among a loop's operands, and their count among its outputs
        loops.while_p: lambda p: (p["cond_nconsts"] + p["body_nconsts"], None, None),
        loops.scan_p: lambda p: (p["num_consts"], p["num_consts"] + p["num_carry"], p["num_carry"]),
    }
    late = []

    def watched(prim, rule):
        def batch(axis_data, operands, dims, **params):
            outs, out_dims = rule(axis_data, operands, dims, **params)
            start, stop, n_out = carries[prim](params)
            before = [d is not None for d in dims[start:stop]]
            after = [d is not None for d in out_dims[:n_out]]
            frame = source_info_util.user_frame(source_info_util.current().traceback)
            if before != after and frame is not None and "gmds_jax" in frame.file_name:
                line = linecache.getline(frame.file_name, frame.start_line)
                if any(call in line for call in ("fori_loop(", "while_loop(", "scan(")):
                    late.append(f"{frame.file_name.rsplit('gmds_jax', 1)[-1]}:{frame.start_line}")
            return outs, out_dims

        return batch

    saved = {prim: rules[prim] for prim in carries}
    try:
        for prim, rule in saved.items():
            rules[prim] = watched(prim, rule)
        jax.make_jaxpr(fun)(*args)
    finally:
        rules.update(saved)
    return sorted(set(late))


def test_loop_carries_are_batched_from_the_start_under_vmap(shapes):
    """Tracing the vmapped GMDS and frontier solvers batches every loop body once: no loop of
    the library starts with a constant carry that its body makes batched (each such loop
    doubled the tracing of everything nested in it; ``_ops.batched_like``)."""
    a, b, _, _ = shapes
    A, B = gj.sampled(a, 12), gj.sampled(b, 12)
    opts = gj.GMDSOptions(rounds=1, coarse_rounds=1)
    pairs = (gj.stack([A, B]), gj.stack([B, A]))
    gh = jax.vmap(lambda X, Y: solve_gh(X, Y, opts).distance)
    assert _loops_batched_late(gh, *pairs) == []
    frontier = jax.vmap(
        lambda X, Y: gj.solve_partial(X, Y, jnp.array([0.0, 0.1]), opts, gj.PartialOptions())
    )
    assert _loops_batched_late(frontier, *pairs) == []


def _irls_loops(jaxpr) -> int:
    """How many IRLS loops (``gh.irls``'s while loop) a jaxpr holds, counted recursively."""
    source_info_util = pytest.importorskip("jax._src.source_info_util")

    count = 0
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "while":
            frame = source_info_util.user_frame(eqn.source_info.traceback)
            count += frame is not None and frame.function_name == "irls"
        count += sum(_irls_loops(sub) for sub in _subjaxprs(eqn))
    return count


def test_a_gh_solve_at_50_samples_holds_two_irls_loops(shapes):
    """Levels 6, 12, 50: the two coarse levels run as one loop (``gh.level_groups``), so the
    program XLA compiles holds two IRLS instances, not one per level (each is about a quarter
    of a four-level solve's compile time)."""
    a, b, _, _ = shapes
    A, B = gj.sampled(a, 50), gj.sampled(b, 50)
    jaxpr = jax.make_jaxpr(lambda X, Y: solve_gh(X, Y).distance)(A, B).jaxpr
    assert _irls_loops(jaxpr) == 2


def test_frontier_program_holds_each_solver_once(shapes):
    """The frontier's program (what compiles) holds the robust GMDS, one fresh GMDS and one warm
    IRLS: the ranked start is the alternation loop's first turn, not copies of its solves (it
    was 3 GMDS and 2 warm IRLS, 1.6 times as long to compile)."""
    a, b, _, _ = shapes
    A, B = gj.sampled(a, 12), gj.sampled(b, 12)
    opts = gj.GMDSOptions(rounds=1, coarse_rounds=1)
    per_gmds = _irls_loops(jax.make_jaxpr(lambda X, Y: solve_gh(X, Y, opts).distance)(A, B).jaxpr)
    assert per_gmds >= 1
    frontier = jax.make_jaxpr(
        lambda X, Y: gj.solve_partial(X, Y, jnp.array([0.0, 0.1]), opts, gj.PartialOptions())
    )(A, B).jaxpr
    assert _irls_loops(frontier) == 2 * per_gmds + 1


def test_the_frontier_takes_the_gw_start_in_its_part_weighted_solves(shapes, monkeypatch):
    """The partial problem's part-weighted GMDS solves start from the GW coupling too
    (``GMDSOptions.gw_start``), its robust ranking maps from the discrete search alone: one
    traced GW start per frontier (its one fresh-solve instance), as in a plain GH solve; none
    with ``gw_start=False``."""
    from gmds_jax.solvers import gh

    calls = []
    real = gh.gw_maps

    def counted(*args):
        calls.append(1)
        return real(*args)

    monkeypatch.setattr(gh, "gw_maps", counted)
    a, b, _, _ = shapes
    A, B = gj.sampled(a, 12), gj.sampled(b, 12)

    def frontier(options):
        return lambda X, Y: gj.solve_partial(
            X, Y, jnp.array([0.0, 0.1]), options, gj.PartialOptions()
        )

    jax.make_jaxpr(frontier(gj.GMDSOptions()))(A, B)
    assert calls == [1]
    jax.make_jaxpr(frontier(gj.GMDSOptions(gw_start=False)))(A, B)
    assert calls == [1]
    jax.make_jaxpr(lambda X, Y: solve_gh(X, Y).distance)(A, B)
    assert calls == [1, 1]
