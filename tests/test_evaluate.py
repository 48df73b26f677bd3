"""Retrieval scores (gmds_jax.metrics.evaluate) and the ``gmds-jax evaluate`` command."""

import json

import numpy as np
import pytest
from PIL import Image

import gmds_jax as gj
from gmds_jax import datasets
from gmds_jax.cli import main
from gmds_jax.metrics import evaluate, labels_from_names, nearest_neighbor_confusion, read_labels


def clustered(seed: int, classes: int = 4, per_class: int = 5, spread: float = 1.0):
    """Distances of random points in the plane, one blob per class (spread: blob size / gap)."""
    rng = np.random.default_rng(seed)
    labels = np.repeat(np.arange(classes), per_class)
    x = (
        rng.normal(size=(labels.size, 2)) * spread
        + np.c_[labels * 4.0, rng.normal(size=labels.size)]
    )
    return np.linalg.norm(x[:, None] - x[None], axis=-1), labels


def reference_scores(D, labels):
    """The scores by their definitions, one query at a time."""
    K = len(labels)
    nn, ranks, ap, pr = 0, np.zeros(K - 1), [], []
    for q in range(K):
        others = [i for i in np.argsort(D[q], kind="stable") if i != q]
        hit = np.array([labels[i] == labels[q] for i in others])
        nn += hit[0]
        ranks += hit
        if hit.sum():
            prec = np.cumsum(hit) / np.arange(1, K)
            rec = np.cumsum(hit) / hit.sum()
            ap.append(prec[hit].mean())
            pr.append([prec[rec >= level - 1e-12].max() for level in np.linspace(0, 1, 11)])
    return nn / K, ranks, np.mean(ap), np.mean(pr, 0)


@pytest.mark.parametrize("seed", range(6))
def test_scores_match_their_definitions(seed):
    D, labels = clustered(seed, classes=3 + seed % 3, per_class=4 + seed % 4, spread=0.5 + seed)
    scores = evaluate(D, labels, ranks=6)
    nn, ranks, ap, pr = reference_scores(D, labels)
    assert scores["nn"] == pytest.approx(nn)
    assert scores["top_k"] == [int(c) for c in ranks[:6]]
    assert scores["mean_average_precision"] == pytest.approx(ap)
    np.testing.assert_allclose(scores["precision_recall"]["precision"], pr)
    assert np.all(
        np.diff(scores["precision_recall"]["precision"]) <= 1e-12
    )  # interpolated: non-increasing
    assert scores["n"] == len(labels) and scores["classes"] == len(set(labels))
    classes, confusion = nearest_neighbor_confusion(D, labels)
    assert confusion.sum() == len(labels) and np.trace(confusion) == round(nn * len(labels))


def test_separated_classes_score_one_and_permutations_change_nothing():
    D, labels = clustered(0, classes=5, per_class=6, spread=0.2)
    scores = evaluate(D, labels)
    assert scores["nn"] == scores["bulls_eye"] == scores["mean_average_precision"] == 1.0
    assert scores["top_k"] == [30] * 5 + [0] * 5  # the 5 others of each class first
    assert scores["precision_recall"]["precision"] == [1.0] * 11
    perm = np.random.default_rng(1).permutation(len(labels))
    shuffled = evaluate(D[np.ix_(perm, perm)], labels[perm])
    assert shuffled == scores
    mixed = evaluate(*clustered(0, classes=5, per_class=6, spread=3.0))
    assert mixed["nn"] < 1.0 and mixed["bulls_eye"] < 1.0 and mixed["mean_average_precision"] < 1.0


def test_labels_from_file_names():
    names = [
        "apple-1.gif",
        "apple-12.gif",
        "obj10_1.pgm.png.png",
        "trainimage1_11.png",
        "centaur2.png",
        "bird01.bmp",
        "dir/a_b-c_3.png",
    ]
    assert labels_from_names(names) == [
        "apple",
        "apple",
        "obj10",
        "trainimage1",
        "centaur",
        "bird",
        "a_b-c",
    ]
    assert labels_from_names(["a_b-c_3.png"], separator="-") == ["a_b"]
    with pytest.raises(ValueError, match="cannot read a class label from '12.png'"):
        labels_from_names(["12.png"])
    with pytest.raises(ValueError, match="before the last '-'"):
        labels_from_names(["apple_1.png"], separator="-")


