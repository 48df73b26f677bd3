"""Retrieval and correspondence scores, and class labels from file names."""

from __future__ import annotations

import csv
import os
import re

import numpy as np

__all__ = [
    "nearest_neighbor_accuracy", "top_k_counts", "rank_counts", "bullseye", "precision_recall", "nearest_neighbor_confusion",
    "evaluate", "labels_from_names", "read_labels", "correspondence_error",
]  # fmt: skip


def _check(D, labels):
    D = np.asarray(D, dtype=np.float64)
    labels = np.asarray(labels)
    if labels.ndim != 1:
        raise ValueError(f"labels must be a sequence of K labels, one per row, got {labels!r}")
    if D.ndim != 2 or D.shape[0] != D.shape[1] or D.shape[0] != len(labels):
        raise ValueError(
            f"need a square (K, K) matrix and K labels, got {D.shape} and {len(labels)}"
        )
    if not np.all(np.isfinite(D)):
        raise ValueError("the distance matrix has non-finite entries")
    return D, labels


def _ranking(D):
    """(K, K-1) other shapes of each row, nearest first (ties broken by index)."""
    K = D.shape[0]
    order = np.argsort(D + np.diag(np.full(K, np.inf)), axis=1, kind="stable")
    return order[:, : K - 1]


def top_k_counts(D, labels, k: int) -> np.ndarray:
    """(K,) how many of each shape's k nearest others share its label."""
    D, labels = _check(D, labels)
    rank = _ranking(D)[:, :k]
    return np.sum(labels[rank] == labels[:, None], axis=1)


def nearest_neighbor_accuracy(D, labels) -> float:
    """Fraction of shapes whose nearest other shape has the same label."""
    return float(np.mean(top_k_counts(D, labels, 1)))


def bullseye(D, labels) -> float:
    """Bull's eye score: same-label shapes among the 2·(class size) nearest (the query
    counts itself, as in the MPEG-7 protocol), over all same-label shapes."""
    D, labels = _check(D, labels)
    _, inverse, counts = np.unique(labels, return_inverse=True, return_counts=True)
    size = counts[inverse]
    rank = _ranking(D)
    hits = [1 + np.sum(labels[rank[q, : 2 * size[q] - 1]] == labels[q]) for q in range(len(labels))]
    return float(np.sum(hits) / np.sum(size))


def rank_counts(D, labels, ranks: int = 10) -> np.ndarray:
    """(ranks,) Kimia/Ling-style top-k table: for r = 1..ranks, how many queries have a shape
    of their own label as their r-th nearest other shape."""
    D, labels = _check(D, labels)
    ranks = min(int(ranks), D.shape[0] - 1)
    rank = _ranking(D)[:, :ranks]
    return np.sum(labels[rank] == labels[:, None], axis=0)


def precision_recall(D, labels) -> tuple[np.ndarray, np.ndarray, float]:
    """Retrieval precision at the 11 standard recall levels 0, 0.1, ..., 1 (interpolated: the
    best precision at that recall or beyond), averaged over the queries whose label has other
    shapes; and the mean average precision.  Returns (recall (11,), precision (11,), mAP)."""
    D, labels = _check(D, labels)
    rank = _ranking(D)
    hits = labels[rank] == labels[:, None]  # (K, K-1) the k-th retrieved shape shares the label
    relevant = hits.sum(1)
    queries = relevant > 0
    if not np.any(queries):
        raise ValueError(
            "every shape has a label of its own: no retrieval to score (check the labels)"
        )
    hits, relevant = hits[queries], relevant[queries]
    found = np.cumsum(hits, 1)
    precision = found / np.arange(1, hits.shape[1] + 1)
    recall = found / relevant[:, None]
    levels = np.round(np.linspace(0.0, 1.0, 11), 1)
    # interpolated precision: the best precision at any recall >= the level
    best_beyond = np.maximum.accumulate(precision[:, ::-1], axis=1)[:, ::-1]
    first = np.array([[np.searchsorted(r, level, side="left") for level in levels] for r in recall])
    curve = np.take_along_axis(best_beyond, np.minimum(first, hits.shape[1] - 1), 1).mean(0)
    average_precision = np.sum(precision * hits, 1) / relevant
    return levels, curve, float(average_precision.mean())


