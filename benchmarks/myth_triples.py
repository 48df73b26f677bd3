"""The myth intransitivity of Fig. 5 / §7.2 on the myth-tools silhouettes, with what bounds it.

    python benchmarks/myth_triples.py [--data ../shared/data/myth-tools] [--n-vertices 800]
                                      [--figure myth.png]

The paper's claim: a centaur is partially similar to a man and to a horse, which are not
similar to each other, so d_S(man, centaur) and d_S(horse, centaur) both fall below
0.7 · d_S(man, horse) (issue 12's measure) for each of the 8 man / horse / centaur triples
of man1-2, horse1-2, centaur1-2.

Measured on all 15 pairs of the six shapes (pixel units, ``--n-vertices`` each, the defaults of
``gj.partial_similarity`` and ``gj.gromov_hausdorff``):
  * d_S (eq. 14) and the triple test on these values;
  * upper bounds that any exact solver must respect.  A found GH value is the distortion of
    maps the solver built, so it bounds the true d_GH from above; d_GH is a metric, so the
    shortest path through the other shapes (Floyd-Warshall over the found values) bounds it
    too.  The λ = 0 point of eq. 14 (no part left out) then bounds the true d_S:
    d_S(a, b) ≤ d_GH(a, b) / max{diam a, diam b}.  For each triple the test needs
    d_S(man, centaur) and d_S(horse, centaur) below 0.7 × that bound on d_S(man, horse);
  * pairs whose found GH exceeds the path bound by more than 5 % (the solver's local minima:
    the path's composed maps are better).
"""

from __future__ import annotations

import argparse
import itertools
import os
import time

import numpy as np

import gmds_jax as gj
import gmds_jax.plot
from gmds_jax._files import check_output_path

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_DATA = os.environ.get(
    "GMDS_DATA", os.path.normpath(os.path.join(HERE, "..", "..", "shared", "data", "myth-tools"))
)
NAMES = ("man1", "man2", "horse1", "horse2", "centaur1", "centaur2")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=DEFAULT_DATA, help="the myth-tools folder")
    ap.add_argument("--n-vertices", type=int, default=800)
    ap.add_argument("--figure", default=None, help="save the six silhouettes and d_S here")
    args = ap.parse_args()
    if args.figure:
        check_output_path(args.figure, "--figure", gj.plot.figure_suffixes())
    paths = [os.path.join(args.data, f"{n}.png") for n in NAMES]
    if missing := [p for p in paths if not os.path.exists(p)]:
        raise SystemExit(f"no {missing[0]}: pass --data, the folder of myth-tools' PNGs")

    start = time.perf_counter()
    shapes = [gj.load_shape(p, n_vertices=args.n_vertices) for p in paths]
    diameters = [float(gj.sampled(s).diameter) for s in shapes]
    n = len(NAMES)
    d_s, gh, eps0 = (np.zeros((n, n)) for _ in range(3))
    for i, j in itertools.combinations(range(n), 2):
        res = gj.partial_similarity(shapes[i], shapes[j])
        d_s[i, j] = d_s[j, i] = float(res.salukwadze)
        eps0[i, j] = eps0[j, i] = float(res.epsilons[0])
        gh[i, j] = gh[j, i] = float(gj.gromov_hausdorff(shapes[i], shapes[j]).distance)
        print(
            f"{NAMES[i]:9s} {NAMES[j]:9s} d_S {d_s[i, j]:.4f}  GH {gh[i, j]:7.2f}  "
            f"frontier ε(0) {eps0[i, j]:7.2f} px",
            flush=True,
        )
    found = np.minimum(gh, eps0)  # both are distortions of maps found: upper bounds on d_GH
    path = found.copy()
    for k in range(n):  # Floyd-Warshall: d_GH obeys the triangle inequality
        path = np.minimum(path, path[:, k : k + 1] + path[k : k + 1, :])
    alpha = 1.0 / np.maximum.outer(diameters, diameters)
    ds_bound = np.minimum(d_s, alpha * path)  # eq. 14 at λ = 0, or the part found
    print(f"\n15 frontiers and GH solves: {time.perf_counter() - start:.0f} s")
    loose = [
        (NAMES[i], NAMES[j], found[i, j], path[i, j])
        for i, j in itertools.combinations(range(n), 2)
        if found[i, j] > 1.05 * path[i, j]
    ]
    print(f"pairs whose GH found is > 5 % above the path bound: {len(loose)} of 15")
    for a, b, f, p in loose:
        print(f"  {a} / {b}: {f:.1f} px found, ≤ {p:.1f} px through the other shapes")

    passed = 0
    print("\ntriple: d_S(m,c)/d_S(m,h), d_S(h,c)/d_S(m,h) (target < 0.7 both); "
          "bound on d_S(m,h); what the test then needs of d_S(m,c), d_S(h,c)")  # fmt: skip
    for m, h, c in itertools.product((0, 1), (2, 3), (4, 5)):
        r1, r2 = d_s[m, c] / d_s[m, h], d_s[h, c] / d_s[m, h]
        passed += bool(r1 < 0.7 and r2 < 0.7)
        print(
            f"  {NAMES[m]} {NAMES[h]} {NAMES[c]}: {r1:.2f}, {r2:.2f}; d_S(m,h) ≤ "
            f"{ds_bound[m, h]:.3f}, so < {0.7 * ds_bound[m, h]:.3f} needed; found "
            f"{d_s[m, c]:.3f}, {d_s[h, c]:.3f}"
        )
    print(f"triples passing: {passed} of 8")
    if args.figure:
        _figure(paths, d_s, args.figure)


def _figure(paths, d_s, path) -> None:
    """The six silhouettes, and d_S between them as a matrix."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    fig, ax = plt.subplots(1, len(paths) + 1, figsize=(3 * (len(paths) + 1), 3.2))
    for a, p, name in zip(ax, paths, NAMES):
        a.imshow(np.asarray(Image.open(p).convert("L")), cmap="gray")
        a.set_title(name)
        a.axis("off")
    im = ax[-1].imshow(d_s, cmap="viridis")
    ax[-1].set_xticks(range(len(NAMES)), NAMES, rotation=90)
    ax[-1].set_yticks(range(len(NAMES)), NAMES)
    ax[-1].set_title("d_S (eq. 14)")
    fig.colorbar(im, ax=ax[-1], fraction=0.046)
    fig.tight_layout()
    gj.plot.save_figure(fig, path)
    print(f"figure: {path}")


if __name__ == "__main__":
    main()
