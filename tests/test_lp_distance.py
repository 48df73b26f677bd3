"""The measure-weighted L_p distance (GHResult.lp_distance, pairwise_distances(distance="lp"))."""

import numpy as np
import pytest

import gmds_jax as gj
from gmds_jax.cli import main
from gmds_jax.objective import mean_distortion
from gmds_jax.solvers.embedding import MeshPoints

from .conftest import small_mask


@pytest.fixture(scope="module")
def prepared(small_shapes):
    return gj.pairwise.prepare_shapes(small_shapes, 20)


def _maps(r):
    return MeshPoints(r.f_triangles, r.f_barycentric), MeshPoints(r.g_triangles, r.g_barycentric)


def test_lp_distance_is_a_power_mean_of_the_distortions(prepared):
    a, b, _ = prepared
    r = gj.gromov_hausdorff(a, b, n_samples=20)  # L∞-optimal maps; lp_distance at p = 2
    means = [float(mean_distortion(a, b, *_maps(r), p)) for p in (1.0, 2.0, 4.0, 8.0, 256.0)]
    assert means[1] == pytest.approx(float(r.lp_distance), rel=1e-5)
    assert np.all(np.diff(means) > 0) and means[-1] <= float(
        r.distance
    )  # power means grow with p ...
    assert means[-1] == pytest.approx(float(r.distance), rel=0.05)  # ... towards the max
    r4 = gj.gromov_hausdorff(a, b, n_samples=20, loss="lp", p=4.0)
    assert 0 < float(r4.lp_distance) <= float(r4.distance)
    assert float(r4.lp_distance) <= means[2] * 1.02  # maps optimised for L4 have the lower L4 mean
    assert float(gj.gromov_hausdorff(a, a, n_samples=20, loss="lp", p=4.0).lp_distance) == 0.0


@pytest.mark.slow
def test_lp_matrix_is_the_lp_value_of_lp_optimal_maps(prepared):
    D = gj.pairwise_distances(prepared, n_samples=20, distance="lp", p=4.0, progress=False)
    assert np.array_equal(D, D.T) and np.all(np.diag(D) == 0)
    one = gj.gromov_hausdorff(prepared[0], prepared[2], n_samples=20, loss="lp", p=4.0)
    assert D[0, 2] == pytest.approx(float(one.lp_distance), rel=1e-4)
    assert D[0, 1] < D[0, 2] and D[0, 1] < D[1, 2]  # same class closer


@pytest.mark.parametrize(
    "kwargs, loss, p, values",
    [
        ({}, "lp", 1.0, ("lp",)),  # the default: the L_p value at p = 1 (best retrieval)
        ({"distance": "linf"}, "linf", 2.0, ("linf",)),
        ({"distance": "lp"}, "lp", 1.0, ("lp",)),
        ({"distance": "lp", "p": 6.0}, "lp", 6.0, ("lp",)),
        ({"loss": "l2"}, "l2", 2.0, ("lp",)),  # the L2 maps' own value, not their L∞ distortion
        ({"loss": "lp", "p": 3.0}, "lp", 3.0, ("lp",)),
        ({"loss": "huber", "eps": 0.1}, "huber", 2.0, ("linf",)),
        ({"loss": "linf", "distance": "lp", "p": 4.0}, "linf", 4.0, ("lp",)),
        ({"loss": "linf", "distance": "lp"}, "linf", 1.0, ("lp",)),
        ({"lower_bounds": True}, "lp", 1.0, ("lp", "lower_bound")),
        ({"distance": "linf", "lower_bounds": True}, "linf", 2.0, ("linf", "lower_bound")),
        ({"kind": "partial"}, "linf", 2.0, None),  # the frontier keeps the L∞ loss
    ],
)
def test_which_maps_and_value_a_matrix_holds(prepared, monkeypatch, kwargs, loss, p, values):
    seen = []

    def chunk(stack_a, stack_b, a, b, opts, popts, lambdas, values):
        seen.append((opts.loss.name, opts.p, None if popts is not None else values))
        return np.zeros((len(a), len(values)))

    monkeypatch.setattr(gj.pairwise, "_gh_chunk", chunk)
    gj.pairwise_distances(prepared, n_samples=20, progress=False, **kwargs)
    assert set(seen) == {(loss, p, values)}


@pytest.mark.parametrize(
    "args, loss, p, values",
    [
        ([], "lp", 1.0, ("lp",)),
        (["--p", "3"], "lp", 3.0, ("lp",)),
        (["--distance", "linf"], "linf", 2.0, ("linf",)),
        (["--loss", "linf"], "linf", 2.0, ("linf",)),
        (["--loss", "l2"], "l2", 2.0, ("lp",)),
        (["--loss", "linf", "--distance", "lp"], "linf", 1.0, ("lp",)),
        (["--lower-bounds"], "lp", 1.0, ("lp", "lower_bound")),
    ],
)
def test_which_maps_and_value_the_matrix_command_writes(
    tmp_path, monkeypatch, capsys, args, loss, p, values
):
    from PIL import Image

    folder = tmp_path / "shapes"
    folder.mkdir()
    for k in range(2):
        Image.fromarray(np.where(small_mask(k), 0, 255).astype(np.uint8)).save(folder / f"s{k}.png")
    seen = []

    def chunk(stack_a, stack_b, a, b, opts, popts, lambdas, values):
        seen.append((opts.loss.name, opts.p, values))
        return np.ones((len(a), len(values)))

    monkeypatch.setattr(gj.pairwise, "_gh_chunk", chunk)
    out = str(tmp_path / "D.npy")
    common = ["--n-vertices", "300", "--n-samples", "20", "--no-cache"]
    assert main(["matrix", str(folder), "--out", out, *common, *args]) == 0
    assert set(seen) == {(loss, p, values)}
    assert np.load(out)[0, 1] == 1.0
    said = "gh L∞" if values[0] == "linf" else f"gh L_p, p = {p:g}"
    assert f"(2×2, {said})" in capsys.readouterr().out


def test_distance_options_are_checked(prepared, tmp_path, capsys):
    with pytest.raises(ValueError, match="distance must be one of"):
        gj.pairwise_distances(prepared, n_samples=20, distance="l3")
    with pytest.raises(ValueError, match="takes no GMDS or partial options, got \\['distance'\\]"):
        gj.pairwise_distances(prepared, kind="cf", distance="lp")
    with pytest.raises(ValueError, match="options of kind='gh'"):
        gj.pairwise_distances(prepared, kind="partial", lower_bounds=True)
    from PIL import Image

    folder = tmp_path / "shapes"
    folder.mkdir()
    for k in range(2):
        Image.fromarray(np.where(small_mask(k), 0, 255).astype(np.uint8)).save(folder / f"s{k}.png")
    out = str(tmp_path / "D.npy")
    assert main(["matrix", str(folder), "--out", out, "--distance", "linf", "--p", "4"]) == 2
    assert "--p is the exponent of --distance lp" in capsys.readouterr().err
    assert main(["matrix", str(folder), "--out", out, "--loss", "linf", "--p", "4"]) == 2
    assert "--p is the exponent of --distance lp" in capsys.readouterr().err
    assert main(["matrix", str(folder), "--out", out, "--kind", "cf", "--distance", "lp"]) == 2
    assert "--distance: only with --kind gh" in capsys.readouterr().err
    assert main(["matrix", str(folder), "--out", out, "--distance", "lp", "--p", "0.5"]) == 2
