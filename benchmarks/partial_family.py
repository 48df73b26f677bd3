"""Partial similarity on the generated extra-part / missing-part family (``datasets.part_cases``),
against POT's partial Gromov-Wasserstein on the same samples, in the same run.

    python benchmarks/partial_family.py [--cases 100] [--seed 0] [--n-vertices 800]
                                        [--n-samples 50] [--figure cases.png] [--no-pot]
                                        [--ranked-start 0.05] [--timing K] [--nearest-class]

Case k of seed s is ``next(part_cases(1, ...))`` with generator ``default_rng([s, k])``: a
built-in articulated silhouette (200-500 px) with a spear, sword or whip attached at a random
boundary point, or with a limb cut off at its joint (kinds in turn).  a = the unmodified
silhouette, b = the modified one; both loaded at ``--n-vertices`` and kept in pixel units.
The part's samples are those ``datasets.in_part`` labels (b's for an extra part, a's for a
missing one); "the rest" are all other samples of both shapes.  A missing limb with twins
(``PartCase.twins``: the other arm, another of the star's rays) is found when the solver leaves
out the limb or a twin of it (leaving out the other arm is an equally exact answer): "part" is
the lowest of their mean memberships, "strict" the cut limb's own (printed for "missing").

Measured per case, at the Salukwadze point of ``gj.partial_similarity(a, b, lambdas=...)``
with λ ∈ {0, share/2, share, share + 0.02, 0.1, 0.2, 0.3} (sorted; share = the part's area
over μ(a) + μ(b), ``PartCase.share``; one compile for every case):
  * part membership: mean membership of the part's samples (target ≤ 0.3: left out);
  * rest membership: mean membership of the other samples (target ≥ 0.8: kept);
  * ε(share + 0.02) / ε(0) (target ≤ 0.15);
  * the part's mean membership at the frontier point λ = share + 0.02 (≤ 0.3: the solver found
    the part where it may leave it out, wherever eq. 14 puts the Salukwadze point);
  * for a missing limb, whether d_S is below the partiality weight of every whole cut of the
    limb or of a twin (a's samples in it; eq. 18): eq. 14 scores such a cut at least that, so
    then no solver can leave the whole limb out at the Salukwadze point; and the missing limbs'
    results per built-in class;
  * with ``--nearest-class``: d_S(a, b) over d_S(a, nearest other class), the least d_S between
    a and one random pose of each other built-in class at a's pixel size, on the same λ grid
    (target < ½).
POT (``ot.gromov.partial_gromov_wasserstein``, square loss, Voronoi measures of unit mass on
each side, transported mass m = 1 − part's fraction of its own shape): the transported fraction
of the part samples' mass (0 = left out) and of the rest, the analogue of the memberships.
Each target's share of cases is printed, with the per-kind breakdown and the seed list.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

import gmds_jax as gj
from gmds_jax import datasets


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-vertices", type=int, default=800)
    parser.add_argument("--n-samples", type=int, default=50)
    parser.add_argument("--figure", default=None, help="save the first 12 cases' parts here")
    parser.add_argument("--no-pot", action="store_true")
    parser.add_argument("--ranked-start", type=float, default=0.05, help="0: without it")
    parser.add_argument(
        "--timing", type=int, default=0, metavar="K",
        help="also time one frontier (warm, median of 3 on each of the first K cases) with the "
        "ranked start and without it (ranked_start=0), in the same run",
    )  # fmt: skip
    parser.add_argument(
        "--nearest-class", action="store_true",
        help="also d_S against one random pose of each other class (5 more frontiers a case)",
    )  # fmt: skip
    args = parser.parse_args()
    if not args.no_pot:
        import ot

    rows, shown = [], []
    start = time.perf_counter()
    for k, case in enumerate(datasets.part_cases(args.cases, seed=args.seed)):
        a = gj.load_shape(case.base, n_vertices=args.n_vertices)
        b = gj.load_shape(case.mask, n_vertices=args.n_vertices)
        s = case.share
        lambdas = sorted({0.0, s / 2, s, s + 0.02, 0.1, 0.2, 0.3})
        while len(lambdas) < 7:  # one λ count: one compile
            lambdas.append(lambdas[-1] + 0.05)
        lambdas = sorted(lambdas)
        res = gj.partial_similarity(
            a, b, lambdas=lambdas, n_samples=args.n_samples, ranked_start=args.ranked_start
        )
        on_b = case.kind != "missing"
        m_a, m_b = np.asarray(res.membership_a), np.asarray(res.membership_b)
        none = np.zeros(args.n_samples, bool)
        if on_b:
            part_a, part_b, strict = none, datasets.in_part(case, res.points_b), np.nan
        else:
            part_a, strict = _missing_region(case, res.points_a, lambda r: m_a[r].mean())
            part_b = none
        m_part = np.r_[m_a[part_a], m_b[part_b]]
        m_rest = np.r_[m_a[~part_a], m_b[~part_b]]
        eps = np.asarray(res.epsilons)
        at = lambdas.index(s + 0.02)
        ratio = float(eps[at] / eps[0]) if eps[0] > 0 else 0.0
        # The frontier point at λ = share + 0.02, whatever eq. 14 picks: does the solver find
        # the part when it may leave it out (the Salukwadze point may be elsewhere)?
        ms_a, ms_b = np.asarray(res.memberships_a[at]), np.asarray(res.memberships_b[at])
        if on_b:
            part_at = float(ms_b[part_b].mean()) if part_b.any() else np.nan
        else:
            region, _ = _missing_region(case, res.points_a, lambda r: ms_a[r].mean())
            part_at = float(ms_a[region].mean()) if region.any() else np.nan
        row = dict(
            k=k, kind=case.kind, class_name=case.class_name, share=s, n_part=int(m_part.size),
            part=float(m_part.mean()) if m_part.size else np.nan, strict=float(strict),
            rest=float(m_rest.mean()), ratio=ratio, salukwadze=float(res.salukwadze),
            part_at_share=part_at, at_share=bool(int(res.index) == at),
            below_whole_cut=not on_b and float(res.salukwadze) < _whole_cut_weight(case, a, b, res, args.n_samples),
        )  # fmt: skip
        if args.nearest_class:
            nearest = min(
                float(
                    gj.partial_similarity(
                        a, gj.load_shape(other, n_vertices=args.n_vertices), lambdas=lambdas,
                        n_samples=args.n_samples, ranked_start=args.ranked_start,
                    ).salukwadze
                )
                for other in _other_classes(case, args.seed, k)
            )  # fmt: skip
            row["nearest"], row["ds_ratio"] = nearest, row["salukwadze"] / nearest
        if not args.no_pot:
            A, B = gj.sampled(a, args.n_samples), gj.sampled(b, args.n_samples)
            p, q = np.asarray(A.measure, np.float64), np.asarray(B.measure, np.float64)
            own = case.part.sum() / (case.mask.sum() if on_b else case.base.sum())
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                T = ot.gromov.partial_gromov_wasserstein(
                    np.asarray(A.sample_geodesics(), np.float64),
                    np.asarray(B.sample_geodesics(), np.float64), p, q, m=1.0 - own,
                )  # fmt: skip
            kept_a, kept_b = T.sum(1) / p, T.sum(0) / q
            xy_a = np.asarray(A.vertices)[np.asarray(A.samples)]
            xy_b = np.asarray(B.vertices)[np.asarray(B.samples)]
            pa, pb = np.zeros(len(p), bool), np.zeros(len(q), bool)
            if on_b:
                pb = datasets.in_part(case, xy_b)
            else:
                pa, _ = _missing_region(case, xy_a, lambda r: kept_a[r] @ p[r] / p[r].sum())
            w_part = np.r_[p[pa], q[pb]]
            row["pot_part"] = (
                float(np.r_[kept_a[pa], kept_b[pb]] @ w_part / w_part.sum())
                if w_part.size
                else np.nan
            )
            w_rest = np.r_[p[~pa], q[~pb]]
            row["pot_rest"] = float(np.r_[kept_a[~pa], kept_b[~pb]] @ w_rest / w_rest.sum())
        rows.append(row)
        if len(shown) < 12:
            shown.append((case, res, part_a, part_b))
        print(
            f"case {k:3d} {case.kind:8s} share {s:.3f}  part {row['part']:.2f}  rest "
            f"{row['rest']:.2f}  eps ratio {ratio:.2f}  part at share+0.02 {part_at:.2f}"
            + (
                f"  d_S {row['salukwadze']:.3f} / nearest {row['nearest']:.3f}"
                if args.nearest_class
                else ""
            )
            + (
                ""
                if args.no_pot
                else f"  POT part {row['pot_part']:.2f} rest {row['pot_rest']:.2f}"
            ),
            flush=True,
        )
    seconds = time.perf_counter() - start

    def share_of(values, test):
        values = np.asarray(values, float)
        ok = values[np.isfinite(values)]
        return f"{np.mean(test(ok)):.0%} of {ok.size}"

    if rows:
        print(f"\n{len(rows)} cases (seed {args.seed}, cases 0-{len(rows) - 1}), {seconds:.0f} s")
    for kind in (*datasets.EXTRA_KINDS, "missing", "all"):
        sel = [r for r in rows if kind in ("all", r["kind"])]
        if not sel:
            continue
        line = (
            f"{kind:8s} part ≤ 0.3: {share_of([r['part'] for r in sel], lambda x: x <= 0.3)}; "
            f"rest ≥ 0.8: {share_of([r['rest'] for r in sel], lambda x: x >= 0.8)}; "
            f"ε ratio ≤ 0.15: {share_of([r['ratio'] for r in sel], lambda x: x <= 0.15)}; "
            f"at λ = share + 0.02 part ≤ 0.3: {share_of([r['part_at_share'] for r in sel], lambda x: x <= 0.3)} "
            f"(the Salukwadze point there: {share_of([r['at_share'] for r in sel], lambda x: x)}); "
            f"median part {np.nanmedian([r['part'] for r in sel]):.2f}, "
            f"rest {np.median([r['rest'] for r in sel]):.2f}, "
            f"ratio {np.median([r['ratio'] for r in sel]):.2f}"
        )
        if not args.no_pot:
            line += (
                f" | POT part ≤ 0.3: {share_of([r['pot_part'] for r in sel], lambda x: x <= 0.3)},"
                f" rest ≥ 0.8: {share_of([r['pot_rest'] for r in sel], lambda x: x >= 0.8)}"
            )
        if args.nearest_class:
            line += (
                f" | d_S < ½ nearest other class: {share_of([r['ds_ratio'] for r in sel], lambda x: x < 0.5)},"
                f" median ratio {np.median([r['ds_ratio'] for r in sel]):.2f}"
            )
        if kind == "missing":
            line += (
                f" | strict (the cut limb itself) ≤ 0.3: {share_of([r['strict'] for r in sel], lambda x: x <= 0.3)}"
                f" | d_S below every whole cut of the limb or a twin: {share_of([r['below_whole_cut'] for r in sel], lambda x: x)}"
            )
        print(line)
    missing = [r for r in rows if r["kind"] == "missing"]
    for name in sorted({r["class_name"] for r in missing}):
        sel = [r for r in missing if r["class_name"] == name]
        print(
            f"missing, {name:9s} ({len(sel):2d}): left out at the Salukwadze point "
            f"{sum(r['part'] <= 0.3 for r in sel):2d}, at λ = share + 0.02 "
            f"{sum(r['part_at_share'] <= 0.3 for r in sel):2d}; d_S below every whole cut "
            f"{sum(r['below_whole_cut'] for r in sel):2d}; median share {np.median([r['share'] for r in sel]):.3f}"
        )
    if args.figure:
        _figure(shown, args.figure)
    if args.timing:
        _timing(args)


def _missing_region(case, xy, kept):
    """a's samples (at ``xy``) of the cut limb or of the twin of it that was left out: the
    region with the lowest ``kept(region)``; and the cut limb's own value ("strict")."""
    regions = [datasets.in_part(case, xy, r) for r in (case.part, *case.twins)]
    values = [kept(r) if r.any() else np.inf for r in regions]
    return regions[int(np.argmin(values))], values[0]


