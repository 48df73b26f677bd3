"""Partial similarity (§4, §6.7): one-compile λ sweep vs λ one by one, and POT's partial Gromov-Wasserstein.

    python benchmarks/partial.py [--repeats 3] [--pot-repeats 10] [--n-vertices 450]
                                 [--n-vertices-data 600] [--n-samples 50] [--data PATH | --data ""]
                                 [--lambdas 0 0.05 ... 0.4] [--seed 10] [--bar-scale unit|common]
                                 [--no-test-cases]

Pairs:
  * "quadruped | quadruped+bar": the built-in quadruped (``articulated_shape("quadruped",
    seed)``) and the same mask with a 7-px-wide vertical bar of length 0.7 × the mask height
    attached at its topmost pixel (``datasets.with_bar``; ``--n-vertices`` each).  The bar is an extra part of
    shape b only; "bar samples" are b's samples whose pixel row y lies above the body's
    original top row (y grows downwards).
  * with ``--data`` (default: ``$GMDS_DATA`` or ../shared/data/myth-tools next to the repository,
    skipped when absent): man1 | centaur1 and horse1 | centaur1 (``--n-vertices-data``).
Every shape is rescaled to unit area (``sampled(shape, N, scale=1/sqrt(area))``, as
``pairwise_distances`` does) and padded to its size bucket.  Unit area shrinks b's body relative
to a's (b has the bar's area too); ``--bar-scale common`` scales both by the quadruped's factor
instead, so that the body of b is isometric to a.

Measured, per pair, on the same prepared shapes:
  (a) gmds_jax ``distances._solve_partial_result`` (the jitted body of ``partial_similarity``):
      * sweep: all L λ values in one call (``lax.scan`` with warm starts, λ traced: one compile);
        first call (compile + run) and warm time (median of ``--repeats``); compile ≈ first − warm.
      * one by one: the same λ values as L length-1 calls (one compile serves all of them, then
        warm); warm time of the L calls together (median of ``--repeats``).  This is a different
        computation: each call starts from memberships m = 1 and fresh maps, without the
        previous λ's solution, so its ε(λ) need not be non-increasing; its ε are printed.
      A cache hit (a later pair in an already compiled size bucket) shows compile ≈ 0.
      The pair is solved in ``partial_similarity``'s canonical order (by ``fingerprint``) and
      reported as (a, b); each call solves both role assignments and keeps the better ε per λ.
  (b) POT ``ot.gromov.partial_gromov_wasserstein(C1, C2, p, q, m)`` (square loss) on the same
      N-sample geodesic matrices (``Sampled.sample_geodesics()``) with the Voronoi measures
      (``Sampled.measure``) as p, q, for transported mass m = 1 − λ.  Why 1 − λ: gmds_jax's
      partiality (eq. 18) is the area left out over μ(a) + μ(b); with unit-area shapes it is
      the mean of the fractions left out of a and of b.  POT transports mass m out of each unit
      mass, leaving out the fraction 1 − m of each shape, i.e. partiality 1 − m (for any areas).
      POT must leave out the same fraction of both shapes; gmds_jax may take all of it from one,
      so an extra part of b of area fraction β costs gmds_jax λ = β·μ(b)/(μ(a) + μ(b)) (β/2 at
      unit areas) and POT λ = β.  Time: the L calls together, median of ``--pot-repeats``
      (per call = that / L).
      Quality columns, indicative only (different objectives: POT minimises the square-loss
      sum, gmds_jax the max distortion): "POT ε crisp" = ½ max distortion of the sample maps
      f = argmax of T's rows, g = argmax of its columns, restricted to the samples that keep at
      least half their mass (T·1 ≥ p/2, Tᵀ·1 ≥ q/2), as in benchmarks/pairwise.py.
Whether the extra part is left out (bar pair): POT's transported fraction of the bar samples'
mass, Σ_bar (Tᵀ·1) / Σ_bar q, against gmds_jax's mean membership of the bar samples (sweep and
one by one) at each λ, at the Salukwadze point and at λ = 0.1 / 0.15.  0 = left out, 1 = kept.
Timings on a shared CPU are noisy: the load average is printed.
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import ot
from _timing import median_time

import gmds_jax as gj
from gmds_jax import datasets
from gmds_jax.distances import (
    DEFAULT_LAMBDAS,
    _bucketed,
    _solve_partial_result,
    fingerprint,
    gmds_options,
    partial_options,
    role_threads,
)
from gmds_jax.problems import sampled

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_DATA = os.environ.get(
    "GMDS_DATA", os.path.normpath(os.path.join(HERE, "..", "..", "shared", "data", "myth-tools"))
)


def bar_pair(seed: int, n_vertices: int):
    """(quadruped, quadruped + bar, the row above which b's bar lies, in b's pixel frame)."""
    mask = datasets.articulated_shape("quadruped", seed=seed).mask
    barred, bar_row = datasets.with_bar(mask)
    return (
        gj.load_shape(mask, n_vertices=n_vertices),
        gj.load_shape(barred, n_vertices=n_vertices),
        bar_row,
    )


def unit_area(shape, n_samples):
    return sampled(shape, n_samples, scale=1.0 / np.sqrt(float(shape.area)))


def crisp_distortion(C1, C2, T, p, q):
    """½ max distortion of T's argmax sample maps on the samples that keep ≥ half their mass."""
    ka, kb = T.sum(1) >= 0.5 * p, T.sum(0) >= 0.5 * q
    f, g = T.argmax(1), T.argmax(0)
    ia, ib = np.flatnonzero(ka), np.flatnonzero(kb)
    if len(ia) == 0 or len(ib) == 0:
        return np.nan
    dis_f = np.max(np.abs(C1[np.ix_(ia, ia)] - C2[np.ix_(f[ia], f[ia])]))
    dis_g = np.max(np.abs(C2[np.ix_(ib, ib)] - C1[np.ix_(g[ib], g[ib])]))
    dis_fg = np.max(np.abs(C1[np.ix_(ia, g[ib])] - C2[np.ix_(f[ia], ib)]))
    return 0.5 * max(dis_f, dis_g, dis_fg)


