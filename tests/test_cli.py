"""The gmds-jax command line: help, shape, demo, errors."""

import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from gmds_jax import datasets
from gmds_jax.cli import main


def test_the_entry_point_runs():
    out = subprocess.run(
        [sys.executable, "-m", "gmds_jax", "--help"], capture_output=True, text=True, check=True
    )
    assert "usage: gmds-jax" in out.stdout


@pytest.mark.parametrize(
    "command", ["shape", "demo", "compare", "matrix", "correspond", "partial", "evaluate"]
)
def test_help(command, capsys):
    assert main([command, "--help"]) == 0
    assert f"usage: gmds-jax {command}" in capsys.readouterr().out


def test_shape_command_writes_a_plot(tmp_path, capsys):
    art = datasets.articulated_shape("antler", seed=2)
    img = tmp_path / "antler.png"
    Image.fromarray(np.where(art.mask, 0, 255).astype(np.uint8)).save(img)
    out = tmp_path / "fig.png"
    assert (
        main(["shape", str(img), "--plot", str(out), "--n-vertices", "300", "--samples", "20"]) == 0
    )
    info = json.loads(capsys.readouterr().out)
    assert abs(info["vertices"] / 300 - 1) <= 0.1 and info["area"] > 0
    assert out.stat().st_size > 10_000
    with Image.open(out) as im:
        assert im.size[0] > 200


def test_shape_command_bad_input(tmp_path, capsys):
    assert main(["shape", str(tmp_path / "missing.png"), "--plot", str(tmp_path / "fig.png")]) == 2
    assert "no such image file" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # no figure for a failed run


def test_files_are_written_completely_or_not_at_all(tmp_path):
    from gmds_jax._files import atomic_path

    target = tmp_path / "out" / "report.json"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            with open(tmp, "w") as fh:
                fh.write('{"half": ')
            raise RuntimeError("interrupted while writing")
    assert not target.exists() and not list(
        target.parent.iterdir()
    )  # no partial file, no temp left
    target.write_text("old")
    with atomic_path(target) as tmp:
        with open(tmp, "w") as fh:
            fh.write("new")
        assert target.read_text() == "old"  # replaced only once the write has finished
    assert target.read_text() == "new" and len(list(target.parent.iterdir())) == 1