def test_labels_from_a_csv_file(tmp_path):
    csv = tmp_path / "labels.csv"
    csv.write_text("name,label\n# a comment\nfoo.png, fruit\nbar,tool\n")
    assert read_labels(csv, ["bar.png", "foo.png"]) == ["tool", "fruit"]
    with pytest.raises(ValueError, match="no label for 1 of 2 shapes, e.g. 'baz.png'"):
        read_labels(csv, ["foo.png", "baz.png"])


def test_bad_matrices_and_labels_are_refused():
    D, labels = clustered(0)
    with pytest.raises(ValueError, match="square"):
        evaluate(D[:, :-1], labels)
    with pytest.raises(ValueError, match="non-finite"):
        evaluate(np.where(D > 5, np.nan, D), labels)
    with pytest.raises(ValueError, match="a label of its own"):
        evaluate(D, np.arange(len(labels)))
    for bad in (None, "abc", [labels]):  # not one label per row (None was a TypeError)
        with pytest.raises(ValueError, match="labels must be a sequence of K labels"):
            evaluate(D, bad)


def _write_matrix(folder, D, names):
    np.save(folder / "D.npy", D)
    (folder / "D.names.txt").write_text("\n".join(names) + "\n")
    return str(folder / "D.npy")


def test_evaluate_command(tmp_path, capsys):
    D, labels = clustered(2, classes=3, per_class=4, spread=1.5)
    names = [f"class{c}-{i}.png" for i, c in enumerate(labels)]
    path = _write_matrix(tmp_path, D, names)
    figure = tmp_path / "pr.png"
    assert main(["evaluate", path, "--json", "--plot", str(figure)]) == 0
    scores = json.loads(capsys.readouterr().out)
    assert {"nn", "top_k", "bulls_eye", "n"} <= set(scores) and scores["n"] == 12
    assert scores == json.loads(json.dumps(evaluate(D, [f"class{c}" for c in labels])))
    assert figure.stat().st_size > 10_000
    csv = tmp_path / "l.csv"
    csv.write_text("".join(f"{n},{'even' if i % 2 else 'odd'}\n" for i, n in enumerate(names)))
    assert main(["evaluate", path, "--labels", str(csv)]) == 0
    assert "12 shapes, 2 classes" in capsys.readouterr().out


@pytest.mark.parametrize(
    "case, message",
    [
        ("no names", "no row names beside it"),
        ("wrong size", "a (12, 12) matrix for 11 row names"),
        ("nan", "non-finite"),
        ("bad labels", "neither 'prefix', 'prefix:SEP' nor an existing CSV file"),
        ("not npy", "not a readable .npy matrix"),
    ],
)
def test_evaluate_command_errors(tmp_path, capsys, case, message):
    D, labels = clustered(2, classes=3, per_class=4)
    names = [f"c{c}-{i}.png" for i, c in enumerate(labels)]
    path = _write_matrix(
        tmp_path,
        np.where(np.eye(12, dtype=bool), D, np.nan) if case == "nan" else D,
        names[:-1] if case == "wrong size" else names,
    )
    args = ["evaluate", path]
    if case == "no names":
        (tmp_path / "D.names.txt").unlink()
    if case == "bad labels":
        args += ["--labels", "by-colour"]
    if case == "not npy":
        (tmp_path / "D.npy").write_text("not a matrix")
    assert main(args) == 2
    assert message in capsys.readouterr().err


@pytest.mark.slow
def test_matrix_then_evaluate_on_a_folder_named_by_class(tmp_path, capsys):
    # Built-in articulated classes, three random poses each, as PNG files named CLASS_K.png.
    arts = datasets.make_dataset(("human", "quadruped", "star"), 3, seed=5, size=120)
    folder = tmp_path / "shapes"
    folder.mkdir()
    for k, art in enumerate(arts):
        Image.fromarray(np.where(art.mask, 0, 255).astype(np.uint8)).save(
            folder / f"{art.class_name}_{k}.png"
        )
    out = tmp_path / "D.npy"
    assert (
        main(["matrix", str(folder), "--out", str(out), "--n-vertices", "400", "--n-samples", "30"])
        == 0
    )
    capsys.readouterr()
    assert main(["evaluate", str(out), "--json"]) == 0
    scores = json.loads(capsys.readouterr().out)
    assert scores["n"] == 9 and scores["classes"] == 3
    assert scores["nn"] == 1.0, scores
    assert (
        gj.metrics.bullseye(
            np.load(out), labels_from_names((tmp_path / "D.names.txt").read_text().split())
        )
        == scores["bulls_eye"]
    )