def _whole_cut_weight(case, a, b, res, n_samples: int) -> float:
    """The least partiality of a crisp part that leaves all of a's samples of the cut limb, or
    of one of its twins, out: their share of the partiality weights (eq. 18).  Eq. 14 scores
    such a part at least this, so when the solver's d_S (the score of a part it found: at or
    above the true minimum) is below it, no whole cut of the limb can be the Salukwadze point,
    however well the frontier is solved."""
    from gmds_jax.solvers.partial import partiality_weights

    weights = np.asarray(partiality_weights(gj.sampled(a, n_samples), gj.sampled(b, n_samples)))[
        :n_samples
    ]
    xy = np.asarray(res.points_a)
    return min(
        float(weights[datasets.in_part(case, xy, r)].sum()) for r in (case.part, *case.twins)
    )


def _other_classes(case, seed: int, k: int):
    """Masks of one random pose of each built-in class but case ``k``'s own, at its size (its
    class and size replayed from ``part_cases``' generator and checked by the base's area, as
    an extra part may widen the frame)."""
    rng = np.random.default_rng([seed, k])
    name = datasets.CLASSES[rng.integers(len(datasets.CLASSES))]
    size = int(rng.integers(200, 500))  # part_cases' default sizes
    if datasets.articulated_shape(name, seed=rng, size=size).mask.sum() != case.base.sum():
        raise RuntimeError("part_cases no longer draws (class, size) first: update this replay")
    others = [c for c in datasets.CLASSES if c != name]
    return [
        datasets.articulated_shape(c, seed=np.random.default_rng([seed, k, 1 + i]), size=size).mask
        for i, c in enumerate(others)
    ]


