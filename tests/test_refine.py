"""``refine_matrix``: pairs above their best two-leg path solved again from composed maps,
only ever lowered, symmetric and independent of the shapes' order; the composition itself;
bad input; ``gmds-jax matrix --refine``."""

import types

import numpy as np
import pytest
from PIL import Image

import gmds_jax as gj
from gmds_jax import datasets, refine
from gmds_jax.cli import main
from gmds_jax.solvers.embedding import MeshPoints, place_at_vertices, points_xy

SETTINGS = dict(n_samples=8, progress=False)
POSES = (("quadruped", 1), ("quadruped", 2), ("star", 3), ("star", 4), ("human", 5))


@pytest.fixture(scope="module")
def shapes():
    return [
        gj.load_shape(datasets.articulated_shape(c, seed=s, size=110).mask, n_vertices=150)
        for c, s in POSES
    ]


def _stuck(D):
    """``D`` with the pairs (0, 1), (2, 3) (two poses of one class each) and (1, 4) as solves
    stuck far above their paths would leave them."""
    bad = D.copy()
    for i, j in ((0, 1), (2, 3), (1, 4)):
        bad[i, j] = bad[j, i] = 3 * D[i, j] + 1.0
    return bad


@pytest.mark.parametrize(
    "distance", ["linf", pytest.param("lp", marks=pytest.mark.slow)]
)  # fmt: skip
def test_refine_lowers_the_pairs_above_their_paths_and_no_other(shapes, distance):
    D = gj.pairwise_distances(shapes, distance=distance, batch_size=2, threads=1, **SETTINGS)
    bad = _stuck(D)
    bound, via = refine.path_bounds(bad)
    flagged = bad > 1.05 * bound
    assert flagged[0, 1] and flagged[2, 3] and flagged[1, 4] and via[0, 1] not in (0, 1)
    R = gj.refine_matrix(shapes, bad, distance=distance, **SETTINGS)
    assert np.array_equal(R, R.T) and np.all(np.diag(R) == 0)
    assert np.all(R <= bad)
    assert np.array_equal(R[~flagged], bad[~flagged])  # pairs within 5 % of their path: kept
    assert R[0, 1] < bound[0, 1]  # the composed start refined: below the path it came from
    # Independent of the order of the shapes (each pair solved in the canonical order).
    reverse = gj.refine_matrix(shapes[::-1], bad[::-1, ::-1], distance=distance, **SETTINGS)
    assert np.array_equal(reverse[::-1, ::-1], R)
    one_thread = gj.refine_matrix(shapes, bad, distance=distance, threads=1, **SETTINGS)
    assert np.array_equal(one_thread, R)
    # A pair whose path is shorter than any maps reach (two legs of a made-up length) is
    # solved again, but its own value stays: only a lower value replaces one.
    short = D.copy()
    short[0, 2:] = short[2:, 0] = short[1, 2:] = short[2:, 1] = 1e-4
    kept = gj.refine_matrix(shapes, short, distance=distance, **SETTINGS)
    assert kept[0, 1] == D[0, 1] and np.all(kept <= short)


def test_a_matrix_within_its_paths_is_returned_unchanged_without_solving(shapes, monkeypatch):
    points = np.random.default_rng(0).normal(size=(len(shapes), 2))
    D = np.linalg.norm(points[:, None] - points[None], axis=-1)  # a metric
    monkeypatch.setattr(refine, "_refined", lambda *a, **k: pytest.fail("solved a pair"))
    R = gj.refine_matrix(shapes, D, **SETTINGS)
    assert np.array_equal(R, D) and R is not D


def test_path_bounds():
    D = np.array([[0, 1, 5], [1, 0, 1], [5, 1, 0]], float)
    bound, via = refine.path_bounds(D)
    assert bound[0, 2] == 2 and via[0, 2] == 1 and via[2, 0] == 1
    assert bound[0, 1] == 6 and via[0, 1] == 2  # through the only third shape
    two = refine.path_bounds(np.array([[0.0, 1.0], [1.0, 0.0]]))
    assert np.all(np.isinf(two[0])) and np.all(two[1] == -1)


