"""Shape retrieval on a folder of silhouettes: GMDS Gromov-Hausdorff (L∞ and L_p) vs canonical
forms vs POT exact GW vs OTT-JAX entropic GW, with GH's certified lower bounds.

    python benchmarks/retrieval.py --data DIR [--classes N] [--per-class M] [--n-vertices 600] [--n-samples 50]
        [--lp 2 4] [--ott-eps 0.005 0.02 0.05] [--samplings K] [--no-pot] [--no-ott]

Labels come from file names ``<prefix><class>_<index>.<ext>`` (Tari-1000 ``obj12_3.pgm.png.png``,
Kimia-99 ``trainimage4_7.png``), failing that from the image's subfolder, and failing that by
the rule of ``gmds-jax evaluate`` (myth-tools ``centaur2.png`` → centaur).  The subset is the
first ``--classes`` classes (sorted numerically) and the first ``--per-class`` images of each
(sorted by index).  On the same shapes, in the same run: d_GH by GMDS
(``pairwise_distances(kind="gh")``), canonical forms (``kind="cf"``), and POT's exact
Gromov-Wasserstein (``ot.gromov.gromov_wasserstein``, square loss) between the unit-area
``--n-samples`` farthest-point sample geodesics with their Voronoi measures (GW value =
``log["gw_dist"]``; upper triangle solved, mirrored), and OTT-JAX's entropic GW on the same
matrices (``primal_cost`` of the coupling, ε relative to the mean cost, one row per ``--ott-eps``).
GH rows: the L∞ distance (with ``lower_bounds=True``: the median certified gap
(d − lower bound)/d over pairs is printed) and, per ``--lp`` exponent, ``distance="lp"`` (the
measure-weighted L_p mean distortion of L_p-optimal maps).  Scores (``gj.metrics.evaluate``):
nearest-neighbour accuracy, bull's eye (2 × class size), mean average precision.  Seconds are
wall time of each matrix (GMDS/CF/OTT include compile; loading and geodesics are shared and
reported separately).
"""

from __future__ import annotations

import argparse
import os
import re
import time
import warnings
from collections import defaultdict

import numpy as np

import gmds_jax as gj
from gmds_jax.pairwise import prepare_shapes

IMAGE_EXT = (".png", ".pgm", ".gif", ".bmp", ".tif", ".tiff", ".jpg", ".jpeg", ".ppm", ".pbm")
NAME = re.compile(r"^(?P<prefix>[A-Za-z]*?)[-_]?(?P<cls>\d+)[-_](?P<idx>\d+)")


def parse_label(root, path):
    """(class key, index key) of an image: from ``<prefix><c>_<k>`` in the name, else the subfolder."""
    name = os.path.basename(path)
    m = NAME.match(name)
    if m:
        return (m["prefix"], int(m["cls"])), int(m["idx"])
    rel = os.path.relpath(os.path.dirname(path), root)
    if rel != ".":
        digits = re.findall(r"\d+", name)
        return ("", rel), int(digits[-1]) if digits else name
    # the library's rule (`gmds-jax evaluate`): the name before its last -, _ or digit run
    label = gj.metrics.labels_from_names([name])[0]
    digits = re.findall(r"\d+", name[len(label) :])
    return (label, ""), int(digits[0]) if digits else name


def list_images(root, n_classes=None, per_class=None):
    by_class = defaultdict(list)
    for d, _, files in os.walk(root):
        for f in files:
            if not f.lower().endswith(IMAGE_EXT):
                continue
            p = os.path.join(d, f)
            try:
                c, k = parse_label(root, p)
            except ValueError as e:
                warnings.warn(str(e))
                continue
            by_class[c].append((k, p))
    classes = sorted(
        by_class, key=lambda c: (c[0], c[1]) if isinstance(c[1], int) else (c[0], 10**9, c[1])
    )
    classes = classes[:n_classes] if n_classes else classes
    out = []
    for c in classes:
        items = sorted(by_class[c], key=lambda t: (isinstance(t[0], str), t[0]))
        items = items[:per_class] if per_class else items
        out += [(p, f"{c[0]}{c[1]}") for _, p in items]
    return out


def gw_matrix(prepared):
    import ot

    Cs = [np.asarray(x.sample_geodesics(), np.float64) for x in prepared]
    ps = [np.asarray(x.measure, np.float64) for x in prepared]
    ps = [p / p.sum() for p in ps]
    K = len(prepared)
    D = np.zeros((K, K))
    for i, j in zip(*np.triu_indices(K, 1)):
        _, log = ot.gromov.gromov_wasserstein(
            Cs[i], Cs[j], ps[i], ps[j], loss_fun="square_loss", log=True
        )
        D[i, j] = log["gw_dist"]
    return np.maximum(D, D.T)


