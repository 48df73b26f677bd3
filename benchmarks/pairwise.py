"""Gromov-Hausdorff pairs per second: batched GMDS (gmds_jax) vs POT's exact Gromov-Wasserstein.

    python benchmarks/pairwise.py [--n-samples 25 50 100 200] [--pairs 64] [--pairs-large 8]
                                  [--batch-size 16] [--batch-sizes 1 8 32] [--repeats 3] [--quality-n 50]
                                  [--matrix-folder DIR [--matrix-shapes 30] [--matrix-vertices 1000]
                                   [--matrix-samplings K] [--matrix-options "--distance lp --p 1"]
                                   [--matrix-only]]

Shapes: the built-in articulated silhouettes (5 classes × 4 poses, seed 0) at ``--n-vertices``,
unit-area normalised as in ``pairwise_distances``.  The same random pairs are solved by
  * gmds_jax: ``pairwise._gh_chunk`` (jitted, vmapped over ``--batch-size`` pairs; all shapes
    padded to one size, so one compile per (N, batch size)); compiled and warm, median of
    ``--repeats``; one chunk at a time (the main ratio), and also two chunks at a time from
    two host threads, as ``pairwise_distances`` does on a multi-core CPU ("2 threads");
  * POT: ``ot.gromov.gromov_wasserstein`` (square loss) looped over the pairs, on the same
    N-sample geodesic matrices with the Voronoi measures as weights; median of ``--repeats``
    (one pair at a time, as POT offers it).
Quality, on the same objective: the GH distortion ½·max{dis f, dis g, dis(f, g)}.  gmds_jax
reports it for its maps (points anywhere on the meshes, interpolated distances); POT's
coupling T is turned into maps f = argmax of each row, g = argmax of each column (sample to
sample) and their distortion is evaluated on the sample matrices.  "within 5 %" = how often a
method's value is ≤ 1.05 × the smaller of the two for that pair (lower is better).
N ≥ 100 uses ``--pairs-large`` pairs.  Then the same quality over every pair of the 20 shapes
(190) at N = 50 (``--quality-n``; 0 skips it): 32 pairs leave "within 5 %" a few pairs' noise
(one pair is 3 %).  Then time per pair vs batch size at N = 50 (the batch sizes timed alternately).

With ``--matrix-folder`` (e.g. ../shared/data/tari1000), what a user waits for: the whole
``gmds-jax matrix`` command on the first ``--matrix-shapes`` images of the folder (every
k-th file, so several classes), in fresh processes, first with an empty compilation cache
(cold: everything compiles, meshes and computes geodesics, with empty compilation, mesh and
prepared-shape caches of its own) and then again (warm: compiled programs and prepared shapes
come from those caches), with each run's wall time and peak RSS (the child's ``ru_maxrss``); against POT's exact
GW over all pairs of the same 50-sample unit-area geodesic matrices (its solve time only:
meshing and geodesics not counted for POT).  ``--matrix-samplings K`` runs the command with
``--samplings K`` and gives POT the same K sample sets (K solves per pair, times summed);
``--matrix-options`` are further options of the command (one string); ``--matrix-only`` skips
the throughput tables.
"""

from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np
import ot
from _timing import alternated_median_times, median_time

import gmds_jax as gj
from gmds_jax.distances import gmds_options
from gmds_jax.pairwise import _gh_chunk, _group_stacks, prepare_shapes

CLASSES = ("human", "quadruped", "star", "tongs", "snake")


def padded_stack(prepared):
    """All shapes in one padded stack (one compile), as ``pairwise_distances`` groups them."""
    return _group_stacks(prepared, spread=float("inf"))[0][0]


def gmds_runner(stack, ia, ib, batch, opts, threads=1):
    chunks = []
    for k in range(0, len(ia), batch):
        a, b = ia[k : k + batch], ib[k : k + batch]
        n = len(a)
        if n < batch:  # pad by repeating the last pair: one compile per batch size
            a = np.concatenate([a, np.full(batch - n, a[-1])])
            b = np.concatenate([b, np.full(batch - n, b[-1])])
        chunks.append((n, jnp.asarray(a), jnp.asarray(b)))

    def solve(chunk):
        n, a, b = chunk
        return np.asarray(_gh_chunk(stack, stack, a, b, opts))[:n, 0]  # (n, 1): values=("linf",)

    def run():
        if threads == 1:
            return np.concatenate([solve(c) for c in chunks])
        with ThreadPoolExecutor(max_workers=threads) as pool:  # as pairwise_distances(threads=...)
            return np.concatenate(list(pool.map(solve, chunks)))

    return run


