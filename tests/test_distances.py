"""Gromov-Hausdorff and canonical-forms distances on the built-in articulated shapes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gmds_jax as gj
from gmds_jax import datasets

N_VERTICES = 450


def _load(art):
    return gj.load_shape(art.mask, n_vertices=N_VERTICES)


@pytest.fixture(scope="module")
def quads():
    arts = [datasets.articulated_shape("quadruped", seed=s) for s in (10, 11)]
    return arts, [_load(a) for a in arts]


@pytest.fixture(scope="module")
def antlers():
    arts = [datasets.articulated_shape("antler", seed=s) for s in (20, 21)]
    return arts, [_load(a) for a in arts]


def test_isometric_copy_rigidly_moved_and_reflected_is_at_distance_zero(quads):
    arts, shapes = quads
    a = shapes[0]
    # The same outline rotated by 37°, mirrored and translated, meshed anew.
    from gmds_jax.preprocess import source_to_polygon

    t = np.deg2rad(37.0)
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]]) @ np.diag([-1.0, 1.0])
    rings = [ring @ R.T + np.array([500.0, -80.0]) for ring in source_to_polygon(arts[0].mask)]
    b = gj.load_shape([r[::-1] for r in rings], n_vertices=N_VERTICES)
    r = gj.gromov_hausdorff(a, b)
    assert float(r.distance) <= 0.02 * float(a.diameter)
    assert float(gj.gromov_hausdorff(a, a).distance) == pytest.approx(0.0, abs=1e-4)


def test_distance_is_exactly_symmetric(quads):
    _, (a, b) = quads
    ab, ba = gj.gromov_hausdorff(a, b), gj.gromov_hausdorff(b, a)
    assert float(ab.distance) == float(ba.distance)
    np.testing.assert_array_equal(np.asarray(ab.f_points), np.asarray(ba.g_points))
    assert ab.points_a.shape == (50, 2) and ab.f_barycentric.shape == (50, 3)
    assert float(ab.distance) == pytest.approx(
        0.5 * max(float(ab.dis_f), float(ab.dis_g), float(ab.dis_fg))
    )


@pytest.mark.parametrize("fixture", ["quads", "antlers"])
def test_correspondence_matches_the_ground_truth(fixture, request):
    # Classes without self-isometries: with symmetric ones (human, star, tongs) the
    # correspondence is only defined up to the symmetry (§5, Fig. 8).
    arts, (a, b) = request.getfixturevalue(fixture)
    r = gj.gromov_hausdorff(a, b)
    truth = datasets.correspondence(arts[0], arts[1], np.asarray(r.points_a))
    err = gj.metrics.correspondence_error(r.f_points, truth, b.diameter)
    assert err.mean() <= 0.03, err.mean()
    assert np.mean(err <= 0.05) >= 0.9, np.mean(err <= 0.05)
    truth_g = datasets.correspondence(arts[1], arts[0], np.asarray(r.points_b))
    err_g = gj.metrics.correspondence_error(r.g_points, truth_g, a.diameter)
    assert err_g.mean() <= 0.03


@pytest.mark.slow
def test_retrieval_on_articulated_classes_with_rotations_and_reflections():
    classes = ("human", "quadruped", "star", "tongs", "antler")
    arts = datasets.make_dataset(classes, 5, seed=7)  # random rotations and reflections
    shapes = [_load(a) for a in arts]
    labels = [a.class_name for a in arts]
    D = gj.pairwise_distances(shapes, progress=False)
    assert gj.metrics.nearest_neighbor_accuracy(D, labels) == 1.0
    same = np.equal.outer(labels, labels)
    off = ~np.eye(len(labels), dtype=bool)
    # every articulation is closer than any shape of another class
    for q in range(len(labels)):
        assert D[q][same[q] & off[q]].max() < D[q][~same[q]].min(), labels[q]
    assert gj.metrics.bullseye(D, labels) == 1.0


def test_pairwise_matrix_is_symmetric_and_matches_single_calls(quads, antlers):
    shapes = [quads[1][0], antlers[1][0], quads[1][1]]
    D = gj.pairwise_distances(shapes, progress=False)
    assert D.shape == (3, 3) and np.all(np.diag(D) == 0) and np.array_equal(D, D.T)
    prepared = gj.pairwise.prepare_shapes(shapes, 50)
    # the default value: the L_p (p = 1) distance of L_p-optimal maps
    one = float(gj.gromov_hausdorff(prepared[0], prepared[1], loss="lp", p=1.0).lp_distance)
    assert D[0, 1] == pytest.approx(one, rel=1e-5)
    assert D[0, 2] < D[0, 1] and D[0, 2] < D[1, 2]  # same class is closer
    # normalisation: the unit-area matrix is that of the shapes divided by sqrt(area)
    assert np.isclose(float(prepared[0].area), 1.0, rtol=1e-5)
    # chunks solved two at a time from threads give exactly the one-at-a-time matrix
    D1 = gj.pairwise_distances(shapes, progress=False, batch_size=2, threads=1)
    D2 = gj.pairwise_distances(shapes, progress=False, batch_size=2, threads=2)
    assert np.array_equal(D1, D2)
    np.testing.assert_allclose(D1, D, rtol=1e-4)
    # an iterator of shapes (read once, as the command line streams them) gives the same matrix
    assert np.array_equal(gj.pairwise_distances(iter(shapes), progress=False), D)


def test_preparing_shapes_of_new_sizes_compiles_nothing(quads, antlers, caplog):
    """Sampling, padding and stacking run on the host: a folder of many sizes would otherwise
    compile (and keep in memory) small programs for every shape."""
    import logging

    from gmds_jax.pairwise import _group_stacks

    shapes = [
        quads[1][0],
        antlers[1][0],
        gj.load_shape(datasets.articulated_shape("star", seed=5).mask, n_vertices=333),
    ]
    with jax.log_compiles(True), caplog.at_level(logging.WARNING, logger="jax"):
        caplog.clear()
        prepared = gj.pairwise.prepare_shapes(shapes, 20)
        stacks, group, position = _group_stacks(prepared)
    compiled = [r.getMessage() for r in caplog.records if "Compiling" in r.getMessage()]
    assert not compiled, compiled
    for x, g, k in zip(prepared, group, position):  # each shape sits in its stack, padded
        V = x.vertices.shape[0]
        np.testing.assert_array_equal(
            np.asarray(stacks[g].geodesics[k, :V, :V]), np.asarray(x.geodesics)
        )
        assert not np.any(np.asarray(stacks[g].valid[k, V:]))


def test_canonical_forms_distance(quads, antlers):
    (a, b), c = quads[1], antlers[1][0]
    assert gj.canonical_forms_distance(a, a) == pytest.approx(0.0, abs=1e-3 * float(a.diameter))
    ab, ba = gj.canonical_forms_distance(a, b), gj.canonical_forms_distance(b, a)
    assert ab == ba
    assert ab < gj.canonical_forms_distance(a, c)
    X, stress = gj.canonical_form(gj.sampled(a, 60).sample_geodesics())
    assert X.shape == (60, 2) and 0 < float(stress) < 0.3
    D = gj.pairwise_distances([a, b, c], kind="cf", progress=False)
    assert np.array_equal(D, D.T) and D[0, 1] < D[0, 2]


@pytest.mark.slow
def test_gradient_of_the_smooth_distance_matches_finite_differences():
    with jax.enable_x64(True):
        art = datasets.articulated_shape("tongs", seed=4, size=80)
        shapes = [gj.load_shape(art.mask, n_vertices=120, dtype=jnp.float64)]
        art2 = datasets.articulated_shape("tongs", seed=5, size=80)
        shapes.append(gj.load_shape(art2.mask, n_vertices=120, dtype=jnp.float64))
        A, B = (gj.sampled(s, 12) for s in shapes)
        opts = dict(rounds=40, sweeps=5, init_points=4, candidates=4)
        value = jax.jit(
            lambda DA, DB: gj.smooth_distance(eqx_set(A, DA), eqx_set(B, DB), loss="l2", **opts)
        )
        gA, gB = jax.grad(value, argnums=(0, 1))(A.geodesics, B.geodesics)
        rng = np.random.default_rng(0)
        # directional finite differences along symmetric random perturbations
        for G, which in ((gA, 0), (gB, 1)):
            M = (A if which == 0 else B).geodesics
            P = rng.normal(size=M.shape)
            P = jnp.asarray((P + P.T) / 2)
            h = 1e-5
            args_p = [A.geodesics, B.geodesics]
            args_m = [A.geodesics, B.geodesics]
            args_p[which] = M + h * P
            args_m[which] = M - h * P
            fd = (value(*args_p) - value(*args_m)) / (2 * h)
            analytic = jnp.sum(G * P)
            assert float(analytic) == pytest.approx(float(fd), rel=1e-3, abs=1e-9)
        assert float(jnp.abs(gA).sum()) > 0


def eqx_set(X, D):
    import equinox as eqx

    return eqx.tree_at(lambda s: s.geodesics, X, D)


def test_bad_input():
    art = datasets.articulated_shape("snake", seed=0, size=60)
    small = gj.load_shape(art.mask, n_vertices=40)
    big = gj.load_shape(datasets.articulated_shape("snake", seed=1).mask, n_vertices=300)
    with pytest.raises(ValueError, match="exceeds the shape's"):
        gj.gromov_hausdorff(small, big, n_samples=small.n_vertices + 1)
    with pytest.raises(ValueError, match="loss must be one of"):
        gj.gromov_hausdorff(small, big, loss="l3")
    with pytest.raises(ValueError, match="needs p"):
        gj.gromov_hausdorff(small, big, loss="lp")
    with pytest.raises(ValueError, match="needs eps"):
        gj.gromov_hausdorff(small, big, loss="huber")
    with pytest.raises(ValueError, match="unknown GMDS option"):
        gj.gromov_hausdorff(small, big, sweepz=3)
    with pytest.raises(TypeError, match="expected a Shape"):
        gj.gromov_hausdorff(np.zeros((5, 5)), big)
    nan = eqx_set(small, small.geodesics.at[0, 1].set(jnp.nan))
    with pytest.raises(ValueError, match="non-finite"):
        gj.gromov_hausdorff(nan, big, n_samples=10)
    nan_prepared = eqx_set(
        gj.sampled(small, 10), gj.sampled(small, 10).geodesics.at[3, 2].set(jnp.inf)
    )
    with pytest.raises(ValueError, match="non-finite"):
        gj.gromov_hausdorff(big, nan_prepared, n_samples=10)
    with jax.enable_x64(True):
        big64 = gj.load_shape(
            datasets.articulated_shape("snake", seed=1).mask, n_vertices=60, dtype=jnp.float64
        )
    with pytest.raises(ValueError, match="different dtypes"):
        gj.gromov_hausdorff(small, big64, n_samples=10)
    # checked as a list or generator is read, before any solve
    with jax.enable_x64(True), pytest.raises(ValueError, match="different dtypes"):
        gj.pairwise_distances(iter([small, big, big64]), n_samples=10)
    with pytest.raises(ValueError, match="kind must be"):
        gj.pairwise_distances([small, big], kind="frontier")
    with pytest.raises(ValueError, match="at least two"):
        gj.pairwise_distances([small])
    with pytest.raises(ValueError, match="threads must be"):
        gj.pairwise_distances([small, big], threads=0)
    with pytest.raises(ValueError, match="dim=2"):
        gj.canonical_forms_distance(small, big, dim=3, n_samples=20)
    # Very different sizes are fine (documented): a finite distance, large relative to the small one.
    d = float(gj.gromov_hausdorff(small, big, n_samples=20).distance)
    assert np.isfinite(d) and d > 0.1 * float(small.diameter)