def ott_matrix(prepared, epsilon: float, batch: int = 64):
    import jax
    import jax.numpy as jnp
    from ott.geometry import geometry
    from ott.problems.quadratic import quadratic_problem
    from ott.solvers.linear import sinkhorn
    from ott.solvers.quadratic import gromov_wasserstein

    solver = gromov_wasserstein.GromovWasserstein(
        sinkhorn.Sinkhorn(), epsilon=epsilon, relative_epsilon="mean"
    )
    Cs = jnp.stack([jnp.asarray(x.sample_geodesics(), jnp.float32) for x in prepared])
    ws = jnp.stack([jnp.asarray(x.measure / x.measure.sum(), jnp.float32) for x in prepared])

    @jax.jit
    def chunk(ia, ib):
        def one(i, j):
            problem = quadratic_problem.QuadraticProblem(
                geometry.Geometry(cost_matrix=Cs[i]),
                geometry.Geometry(cost_matrix=Cs[j]),
                a=ws[i],
                b=ws[j],
            )
            return solver(problem).primal_cost

        return jax.vmap(one)(ia, ib)

    K = len(prepared)
    iu, ju = np.triu_indices(K, 1)
    values = np.zeros(len(iu))
    for k in range(0, len(iu), batch):
        a, b = iu[k : k + batch], ju[k : k + batch]
        pad = batch - len(a)
        out = np.asarray(chunk(np.r_[a, np.full(pad, a[-1])], np.r_[b, np.full(pad, b[-1])]))
        values[k : k + len(a)] = out[: len(a)]
    D = np.zeros((K, K))
    D[iu, ju] = values
    return np.maximum(D, D.T)