def run_pair(name, a, b, args, lams, onbar_y=None, common_scale=False):
    if common_scale:  # both scaled by a's unit-area factor: b's body stays isometric to a
        s = 1.0 / np.sqrt(float(a.area))
        A, B = sampled(a, args.n_samples, scale=s), sampled(b, args.n_samples, scale=s)
    else:
        A, B = unit_area(a, args.n_samples), unit_area(b, args.n_samples)
    # Solve in the canonical order of ``partial_similarity``; the results are swapped back to (a, b).
    swap = fingerprint(A) > fingerprint(B)
    Ab, Bb = _bucketed(B, A) if swap else _bucketed(A, B)
    threads = role_threads(args.threads)

    def back(r):
        return r.swapped() if swap else r

    opts, popts = gmds_options("linf"), partial_options()
    lam_all = jnp.asarray(lams, jnp.float32)
    onbar = None
    if onbar_y is not None:
        pts = np.asarray(b.vertices)[np.asarray(B.samples)]  # pixel units, y down
        onbar = pts[:, 1] < onbar_y

    # (a) sweep, one compile
    def sweep():
        return jax.block_until_ready(_solve_partial_result(Ab, Bb, lam_all, opts, popts, threads))

    t0 = time.perf_counter()
    res = back(sweep())
    first_sweep = time.perf_counter() - t0
    t_sweep = median_time(sweep, args.repeats, warmup=False)

    # (a) one by one, length-1 calls (one compile for all of them)
    singles = [jnp.asarray([lam], jnp.float32) for lam in lams]

    ones = []

    def one_by_one():
        ones[:] = [
            back(jax.block_until_ready(_solve_partial_result(Ab, Bb, s, opts, popts, threads)))
            for s in singles
        ]

    t0 = time.perf_counter()
    jax.block_until_ready(_solve_partial_result(Ab, Bb, singles[0], opts, popts, threads))
    first_single = time.perf_counter() - t0
    t_ones = median_time(one_by_one, args.repeats, warmup=False)
    compile_single = first_single - t_ones / len(lams)

    # (b) POT partial GW, same sample matrices and measures
    C1 = np.asarray(A.sample_geodesics(), np.float64)
    C2 = np.asarray(B.sample_geodesics(), np.float64)
    p = np.asarray(A.measure, np.float64)
    q = np.asarray(B.measure, np.float64)
    p, q = p / p.sum(), q / q.sum()
    top = min(p.sum(), q.sum())  # 1 up to rounding; POT refuses m > min(|p|, |q|)
    masses = [float(np.clip(1.0 - lam, 1e-6, top)) for lam in lams]

    def pot_all():
        out = []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for mass in masses:
                out.append(ot.gromov.partial_gromov_wasserstein(C1, C2, p, q, m=mass))
        return out

    Ts = pot_all()
    t_pot = median_time(pot_all, args.pot_repeats, warmup=False)

    eps = np.asarray(res.epsilons)
    eps1 = np.array([float(np.asarray(r.epsilons)[0]) for r in ones])
    part = np.asarray(res.partialities)
    part1 = np.array([float(np.asarray(r.partialities)[0]) for r in ones])
    sal1 = [float(e / max(float(A.diameter), float(B.diameter)) + pp) for e, pp in zip(eps1, part1)]
    row = {
        "name": name, "V": (a.n_vertices, b.n_vertices), "Vb": (Ab.vertices.shape[0], Bb.vertices.shape[0]),
        "t_sweep": t_sweep, "c_sweep": first_sweep - t_sweep, "t_ones": t_ones, "c_single": compile_single, "t_pot": t_pot,
        "lams": np.asarray(lams), "eps": eps, "eps1": eps1, "part": part, "part1": part1, "masses": masses,
        "pot_eps": [crisp_distortion(C1, C2, T, p, q) for T in Ts],
        "sal": float(res.salukwadze), "k": int(res.index), "sal1": min(sal1), "diam": (float(A.diameter), float(B.diameter)),
        "monotone": bool(np.all(np.diff(eps) <= 1e-6)), "swap": swap,
        "scale": "both at the quadruped's unit-area scale" if common_scale else "unit area",
    }  # fmt: skip
    if onbar is not None:
        row["n_bar"], row["bar_mass"] = int(onbar.sum()), float(q[onbar].sum())
        row["bar_partiality"] = row["bar_mass"] * float(B.area) / float(A.area + B.area)  # eq. 18
        row["bar_gmds"] = np.asarray(res.memberships_b)[:, onbar].mean(1)
        row["bar_gmds1"] = np.array(
            [float(np.asarray(r.memberships_b)[0][onbar].mean()) for r in ones]
        )
        row["rest_gmds"] = np.asarray(res.memberships_b)[:, ~onbar].mean(1)
        row["bar_pot"] = np.array([T.sum(0)[onbar].sum() / q[onbar].sum() for T in Ts])
        row["rest_pot"] = np.array([T.sum(0)[~onbar].sum() / q[~onbar].sum() for T in Ts])
    print(
        f"  {name}: done (sweep first call {first_sweep:.1f} s, single first call {first_single:.1f} s)",
        flush=True,
    )
    return row


