"""Certified lower bounds on d_GH: below the exact value on small spaces (brute force over
all correspondences), tight where d_GH is known, and below every GMDS distance."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gmds_jax as gj
from gmds_jax.objective import correspondence_tables
from gmds_jax.solvers.bounds import GRID, gh_lower_bound
from gmds_jax.solvers.embedding import MeshPoints


def exact_gh(DX, DY) -> float:
    """d_GH = ½ min over correspondences of their distortion; every correspondence contains
    the union of the graphs of some φ: X → Y and ψ: Y → X, so those unions suffice."""
    n, m = len(DX), len(DY)
    phis = np.array(list(itertools.product(range(m), repeat=n)), int).reshape(-1, n)  # (m^n, n)
    psis = np.array(list(itertools.product(range(n), repeat=m)), int).reshape(-1, m)  # (n^m, m)
    xs = np.concatenate([np.broadcast_to(np.arange(n), (len(psis), n)), psis], 1)  # (n^m, n + m)
    best = np.inf
    for phi in phis:
        ys = np.r_[phi, np.arange(m)]
        dis = np.abs(DX[xs[:, :, None], xs[:, None, :]] - DY[np.ix_(ys, ys)]).max(axis=(1, 2))
        best = min(best, dis.min())
    return 0.5 * best


def exact_distance_set_bound(DX, DY) -> float:
    """½ max{max_x min_y H, max_y min_x H} with H the exact Hausdorff distance of two rows."""

    def hausdorff(a, b):
        d = np.abs(a[:, None] - b[None, :])
        return max(d.min(1).max(), d.min(0).max())

    H = np.array([[hausdorff(a, b) for b in DY] for a in DX])
    return 0.5 * max(H.min(1).max(), H.min(0).max())


def random_metric(rng, n: int, kind: str) -> np.ndarray:
    if kind == "plane":  # Euclidean distances of random points
        x = rng.normal(size=(n, 2)) * rng.uniform(0.5, 3.0)
        return np.linalg.norm(x[:, None] - x[None], axis=-1)
    # shortest paths of a random weighted complete graph (a general finite metric)
    W = rng.uniform(0.2, 2.0, size=(n, n))
    W = np.minimum(W, W.T)
    np.fill_diagonal(W, 0.0)
    for k in range(n):
        W = np.minimum(W, W[:, [k]] + W[[k], :])
    return W


def _bound(DX, DY) -> float:
    with jax.enable_x64(True):
        return float(gh_lower_bound(jnp.asarray(DX, jnp.float64), jnp.asarray(DY, jnp.float64)))


@pytest.mark.parametrize("seed", range(12))
def test_bound_is_below_the_exact_distance_and_near_the_exact_distance_set_bound(seed):
    rng = np.random.default_rng(seed)
    kinds = ("plane", "graph")
    DX = random_metric(rng, int(rng.integers(1, 5)), kinds[seed % 2])
    DY = random_metric(rng, int(rng.integers(1, 5)), kinds[(seed // 2) % 2])
    lb, gh = _bound(DX, DY), exact_gh(DX, DY)
    assert lb <= gh + 1e-12
    step = max(DX.max(), DY.max()) / (GRID - 1)
    exact_lb = exact_distance_set_bound(DX, DY)
    assert exact_lb - step <= lb <= exact_lb + 1e-12
    assert lb >= 0.5 * abs(DX.max() - DY.max()) - 1e-12  # the diameter bound is contained


@pytest.mark.parametrize("sizes", [(30, 30), (30, 12), (8, 30)])
def test_bound_on_shape_geodesics_is_symmetric_and_near_the_exact_bound(small_shapes, sizes):
    # Sample geodesics of real shapes: unlike random point clouds (where it equals the
    # eccentricity bound), the distance-set bound is well above the eccentricity bound here,
    # so the grid evaluation is what is tested.
    # two poses of one class, sampled at different densities
    DX, DY = (
        np.asarray(gj.sampled(small_shapes[k], n).sample_geodesics(), np.float64)
        for k, n in zip((0, 1), sizes)
    )
    lb = _bound(DX, DY)
    assert lb == _bound(DY, DX)  # both directions of the max count
    step = max(DX.max(), DY.max()) / (GRID - 1)
    exact_lb = exact_distance_set_bound(DX, DY)
    assert exact_lb - step <= lb <= exact_lb + 1e-12
    E = np.abs(DX.max(1)[:, None] - DY.max(1)[None])
    assert exact_lb > 0.5 * max(E.min(1).max(), E.min(0).max()) + step


@pytest.mark.parametrize("n", [1, 3, 7])
def test_bound_is_exact_against_a_point_and_between_simplices(n):
    # d_GH(X, point) = ½ diam X; two simplices with edges a and b: ½ |a − b| (n ≥ 2).
    rng = np.random.default_rng(n)
    X = random_metric(rng, n, "plane")
    assert _bound(X, np.zeros((1, 1))) == pytest.approx(0.5 * X.max(), abs=1e-12)
    if n >= 2:
        simplex = 1.0 - np.eye(n)
        assert _bound(1.5 * simplex, 4.0 * simplex[:2, :2]) == pytest.approx(1.25, abs=1e-12)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_bound_is_zero_for_isometric_tables(dtype):
    rng = np.random.default_rng(0)
    D = random_metric(rng, 40, "plane")
    perm = rng.permutation(40)
    with jax.enable_x64(True):
        lb = gh_lower_bound(jnp.asarray(D, dtype), jnp.asarray(D[np.ix_(perm, perm)], dtype))
        assert lb.dtype == dtype and float(lb) == 0.0


@pytest.fixture(scope="module")
def pairs(small_shapes):
    return [(a, b) for i, a in enumerate(small_shapes) for b in small_shapes[i:]]


def test_every_gmds_result_lies_above_its_certified_bound(pairs):
    gaps = []
    for a, b in pairs:
        r = gj.gromov_hausdorff(a, b, n_samples=20)
        assert 0.0 <= float(r.lower_bound) <= float(r.distance)
        assert float(r.lower_bound) == float(gj.gromov_hausdorff(b, a, n_samples=20).lower_bound)
        if a is b:
            assert float(r.lower_bound) == 0.0
        else:
            gaps.append(1 - float(r.lower_bound) / float(r.distance))
    assert max(gaps) < 1.0  # the bound says something on every pair of different shapes


def test_the_tables_are_those_of_the_reported_distance(pairs):
    # ½ max |T_B − T_A| over the paired points is the distance: the bound certifies the
    # spaces the distance is computed on.
    a, b = pairs[1]
    A, B = gj.sampled(a, 20), gj.sampled(b, 20)
    r = gj.gromov_hausdorff(A, B, n_samples=20)
    f, g = MeshPoints(r.f_triangles, r.f_barycentric), MeshPoints(r.g_triangles, r.g_barycentric)
    T_A, T_B = correspondence_tables(A, B, f, g)
    assert T_A.shape == T_B.shape == (40, 40)
    np.testing.assert_allclose(
        0.5 * float(jnp.max(jnp.abs(T_B - T_A))), float(r.distance), rtol=1e-6
    )
    np.testing.assert_array_equal(np.diag(np.asarray(T_A)), 0.0)
    assert float(gh_lower_bound(T_A, T_B)) == pytest.approx(float(r.lower_bound), abs=1e-6)


@pytest.mark.slow
def test_matrix_of_lower_bounds_equals_single_calls(small_shapes):
    D, L = gj.pairwise_distances(
        small_shapes, n_samples=20, distance="linf", lower_bounds=True, progress=False
    )
    assert L.shape == D.shape == (3, 3) and np.array_equal(L, L.T) and np.all(np.diag(L) == 0)
    assert np.all(L <= D) and np.all(L[~np.eye(3, dtype=bool)] > 0)
    prepared = gj.pairwise.prepare_shapes(small_shapes, 20)
    single = gj.gromov_hausdorff(prepared[0], prepared[2], n_samples=20)
    assert D[0, 2] == pytest.approx(float(single.distance), rel=1e-4)
    assert L[0, 2] == pytest.approx(float(single.lower_bound), rel=1e-4, abs=1e-6)


def test_matrix_command_writes_lower_bounds(tmp_path):
    from PIL import Image

    from gmds_jax.cli import main

    from .conftest import small_mask

    folder = tmp_path / "shapes"
    folder.mkdir()
    for k in range(3):
        Image.fromarray(np.where(small_mask(k), 0, 255).astype(np.uint8)).save(folder / f"s{k}.png")
    out = tmp_path / "D.npy"
    assert (
        main(
            [
                "matrix",
                str(folder),
                "--out",
                str(out),
                "--n-vertices",
                "300",
                "--n-samples",
                "20",
                "--distance",
                "linf",
                "--lower-bounds",
            ]
        )
        == 0
    )
    D, L = np.load(out), np.load(tmp_path / "D.lower.npy")
    assert L.shape == D.shape == (3, 3) and np.all(L <= D) and L[0, 2] > 0
    assert (
        main(
            [
                "matrix",
                str(folder),
                "--out",
                str(tmp_path / "C.npy"),
                "--kind",
                "cf",
                "--lower-bounds",
            ]
        )
        == 2
    )
