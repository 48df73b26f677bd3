"""The README's partial-similarity figures: ``gj.plot.plot_partial`` (frontier, crisp parts and
partial correspondence) on generated cases of ``datasets.part_cases``, with the ground-truth
part outlined on the modified shape.

    python benchmarks/partial_figures.py [--seed 0] [--cases 0 3] [--out docs]

Defaults: the first extra-part case (0, a spear) and the first missing-limb case (3) of seed
0, as ``benchmarks/partial_family.py`` solves them (800 vertices, 50 samples, pixel units,
λ ∈ {0, share/2, share, share + 0.02, 0.1, 0.2, 0.3}).  Writes OUT/partial_CASE_KIND.png.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

import gmds_jax as gj
from gmds_jax import datasets
from gmds_jax.plot import _pyplot, save_figure


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cases", type=int, nargs="+", default=[0, 3])
    parser.add_argument("--out", default="docs")
    args = parser.parse_args()
    os.makedirs(args.out, exist_ok=True)
    cases = list(datasets.part_cases(max(args.cases) + 1, seed=args.seed))
    for k in args.cases:
        case = cases[k]
        a = gj.load_shape(case.base, n_vertices=800)
        b = gj.load_shape(case.mask, n_vertices=800)
        s = case.share
        res = gj.partial_similarity(a, b, lambdas=sorted({0.0, s / 2, s, s + 0.02, 0.1, 0.2, 0.3}))
        fig = _pyplot().figure(figsize=(16, 5))
        gj.plot.plot_partial(a, b, res, fig=fig)
        # Ground truth: the extra part on b (the third panel), a missing limb on a (the second).
        ax = fig.axes[2 if case.kind != "missing" else 1]
        ax.contour(case.part, levels=[0.5], colors="red", linewidths=1.2)
        for twin in case.twins:
            ax.contour(twin, levels=[0.5], colors="darkorange", linewidths=1.0, linestyles="--")
        fig.suptitle(
            f"part_cases(seed={args.seed}) case {k}: {case.kind}, {s:.1%} of the total area "
            f"(red outline: the ground truth{'; dashed: its twins' if case.twins else ''}); "
            f"d_S = {float(res.salukwadze):.3f}"
        )
        path = os.path.join(args.out, f"partial_{k}_{case.kind}.png")
        save_figure(fig, path)
        print(
            f"wrote {path}; index {int(res.index)}, part memberships "
            f"{np.round(np.asarray(res.membership_b if case.kind != 'missing' else res.membership_a), 2)}"
        )


if __name__ == "__main__":
    main()