def print_test_cases(n_vertices: int):
    """The cases of tests/test_partial.py (pixel units, default λ grid), with their figures."""
    mask = datasets.articulated_shape("quadruped", seed=10).mask
    barred, bar_row = datasets.with_bar(mask)
    a, b = gj.load_shape(mask, n_vertices=n_vertices), gj.load_shape(barred, n_vertices=n_vertices)
    star = gj.load_shape(datasets.articulated_shape("star", seed=3).mask, n_vertices=n_vertices)
    r = gj.partial_similarity(a, b)
    eps = np.asarray(r.epsilons)
    k15 = int(np.argmin(np.abs(np.asarray(r.lambdas) - 0.15)))
    on_bar = np.asarray(r.points_b)[:, 1] < bar_row
    m_b = np.asarray(r.membership_b)
    print("\n### The test cases (pixel units, 9 λ values)\n")
    print(f"quadruped | quadruped+bar: ε = {np.array2string(eps, precision=2)} px; ε(0.15) / ε(0) = {eps[k15] / eps[0]:.3f}; "
          f"at the Salukwadze point (λ = {float(r.partialities[int(r.index)]):.3f}): bar m̄ {m_b[on_bar].mean():.2f} "
          f"({on_bar.sum()} samples), rest of b {m_b[~on_bar].mean():.3f}, a {np.asarray(r.membership_a).mean():.3f}; "
          f"d_S = {float(r.salukwadze):.4f}")  # fmt: skip
    print(f"quadruped | star: d_S = {float(gj.partial_similarity(a, star).salukwadze):.4f}")
    print(
        f"quadruped | itself: max ε = {float(np.max(gj.partial_similarity(a, a).epsilons)):.3g} px"
    )
    snake_mask, star_mask = (
        datasets.articulated_shape(c, seed=s).mask for c, s in (("snake", 3), ("star", 4))
    )
    x, y, c = (
        gj.load_shape(m, n_vertices=n_vertices)
        for m in (snake_mask, star_mask, datasets.composite(snake_mask, star_mask))
    )
    for name, (p, q) in {
        "snake | composite": (x, c),
        "star | composite": (y, c),
        "snake | star": (x, y),
    }.items():
        rr = gj.partial_similarity(p, q)
        diam = max(float(p.diameter), float(q.diameter))
        print(f"{name}: d_S = {float(rr.salukwadze):.4f}, ε(0) / max diameter = {float(rr.epsilons[0]) / diam:.3f}, "
              f"ε at the Salukwadze point / max diameter = {float(rr.epsilons[int(rr.index)]) / diam:.3f}")  # fmt: skip


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--repeats", type=int, default=3, help="warm repeats of the gmds_jax timings (median)"
    )
    ap.add_argument(
        "--pot-repeats", type=int, default=10, help="repeats of the POT timings (median)"
    )
    ap.add_argument(
        "--threads",
        type=int,
        default=None,
        help="host threads for a frontier's two roles (default: partial_similarity's, 2 on a "
        "CPU with two or more cores; 1: both roles in one program)",
    )
    ap.add_argument("--n-samples", type=int, default=50)
    ap.add_argument("--n-vertices", type=int, default=450, help="mesh size of the quadruped pair")
    ap.add_argument(
        "--n-vertices-data", type=int, default=600, help="mesh size of the myth-tools shapes"
    )
    ap.add_argument(
        "--data", default=DEFAULT_DATA, help="myth-tools folder ('' to skip; skipped when absent)"
    )
    ap.add_argument("--lambdas", type=float, nargs="+", default=list(DEFAULT_LAMBDAS))
    ap.add_argument("--seed", type=int, default=10, help="pose of the quadruped")
    ap.add_argument(
        "--bar-scale",
        choices=("unit", "common"),
        default="unit",
        help="bar pair: each shape at unit area (default), or both scaled by the quadruped's unit-area factor",
    )
    ap.add_argument(
        "--test-cases",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also print the figures of the test cases (bar, star, itself, snake/star composite)",
    )
    args = ap.parse_args()
    lams = sorted({float(x) for x in args.lambdas})
    if args.repeats < 1 or args.pot_repeats < 1:
        ap.error("--repeats and --pot-repeats must be >= 1")
    if min(lams) < 0 or max(lams) >= 1:
        ap.error("--lambdas must lie in [0, 1)")

    print(f"JAX {jax.__version__} on {jax.devices()[0]}, POT {ot.__version__}; N = {args.n_samples} samples, "
          f"{len(lams)} λ = {lams}; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")  # fmt: skip
    rows = []
    a, b, top = bar_pair(args.seed, args.n_vertices)
    rows.append(
        run_pair(
            "quadruped | quadruped+bar",
            a,
            b,
            args,
            lams,
            onbar_y=top,
            common_scale=args.bar_scale == "common",
        )
    )
    data = args.data
    if data and os.path.isdir(data):
        load = {
            k: gj.load_shape(os.path.join(data, f"{k}.png"), n_vertices=args.n_vertices_data)
            for k in ("man1", "horse1", "centaur1")
        }
        rows.append(run_pair("man1 | centaur1", load["man1"], load["centaur1"], args, lams))
        rows.append(run_pair("horse1 | centaur1", load["horse1"], load["centaur1"], args, lams))
    else:
        print(f"  (myth-tools pairs skipped: no folder {data!r})")
    L = len(lams)

    print(
        f"\n### Time (s; gmds_jax warm = median of {args.repeats}, its frontier's two roles on "
        f"{role_threads(args.threads)} host thread(s); POT = median of {args.pot_repeats}; "
        f"load average now {os.getloadavg()[0]:.2f})\n"
    )
    print(
        "| pair | vertices (bucket) | gmds sweep warm | sweep compile | one-by-one warm (L calls) | single compile "
        "| sweep ÷ one-by-one | POT L calls | POT ms/call | gmds sweep ÷ POT |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['name']} | {r['V'][0]}, {r['V'][1]} ({r['Vb'][0]}, {r['Vb'][1]}) | {r['t_sweep']:.2f} | {r['c_sweep']:.1f} | "
            f"{r['t_ones']:.2f} | {r['c_single']:.1f} | {r['t_sweep'] / r['t_ones']:.2f} | {r['t_pot']:.3f} | "
            f"{1e3 * r['t_pot'] / L:.1f} | {r['t_sweep'] / r['t_pot']:.0f} |"
        )

    for r in rows:
        print(
            f"\n### {r['name']}: frontier ({r['scale']}; diameters {r['diam'][0]:.3f}, {r['diam'][1]:.3f})\n"
        )
        bar = "n_bar" in r
        head = "| λ | POT m | ε sweep | partiality sweep | ε one-by-one | partiality one-by-one | POT ε crisp |"
        if bar:
            head += " bar m̄ sweep | bar m̄ one-by-one | rest m̄ sweep | POT bar transported | POT rest transported |"
        print(head)
        print("|" + "---|" * (head.count("|") - 1))
        for i, lam in enumerate(r["lams"]):
            star = " ★" if i == r["k"] else ""
            line = (f"| {lam:.3f}{star} | {r['masses'][i]:.3f} | {r['eps'][i]:.4f} | {r['part'][i]:.3f} | {r['eps1'][i]:.4f} | "
                    f"{r['part1'][i]:.3f} | {r['pot_eps'][i]:.4f} |")  # fmt: skip
            if bar:
                line += (f" {r['bar_gmds'][i]:.2f} | {r['bar_gmds1'][i]:.2f} | {r['rest_gmds'][i]:.2f} | "
                         f"{r['bar_pot'][i]:.2f} | {r['rest_pot'][i]:.2f} |")  # fmt: skip
            print(line)
        print(f"\nSalukwadze d_S (sweep) = {r['sal']:.4f} at λ = {r['lams'][r['k']]:.3f} (★); best over the one-by-one "
              f"points = {r['sal1']:.4f}; sweep frontier non-increasing: {r['monotone']}; "
              f"one-by-one ε / sweep ε (mean over λ > 0) = {np.mean(r['eps1'][1:] / r['eps'][1:]):.3f}")  # fmt: skip
        if bar:
            print(
                f"Bar: {r['n_bar']} of {args.n_samples} samples of b, measure {r['bar_mass']:.3f} of b "
                f"(gmds_jax can leave it out from λ ≈ {r['bar_partiality']:.3f}, POT from λ ≈ {r['bar_mass']:.3f})."
            )
            k = r["k"]
            print(f"  bar mean membership at the Salukwadze point (λ = {r['lams'][k]:.3f}): gmds_jax {r['bar_gmds'][k]:.2f}; "
                  f"POT transported fraction at m = {r['masses'][k]:.3f}: {r['bar_pot'][k]:.2f}")  # fmt: skip
            for lam in (0.1, 0.15):
                j = int(np.argmin(np.abs(r["lams"] - lam)))
                if abs(r["lams"][j] - lam) < 1e-6:
                    print(f"  λ = {lam}: gmds_jax bar m̄ {r['bar_gmds'][j]:.2f} (one-by-one {r['bar_gmds1'][j]:.2f}); "
                          f"POT bar transported {r['bar_pot'][j]:.2f} (m = {r['masses'][j]:.2f})")  # fmt: skip

    if args.test_cases:
        print_test_cases(args.n_vertices)


if __name__ == "__main__":
    main()
