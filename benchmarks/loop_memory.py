"""Memory of a long loop of single-pair calls on shapes of many sizes (a check, not a race).

    python benchmarks/loop_memory.py [--calls 1000] [--shapes 40] [--n-samples 20]

A user's loop ``for a, b in pairs: gj.gromov_hausdorff(a, b)`` over shapes of varied sizes used
to compile one program per pair of size buckets and keep them all: memory grew until LLVM
could not allocate any more.  Here: ``--shapes`` built-in silhouettes (6 classes, random
poses) meshed at sizes spread over 120-480 vertices, then ``--calls`` calls on random pairs.
Printed every tenth of the way: the resident memory (RSS), the compiled solver programs held
in memory (``gmds_jax._jit.programs_in_memory``, bounded by ``MAX_PROGRAMS``) and the calls per
second.  The RSS should level off once every size bucket has been seen.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import gmds_jax as gj
from gmds_jax import _jit


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * 4096 / 2**20


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--calls", type=int, default=1000)
    ap.add_argument("--shapes", type=int, default=40)
    ap.add_argument("--n-samples", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    classes = gj.datasets.CLASSES
    shapes = []
    for k in range(args.shapes):
        art = gj.datasets.articulated_shape(
            classes[k % len(classes)], seed=int(rng.integers(1 << 30))
        )
        shapes.append(gj.load_shape(art.mask, n_vertices=int(rng.integers(120, 480))))
    sizes = sorted(s.n_vertices for s in shapes)
    print(
        f"{len(shapes)} shapes, {sizes[0]}-{sizes[-1]} vertices; {args.calls} gromov_hausdorff calls, N = {args.n_samples}; MAX_PROGRAMS = {_jit.MAX_PROGRAMS}"
    )
    print("| calls | RSS MB | programs in memory | calls/s (last tenth) |")
    print("|---:|---:|---:|---:|")
    t0, done = time.perf_counter(), 0
    for k in range(1, args.calls + 1):
        i, j = rng.choice(len(shapes), 2, replace=False)
        gj.gromov_hausdorff(shapes[i], shapes[j], n_samples=args.n_samples)
        if k % max(1, args.calls // 10) == 0:
            t1 = time.perf_counter()
            print(
                f"| {k} | {rss_mb():.0f} | {_jit.programs_in_memory()} | {(k - done) / (t1 - t0):.1f} |",
                flush=True,
            )
            t0, done = t1, k


if __name__ == "__main__":
    main()
