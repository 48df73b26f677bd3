"""GMDS solver options compared on the built-in articulated shapes: speed and minima found.

    python benchmarks/gh_options.py "" "hypotheses=2" "loss='l2'" "coarse_rounds=3" ...

Each argument is a set of ``GMDSOptions`` fields (Python keyword syntax; "" = the defaults).
Shapes: 5 classes × 4 poses (human, star, quadruped, tongs, snake; seed 0), 1000 vertices,
50 samples, all 190 pairs batched (compiled, warm).  Printed per setting: ms per pair; the mean
GH distance of same-class and of different-class pairs (lower = a better minimum: every value
is the distortion of actual maps); the largest same-class and smallest different-class value;
nearest-neighbour accuracy; and the correspondence error of the asymmetric quadruped pairs
against the ground truth (fraction of the diameter; symmetric classes are ambiguous, §5).
"""

from __future__ import annotations

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import gmds_jax as gj
from gmds_jax import datasets
from gmds_jax._jit import jit
from gmds_jax.pairwise import _group_stacks
from gmds_jax.problems import select
from gmds_jax.solvers.embedding import points_xy
from gmds_jax.solvers.gh import GMDSOptions, solve_gh

CLASSES = ("human", "star", "quadruped", "tongs", "snake")
CHUNK = 38


def main(settings: list[str]) -> None:
    arts = datasets.make_dataset(CLASSES, 4, seed=0)
    prepared = [gj.sampled(gj.load_shape(a.mask, n_vertices=1000), 50) for a in arts]
    stack = _group_stacks(prepared, spread=float("inf"))[0][0]  # one stack: one compile
    K = len(arts)
    pairs = np.array([(i, j) for i in range(K) for j in range(i + 1, K)])
    labels = np.array([a.class_name for a in arts])
    same = labels[pairs[:, 0]] == labels[pairs[:, 1]]
    print(
        "| options | ms/pair | same-class mean | different-class mean | max same | min different | NN | quadruped corr. error |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for setting in settings or [""]:
        opts = GMDSOptions(**eval(f"dict({setting})"))  # noqa: S307 - command-line options of a benchmark

        @jit
        def batch(ii, jj, opts=opts):
            def one(i, j):
                A, B = select(stack, i), select(stack, j)
                sol = solve_gh(A, B, opts)
                return sol.distance, points_xy(B, sol.f)

            return jax.vmap(one)(ii, jj)

        def run():
            out = [
                batch(jnp.asarray(pairs[k : k + CHUNK, 0]), jnp.asarray(pairs[k : k + CHUNK, 1]))
                for k in range(0, len(pairs), CHUNK)
            ]
            return jax.block_until_ready(out)

        run()  # compile
        t0 = time.perf_counter()
        out = run()
        ms = (time.perf_counter() - t0) / len(pairs) * 1e3
        d = np.concatenate([np.asarray(o[0]) for o in out])
        mapped = np.concatenate([np.asarray(o[1]) for o in out])
        D = np.zeros((K, K))
        D[pairs[:, 0], pairs[:, 1]] = d
        D += D.T
        nn = gj.metrics.nearest_neighbor_accuracy(D, labels)
        errs = []
        for k, (i, j) in enumerate(pairs):
            if same[k] and labels[i] == "quadruped":
                pa = np.asarray(prepared[i].vertices[prepared[i].samples])
                truth = datasets.correspondence(arts[i], arts[j], pa)
                errs.append(
                    gj.metrics.correspondence_error(mapped[k], truth, prepared[j].diameter).mean()
                )
        print(
            f"| {setting or 'defaults'} | {ms:.1f} | {d[same].mean():.3f} | {d[~same].mean():.2f} | {d[same].max():.2f} | "
            f"{d[~same].min():.2f} | {nn:.2f} | {np.mean(errs):.3f} |",
            flush=True,
        )


if __name__ == "__main__":
    main(sys.argv[1:])
