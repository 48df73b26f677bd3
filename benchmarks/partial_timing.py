"""Time per Pareto frontier of ``gj.partial_similarity``, for A/B runs across library versions.

    python benchmarks/partial_timing.py [--cases 3] [--seed 5] [--repeats 3] [--n-vertices 800]
    PYTHONPATH=/path/to/other/checkout python benchmarks/partial_timing.py   # the other version

Pairs: the unmodified and the modified silhouette of ``datasets.part_cases(cases, seed)``, the
default 9 λ values and 50 samples.  Prints the first call (trace, compilation and solve: run
with ``GMDS_JAX_COMPILATION_CACHE=off`` to time compilation) and the warm median over
``--repeats`` calls per case.  No peer here: ``benchmarks/partial.py`` compares with POT.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import gmds_jax as gj
from gmds_jax import datasets


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--cases", type=int, default=3)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--n-vertices", type=int, default=800)
    args = ap.parse_args()
    print("library", gj.__file__)
    pairs = [
        (
            gj.load_shape(c.base, n_vertices=args.n_vertices),
            gj.load_shape(c.mask, n_vertices=args.n_vertices),
        )
        for c in datasets.part_cases(args.cases, seed=args.seed)
    ]
    t0 = time.perf_counter()
    gj.partial_similarity(*pairs[0]).salukwadze.block_until_ready()
    first = time.perf_counter() - t0
    warm = []
    for a, b in pairs:
        gj.partial_similarity(a, b).salukwadze.block_until_ready()  # its size bucket compiled
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            gj.partial_similarity(a, b).salukwadze.block_until_ready()
            warm.append(time.perf_counter() - t0)
    print(
        f"first call {first:.1f} s; warm median {np.median(warm):.2f} s per frontier (n={len(warm)})"
    )


if __name__ == "__main__":
    main()
