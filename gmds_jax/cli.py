"""The ``gmds-jax`` command line."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

__all__ = ["main"]


def _add_mesh_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--n-vertices", type=int, default=1000, help="target mesh size (±10%%), default 1000")
    p.add_argument("--threshold", type=float, default=None, help="grey threshold (default: mid-grey)")
    p.add_argument("--foreground", choices=("auto", "dark", "light"), default="auto", help="shape polarity (default: from the border)")
    p.add_argument("--geodesics", choices=("exact", "marching"), default="exact", help="geodesic method (default: exact)")


def _cmd_shape(args) -> int:
    import gmds_jax as gj
    from gmds_jax.plot import _pyplot, plot_shape, save_figure

    t0 = time.perf_counter()
    shape = gj.load_shape(
        args.image, n_vertices=args.n_vertices, threshold=args.threshold, foreground=args.foreground, geodesic_method=args.geodesics
    )
    samples = gj.farthest_point_sampling(shape.geodesics, min(args.samples, shape.n_vertices))
    seconds = time.perf_counter() - t0
    info = {
        "image": os.fspath(args.image),
        "vertices": shape.n_vertices,
        "faces": int(shape.faces.shape[0]),
        "area": float(shape.area),
        "diameter": float(shape.diameter),
        "min_angle_deg": shape.min_angle,
        "seconds": seconds,
    }
    print(json.dumps(info, indent=2))
    if args.plot:
        plt = _pyplot()
        fig, ax = plt.subplots(figsize=(7, 7))
        plot_shape(shape, samples=samples, source=int(samples[-1]) if args.source is None else args.source, ax=ax)
        save_figure(fig, args.plot)
        print(f"wrote {args.plot}", file=sys.stderr)
    return 0


def _cmd_demo(args) -> int:
    import numpy as np
    from tqdm import tqdm

    import gmds_jax as gj
    from gmds_jax._files import atomic_path
    from gmds_jax.plot import _pyplot, plot_shape, save_figure

    os.makedirs(args.out, exist_ok=True)
    plt = _pyplot()
    rows = []
    classes = gj.datasets.CLASSES
    fig, axes = plt.subplots(2, (len(classes) + 1) // 2, figsize=(5 * ((len(classes) + 1) // 2), 10))
    for k, (name, ax) in enumerate(tqdm(list(zip(classes, axes.ravel())), desc="demo shapes", unit="shape")):
        art = gj.datasets.articulated_shape(name, seed=k)
        t0 = time.perf_counter()
        shape = gj.load_shape(art.mask, n_vertices=args.n_vertices)
        seconds = time.perf_counter() - t0
        samples = gj.farthest_point_sampling(shape.geodesics, 30)
        mu = gj.voronoi_areas(shape.geodesics, samples, shape.areas)
        plot_shape(shape, samples=samples, source=int(samples[1]), ax=ax, title=f"{name}: V={shape.n_vertices}")
        rows.append(
            {
                "class": name,
                "vertices": shape.n_vertices,
                "faces": int(shape.faces.shape[0]),
                "min_angle_deg": round(shape.min_angle, 2),
                "mesh_area": float(shape.area),
                "mask_pixels": int(art.mask.sum()),
                "voronoi_area_sum": float(np.sum(mu)),
                "diameter": float(shape.diameter),
                "seconds": round(seconds, 3),
            }
        )
    save_figure(fig, os.path.join(args.out, "shapes.png"))
    with atomic_path(os.path.join(args.out, "report.json")) as tmp:
        with open(tmp, "w") as fh:
            json.dump({"shapes": rows}, fh, indent=2)
    for r in rows:
        print(
            f"{r['class']:>10}: V={r['vertices']:5d}  min angle {r['min_angle_deg']:5.1f}°  "
            f"area {r['mesh_area']:8.1f} (mask {r['mask_pixels']})  diameter {r['diameter']:6.1f}  {r['seconds']:.2f} s"
        )
    print(f"wrote {args.out}/shapes.png and {args.out}/report.json")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gmds-jax", description="Non-rigid 2-D shape analysis (GMDS, Gromov-Hausdorff) in JAX.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("shape", help="mesh a silhouette, report it and optionally plot mesh, samples and a geodesic field")
    p.add_argument("image", help="image file (PNG, GIF, BMP, PGM, TIFF, ...)")
    p.add_argument("--plot", metavar="OUT.png", help="write a figure of the mesh, samples and distance field")
    p.add_argument("--samples", type=int, default=50, help="farthest-point samples to draw (default 50)")
    p.add_argument("--source", type=int, default=None, help="vertex whose distance field is drawn (default: the last sample)")
    _add_mesh_options(p)
    p.set_defaults(func=_cmd_shape)

    p = sub.add_parser("demo", help="run on the built-in articulated shapes and write a small report with figures")
    p.add_argument("--out", default="demo-out", help="output folder (default ./demo-out)")
    p.add_argument("--n-vertices", type=int, default=800, help="mesh size per shape (default 800)")
    p.set_defaults(func=_cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ValueError as err:  # bad input: one clear line, no traceback
        print(f"gmds-jax {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