def _timing(args) -> None:
    """Seconds per frontier (``partial_similarity`` on prepared shapes, 7 λ), ranked start on
    and off, interleaved so that both see the same machine load: the first round (with the
    compilation) and the median of the warm rounds."""
    lambdas = np.linspace(0.0, 0.3, 7)
    pairs = [
        (gj.sampled(gj.load_shape(c.base, n_vertices=args.n_vertices), args.n_samples),
         gj.sampled(gj.load_shape(c.mask, n_vertices=args.n_vertices), args.n_samples))
        for c in datasets.part_cases(args.timing, seed=args.seed)
    ]  # fmt: skip
    times, first = {0.05: [], 0.0: []}, {0.05: 0.0, 0.0: 0.0}
    for rep in range(4):  # the first round compiles (each bucket size once)
        for A, B in pairs:
            for ranked, spent in times.items():
                t = time.perf_counter()
                gj.partial_similarity(
                    A, B, lambdas=lambdas, ranked_start=ranked
                ).epsilons.block_until_ready()
                if rep:
                    spent.append(time.perf_counter() - t)
                else:
                    first[ranked] += time.perf_counter() - t
    print(
        f"first round (compiling, {len(pairs)} pairs): ranked start {first[0.05]:.0f} s, "
        f"without {first[0.0]:.0f} s (GMDS_JAX_COMPILATION_CACHE=off for cold compiles)"
    )
    on, off = np.median(times[0.05]), np.median(times[0.0])
    print(
        f"per frontier (median of {len(times[0.0])}): ranked start {on:.2f} s, without {off:.2f} s, ratio {on / off:.2f}"
    )


