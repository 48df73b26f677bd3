"""Time per Pareto frontier of ``gj.partial_similarity``, for A/B runs across library versions.

    python benchmarks/partial_timing.py [--cases 3] [--seed 5] [--repeats 3] [--n-vertices 800]
    PYTHONPATH=/path/to/other/checkout python benchmarks/partial_timing.py   # the other version
    python benchmarks/partial_timing.py --save-masks cases.npz     # the cases' masks, for
    PYTHONPATH=/path/to/old python benchmarks/partial_timing.py --masks cases.npz  # versions
                                                                   # without datasets.part_cases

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
    ap.add_argument("--masks", help="time the (base, modified) masks of this .npz instead")
    ap.add_argument("--save-masks", help="write the cases' masks to this .npz (base0, mask0, ...)")
    args = ap.parse_args()
    print("library", gj.__file__)
    if args.masks:
        with np.load(args.masks) as z:
            masks = [(z[f"base{k}"], z[f"mask{k}"]) for k in range(len(z.files) // 2)]
    else:
        masks = [(c.base, c.mask) for c in datasets.part_cases(args.cases, seed=args.seed)]
    if args.save_masks:
        np.savez(args.save_masks, **{f"{name}{k}": m for k, pair in enumerate(masks)
                                     for name, m in zip(("base", "mask"), pair)})  # fmt: skip
    pairs = [
        (
            gj.load_shape(base, n_vertices=args.n_vertices),
            gj.load_shape(mask, n_vertices=args.n_vertices),
        )
        for base, mask in masks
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
