"""Shape retrieval on a folder of silhouettes: GMDS Gromov-Hausdorff vs canonical forms vs POT GW.

    python benchmarks/retrieval.py --data DIR [--classes N] [--per-class M] [--n-vertices 600] [--n-samples 50]

Labels come from file names ``<prefix><class>_<index>.<ext>`` (Tari-1000 ``obj12_3.pgm.png.png``,
Kimia-99 ``trainimage4_7.png``) or, failing that, from the image's subfolder.  The subset is the
first ``--classes`` classes (sorted numerically) and the first ``--per-class`` images of each
(sorted by index).  On the same shapes, in the same run: d_GH by GMDS
(``pairwise_distances(kind="gh")``), canonical forms (``kind="cf"``), and POT's exact
Gromov-Wasserstein (``ot.gromov.gromov_wasserstein``, square loss) between the unit-area
``--n-samples`` farthest-point sample geodesics with their Voronoi measures (GW value =
``log["gw_dist"]``; upper triangle solved, mirrored).  Scores: nearest-neighbour accuracy and
bull's eye (2 × class size).  Seconds are wall time of each matrix (GMDS/CF include compile;
loading and geodesics are shared and reported separately).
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
    raise ValueError(f"cannot read a class label from {path!r}")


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
    classes = sorted(by_class, key=lambda c: (c[0], c[1]) if isinstance(c[1], int) else (c[0], 10**9, c[1]))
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
        _, log = ot.gromov.gromov_wasserstein(Cs[i], Cs[j], ps[i], ps[j], loss_fun="square_loss", log=True)
        D[i, j] = log["gw_dist"]
    return np.maximum(D, D.T)


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--classes", type=int, default=None)
    ap.add_argument("--per-class", type=int, default=None)
    ap.add_argument("--n-vertices", type=int, default=600)
    ap.add_argument("--n-samples", type=int, default=50)
    ap.add_argument("--batch-size", type=int, default=16)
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
    print(f"{args.data}: {len(shapes)} shapes ({len(items) - len(shapes)} skipped), {n_cls} classes; "
          f"load + geodesics {t_load:.1f} s; n_vertices={args.n_vertices}, n_samples={args.n_samples}")

    rows = []
    D_gh, t = timed(lambda: gj.pairwise_distances(shapes, kind="gh", n_samples=args.n_samples, batch_size=args.batch_size, progress=False))
    rows.append(("GMDS GH (gmds_jax)", D_gh, t))
    D_cf, t = timed(lambda: gj.pairwise_distances(shapes, kind="cf", n_samples=args.n_samples, progress=False))
    rows.append(("canonical forms (gmds_jax)", D_cf, t))
    prepared, t_prep = timed(lambda: prepare_shapes(shapes, args.n_samples, "area"))
    D_gw, t = timed(lambda: gw_matrix(prepared))
    rows.append(("POT exact GW (square loss)", D_gw, t + t_prep))

    K = len(shapes)
    print()
    print("| method | NN accuracy | bull's eye | seconds (incl. compile) | per pair |")
    print("|---|---|---|---|---|")
    for name, D, t in rows:
        nn = gj.metrics.nearest_neighbor_accuracy(D, labels)
        be = gj.metrics.bullseye(D, labels)
        print(f"| {name} | {nn:.3f} | {be:.3f} | {t:.1f} | {t / (K * (K - 1) / 2) * 1e3:.1f} ms |")
    r = np.corrcoef(D_gh[np.triu_indices(K, 1)], D_gw[np.triu_indices(K, 1)])[0, 1]
    print(f"\nPearson correlation of GH and GW over pairs: {r:.3f}")


if __name__ == "__main__":
    main()
