"""Shared timing helper of the benchmarks."""

from __future__ import annotations

import time

import numpy as np


def median_time(fn, repeats: int, *, warmup: bool = True) -> float:
    """Median wall time (s) of ``repeats`` calls of ``fn`` (after one untimed call when ``warmup``)."""
    if warmup:
        fn()  # compile / warm up
    return alternated_median_times([fn], repeats)[0]


def alternated_median_times(fns, repeats: int) -> list[float]:
    """Median wall times (s) of ``repeats`` calls of each of ``fns`` (compiled already), the
    calls alternated round by round (forward, then backward order), so that a machine whose
    speed drifts within a run slows all of them alike."""
    times = [[] for _ in fns]
    for r in range(repeats):
        order = range(len(fns)) if r % 2 == 0 else reversed(range(len(fns)))
        for k in order:
            t0 = time.perf_counter()
            fns[k]()
            times[k].append(time.perf_counter() - t0)
    return [float(np.median(t)) for t in times]
