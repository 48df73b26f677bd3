"""Shape retrieval on a folder of silhouettes: GMDS Gromov-Hausdorff (L∞ and L_p) vs canonical
forms vs POT exact GW vs OTT-JAX entropic GW, with GH's certified lower bounds.

    python benchmarks/retrieval.py --data DIR [--classes N] [--per-class M] [--n-vertices 600] [--n-samples 50]
        [--lp 2 4] [--ott-eps 0.005 0.02 0.05] [--samplings K] [--refine PASSES] [--no-pot] [--no-ott]
        [--save DIR [--resume]]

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
reported separately).  ``--refine PASSES`` adds, per GH matrix, the row of
``gj.refine_matrix`` (pairs above their best two-leg path solved again from composed maps).
``--save DIR`` writes every matrix (each sampling's too) as soon as it is
computed, and ``--resume`` continues a stopped run from DIR: a run of many samplings on a large
set (hours) can be split over several processes.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import re
import time
import warnings
from collections import defaultdict

import numpy as np

import gmds_jax as gj
from gmds_jax.pairwise import prepare_shapes, prepared_samples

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


def file_name(name):
    """The .npy file name of a matrix called ``name`` (row names are the keys)."""
    return re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_") + ".npy"


def _write_whole(path, write):
    """``write(file)`` to ``path`` through a temporary file: the file is whole or absent."""
    with open(path + ".tmp", "wb") as f:
        write(f)
    os.replace(path + ".tmp", path)


def save_matrix(folder, name, D):
    """``D`` (any array) as ``folder``/<name as a file name>.npy, written whole or not at all."""
    _write_whole(os.path.join(folder, file_name(name)), lambda f: np.save(f, D))


class Saved:
    """The matrices of a run, kept in ``--save`` DIR as they are computed (each whole or not
    at all, its seconds in ``seconds.json``); with ``--resume`` a matrix already there, from a
    run with the same settings and shapes (``settings.json``), is read instead of computed.  A
    run of many samplings can so be stopped and continued, in another process or session."""

    def __init__(self, folder, settings, resume):
        self.folder, self.resume, self.seconds = folder, resume, {}
        if not folder:
            if resume:
                raise SystemExit("--resume needs --save DIR (the folder to continue)")
            return
        os.makedirs(folder, exist_ok=True)
        path = os.path.join(folder, "settings.json")
        if resume and os.path.exists(path):
            with open(path) as f:
                before = json.load(f)
            if before != settings:
                changed = sorted(k for k in settings if before.get(k) != settings[k])
                raise SystemExit(
                    f"--resume: {folder} holds a run with other settings ({', '.join(changed)}); "
                    "save this run elsewhere"
                )
            seconds = os.path.join(folder, "seconds.json")
            if os.path.exists(seconds):
                with open(seconds) as f:
                    self.seconds = json.load(f)
        self._write_json("settings.json", settings)

    def _write_json(self, name, value):
        text = json.dumps(value, indent=1).encode()
        _write_whole(os.path.join(self.folder, name), lambda f: f.write(text))

    def put(self, name, D, seconds):
        if self.folder:
            save_matrix(self.folder, name, D)
            self.seconds[name] = seconds
            self._write_json("seconds.json", self.seconds)

    def get(self, name, compute, needs=()):
        """(matrix, seconds): ``compute()``'s, timed and saved; or, resuming, the saved ones
        (when the matrices named in ``needs``, saved with it, are there too)."""
        if self.resume and all(self.has(n) for n in (name, *needs)):
            return self.read(name), self.seconds[name]
        D, t = timed(compute)
        self.put(name, D, t)
        return D, t

    def has(self, name):
        return name in self.seconds and os.path.exists(os.path.join(self.folder, file_name(name)))

    def read(self, name):
        return np.load(os.path.join(self.folder, file_name(name)))


def report(name, D, seconds, labels):
    """One progress line: the matrix's scores as soon as it is computed (or read)."""
    score = gj.metrics.evaluate(D, labels)
    print(
        f"  {name}: NN {score['nn']:.3f}, bull's eye {score['bulls_eye']:.3f} ({seconds:.0f} s)",
        flush=True,
    )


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
        "(as pairwise_distances(samplings=K): sampling k's matrix from "
        "prepare_shapes(..., sampling=k), k = 0 being the one-sampling row's) for GH L∞, each "
        "--lp and canonical forms, and for POT and OTT on the same K sample sets",
    )  # fmt: skip
    ap.add_argument(
        "--no-linf-samplings",
        action="store_true",
        help="with --samplings: no least-of-K row for GH L∞ (K more L∞ matrices)",
    )
    ap.add_argument(
        "--refine", type=int, default=0, metavar="PASSES",
        help="also a row per GH matrix (sampling 0) after gj.refine_matrix(passes=PASSES): its "
        "pairs more than 5 %% above their best two-leg path solved again from composed maps "
        "(seconds: the matrix's plus the refinement's)",
    )  # fmt: skip
    ap.add_argument("--no-pot", action="store_true")
    ap.add_argument("--no-ott", action="store_true")
    ap.add_argument(
        "--save",
        metavar="DIR",
        help="also write each matrix (each sampling's too, and the labels) there as .npy, each "
        "as soon as it is computed",
    )
    ap.add_argument(
        "--resume",
        action="store_true",
        help="with --save DIR: read the matrices a stopped run of the same settings left there "
        "instead of computing them again (their seconds from DIR/seconds.json)",
    )
    args = ap.parse_args()

    items = list_images(args.data, args.classes, args.per_class)
    shapes, labels, files = [], [], []
    t0 = time.perf_counter()
    for p, lab in items:
        try:
            shapes.append(gj.load_shape(p, n_vertices=args.n_vertices))
            labels.append(lab)
            files.append(os.path.relpath(p, args.data))
        except Exception as e:  # noqa: BLE001
            warnings.warn(f"skipping {p}: {type(e).__name__}: {e}")
    t_load = time.perf_counter() - t0
    labels = np.array(labels)
    n_cls = len(np.unique(labels))
    print(
        f"{args.data}: {len(shapes)} shapes ({len(items) - len(shapes)} skipped), {n_cls} classes; "
        f"load + geodesics {t_load:.1f} s; n_vertices={args.n_vertices}, n_samples={args.n_samples}"
    )

    settings = dict(
        data=os.path.abspath(args.data), files=files, n_vertices=args.n_vertices,
        n_samples=args.n_samples, batch_size=args.batch_size, gmds_jax=gj.__version__,
    )  # fmt: skip
    saved = Saved(args.save, settings, args.resume)
    if args.save:
        save_matrix(args.save, "labels", labels)
    run = dict(n_samples=args.n_samples, batch_size=args.batch_size, progress=False)
    prepared = {}  # (sampling k, samples) → unit-area sample sets, while sampling k is solved

    def sample_sets(k, n=args.n_samples):
        if (k, n) not in prepared:
            prepared[k, n] = prepare_shapes(shapes, n, "area", sampling=k)
        return prepared[k, n]

    def gmds(k, **how):
        """Sampling k's matrix, on the sets samplings=K prepares (k = 0: prepared inside)."""
        source = sample_sets(k, prepared_samples(how["kind"], args.n_samples)) if k else shapes
        return gj.pairwise_distances(source, **how, **run)

    bounds = {}

    def linf(k):  # sampling 0 with the bounds, saved before their matrix (which then has them)
        if k:
            return gmds(k, kind="gh", distance="linf")
        D, bounds["L"] = gmds(0, kind="gh", distance="linf", lower_bounds=True)
        saved.put("gh_lower_bounds", bounds["L"], 0.0)
        return D

    # Each method: its row's name, its least-of-K row's, sampling k → matrix, how many samplings,
    # and what its sampling-0 matrix is saved with (resumed only when that is there too).
    linf_row, pot_row = "GMDS GH L∞ (gmds_jax)", "POT exact GW (square loss)"
    many = args.samplings
    methods = [
        (linf_row, "GMDS GH L∞", linf, 1 if args.no_linf_samplings else many, ("gh_lower_bounds",))
    ]
    gh_values = {linf_row: dict(distance="linf")}  # what each GH row holds, for --refine
    for p in args.lp:
        lp = functools.partial(gmds, kind="gh", distance="lp", p=p)
        methods.append(
            (f"GMDS GH L_p, p = {p:g} (gmds_jax)", f"GMDS GH L_p, p = {p:g}", lp, many, ())
        )
        gh_values[methods[-1][0]] = dict(distance="lp", p=p)
    cf = functools.partial(gmds, kind="cf")
    methods.append(("canonical forms (gmds_jax)", "canonical forms", cf, many, ()))
    if not args.no_pot:
        pot = lambda k: gw_matrix(sample_sets(k))  # noqa: E731
        methods.append((pot_row, "POT exact GW", pot, many, ()))
    for eps in [] if args.no_ott else args.ott_eps:
        ott = lambda k, eps=eps: ott_matrix(sample_sets(k), eps)  # noqa: E731
        name = f"OTT-JAX entropic GW, ε = {eps:g} (relative)"
        methods.append((name, f"OTT-JAX, ε = {eps:g}", ott, many, ()))
    # Sampling by sampling (each sampling's sample sets held only while it is solved, and their
    # preparation counted in the first matrix that needs them), every matrix saved as it is
    # computed; the least of the K per pair at the end (the matrix of the library's
    # samplings=K: tests/test_samplings.py).
    each = {name: [] for name, *_ in methods}
    for k in range(many):
        for name, _, matrix, samplings, saved_with in methods:
            if k < samplings:
                key = name if k == 0 else f"{name}, sampling {k}"
                each[name].append(saved.get(key, lambda: matrix(k), () if k else saved_with))
                report(key, *each[name][-1], labels)
        for key in [key for key in prepared if key[0] == k]:
            del prepared[key]
    rows = []
    for name, least_name, *_ in methods:
        rows.append((name, *each[name][0]))
        if args.refine and name in gh_values:
            D, t = each[name][0]
            key = f"{name} + refine_matrix, {args.refine} pass(es)"
            R, t_refine = saved.get(
                key,
                lambda: gj.refine_matrix(
                    shapes, D, n_samples=args.n_samples, passes=args.refine, progress=False,
                    **gh_values[name],
                ),
            )  # fmt: skip
            iu = np.triu_indices(len(D), 1)
            print(
                f"  {key}: {np.sum(R[iu] < D[iu])} of {len(iu[0])} pairs lowered, mean "
                f"{np.mean(D[iu]):.4g} → {np.mean(R[iu]):.4g} ({t_refine:.0f} s)"
            )
            rows.append((key, R, t + t_refine))
        if len(each[name]) > 1:
            least = np.min([D for D, _ in each[name]], axis=0)
            seconds = sum(t for _, t in each[name])
            row = (f"{least_name}, least of {len(each[name])} samplings", least, seconds)
            saved.put(*row)
            rows.append(row)
    D_gh = each[linf_row][0][0]
    L_gh = bounds["L"] if "L" in bounds else saved.read("gh_lower_bounds")
    D_gw = each[pot_row][0][0] if pot_row in each else None

    K = len(shapes)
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