@pytest.mark.slow
def test_demo_writes_report(tmp_path):
    assert main(["demo", "--out", str(tmp_path), "--n-vertices", "300"]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert [r["class"] for r in report["shapes"]] == list(datasets.CLASSES)
    for r in report["shapes"]:
        assert r["voronoi_area_sum"] == pytest.approx(r["mesh_area"], rel=1e-4)
        assert r["mesh_area"] == pytest.approx(r["mask_pixels"], rel=0.02)
    assert (tmp_path / "shapes.png").stat().st_size > 10_000
    eps = report["partial"]["epsilons_pixels"]
    assert eps[0] > eps[-1] and (tmp_path / "partial.png").stat().st_size > 10_000


@pytest.fixture(scope="module")
def image_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("shapes")
    for name, cls, seed in (
        ("b_quad1.png", "quadruped", 10),
        ("a_quad0.png", "quadruped", 11),
        ("c_antler.png", "antler", 20),
    ):
        art = datasets.articulated_shape(cls, seed=seed)
        Image.fromarray(np.where(art.mask, 0, 255).astype(np.uint8)).save(folder / name)
    return folder


def test_compare_json_has_the_contract_keys(image_folder, capsys, monkeypatch):
    """The keys; and the frontier program is prefetched (before the GH solve) with the
    arguments of the partial-similarity call that then runs it."""
    import gmds_jax as gj

    calls = []
    for module, name in ((gj.distances, "prefetch_partial"), (gj, "gromov_hausdorff"), (gj, "partial_similarity")):  # fmt: skip
        real = getattr(module, name)
        monkeypatch.setattr(
            module, name, lambda *a, _n=name, _f=real, **k: calls.append((_n, k)) or _f(*a, **k)
        )
    a, b = image_folder / "a_quad0.png", image_folder / "c_antler.png"
    small = ["--n-vertices", "300", "--n-samples", "20"]
    assert main(["compare", str(a), str(b), "--json", *small]) == 0
    assert [n for n, _ in calls] == ["prefetch_partial", "gromov_hausdorff", "partial_similarity"]
    assert calls[0][1] == calls[2][1] == {"n_samples": 20, "loss": "linf"}
    info = json.loads(capsys.readouterr().out)
    assert {"gromov_hausdorff", "canonical_forms", "salukwadze", "seconds"} <= set(info)
    assert (
        info["gromov_hausdorff"] > 0
        and info["canonical_forms"] > 0
        and info["units"] == "unit-area shapes"
    )
    assert 0 < info["salukwadze"] <= 1


def test_partial_command_writes_frontier_figure(image_folder, tmp_path, capsys):
    a, b = image_folder / "a_quad0.png", image_folder / "b_quad1.png"
    fig = tmp_path / "partial.png"
    assert (
        main(
            [
                "partial",
                str(a),
                str(b),
                "--json",
                "--plot",
                str(fig),
                "--n-vertices",
                "300",
                "--n-samples",
                "20",
                "--lambdas",
                "0",
                "0.1",
                "0.2",
            ]
        )
        == 0
    )
    info = json.loads(capsys.readouterr().out)
    assert info["lambdas"] == [0.0, 0.1, 0.2] and len(info["epsilons"]) == 3
    assert info["epsilons"][0] >= info["epsilons"][1] >= info["epsilons"][2] > 0
    assert 0 < info["salukwadze"] < 1
    assert fig.stat().st_size > 10_000
    assert main(["partial", str(a), str(b), "--lambdas", "2"]) == 2
    assert "lambdas" in capsys.readouterr().err


@pytest.mark.slow
def test_matrix_and_correspond_commands(image_folder, tmp_path, capsys):
    out = tmp_path / "D.npy"
    space = tmp_path / "space.png"
    assert (
        main(
            [
                "matrix",
                str(image_folder),
                "--out",
                str(out),
                "--plot",
                str(space),
                "--n-vertices",
                "450",
            ]
        )
        == 0
    )
    D = np.load(out)
    names = (tmp_path / "D.names.txt").read_text().split()
    assert names == ["a_quad0.png", "b_quad1.png", "c_antler.png"]  # sorted file names
    assert D.shape == (3, 3) and np.array_equal(D, D.T) and D[0, 1] < D[0, 2]
    assert space.stat().st_size > 5_000
    fig = tmp_path / "corr.png"
    assert (
        main(
            [
                "correspond",
                str(image_folder / "a_quad0.png"),
                str(image_folder / "b_quad1.png"),
                "--plot",
                str(fig),
                "--n-vertices",
                "450",
            ]
        )
        == 0
    )
    assert fig.stat().st_size > 10_000
    # Partial: the Salukwadze matrix (same two shapes nearly isometric, the antler far).
    part = tmp_path / "P.npy"
    assert (
        main(
            [
                "matrix",
                str(image_folder),
                "--out",
                str(part),
                "--kind",
                "partial",
                "--n-vertices",
                "450",
            ]
        )
        == 0
    )
    P = np.load(part)
    assert (
        P.shape == (3, 3)
        and np.array_equal(P, P.T)
        and np.all(np.diag(P) == 0)
        and P[0, 1] < P[0, 2]
    )
    assert (
        main(
            [
                "matrix",
                str(image_folder),
                "--out",
                str(tmp_path / "bad.npy"),
                "--kind",
                "partial",
                "--n-samples",
                "0",
            ]
        )
        == 2
    )
    assert not (tmp_path / "bad.npy").exists()
    # Canonical forms: the command's defaults pass no GMDS option (its --loss default included).
    cf = tmp_path / "CF.npy"
    args = ["matrix", str(image_folder), "--out", str(cf), "--kind", "cf", "--n-vertices", "450"]
    assert main(args) == 0
    C = np.load(cf)
    assert C.shape == (3, 3) and np.array_equal(C, C.T) and np.all(np.diag(C) == 0)
    assert C[0, 1] < C[0, 2]
    assert main([*args[:3], str(tmp_path / "bad.npy"), *args[4:], "--loss", "l2"]) == 2
    assert "take no GMDS loss" in capsys.readouterr().err and not (tmp_path / "bad.npy").exists()