def discrete_gh(DA, DB, f, g):
    """½ max distortion of sample maps f: A → B, g: B → A (index arrays)."""
    dis_f = np.max(np.abs(DA - DB[np.ix_(f, f)]))
    dis_g = np.max(np.abs(DB - DA[np.ix_(g, g)]))
    dis_fg = np.max(np.abs(DA[:, g] - DB[f, :]))  # d_A(s_i, g(q_k)) − d_B(f(s_i), q_k)
    return 0.5 * max(dis_f, dis_g, dis_fg)


def pot_runner(Cs, ps, ia, ib):
    def run():
        out = []
        for i, j in zip(ia, ib):
            T, log = ot.gromov.gromov_wasserstein(
                Cs[i], Cs[j], ps[i], ps[j], loss_fun="square_loss", log=True
            )
            out.append((T, log["gw_dist"]))
        return out

    return run


def quality(d_gmds, d_pot) -> dict:
    """The quality columns of two methods' GH values on the same pairs (lower is better)."""
    best = np.minimum(d_gmds, d_pot)
    return dict(
        ok_gmds=np.mean(d_gmds <= 1.05 * best),
        ok_pot=np.mean(d_pot <= 1.05 * best),
        wins=np.mean(d_gmds < d_pot),
        median_gmds=np.median(d_gmds),
        median_pot=np.median(d_pot),
    )


def pot_values(Cs, ps, ia, ib):
    """GH distortion of POT's couplings as maps (row / column argmax), and the couplings."""
    pot = pot_runner(Cs, ps, ia, ib)()
    d = np.array(
        [discrete_gh(Cs[i], Cs[j], T.argmax(1), T.argmax(0)) for (T, _), i, j in zip(pot, ia, ib)]
    )
    return d, pot


