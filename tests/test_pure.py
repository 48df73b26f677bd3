"""The pure layer: ``solve_pair`` / ``solve_partial`` under jit and vmap, convergence reports,
and gradients with respect to vertex positions (``Deformable``) against finite differences."""

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gmds_jax as gj
from gmds_jax.solvers.gh import levels_for

#: small options: a few levels and rounds, so each program compiles in seconds.
SMALL = dict(init_points=4, candidates=3, hypotheses=2, rounds=3, coarse_rounds=2)


def star(points: int, inner: float, phase: float = 0.0, stretch: float = 1.0) -> np.ndarray:
    """A star polygon (xy, ~40 units across): reflex corners where geodesics bend."""
    t = phase + np.pi * np.arange(2 * points) / points
    r = np.where(np.arange(2 * points) % 2 == 0, 1.0, inner)
    return np.stack([stretch * 40 * r * np.cos(t), 40 * r * np.sin(t)], 1)


@pytest.fixture(scope="module")
def stars():
    """Four prepared float64 star shapes of different sizes (8 samples)."""
    with jax.enable_x64(True):
        shapes = [
            gj.load_shape(star(5, 0.45), n_vertices=60, dtype="float64"),
            gj.load_shape(star(5, 0.5, 0.3, 1.2), n_vertices=70, dtype="float64"),
            gj.load_shape(star(4, 0.4, 0.1), n_vertices=64, dtype="float64"),
            gj.load_shape(star(6, 0.55, 0.2, 0.9), n_vertices=80, dtype="float64"),
        ]
        return [gj.sampled(x, 8) for x in shapes]


@pytest.mark.slow
def test_vmapped_solve_pair_equals_single_calls(stars):
    opts = gj.GMDSOptions(**SMALL)
    with jax.enable_x64(True):
        A, B = gj.stack(stars[:3]), gj.stack(stars[1:])
        batched = jax.jit(jax.vmap(gj.solve_pair, in_axes=(0, 0, None)))(A, B, opts)
        single = jax.jit(gj.solve_pair)
        for k in range(3):
            one = single(stars[k], stars[k + 1], opts)
            for name in ("distance", "stress", "lower_bound", "iterations", "converged"):
                np.testing.assert_allclose(
                    np.asarray(getattr(batched, name)[k]),
                    np.asarray(getattr(one, name)),
                    rtol=1e-10,
                )
            np.testing.assert_array_equal(batched.f_triangles[k], one.f_triangles)
            assert one.stats.shape == (
                len(levels_for(8, SMALL["init_points"])),
                SMALL["rounds"] + 1,
            )
            # Padding to the stack's sizes changes nothing.
            both = gj.stack([stars[k], stars[k + 1]])
            padded = single(*(jax.tree.map(lambda x: x[i], both) for i in (0, 1)), opts)
            np.testing.assert_allclose(padded.distance, one.distance, rtol=1e-10)
            np.testing.assert_allclose(padded.f_barycentric, one.f_barycentric, atol=1e-10)


def test_stack_checks_sample_counts(stars):
    with jax.enable_x64(True):
        other = gj.sampled(gj.load_shape(star(5, 0.45), n_vertices=60, dtype="float64"), 6)
    with pytest.raises(ValueError, match="equal sample counts"):
        gj.stack([stars[0], other])
    with pytest.raises(ValueError, match="at least one"):
        gj.stack([])


def test_converged_false_at_a_tiny_cap_and_the_wrapper_warns(stars):
    with jax.enable_x64(True):
        capped = dict(SMALL, rounds=1, coarse_rounds=1, tol=1e-6)
        with pytest.warns(gj.ConvergenceWarning, match="rounds cap"):
            result = gj.gromov_hausdorff(stars[0], stars[1], n_samples=8, loss="l2", **capped)
        n_levels = len(levels_for(8, SMALL["init_points"]))
        assert not bool(result.converged) and int(result.iterations) == n_levels
        with pytest.raises(RuntimeError, match="rounds cap"):
            gj.gromov_hausdorff(stars[0], stars[1], n_samples=8, loss="l2", throw=True, **capped)
        # The history is the best objective so far: it never increases.
        history = np.asarray(result.stats)
        ran = history[np.isfinite(history)]
        assert ran.size == 2 * n_levels and np.all(np.diff(history[-1][:2]) <= 0)