def _figure(shown, path) -> None:
    """Each case's modified shape with its samples coloured by membership (black = left
    out) over the ground-truth part (red; a missing limb's twins dashed orange)."""
    from gmds_jax.plot import _pyplot, save_figure

    plt = _pyplot()
    fig, axes = plt.subplots(3, 4, figsize=(16, 12))
    for ax, (case, res, part_a, part_b) in zip(axes.ravel(), shown):
        on_b = case.kind != "missing"
        silhouette = case.mask if on_b else case.base
        img = np.ones(silhouette.shape + (3,))
        img[silhouette] = 0.8
        img[case.part] = (1.0, 0.55, 0.55)
        ax.imshow(img)
        pts = np.asarray(res.points_b if on_b else res.points_a)
        m = np.asarray(res.membership_b if on_b else res.membership_a)
        ax.scatter(pts[:, 0], pts[:, 1], c=m, cmap="viridis", vmin=0, vmax=1, s=22, edgecolors="k")
        ax.contour(case.part, levels=[0.5], colors="red", linewidths=1.0)
        for twin in case.twins:  # equally exact answers for a missing limb
            ax.contour(twin, levels=[0.5], colors="darkorange", linewidths=1.0, linestyles="--")
        ax.set_title(f"{case.kind}: share {case.share:.3f}, d_S {float(res.salukwadze):.3f}")
        ax.axis("off")
    for ax in axes.ravel()[len(shown) :]:
        ax.axis("off")
    save_figure(fig, path)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
