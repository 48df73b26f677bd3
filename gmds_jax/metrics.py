"""Retrieval and correspondence scores."""

from __future__ import annotations

import numpy as np

__all__ = ["nearest_neighbor_accuracy", "top_k_counts", "bullseye", "correspondence_error"]


def _check(D, labels):
    D = np.asarray(D, dtype=np.float64)
    labels = np.asarray(labels)
    if D.ndim != 2 or D.shape[0] != D.shape[1] or D.shape[0] != len(labels):
        raise ValueError(f"need a square (K, K) matrix and K labels, got {D.shape} and {len(labels)}")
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


def correspondence_error(mapped, truth, diameter) -> np.ndarray:
    """(n,) distances between mapped and true points as fractions of ``diameter``."""
    mapped, truth = np.asarray(mapped, np.float64), np.asarray(truth, np.float64)
    if mapped.shape != truth.shape:
        raise ValueError(f"mapped {mapped.shape} and true {truth.shape} points differ in shape")
    return np.linalg.norm(mapped - truth, axis=-1) / float(diameter)