def test_options_are_validated_at_construction():
    with pytest.raises(ValueError, match="tol"):
        gj.GMDSOptions(tol=1.5)
    with pytest.raises(ValueError, match="early_stop"):
        gj.GMDSOptions(early_stop="yes")
    # PartialOptions check themselves too (not only through partial_similarity).
    with pytest.raises(ValueError, match="crispness"):
        gj.PartialOptions(crispness=0.5)
    with pytest.raises(ValueError, match="alternations"):
        gj.PartialOptions(alternations=0)
    assert gj.PartialOptions(crispness=2) == gj.PartialOptions(crispness=2.0)


def test_deformable_reproduces_the_prepared_shape(stars):
    with jax.enable_x64(True):
        for A in stars:
            moved = gj.Deformable(A)(A.vertices)
            np.testing.assert_allclose(moved.geodesics, A.geodesics, atol=1e-9 * float(A.diameter))
            np.testing.assert_allclose(moved.measure, A.measure, rtol=1e-9)
            np.testing.assert_allclose(moved.areas, A.areas, rtol=1e-9)
            np.testing.assert_allclose(moved.diameter, A.diameter, rtol=1e-12)
            np.testing.assert_allclose(moved.ball_distances, A.ball_distances, atol=1e-9)
        # Geodesics bend at reflex corners: a star's inner distances exceed the straight ones.
        D = np.asarray(stars[0].geodesics)
        E = np.linalg.norm(
            np.asarray(stars[0].vertices)[:, None] - np.asarray(stars[0].vertices), axis=-1
        )
        assert (D > E + 1e-6).mean() > 0.1


def test_deformable_refuses_other_geodesics():
    shape = gj.load_shape(star(5, 0.45), n_vertices=60, geodesic_method="marching")
    with pytest.raises(ValueError, match="exact inner distances"):
        gj.Deformable(gj.sampled(shape, 8))
    with pytest.raises(TypeError, match="Sampled"):
        gj.Deformable(shape)


@pytest.mark.parametrize("pair", [(0, 1), pytest.param((2, 3), marks=pytest.mark.slow)])
def test_gradient_to_vertices_at_fixed_maps_matches_finite_differences(stars, pair):
    """Vertex positions → exact geodesics, areas, measure → distortions of fixed maps."""
    with jax.enable_x64(True):
        A, B = stars[pair[0]], stars[pair[1]]
        opts = gj.GMDSOptions(**SMALL)
        result = jax.jit(gj.solve_pair)(A, B, opts)
        move = gj.Deformable(A)
        rng = np.random.default_rng(pair[0])
        names = ("distance", "stress", "lp_distance")

        @jax.jit
        def values(X):
            moved = gj.evaluate_pair(move(X), B, result, opts)
            return jnp.stack([getattr(moved, name) for name in names])

        grads = np.asarray(jax.jit(jax.jacrev(values))(A.vertices))  # (3, V, 2)
        assert np.all(np.isfinite(grads)) and np.all(np.abs(grads).max(axis=(1, 2)) > 0)
        h = 1e-6
        for _ in range(3):
            d = rng.normal(size=A.vertices.shape)
            fd = np.asarray(values(A.vertices + h * d)) - np.asarray(values(A.vertices - h * d))
            fd = fd / (2 * h)
            directional = np.sum(grads * d, axis=(1, 2))
            assert np.all(np.abs(directional - fd) <= 1e-3 * np.abs(fd)), (names, fd, directional)


