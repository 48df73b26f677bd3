"""Gromov-Hausdorff pairs per second on an accelerator: batched GMDS (gmds_jax) vs OTT-JAX's
entropic Gromov-Wasserstein, on the same device, in the same run.

    python benchmarks/gpu.py [--n-samples 50 100 200] [--batch-sizes 16 64 256 1024]
                             [--pairs 1024] [--n-vertices 600] [--repeats 3] [--quick]

Shapes: the built-in articulated silhouettes (5 classes × 4 poses, seed 0) at ``--n-vertices``,
unit area, one padded stack (one compile per (N, batch size)).  For each N and batch size:

* gmds_jax: ``pairwise._gh_chunk`` (the solver ``pairwise_distances`` runs), jitted, vmapped
  over the batch, geodesics read in place from the stack; warm, median of ``--repeats``;
* OTT-JAX: ``GromovWasserstein`` (entropic, ε = 5e-3 relative to the mean cost, Sinkhorn
  inner solver) on the same N-sample geodesic matrices with the Voronoi measures as weights,
  ``jax.jit(jax.vmap(...))`` over the same batch of pairs, warm, median of ``--repeats``.

Batch sizes that do not fit the device's memory are reported as "out of memory" and the
larger ones skipped.  No host callbacks run in either hot loop.  The first table row of
each N states the device; on a CPU the script runs too (use ``--quick``), so it can be checked
before a GPU is at hand.  Needs the ``[bench]`` extra (ott-jax).
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import gmds_jax as gj
from gmds_jax.distances import gmds_options
from gmds_jax.pairwise import _gh_chunk, _group_stacks, prepare_shapes

CLASSES = ("human", "quadruped", "star", "tongs", "snake")


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _ott_batch_solver():
    from ott.geometry import geometry
    from ott.problems.quadratic import quadratic_problem
    from ott.solvers.linear import sinkhorn
    from ott.solvers.quadratic import gromov_wasserstein

    solver = gromov_wasserstein.GromovWasserstein(
        sinkhorn.Sinkhorn(), epsilon=5e-3, relative_epsilon="mean", max_iterations=20
    )

    def one(ca, cb, a, b):
        problem = quadratic_problem.QuadraticProblem(
            geometry.Geometry(cost_matrix=ca), geometry.Geometry(cost_matrix=cb), a=a, b=b
        )
        return solver(problem).reg_gw_cost

    return jax.jit(jax.vmap(one))


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--n-samples", type=int, nargs="+", default=[50, 100, 200])
    ap.add_argument("--batch-sizes", type=int, nargs="+", default=[16, 64, 256, 1024])
    ap.add_argument(
        "--pairs",
        type=int,
        default=1024,
        help="pairs timed per (N, batch size); at least one batch",
    )
    ap.add_argument("--n-vertices", type=int, default=600)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument(
        "--quick",
        action="store_true",
        help="small settings for a check on a CPU (N = 25, batches 4 and 8)",
    )
    args = ap.parse_args()
    if args.quick:
        args.n_samples, args.batch_sizes, args.pairs, args.n_vertices, args.repeats = (
            [25],
            [4, 8],
            8,
            300,
            1,
        )

    device = jax.devices()[0]
    data = gj.datasets.make_dataset(CLASSES, 4, seed=0)
    shapes = [gj.load_shape(s.mask, n_vertices=args.n_vertices) for s in data]
    K = len(shapes)
    iu, ju = np.triu_indices(K, 1)
    opts = gmds_options("linf")
    ott_solve = _ott_batch_solver()
    print(
        f"device: {device.device_kind} ({jax.default_backend()}), {jax.device_count()} device(s); {K} built-in shapes, ~{args.n_vertices} vertices\n"
    )
    print(
        "| N | batch | GMDS pairs/s | OTT-JAX entropic GW pairs/s | GMDS ÷ OTT | GMDS compile s |"
    )
    print("|---:|---:|---:|---:|---:|---:|")
    for N in args.n_samples:
        prepared = prepare_shapes(shapes, N, "area")
        Cs = jnp.stack([x.sample_geodesics() for x in prepared])
        ws = jnp.stack([x.measure / jnp.sum(x.measure) for x in prepared])
        stack = _group_stacks(prepared, spread=float("inf"))[0][0]
        for batch in args.batch_sizes:
            n_batches = max(1, args.pairs // batch)
            rng = np.random.default_rng(batch)
            sel = [rng.integers(0, len(iu), batch) for _ in range(n_batches)]
            chunks = [(jnp.asarray(iu[s]), jnp.asarray(ju[s])) for s in sel]
            try:
                t0 = time.perf_counter()
                jax.block_until_ready(_gh_chunk(stack, stack, *chunks[0], opts))
                compile_s = time.perf_counter() - t0
                t_gmds = _median_time(
                    lambda: [_gh_chunk(stack, stack, a, b, opts) for a, b in chunks], args.repeats
                )
                ott_args = [(Cs[a], Cs[b], ws[a], ws[b]) for a, b in chunks]
                jax.block_until_ready(ott_solve(*ott_args[0]))
                t_ott = _median_time(lambda: [ott_solve(*x) for x in ott_args], args.repeats)
            except Exception as err:  # noqa: BLE001 - report and stop growing the batch
                if "RESOURCE_EXHAUSTED" in str(err) or "out of memory" in str(err).lower():
                    print(f"| {N} | {batch} | out of memory | | | |")
                    break
                raise
            pairs = batch * n_batches
            g, o = pairs / t_gmds, pairs / t_ott
            print(
                f"| {N} | {batch} | {g:,.0f} | {o:,.0f} | {g / o:.2f} | {compile_s - t_gmds / n_batches:.1f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
