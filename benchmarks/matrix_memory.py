"""Resident memory of ``pairwise_distances`` over a folder, phase by phase (a check, not a race).

    python benchmarks/matrix_memory.py DIR [--shapes 80] [--every 1] [--n-vertices 1000] [--n-samples 50]

Loads ``--shapes`` images of DIR (every ``--every``-th file, so several classes) as ``gmds-jax matrix`` does (a generator: each shape
prepared as it is read) and prints the resident memory (RSS) and its peak so far (sampled every
20 ms) after import, when all shapes are prepared, after they are stacked, and at the end.  Run
it twice: the first run also compiles (XLA's compiler needs several hundred MB for a while), the
second loads the programs from the persistent cache, as a user's second run does.  The memory
model: per shape ~V_pad² · 4 bytes of stacked geodesics (5.3 MB at 1000 vertices, padded to
1152) plus ~4 N · V · 4 bytes of sample columns; a prepared shape before stacking holds its
own unpadded copy; and a few hundred MB of compiled programs and batch temporaries.  Shapes
that need more than one block (1 GiB of stacks per block pair) are written to a temporary
folder as they are prepared and read back block by block ("stacks" counts the block stacks).
"""

from __future__ import annotations

import argparse
import threading
import time


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * 4096 / 2**20


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("folder")
    ap.add_argument("--shapes", type=int, default=80)
    ap.add_argument("--every", type=int, default=1, help="take every k-th file of the folder")
    ap.add_argument("--n-vertices", type=int, default=1000)
    ap.add_argument("--n-samples", type=int, default=50)
    args = ap.parse_args()
    peak = [0.0]

    def sample():
        while True:
            peak[0] = max(peak[0], rss_mb())
            time.sleep(0.02)

    threading.Thread(target=sample, daemon=True).start()
    print("| phase | RSS MB | peak so far MB |")
    print("|---|---:|---:|")

    def mark(phase):
        print(f"| {phase} | {rss_mb():.0f} | {max(peak[0], rss_mb()):.0f} |", flush=True)

    import gmds_jax as gj
    from gmds_jax import pairwise

    mark("import")
    stacks = [0]

    def stacking(stack):  # every stack of a block's shapes, as ``pairwise._matrix`` builds it
        def wrapped(*a, **k):
            if stacks[0] == 0:
                mark(f"{args.shapes} shapes prepared")
            out = stack(*a, **k)
            stacks[0] += 1
            if stacks[0] == 1:
                mark("first stack built")
            return out

        return wrapped

    # in memory (one block) or, beyond one block, spilled to a temporary folder and read back
    pairwise.stack_padded = stacking(pairwise.stack_padded)
    pairwise.stack_loaded = stacking(pairwise.stack_loaded)
    paths = gj.datasets.image_paths(args.folder)[:: args.every][: args.shapes]
    t0 = time.perf_counter()
    gj.pairwise_distances(
        (gj.load_shape(p, n_vertices=args.n_vertices) for p in paths),
        n_samples=args.n_samples,
        progress=False,
    )
    mark(f"matrix done ({time.perf_counter() - t0:.0f} s, {stacks[0]} stacks)")


if __name__ == "__main__":
    main()
