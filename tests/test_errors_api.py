"""Bad values through the Python API: a clear ValueError/TypeError before any solve, never
an error from inside XLA or a silent number."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gmds_jax as gj
from gmds_jax import datasets
from gmds_jax.problems import sampled


@pytest.fixture(scope="module")
def pair():
    return tuple(
        gj.load_shape(datasets.articulated_shape(c, seed=s).mask, n_vertices=150)
        for c, s in (("quadruped", 1), ("star", 2))
    )


def test_very_few_samples_solve(pair):
    """3 samples (fewer than the 5 descriptor candidates): a distance, zero for a shape and
    itself, symmetric."""
    a, b = pair
    d = gj.gromov_hausdorff(a, b, n_samples=3)
    assert float(d.distance) > 0 and float(
        gj.gromov_hausdorff(b, a, n_samples=3).distance
    ) == float(d.distance)
    assert float(gj.gromov_hausdorff(a, a, n_samples=3).distance) == 0.0


@pytest.mark.parametrize("n", [2, 0, -1, 3.0, "50", True, None, 10_000])
def test_bad_sample_counts(pair, n):
    with pytest.raises(ValueError, match="n_samples"):
        gj.gromov_hausdorff(*pair, n_samples=n)


def test_sample_count_as_a_jax_integer(pair):
    a, _ = pair
    assert sampled(a, jnp.array(7)).n_samples == 7


@pytest.mark.parametrize(
    "options, match",
    [
        (dict(rounds="6"), "rounds must be an integer"),
        (dict(rounds=2.5), "rounds must be an integer"),
        (dict(sweeps=True), "sweeps must be an integer"),
        (dict(init_points=0), "init_points must be >= 1"),
        (dict(candidates=-3), "candidates must be >= 1"),
        (dict(reflections="yes"), "reflections must be True or False"),
        (dict(descriptor_radius=float("nan")), "descriptor_radius must be finite"),
        (dict(descriptor_radius=-1.0), "descriptor_radius > 0"),
        (dict(mixed_weight="1"), "mixed_weight must be a number"),
        (dict(init=3), "init must be a string"),
        (dict(init="best"), "init must be one of"),
        (dict(hypothesis_levels=0), "hypothesis_levels must be >= 1"),
        (dict(loss="lp", p="3"), "p must be a number"),
        (dict(loss="huber", eps=float("inf")), "eps must be finite"),
        (dict(loss="L2"), "loss must be one of"),
        (dict(lambdas=[0.1]), "unknown GMDS option"),
    ],
)
def test_bad_gmds_options(pair, options, match):
    with pytest.raises(ValueError, match=match):
        gj.gromov_hausdorff(*pair, **options)
    if (
        "lambdas" not in options
    ):  # GMDSOptions validates itself: building it directly checks the same
        with pytest.raises(ValueError, match=match):
            gj.GMDSOptions(**options)


def test_gmds_options_store_plain_numbers():
    # numpy scalars become Python numbers, so equal options hash equal (one compiled program)
    opts = gj.GMDSOptions(
        rounds=np.int64(3), mixed_weight=np.float32(0.5), reflections=np.bool_(False)
    )
    assert opts == gj.GMDSOptions(rounds=3, mixed_weight=0.5, reflections=False)
    assert hash(opts) == hash(gj.GMDSOptions(rounds=3, mixed_weight=0.5, reflections=False))
    assert (
        type(opts.rounds) is int
        and type(opts.mixed_weight) is float
        and type(opts.reflections) is bool
    )
    with pytest.raises(ValueError, match="searches candidates\\*\\*init_points"):
        gj.GMDSOptions(init="exhaustive", init_points=10)
    with pytest.raises(ValueError, match="hypotheses must be 1 to 4"):
        gj.GMDSOptions(hypotheses=5)


@pytest.mark.parametrize(
    "options, match",
    [
        (dict(crispness=float("inf")), "crispness must be finite"),
        (dict(crispness=float("nan")), "crispness must be finite"),
        (dict(crispness=0.5), "crispness"),
        (dict(crispness="2"), "crispness must be a number"),
        (dict(delta="0.5"), "delta must be a number"),
        (dict(delta=float("nan")), "delta must be finite"),
        (dict(delta=0.0), r"delta must be in \(0, 1\]"),
        (dict(alternations=0), "alternations must be >= 1"),
        (dict(alternations=2.0), "alternations must be an integer"),
        (dict(lambdas=[0.1, 1.5]), "lambdas"),
        (dict(lambdas=[]), "lambdas"),
        (dict(lambdas=["a"]), "lambdas must be numbers"),
        (dict(lambdas="0.1"), "lambdas"),
        (dict(lambdas=[0.1, float("nan")]), "lambdas"),
    ],
)
def test_bad_partial_options(pair, options, match):
    with pytest.raises(ValueError, match=match):
        gj.partial_similarity(*pair, **options)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(kind="cf", lambdas=[0.1]), r"kind='cf'.*\['lambdas'\]"),
        (dict(kind="cf", rounds=3), r"kind='cf'.*\['rounds'\]"),
        (dict(kind="cf", loss="l2"), r"kind='cf'.*\['loss'\]"),
        (dict(kind="gh", lambdas=[0.1]), "unknown GMDS option"),
        (dict(kind="gh", crispness=2.0), "unknown GMDS option"),
        (dict(kind="partial", crispness=float("inf")), "crispness must be finite"),
        (dict(kind="distance"), "kind must be one of"),
        (dict(batch_size=0), "batch_size"),
        (dict(batch_size=True), "batch_size"),
        (dict(threads=0), "threads"),
        (dict(normalize="unit"), "normalize"),
    ],
)
def test_bad_pairwise_options(pair, kwargs, match):
    with pytest.raises(ValueError, match=match):
        gj.pairwise_distances(list(pair), progress=False, **kwargs)


@pytest.mark.parametrize("bad", ["mask", "path", "polygon"])
def test_pairwise_of_non_shapes_is_a_type_error(pair, bad):
    x = {
        "mask": datasets.articulated_shape("star", seed=0).mask,
        "path": "star.png",
        "polygon": np.eye(3)[:, :2],
    }[bad]
    for f in (
        lambda: gj.pairwise_distances([pair[0], x], progress=False),
        lambda: gj.gromov_hausdorff(pair[0], x),
    ):
        with pytest.raises(TypeError, match="expected a Shape"):
            f()


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda D: -D, "negative entries"),
        (lambda D: D.at[3, 5].set(jnp.nan), "non-finite"),
        (lambda D: D.at[0, 1].set(jnp.inf), "non-finite"),
        (lambda D: D[:, :-1], "has shape"),
        (lambda D: D.at[3, 5].add(0.01 * jnp.max(D)), "not symmetric.*D.T"),
        (lambda D: D + 0.01 * jnp.max(D) * jnp.eye(D.shape[0]), "non-zero diagonal"),
    ],
)
def test_bad_geodesic_matrices_are_refused(pair, edit, match):
    a, b = pair
    broken = eqx.tree_at(lambda s: s.geodesics, a, edit(a.geodesics))
    with pytest.raises(ValueError, match=match):
        gj.gromov_hausdorff(broken, b)
    A = sampled(a, 50)
    with pytest.raises(ValueError, match=match):  # a prepared shape edited afterwards
        gj.gromov_hausdorff(eqx.tree_at(lambda s: s.geodesics, A, edit(A.geodesics)), b)


@pytest.mark.parametrize(
    "table, match",
    [
        (np.ones((3, 4)), "has shape"),
        (np.full((3, 3), np.nan), "non-finite"),
        (-np.ones((3, 3)) + np.eye(3), "negative"),
        (np.array([[0.0, 1.0, 2.0], [1.0, 0.0, 1.0], [2.5, 1.0, 0.0]]), "not symmetric"),
        (np.ones((3, 3)), "non-zero diagonal"),
    ],
)
def test_bad_distance_tables_are_refused(table, match):
    """The functions on raw distance tables check them (values only outside ``jit``)."""
    good = jnp.array([[0.0, 1.0], [1.0, 0.0]])
    with pytest.raises(ValueError, match="gh_lower_bound: table_y .*" + match):
        gj.gh_lower_bound(good, jnp.asarray(table))
    with pytest.raises(ValueError, match="canonical_form: D .*" + match):
        gj.canonical_form(jnp.asarray(table), 2)
    assert float(jax.jit(gj.gh_lower_bound)(good, good)) == 0.0  # traced: shapes checked only


@pytest.mark.parametrize("at", [(3, 5), (599, 3), (300, 560)])
def test_matrix_checks_reach_every_block(at):
    """The distance-matrix check runs by blocks of rows and tiles (bounded temporaries): a
    fault anywhere, in the first block or far from it, is found."""
    from gmds_jax.problems import check_distance_matrix

    x = np.random.default_rng(0).random((600, 2))
    D = np.sqrt(np.sum((x[:, None] - x[None]) ** 2, axis=-1))  # a metric, symmetric
    check_distance_matrix(D, 600, "D")
    for edit, match in ((0.5, "not symmetric"), (np.nan, "non-finite"), (-9.0, "negative")):
        bad = D.copy()
        bad[at] = edit if np.isnan(edit) or edit < 0 else bad[at] + edit
        with pytest.raises(ValueError, match=match):
            check_distance_matrix(bad, 600, "D")


def test_smooth_distance_names_what_it_takes(pair):
    with pytest.raises(TypeError, match="smooth_distance takes Sampled shapes"):
        gj.smooth_distance(*pair)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda a: gj.plot.plot_shape(a, source=10**6), "source must be a vertex index"),
        (lambda a: gj.plot.plot_shape(a, source=-1), "source must be a vertex index"),
        (lambda a: gj.plot.plot_shape(a, source=2.0), "source must be a vertex index"),
        (
            lambda a: gj.plot.plot_shape(a, samples=[0, 10**6]),
            "samples must be a 1-D array of vertex indices",
        ),
        (
            lambda a: gj.plot.plot_shape(a, samples=[0.5]),
            "samples must be a 1-D array of vertex indices",
        ),
        (lambda a: gj.plot.plot_shape_space(np.zeros((1, 1))), "K >= 2"),
        (lambda a: gj.plot.plot_shape_space(np.zeros((3, 4))), "square"),
        (lambda a: gj.plot.plot_shape_space(np.full((3, 3), np.nan)), "non-finite"),
        (
            lambda a: gj.plot.plot_shape_space(np.zeros((3, 3)), labels=[1]),
            "1 labels for a 3×3 matrix",
        ),
        (
            lambda a: gj.plot.save_figure(gj.plot._pyplot().figure(), "figure.xyz"),
            "unsupported extension .xyz",
        ),
        (lambda a: datasets.make_dataset(["star"], 0), "n_poses must be a positive integer"),
        (lambda a: datasets.make_dataset(["unicorn"], 2), "unknown class 'unicorn'"),
    ],
)
def test_bad_plot_and_dataset_arguments(pair, call, match):
    import gmds_jax.plot  # noqa: F401  (gj.plot)

    with pytest.raises(ValueError, match=match):
        call(pair[0])


def test_plot_shape_takes_a_jax_index(pair):
    import gmds_jax.plot  # noqa: F401

    samples = gj.farthest_point_sampling(pair[0].geodesics, 5)
    ax = gj.plot.plot_shape(pair[0], samples=samples, source=samples[1])
    gj.plot._pyplot().close(ax.figure)