@pytest.mark.slow
def test_gradient_of_the_solved_distance_matches_finite_differences(human):
    """Through the whole solve (envelope theorem): the smooth stress at converged L2 maps,
    and the L∞ distance at L∞ maps, against central differences of re-solved pairs.  A
    difference quotient means something only where the perturbed solves find the same
    triangles (the solve is locally continuous there): such directions are compared, and
    most directions must be such."""
    from gmds_jax import datasets

    with jax.enable_x64(True):
        a, b = (
            gj.load_shape(
                datasets.articulated_shape("human", seed=s).mask, n_vertices=120, dtype="float64"
            )
            for s in (0, 1)
        )
        A, B = gj.sampled(a, 16), gj.sampled(b, 16)
        move = gj.Deformable(A)
        rng = np.random.default_rng(7)
        cases = (
            ("stress", gj.GMDSOptions(loss="l2", rounds=60, tol=1e-9, early_stop=True)),
            ("distance", gj.GMDSOptions()),
        )
        for name, opts in cases:
            solved = jax.jit(lambda X: gj.solve_pair(move(X), B, opts))
            result = solved(A.vertices)
            assert bool(result.converged)
            if opts.early_stop:  # stopped on its own before the cap
                assert int(result.iterations) < 60 + 2 * opts.coarse_rounds
            value = jax.jit(jax.grad(lambda X: getattr(gj.solve_pair(move(X), B, opts), name)))
            grad, compared = np.asarray(value(A.vertices)), 0
            for _ in range(4):
                d, h = rng.normal(size=grad.shape), 1e-6
                plus, minus = solved(A.vertices + h * d), solved(A.vertices - h * d)
                same = all(
                    np.array_equal(x.f_triangles, result.f_triangles)
                    and np.array_equal(x.g_triangles, result.g_triangles)
                    for x in (plus, minus)
                )
                if not same:
                    continue
                fd = (float(getattr(plus, name)) - float(getattr(minus, name))) / (2 * h)
                assert abs(np.sum(grad * d) - fd) <= 1e-3 * abs(fd), (name, fd, np.sum(grad * d))
                compared += 1
            assert compared >= 3, name


def test_gradient_descent_on_vertices_lowers_the_stress(stars):
    """A few plain gradient steps on a's vertices (maps fixed) lower the stress to b."""
    with jax.enable_x64(True):
        A, B = stars[0], stars[1]
        opts = gj.GMDSOptions(**SMALL)
        result = jax.jit(gj.solve_pair)(A, B, opts)
        move = gj.Deformable(A)
        stress = jax.jit(
            jax.value_and_grad(lambda X: gj.evaluate_pair(move(X), B, result, opts).stress)
        )
        X, values = A.vertices, []
        for _ in range(5):
            value, grad = stress(X)
            values.append(float(value))
            X = X - 0.5 * grad / jnp.linalg.norm(grad)
        assert values[-1] < values[0]


@pytest.mark.slow
def test_solve_partial_is_pure_and_vmaps(stars):
    lambdas = jnp.asarray([0.0, 0.1, 0.3])
    opts = gj.GMDSOptions(**SMALL)
    popts = gj.PartialOptions(alternations=2, membership_steps=20)
    with jax.enable_x64(True):
        lambdas = lambdas.astype(jnp.float64)
        A, B = gj.stack(stars[:2]), gj.stack(stars[2:])
        batched = jax.jit(jax.vmap(gj.solve_partial, in_axes=(0, 0, None, None, None)))(
            A, B, lambdas, opts, popts
        )
        single = jax.jit(gj.solve_partial)(stars[0], stars[2], lambdas, opts, popts)
        # Not bit-equal: batched products round differently and the alternations' discrete
        # steps (peeling, crisp rounding) amplify it, to ~5e-5 relative on this pair.
        np.testing.assert_allclose(batched.epsilons[0], single.epsilons, rtol=1e-3)
        assert single.converged.shape == (3,) and single.converged.dtype == bool
        assert np.all(np.diff(np.asarray(single.epsilons)) <= 1e-12)


def test_marching_reports_its_sweep_cap():
    from gmds_jax.geometry import geodesics as geo

    shape = gj.load_shape(star(5, 0.45), n_vertices=60)
    v, f = np.asarray(shape.vertices, np.float64), np.asarray(shape.faces)
    idx, table = geo._triangle_update_tables(v, f)
    inc = geo._incidence(idx[:, 2], len(v))
    args = (
        jnp.asarray(idx, jnp.int32),
        jnp.asarray(table, jnp.float32),
        jnp.asarray(inc, jnp.int32),
    )
    sources = jnp.arange(64, dtype=jnp.int32) % len(v)
    _, settled = geo.marching_geodesics(*args, sources, max_sweeps=2)
    assert not bool(settled)
    _, settled = geo.marching_geodesics(*args, sources)
    assert bool(settled)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning when the sweeps settle
        gj.geodesic_matrix(shape, method="marching")


