"""Shared timing helper of the benchmarks."""

from __future__ import annotations

import time

import numpy as np


def median_time(fn, repeats: int, *, warmup: bool = True) -> float:
    """Median wall time (s) of ``repeats`` calls of ``fn`` (after one untimed call when ``warmup``)."""
    if warmup:
        fn()  # compile / warm up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))