def test_composed_maps_follow_both_legs(shapes):
    """Legs that send samples onto samples (permutations π, then σ): the composition sends
    sample i of x onto the point of z that the second leg gives sample π(i) of y."""
    X, Y, Z = (gj.sampled(s, 8) for s in shapes[:3])
    rng = np.random.default_rng(1)
    pi, sigma = rng.permutation(8), rng.permutation(8)

    def leg(target, sample_order):
        pts = place_at_vertices(target, target.samples[sample_order])
        return types.SimpleNamespace(f_triangles=pts.faces, f_barycentric=pts.bary)

    faces, bary = refine.compose_maps(leg(Y, pi), leg(Z, sigma), Y)
    composed = np.asarray(points_xy(Z, MeshPoints(faces, bary)))
    expected = np.asarray(Z.vertices)[np.asarray(Z.samples)[sigma[pi]]]
    np.testing.assert_allclose(composed, expected, atol=1e-5)


def test_bad_input(shapes):
    D = np.zeros((len(shapes), len(shapes)))
    with pytest.raises(TypeError, match="by index"):
        gj.refine_matrix(iter(shapes), D)
    with pytest.raises(ValueError, match=r"expected \(5, 5\)"):
        gj.refine_matrix(shapes, D[:4, :4])
    nan = D.copy()
    nan[0, 1] = nan[1, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        gj.refine_matrix(shapes, nan)
    skew = D.copy()
    skew[0, 1] = 1.0
    with pytest.raises(ValueError, match="not symmetric"):
        gj.refine_matrix(shapes, skew)
    with pytest.raises(ValueError, match="tolerance"):
        gj.refine_matrix(shapes, D, tolerance=-0.1)
    with pytest.raises(ValueError, match="passes"):
        gj.refine_matrix(shapes, D, passes=0)
    with pytest.raises(ValueError, match="distance"):
        gj.refine_matrix(shapes, D, distance="l3")


@pytest.mark.slow
def test_matrix_command_refines(tmp_path, capsys, monkeypatch):
    for k, (c, s) in enumerate(POSES[:4]):
        mask = datasets.articulated_shape(c, seed=s, size=110).mask
        Image.fromarray(np.where(mask, 0, 255).astype(np.uint8)).save(tmp_path / f"s{k}.png")
    calls, real = [], gj.refine_matrix

    def recorded(shapes, D, **kwargs):
        calls.append(kwargs)
        return real(shapes, D, **kwargs)

    monkeypatch.setattr(gj, "refine_matrix", recorded)
    args = ["--n-vertices", "150", "--n-samples", "8", "--distance", "linf", "--no-cache"]
    assert main(["matrix", str(tmp_path), "--out", str(tmp_path / "D.npy"), *args]) == 0
    assert calls == []  # off by default
    out = ["--out", str(tmp_path / "R.npy"), *args, "--refine", "2"]
    assert main(["matrix", str(tmp_path), *out]) == 0
    assert len(calls) == 1 and calls[0]["passes"] == 2 and calls[0]["distance"] == "linf"
    assert calls[0]["n_samples"] == 8
    D, R = np.load(tmp_path / "D.npy"), np.load(tmp_path / "R.npy")
    assert np.all(R <= D) and np.array_equal(R, R.T)
    assert np.array_equal(R, gj.refine_matrix(
        [gj.load_shape(str(tmp_path / f"s{k}.png"), n_vertices=150) for k in range(4)], D,
        n_samples=8, distance="linf", passes=2, progress=False,
    ))  # fmt: skip
    capsys.readouterr()
    assert main(["matrix", str(tmp_path), *out, "--kind", "cf"]) == 2
    assert "--refine: only with --kind gh" in capsys.readouterr().err