@pytest.mark.parametrize(
    "name, params, loss",
    [
        ("l2", {}, gj.losses.L2()),
        ("linf", {}, gj.losses.LInf()),
        ("lp", {"p": 3.0}, gj.losses.Lp(3.0)),
        ("huber", {"eps": 0.2}, gj.losses.Huber(0.2)),
        ("geman_mcclure", {"eps": 0.5}, gj.losses.GemanMcClure(0.5)),
    ],
)
def test_loss_objects_are_their_names(name, params, loss):
    """A loss object and its name give the same options (one compiled program), and its IRLS
    weights are ρ'(r) / 2r (eq. 37), up to a constant factor (which leaves the weighted
    least-squares problem unchanged: L_p drops p/2)."""
    assert gj.GMDSOptions(loss=name, **params) == gj.GMDSOptions(loss=loss)
    assert hash(gj.GMDSOptions(loss=name, **params)) == hash(gj.GMDSOptions(loss=loss))
    assert gj.GMDSOptions(loss=name, **params).loss == loss
    r = jnp.linspace(0.05, 2.0, 7)
    if name != "linf":  # L∞ weights follow the round's p (the schedule), not ρ = r²
        slope = jax.vmap(jax.grad(loss.rho))(r)
        w, want = loss.weights(r, scale=1.0), slope / (2 * r)
        np.testing.assert_allclose(w / w[0], want / want[0], rtol=1e-5)
    assert jax.jit(lambda x, fn: fn.rho(x))(r, loss).shape == r.shape  # static under jit


def test_irls_exponent_schedules():
    """L∞ rises from p = 2 (``linf_schedule``); L_p goes from 2 to its p in the first half of
    the rounds and stays there (its last rounds are the loss itself); the other losses have
    no exponent."""
    losses = gj.losses
    assert losses.LInf().schedule(6) == losses.LINF_SCHEDULE
    assert losses.Lp(1.0).schedule(6) == (2.0, 1.5, 1.0, 1.0, 1.0, 1.0)
    assert losses.Lp(3.0).schedule(2) == (2.0, 3.0)
    for p in (1.0, 1.5, 2.0, 4.0):
        for rounds in range(1, 9):
            s = losses.Lp(p).schedule(rounds)
            assert (
                len(s) == rounds
                and s[-1] == p
                and s[rounds // 2 :] == (p,) * (rounds - rounds // 2)
            )
            assert s[0] == (2.0 if rounds > 1 else p)
    for loss in (losses.L2(), losses.Huber(0.1), losses.GemanMcClure(0.1)):
        assert loss.schedule(6) is None


@pytest.mark.slow
def test_the_lp_solve_follows_its_schedule(stars):
    """The L_p IRLS takes its exponents from ``Loss.schedule``: the same loss with p from the
    first round (the schedule of before) gives other maps, and a schedule at p = 2 throughout
    gives the least-squares weights of L2 (the same maps when the best is kept by the same
    objective: here L_p at p = 2 is L2)."""

    @dataclasses.dataclass(frozen=True)
    class Flat(gj.losses.Lp):
        def schedule(self, rounds):
            return (self.p,) * rounds

    opts = dict(SMALL, rounds=4, coarse_rounds=4)
    with jax.enable_x64(True):
        solve = jax.jit(gj.solve_pair, static_argnums=2)

        def distances(loss):
            options = gj.GMDSOptions(loss=loss, **opts)
            return float(solve(stars[0], stars[1], options).lp_distance)

        ramped, flat = distances(gj.losses.Lp(1.0)), distances(Flat(1.0))
        assert ramped != flat  # the schedule reaches the weights
        assert distances(Flat(2.0)) == pytest.approx(distances(gj.losses.L2()), rel=1e-9)


def test_loss_objects_check_their_parameters():
    with pytest.raises(ValueError, match="p >= 1"):
        gj.losses.Lp(0.5)
    with pytest.raises(ValueError, match="eps > 0"):
        gj.losses.Huber(-1.0)
    with pytest.raises(ValueError, match="loss must be one of"):
        gj.GMDSOptions(loss="l3")