def nearest_neighbor_confusion(D, labels) -> tuple[np.ndarray, np.ndarray]:
    """(classes (C,), counts (C, C)): row c counts the labels of the nearest other shape of
    the queries labelled c."""
    D, labels = _check(D, labels)
    classes, index = np.unique(labels, return_inverse=True)
    nearest = _ranking(D)[:, 0]
    counts = np.zeros((len(classes), len(classes)), int)
    np.add.at(counts, (index, index[nearest]), 1)
    return classes, counts


def evaluate(D, labels, *, ranks: int = 10) -> dict:
    """Retrieval scores of a distance matrix D (K, K) against class ``labels`` (K,).

    Returns a JSON-ready dict: ``nn`` (nearest-neighbour accuracy), ``top_k`` (``rank_counts``:
    for r = 1..ranks, the queries whose r-th nearest shape shares their label), ``bulls_eye``
    (MPEG-7 bull's eye), ``mean_average_precision``, ``precision_recall`` (``recall`` and
    ``precision`` at the 11 standard levels), ``n`` (shapes), ``classes``.
    """
    D, labels = _check(D, labels)
    if D.shape[0] < 2:
        raise ValueError("need at least two shapes to evaluate retrieval")
    recall, precision, mean_ap = precision_recall(D, labels)
    return {
        "nn": nearest_neighbor_accuracy(D, labels),
        "top_k": [int(c) for c in rank_counts(D, labels, ranks)],
        "bulls_eye": bullseye(D, labels),
        "mean_average_precision": mean_ap,
        "precision_recall": {
            "recall": [float(r) for r in recall],
            "precision": [float(p) for p in precision],
        },
        "n": int(D.shape[0]),
        "classes": int(len(np.unique(labels))),
    }


_IMAGE_SUFFIX = re.compile(r"\.(png|gif|bmp|pgm|ppm|pbm|pnm|jpe?g|tiff?|webp)$", re.IGNORECASE)


def _stem(name: str) -> str:
    """A file name without its folder and image extensions (``obj10_1.pgm.png`` → ``obj10_1``)."""
    stem = os.path.basename(name.strip())
    while _IMAGE_SUFFIX.search(stem):
        stem = _IMAGE_SUFFIX.sub("", stem)
    return stem


def labels_from_names(names, separator: str | None = None) -> list[str]:
    """Class labels from file names: the part of the name (without folder and image
    extensions) before the last ``separator``; by default before the last ``-`` or ``_``,
    or, with neither, before the trailing digits (``apple-1.gif`` → apple, ``obj10_1.png`` →
    obj10, ``centaur2.png`` → centaur)."""
    labels = []
    for name in names:
        stem = _stem(name)
        if separator is not None:
            label = stem.rpartition(separator)[0]
        elif re.search(r"[-_]", stem):
            label = re.split(r"[-_](?=[^-_]*$)", stem)[0]
        else:
            label = re.sub(r"\d+$", "", stem)
        if not label:
            rule = (
                f"before the last {separator!r}"
                if separator is not None
                else "before the last '-', '_' or digit run"
            )
            raise ValueError(
                f"cannot read a class label from {name!r} (the part {rule} is empty); give the labels in a CSV file"
            )
        labels.append(label)
    return labels


def read_labels(path: str | os.PathLike, names) -> list[str]:
    """Labels of ``names`` from a CSV file of ``name,label`` rows (a header row is allowed;
    names match with or without folder and image extension)."""
    table = {}
    with open(path, newline="") as fh:
        for row in csv.reader(fh):
            if not row or not row[0].strip() or row[0].lstrip().startswith("#"):
                continue
            if len(row) < 2:
                raise ValueError(f"{path}: each row needs a name and a label, got {row!r}")
            table[_stem(row[0])] = row[1].strip()
    missing = [n for n in names if _stem(n) not in table]
    if missing:
        raise ValueError(
            f"{path}: no label for {len(missing)} of {len(names)} shapes, e.g. {missing[0]!r}"
        )
    return [table[_stem(n)] for n in names]


def correspondence_error(mapped, truth, diameter) -> np.ndarray:
    """(n,) distances between mapped and true points as fractions of ``diameter``."""
    mapped, truth = np.asarray(mapped, np.float64), np.asarray(truth, np.float64)
    if mapped.shape != truth.shape:
        raise ValueError(f"mapped {mapped.shape} and true {truth.shape} points differ in shape")
    return np.linalg.norm(mapped - truth, axis=-1) / float(diameter)