def save_matrix(folder, name, D):
    """``D`` (any array) as ``folder``/<name as a file name>.npy, written whole or not at all."""
    path = os.path.join(folder, re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_") + ".npy")
    with open(path + ".tmp", "wb") as f:
        np.save(f, D)
    os.replace(path + ".tmp", path)


class Rows(list):
    """(name, matrix, seconds) rows; each is scored on one line and saved (with ``--save``) as
    soon as it is computed, so a long run's finished matrices survive an interruption."""

    def __init__(self, labels, folder=None):
        super().__init__()
        self.labels, self.folder = labels, folder

    def append(self, row):
        super().append(row)
        name, D, t = row
        score = gj.metrics.evaluate(D, self.labels)
        print(
            f"  {name}: NN {score['nn']:.3f}, bull's eye {score['bulls_eye']:.3f} ({t:.0f} s)",
            flush=True,
        )
        if self.folder:
            save_matrix(self.folder, name, D)


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--data", required=True)
    ap.add_argument("--classes", type=int, default=None)
    ap.add_argument("--per-class", type=int, default=None)
    ap.add_argument("--n-vertices", type=int, default=600)
    ap.add_argument("--n-samples", type=int, default=50)
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument(
        "--lp",
        type=float,
        nargs="*",
        default=[2.0],
        help="exponents of the L_p GH rows (default 2)",
    )
    ap.add_argument(
        "--ott-eps",
        type=float,
        nargs="*",
        default=[5e-3, 2e-2, 5e-2],
        help="relative ε of the OTT rows",
    )
    ap.add_argument(
        "--samplings", type=int, default=1,
        help="also rows with the least value over this many intrinsic samplings "
        "(pairwise_distances(samplings=K)) for GH L∞, each --lp and canonical forms, and for POT and "
        "OTT on the same K sample sets (the least of their values)",
    )  # fmt: skip
    ap.add_argument("--no-pot", action="store_true")
    ap.add_argument("--no-ott", action="store_true")
    ap.add_argument(
        "--save",
        metavar="DIR",
        help="also write each matrix (and the labels) there as .npy, each as soon as it is computed",
    )
    args = ap.parse_args()

    items = list_images(args.data, args.classes, args.per_class)
    shapes, labels = [], []
    t0 = time.perf_counter()
    for p, lab in items:
        try:
            shapes.append(gj.load_shape(p, n_vertices=args.n_vertices))
            labels.append(lab)
        except Exception as e:  # noqa: BLE001
            warnings.warn(f"skipping {p}: {type(e).__name__}: {e}")
    t_load = time.perf_counter() - t0
    labels = np.array(labels)
    n_cls = len(np.unique(labels))
    print(
        f"{args.data}: {len(shapes)} shapes ({len(items) - len(shapes)} skipped), {n_cls} classes; "
        f"load + geodesics {t_load:.1f} s; n_vertices={args.n_vertices}, n_samples={args.n_samples}"
    )

    if args.save:
        os.makedirs(args.save, exist_ok=True)
        save_matrix(args.save, "labels", labels)
    rows = Rows(labels, args.save)
    run = dict(n_samples=args.n_samples, batch_size=args.batch_size, progress=False)
    (D_gh, L_gh), t = timed(
        lambda: gj.pairwise_distances(shapes, kind="gh", distance="linf", lower_bounds=True, **run)
    )
    rows.append(("GMDS GH L∞ (gmds_jax)", D_gh, t))
    for p in args.lp:
        D, t = timed(lambda: gj.pairwise_distances(shapes, kind="gh", distance="lp", p=p, **run))
        rows.append((f"GMDS GH L_p, p = {p:g} (gmds_jax)", D, t))
    if args.samplings > 1:
        many = dict(run, samplings=args.samplings)
        D, t = timed(lambda: gj.pairwise_distances(shapes, kind="gh", distance="linf", **many))
        rows.append((f"GMDS GH L∞, least of {args.samplings} samplings (gmds_jax)", D, t))
        for p in args.lp:
            D, t = timed(
                lambda: gj.pairwise_distances(shapes, kind="gh", distance="lp", p=p, **many)
            )
            rows.append((f"GMDS GH L_p, p = {p:g}, least of {args.samplings} samplings", D, t))
    D_cf, t = timed(
        lambda: gj.pairwise_distances(shapes, kind="cf", n_samples=args.n_samples, progress=False)
    )
    rows.append(("canonical forms (gmds_jax)", D_cf, t))
    if args.samplings > 1:
        D, t = timed(
            lambda: gj.pairwise_distances(
                shapes,
                kind="cf",
                n_samples=args.n_samples,
                samplings=args.samplings,
                progress=False,
            )
        )
        rows.append((f"canonical forms, least of {args.samplings} samplings", D, t))
    prepared, t_prep = timed(lambda: prepare_shapes(shapes, args.n_samples, "area"))
    D_gw = None
    if not args.no_pot:
        D_gw, t = timed(lambda: gw_matrix(prepared))
        rows.append(("POT exact GW (square loss)", D_gw, t + t_prep))
    if not args.no_ott:
        for eps in args.ott_eps:
            D, t = timed(lambda: ott_matrix(prepared, eps))
            rows.append((f"OTT-JAX entropic GW, ε = {eps:g} (relative)", D, t + t_prep))
    if args.samplings > 1:  # the peers on the same K sample sets, the least value kept
        sets = [prepared] + [
            prepare_shapes(shapes, args.n_samples, "area", sampling=k)
            for k in range(1, args.samplings)
        ]
        if not args.no_pot:
            D, t = timed(lambda: np.min([gw_matrix(s) for s in sets], axis=0))
            rows.append((f"POT exact GW, least of {args.samplings} samplings", D, t))
        if not args.no_ott:
            for eps in args.ott_eps:
                D, t = timed(lambda: np.min([ott_matrix(s, eps) for s in sets], axis=0))
                rows.append((f"OTT-JAX, ε = {eps:g}, least of {args.samplings} samplings", D, t))

    K = len(shapes)
    if args.save:
        save_matrix(args.save, "gh_lower_bounds", L_gh)
    print()
    print("| method | NN accuracy | bull's eye | mAP | seconds (incl. compile) | per pair |")
    print("|---|---|---|---|---|---|")
    for name, D, t in rows:
        score = gj.metrics.evaluate(D, labels)
        print(
            f"| {name} | {score['nn']:.3f} | {score['bulls_eye']:.3f} | {score['mean_average_precision']:.3f} | {t:.1f} | {t / (K * (K - 1) / 2) * 1e3:.1f} ms |"
        )
    iu = np.triu_indices(K, 1)
    assert np.all(L_gh[iu] <= D_gh[iu]), "a lower bound above its distance"
    positive = D_gh[iu] > 0  # (identical files are at distance 0: no gap to state)
    gap = (D_gh[iu] - L_gh[iu])[positive] / D_gh[iu][positive]
    print(
        f"\nGH L∞ certified gap (d − lower bound)/d over {len(gap)} pairs (d > 0; {np.sum(~positive)} at d = 0): "
        f"median {np.median(gap):.3f}, quartiles {np.quantile(gap, 0.25):.3f}-{np.quantile(gap, 0.75):.3f}, min {gap.min():.3f}"
    )
    same = (labels[iu[0]] == labels[iu[1]])[positive]
    print(
        f"  same class: median {np.median(gap[same]):.3f}; different classes: median {np.median(gap[~same]):.3f}"
    )
    if D_gw is not None:
        r = np.corrcoef(D_gh[iu], D_gw[iu])[0, 1]
        print(f"Pearson correlation of GH and GW over pairs: {r:.3f}")


if __name__ == "__main__":
    main()