def whole_matrix(
    folder: str, n_shapes: int, n_vertices: int, repeats: int, samplings: int = 1, options=()
) -> None:
    """``gmds-jax matrix`` in fresh processes (cold, then warm caches) against POT (on the same
    ``samplings`` sample sets)."""
    extra = [*(["--samplings", str(samplings)] if samplings > 1 else []), *options]
    paths = gj.datasets.image_paths(folder)
    step = max(1, len(paths) // n_shapes)
    chosen = paths[::step][:n_shapes]
    with tempfile.TemporaryDirectory() as tmp:
        sub = os.path.join(tmp, "shapes")
        os.makedirs(sub)
        for p in chosen:
            os.symlink(os.path.abspath(p), os.path.join(sub, os.path.basename(p)))
        env = {
            **os.environ,
            "GMDS_JAX_COMPILATION_CACHE": os.path.join(tmp, "xla"),
            "GMDS_JAX_MESH_CACHE": os.path.join(tmp, "meshes"),
            "GMDS_JAX_SHAPE_CACHE": os.path.join(tmp, "prepared"),
            "MPLBACKEND": "Agg",
        }
        env.pop("JAX_COMPILATION_CACHE_DIR", None)
        # The command, in a fresh interpreter that reports its own peak RSS (kB) when done.
        runner = (
            "import resource, sys; from gmds_jax.cli import main\n"
            "code = main(sys.argv[1:])\n"
            "print('peak_rss_kb', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)\n"
            "sys.exit(code)\n"
        )
        runs = []
        for label in ("cold cache", *["warm cache"] * repeats):
            cmd = [
                sys.executable,
                "-c",
                runner,
                "matrix",
                sub,
                "--out",
                os.path.join(tmp, "D.npy"),
                "--n-vertices",
                str(n_vertices),
                *extra,
            ]
            t0 = time.perf_counter()
            out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True)
            peak = int(out.stderr.rsplit("peak_rss_kb", 1)[1].split()[0])
            runs.append((label, time.perf_counter() - t0, peak))
        cold, warm = runs[0], runs[1:]
        rows = [
            cold,
            (
                "warm cache (median of %d)" % len(warm),
                float(np.median([t for _, t, _ in warm])),
                max(p for *_, p in warm),
            ),
        ]
        shapes = [gj.load_shape(p, n_vertices=n_vertices) for p in chosen]
        iu, ju = np.triu_indices(len(shapes), 1)
        t_pot = 0.0
        for k in range(samplings):
            prepared = prepare_shapes(shapes, 50, "area", sampling=k)
            Cs = [np.asarray(x.sample_geodesics(), np.float64) for x in prepared]
            ps = [np.asarray(x.measure, np.float64) / float(np.sum(x.measure)) for x in prepared]
            t_pot += median_time(pot_runner(Cs, ps, iu, ju), repeats, warmup=False)
    print(
        f"\n### Whole `gmds-jax matrix {' '.join(extra)}` ({len(chosen)} shapes of {folder}, {len(iu)} pairs, ~{n_vertices} vertices, 50 samples)\n"
    )
    print("| run | wall s | peak RSS MB | POT exact GW on the same samples s | GMDS ÷ POT (time) |")
    print("|---|---|---|---|---|")
    for label, t, peak in rows:
        print(f"| {label} | {t:.1f} | {peak / 1024:.0f} | {t_pot:.2f} | {t_pot / t:.3f} |")


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--n-samples", type=int, nargs="+", default=[25, 50, 100, 200])
    ap.add_argument("--pairs", type=int, default=64)
    ap.add_argument("--pairs-large", type=int, default=8, help="pairs for N >= 100")
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 8, 32])
    ap.add_argument("--n-vertices", type=int, default=600)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--quality-n", type=int, default=50, help="N of the all-pairs quality table (0: none)"
    )
    ap.add_argument(
        "--matrix-folder",
        default=None,
        help="also time whole `gmds-jax matrix` runs on this folder of images",
    )
    ap.add_argument("--matrix-shapes", type=int, default=30)
    ap.add_argument("--matrix-vertices", type=int, default=1000)
    ap.add_argument(
        "--matrix-samplings", type=int, default=1,
        help="the command with --samplings K; POT on the same K sample sets",
    )  # fmt: skip
    ap.add_argument(
        "--matrix-options", default="",
        help='further options of the command, one string (e.g. "--distance lp --p 1")',
    )  # fmt: skip
    ap.add_argument("--matrix-only", action="store_true", help="only the whole-matrix runs")
    args = ap.parse_args()

    def whole():
        whole_matrix(
            args.matrix_folder, args.matrix_shapes, args.matrix_vertices, args.repeats,
            args.matrix_samplings, shlex.split(args.matrix_options),
        )  # fmt: skip

    if args.matrix_only:
        if not args.matrix_folder:
            ap.error("--matrix-only needs --matrix-folder")
        whole()
        return

    data = gj.datasets.make_dataset(CLASSES, 4, seed=0)
    shapes = [gj.load_shape(s.mask, n_vertices=args.n_vertices) for s in data]
    K = len(shapes)
    iu, ju = np.triu_indices(K, 1)
    order = np.random.default_rng(args.seed).permutation(len(iu))
    opts = gmds_options("linf")
    print(
        f"{K} built-in shapes ({', '.join(CLASSES)} × 4), ~{args.n_vertices} vertices; CPU: {jax.devices()[0]}, "
        f"{jax.device_count()} device(s); POT {ot.__version__}; GMDS batch {args.batch_size}"
    )

    results, all_pairs = [], None
    for N in args.n_samples:
        P = args.pairs if N < 100 else min(args.pairs, args.pairs_large)
        sel = order[:P]
        ia, ib = iu[sel], ju[sel]
        prepared = prepare_shapes(shapes, N, "area")
        stack = padded_stack(prepared)
        run = gmds_runner(stack, ia, ib, min(args.batch_size, P), opts)
        t0 = time.perf_counter()
        d_gmds = run()
        t_first = time.perf_counter() - t0
        t_gmds = median_time(run, args.repeats, warmup=False)
        run2 = gmds_runner(stack, ia, ib, min(args.batch_size, P), opts, threads=2)
        t_gmds2 = median_time(run2, args.repeats, warmup=True)
        Cs = [np.asarray(x.sample_geodesics(), np.float64) for x in prepared]
        ps = [np.asarray(x.measure, np.float64) / float(np.sum(x.measure)) for x in prepared]
        d_pot, pot = pot_values(Cs, ps, ia, ib)
        t_pot = median_time(pot_runner(Cs, ps, ia, ib), args.repeats, warmup=False)
        results.append(
            dict(
                N=N,
                P=P,
                t_gmds=t_gmds,
                t_gmds2=t_gmds2,
                t_first=t_first,
                t_pot=t_pot,
                gw=np.array([g for _, g in pot]),
                **quality(d_gmds, d_pot),
            )
        )
        if N == args.quality_n:  # every pair, on the program compiled above
            d_all = gmds_runner(stack, iu, ju, min(args.batch_size, P), opts)()
            all_pairs = quality(d_all, pot_values(Cs, ps, iu, ju)[0])
        print(
            f"  N={N}: {P} pairs done (first GMDS call incl. compile {t_first:.1f} s)", flush=True
        )

    print("\n### Throughput and quality (GH distortion ½·max dis, lower is better)\n")
    print(
        "| N | pairs | GMDS pairs/s | POT GW pairs/s | ratio GMDS ÷ POT | ratio, GMDS 2 threads | GMDS ms/pair | POT ms/pair "
        "| GMDS compile s | median GH GMDS | median GH POT-map | GMDS within 5 % | POT within 5 % | GMDS < POT |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        g, p = r["P"] / r["t_gmds"], r["P"] / r["t_pot"]
        print(
            f"| {r['N']} | {r['P']} | {g:.2f} | {p:.2f} | {g / p:.3f} | {r['t_pot'] / r['t_gmds2']:.3f} | {1e3 * r['t_gmds'] / r['P']:.1f} | "
            f"{1e3 * r['t_pot'] / r['P']:.1f} | {r['t_first'] - r['t_gmds']:.1f} | {r['median_gmds']:.4f} | "
            f"{r['median_pot']:.4f} | {100 * r['ok_gmds']:.0f} % | {100 * r['ok_pot']:.0f} % | "
            f"{100 * r['wins']:.0f} % |"
        )
    if all_pairs is not None:
        q = all_pairs
        print(f"\n### Quality over all {len(iu)} pairs, N = {args.quality_n}\n")
        print(
            "| median GH GMDS | median GH POT-map | GMDS within 5 % | POT within 5 % | GMDS < POT |"
        )
        print("|---|---|---|---|---|")
        print(
            f"| {q['median_gmds']:.4f} | {q['median_pot']:.4f} | {100 * q['ok_gmds']:.1f} % | "
            f"{100 * q['ok_pot']:.1f} % | {100 * q['wins']:.1f} % |"
        )

    # time per pair vs batch size (N = 50, or the first N given)
    N = 50 if 50 in args.n_samples else args.n_samples[0]
    prepared = prepare_shapes(shapes, N, "area")
    stack = padded_stack(prepared)
    runs, firsts, counts = [], [], []
    for b in args.batch_sizes:
        P = max(b, min(args.pairs, 2 * b if b >= 8 else 8))
        sel = order[:P]
        runs.append(gmds_runner(stack, iu[sel], ju[sel], b, opts))
        t0 = time.perf_counter()
        runs[-1]()
        firsts.append(time.perf_counter() - t0)
        counts.append(P)
    # Timed alternately: the machine's speed drifts within a run (by 1.3× between this table
    # and the throughput table's row of the same batch size, timed one after the other).
    times = alternated_median_times(runs, args.repeats)
    rows = list(zip(args.batch_sizes, counts, times, firsts))
    print(f"\n### GMDS time per pair vs batch size (N = {N})\n")
    print("| batch size | pairs | ms / pair | pairs/s | compile s |")
    print("|---|---|---|---|---|")
    for b, P, t, first in rows:
        print(f"| {b} | {P} | {1e3 * t / P:.1f} | {P / t:.2f} | {first - t:.1f} |")
    if args.matrix_folder:
        whole()


if __name__ == "__main__":
    main()
