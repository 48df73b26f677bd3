"""The ``gmds-jax`` command line."""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import time
import warnings

__all__ = ["main"]


def _integer(minimum: int):
    """argparse type: an integer >= ``minimum`` (refused by argparse, exit 2, before any work)."""

    def integer(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        return value

    return integer


def _number(low: float | None = None, high: float | None = None, *, low_open: bool = False):
    """argparse type: a finite float in [low, high] (``low_open``: (low, high])."""

    def number(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if value != value or value in (float("inf"), float("-inf")):
            raise argparse.ArgumentTypeError(f"must be finite, got {text}")
        if (low is not None and (value < low or (low_open and value == low))) or (
            high is not None and value > high
        ):
            bounds = f"{'(' if low_open else '['}{low if low is not None else '-inf'}, {high if high is not None else 'inf'}]"
            raise argparse.ArgumentTypeError(f"must be in {bounds}, got {value}")
        return value

    return number


def _figure_path(path: str | None, option: str = "--plot") -> str | None:
    """``path`` checked as a figure to write (extension, folder) before any work."""
    if path is None:
        return None
    from gmds_jax._files import check_output_path
    from gmds_jax.plot import figure_suffixes

    return check_output_path(path, option, figure_suffixes())


def _add_mesh_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--n-vertices",
        type=_integer(3),
        default=1000,
        help="target mesh size (±10%%), default 1000",
    )
    p.add_argument(
        "--threshold", type=_number(), default=None, help="grey threshold (default: mid-grey)"
    )
    p.add_argument(
        "--foreground",
        choices=("auto", "dark", "light"),
        default="auto",
        help="shape polarity (default: in a grey image the class that does not cover most of the border; in a 0/1 image the 1s)",
    )
    p.add_argument(
        "--geodesics",
        choices=("exact", "marching"),
        default="exact",
        help="geodesic method (default: exact)",
    )
    p.add_argument(
        "--on-multiple",
        choices=("warn", "error", "ignore"),
        default="warn",
        help="an image of several connected components: warn (default: keep the largest when the "
        "others are specks under 10%% of its area, else an error), error (refuse), ignore (keep the largest)",
    )  # fmt: skip


def _cmd_shape(args) -> int:
    import gmds_jax as gj
    from gmds_jax.plot import _pyplot, plot_shape, save_figure

    _figure_path(args.plot)
    t0 = time.perf_counter()
    shape = _load(args.image, args)
    if args.source is not None and args.source >= shape.n_vertices:
        raise ValueError(
            f"--source {args.source} is not a vertex: the mesh has {shape.n_vertices} (0 to {shape.n_vertices - 1})"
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
        plot_shape(
            shape,
            samples=samples,
            source=int(samples[-1]) if args.source is None else args.source,
            ax=ax,
        )
        save_figure(fig, args.plot)
        print(f"wrote {args.plot}", file=sys.stderr)
    return 0


def _add_gh_options(p: argparse.ArgumentParser, matrix: bool = False) -> None:
    p.add_argument(
        "--n-samples",
        type=_integer(3),
        default=50,
        help="farthest-point samples per shape (default 50)",
    )
    p.add_argument(
        "--loss",
        choices=("linf", "l2"),
        default=None if matrix else "linf",
        help="GMDS loss (default: the one --distance is: L_p, or linf with --distance linf)"
        if matrix
        else "GMDS loss (default linf, the paper's)",
    )  # fmt: skip
    p.add_argument(
        "--normalize",
        choices=("area", "none"),
        default="area",
        help="rescale each shape to unit area first (default), or keep pixel units",
    )


def _add_pair_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("a", help="first image")
    p.add_argument("b", help="second image")
    _add_mesh_options(p)
    _add_gh_options(p)


def _load(path, args):
    import gmds_jax as gj

    return gj.load_shape(
        path,
        n_vertices=args.n_vertices,
        threshold=args.threshold,
        foreground=args.foreground,
        geodesic_method=args.geodesics,
        on_multiple=args.on_multiple,
    )


def _scaled(shape, args, n_samples=None):
    """``Sampled`` shape (``n_samples``, default --n-samples), rescaled to unit area when
    --normalize area."""
    import gmds_jax as gj

    scale = 1.0 / float(shape.area) ** 0.5 if args.normalize == "area" else None
    return gj.sampled(shape, n_samples or args.n_samples, scale=scale)


def _unscaled_result(result, args, shape_a, shape_b):
    """Plot coordinates back in the images' pixel units."""
    import equinox as eqx

    if args.normalize != "area":
        return result
    sa, sb = float(shape_a.area) ** 0.5, float(shape_b.area) ** 0.5
    return eqx.tree_at(
        lambda r: (r.points_a, r.g_points, r.points_b, r.f_points),
        result,
        (result.points_a * sa, result.g_points * sa, result.points_b * sb, result.f_points * sb),
    )


def _cmd_compare(args) -> int:
    import gmds_jax as gj

    _figure_path(args.plot)
    t0 = time.perf_counter()
    a, b = _load(args.a, args), _load(args.b, args)
    n_cf = max(100, args.n_samples)  # canonical forms: more samples for the Hausdorff distance
    # every sub-computation's needs, before any solve
    for path, shape in ((args.a, a), (args.b, b)):
        if shape.n_vertices < n_cf:
            raise ValueError(
                f"{path}: the canonical-forms distance uses {n_cf} samples but the mesh has {shape.n_vertices} vertices; "
                f"use --n-vertices {math.ceil(n_cf / 0.9)} or more"  # meshes have n_vertices ± 10 %
            )
    A, B = _scaled(a, args), _scaled(b, args)
    gmds = dict(n_samples=args.n_samples, loss=args.loss)
    # the frontier program loads (seconds) on another core while GH and canonical forms run
    gj.distances.prefetch_partial(A, B, **gmds)
    result = gj.gromov_hausdorff(A, B, **gmds)
    cf = gj.canonical_forms_distance(_scaled(a, args, n_cf), _scaled(b, args, n_cf), n_samples=n_cf)
    partial = gj.partial_similarity(A, B, **gmds)
    seconds = time.perf_counter() - t0
    info = {
        "a": os.fspath(args.a),
        "b": os.fspath(args.b),
        "gromov_hausdorff": float(result.distance),
        "canonical_forms": cf,
        "salukwadze": float(partial.salukwadze),
        "dis_f": float(result.dis_f),
        "dis_g": float(result.dis_g),
        "dis_fg": float(result.dis_fg),
        "units": "unit-area shapes" if args.normalize == "area" else "pixels",
        "n_samples": args.n_samples,
        "vertices": [a.n_vertices, b.n_vertices],
        "seconds": seconds,
    }
    if args.json:
        print(json.dumps(info))
    else:
        print(
            f"Gromov-Hausdorff d = {info['gromov_hausdorff']:.6g}   canonical forms d = {cf:.6g}   "
            f"Salukwadze d_S = {info['salukwadze']:.4g}   ({info['units']}, {seconds:.1f} s)"
        )
    if args.plot:
        _correspondence_figure(
            a, b, _unscaled_result(result, args, a, b), args.plot, info["gromov_hausdorff"]
        )
    return 0


def _correspondence_figure(a, b, result, path, distance):
    from gmds_jax.plot import _pyplot, plot_correspondence, save_figure

    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.5))
    plot_correspondence(a, b, result, axes=axes)
    fig.suptitle(f"full correspondence (GMDS), d_GH = {distance:.4g}")
    save_figure(fig, path)
    print(f"wrote {path}", file=sys.stderr)


def _cmd_correspond(args) -> int:
    import gmds_jax as gj

    _figure_path(args.plot)
    a, b = _load(args.a, args), _load(args.b, args)
    result = gj.gromov_hausdorff(
        _scaled(a, args), _scaled(b, args), n_samples=args.n_samples, loss=args.loss
    )
    result = _unscaled_result(result, args, a, b)
    if args.json:
        print(
            json.dumps(
                {
                    "gromov_hausdorff": float(result.distance),
                    "points_a": result.points_a.tolist(),
                    "f_points": result.f_points.tolist(),
                }
            )
        )
    else:
        print(f"Gromov-Hausdorff d = {float(result.distance):.6g}")
    _correspondence_figure(a, b, result, args.plot, float(result.distance))
    return 0


def _cmd_partial(args) -> int:
    import gmds_jax as gj
    from gmds_jax.distances import DEFAULT_LAMBDAS

    _figure_path(args.plot)
    t0 = time.perf_counter()
    a, b = _load(args.a, args), _load(args.b, args)
    result = gj.partial_similarity(
        _scaled(a, args), _scaled(b, args), lambdas=args.lambdas or DEFAULT_LAMBDAS, n_samples=args.n_samples, delta=args.delta,
        crispness=args.crispness, ranked_start=args.ranked_start, loss=args.loss,
    )  # fmt: skip
    seconds = time.perf_counter() - t0
    k = int(result.index)
    info = {
        "a": os.fspath(args.a),
        "b": os.fspath(args.b),
        "salukwadze": float(result.salukwadze),
        "lambdas": [round(float(x), 6) for x in result.lambdas],  # float32 in the result
        "epsilons": [float(x) for x in result.epsilons],
        "partialities": [float(x) for x in result.partialities],
        "salukwadze_lambda": float(result.partialities[k]),
        "gromov_hausdorff_upper_bound": float(result.epsilons[0])
        if float(result.lambdas[0]) == 0.0
        else None,
        "part_samples": [int(result.part_a.sum()), int(result.part_b.sum())],
        "units": "unit-area shapes" if args.normalize == "area" else "pixels",
        "seconds": seconds,
    }
    if args.json:
        print(json.dumps(info))
    else:
        print(
            f"Salukwadze d_S = {info['salukwadze']:.4g} at λ = {info['salukwadze_lambda']:.3f}   ({info['units']}, {seconds:.1f} s)"
        )
        print("  λ      ε(λ)")
        for lam, eps in zip(info["lambdas"], info["epsilons"]):
            print(f"  {lam:5.3f}  {eps:.4g}")
    if args.plot:
        from gmds_jax.plot import plot_partial, save_figure

        fig = plot_partial(a, b, _unscaled_result(result, args, a, b))
        fig.suptitle(
            f"partial similarity: {os.path.basename(args.a)} vs {os.path.basename(args.b)}, d_S = {info['salukwadze']:.3g}"
        )
        save_figure(fig, args.plot)
        print(f"wrote {args.plot}", file=sys.stderr)
    return 0


def _names_path(out: str) -> str:
    """Where ``_save_matrix`` writes the row names of the matrix file ``out``."""
    return (out[:-4] if out.endswith(".npy") else out) + ".names.txt"


def _save_npy(array, path: str) -> None:
    """``array`` written to ``path`` atomically (complete or absent)."""
    import numpy as np

    from gmds_jax._files import atomic_path

    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, array)


def _save_matrix(D, names, out):
    from gmds_jax._files import atomic_path

    _save_npy(D, out)
    with atomic_path(_names_path(out)) as tmp:
        with open(tmp, "w") as fh:
            fh.write("\n".join(names) + "\n")
    return _names_path(out)


def _chunks_folder(out: str) -> str:
    """Where ``matrix`` keeps the finished chunks of pairs of ``out`` until it is written."""
    folder, name = os.path.split(os.path.abspath(out))
    return os.path.join(folder, f".{name}.chunks")


def _prepared(paths, args, n_samples: int):
    """The image files ``paths`` as ``PreparedShapes`` (through the shape cache unless
    --no-cache).  The matrix prepares them (or finds them in the cache) under progress bars
    that are closed before any error is printed; errors name the file."""
    import gmds_jax as gj

    cache = False if args.no_cache else args.cache
    return gj.PreparedShapes(
        paths, n_samples=n_samples, normalize=args.normalize, cache=cache, n_vertices=args.n_vertices, threshold=args.threshold,
        foreground=args.foreground, geodesic_method=args.geodesics, on_multiple=args.on_multiple,
    )  # fmt: skip


def _distributed(args) -> None:
    """``jax.distributed.initialize`` from --coordinator (``auto``: the cluster's own variables,
    e.g. SLURM or Open MPI), before any other JAX call; CPU processes talk through gloo."""
    if args.coordinator is None:
        if args.num_processes is not None or args.process_id is not None:
            raise ValueError("--num-processes and --process-id go with --coordinator HOST:PORT")
        return
    import jax

    if args.coordinator != "auto":
        if args.num_processes is None or args.process_id is None:
            raise ValueError("--coordinator HOST:PORT needs --num-processes and --process-id")
        if args.process_id >= args.num_processes:
            raise ValueError(
                f"--process-id {args.process_id} must be below --num-processes {args.num_processes}"
            )
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if args.coordinator == "auto":
        jax.distributed.initialize()
    else:
        jax.distributed.initialize(
            coordinator_address=args.coordinator,
            num_processes=args.num_processes,
            process_id=args.process_id,
        )


def _lower_path(out: str) -> str:
    """Where ``gmds-jax matrix --lower-bounds`` writes the lower bounds of the matrix ``out``."""
    return (out[:-4] if out.endswith(".npy") else out) + ".lower.npy"


def _print_estimate(plan: dict) -> None:
    mib = 2.0**20
    blocks = (
        "1 block"
        if plan["blocks"] == 1
        else f"{plan['blocks']} blocks of {plan['block_size']} shapes ({plan['block_pairs']} block pairs)"
    )
    print(
        f"{plan['shapes']} shapes, {plan['pairs']} pairs, {plan['groups']} size group(s), {blocks}"
    )
    print(
        f"memory model: {plan['bytes_per_shape'] / mib:.1f} MiB per shape in flight, at most {plan['shapes_in_flight']} in flight ({plan['bytes_in_flight'] / mib:.0f} MiB)"
    )
    print(
        f"calibration: {plan['calibration_pairs']} pairs of {plan['calibration_shapes']} shapes at {plan['pairs_per_s']:.1f} pairs/s "
        f"(compilation {plan['compile_s']:.1f} s, nothing once cached), peak memory {plan['peak_rss_calibration'] / mib:.0f} MiB"
    )
    print(
        f"expected: {plan['expected_s']:.0f} s of solving ({plan['expected_s'] / 3600:.2f} h), peak memory {plan['expected_peak_rss'] / mib:.0f} MiB"
    )
    print(json.dumps(plan))


def _cmd_matrix(args) -> int:
    import gmds_jax as gj
    from gmds_jax._files import check_output_path

    gh_only = {
        "--distance": args.distance,
        "--p": args.p,
        "--lower-bounds": args.lower_bounds or None,
        "--refine": args.refine or None,
    }
    if args.kind != "gh" and any(v is not None for v in gh_only.values()):
        raise ValueError(
            f"{', '.join(k for k, v in gh_only.items() if v is not None)}: only with --kind gh"
        )
    if args.kind == "partial" and args.samplings != 1:
        raise ValueError("--samplings: only with --kind gh or cf")
    if args.refine and args.coordinator is not None:
        raise ValueError("--refine: one process only (it solves the pairs it picks one by one)")
    # what the matrix holds, with pairwise_distances' defaults (checked here, said at the end)
    value, p = gj.pairwise.matrix_value(args.kind, args.loss, args.distance)
    p = p if args.p is None else args.p
    if args.p is not None and value != "lp":
        raise ValueError("--p is the exponent of --distance lp")
    if args.kind == "cf" and args.loss is not None:
        raise ValueError(f"--loss {args.loss}: canonical forms (--kind cf) take no GMDS loss")
    check_output_path(args.out, "--out")
    check_output_path(_names_path(args.out), "--out (row names)")
    if args.lower_bounds:
        check_output_path(_lower_path(args.out), "--out (lower bounds)")
    _figure_path(args.plot)
    own = {
        os.path.realpath(p)
        for p in (args.out, _names_path(args.out), _lower_path(args.out), args.plot)
        if p
    }
    paths = gj.datasets.image_paths(args.folder)
    skipped = [
        p for p in paths if os.path.realpath(p) in own
    ]  # this command's own outputs, from an earlier run
    if skipped:
        print(f"skipping this command's own output(s): {', '.join(skipped)}", file=sys.stderr)
        paths = [p for p in paths if p not in skipped]
    if len(paths) < 2:
        raise ValueError(f"need at least two images in {args.folder!r}, found {len(paths)}")
    if args.no_cache and args.cache is not None:
        raise ValueError("--cache and --no-cache: choose one")
    if args.cache is not None:
        from gmds_jax._files import check_output_folder

        check_output_folder(args.cache, "--cache")
    _distributed(args)
    import jax

    if args.devices is not None and args.devices > len(jax.local_devices()):
        raise ValueError(
            f"--devices {args.devices}: this process has {len(jax.local_devices())} local device(s)"
        )
    t0 = time.perf_counter()
    chunks = _chunks_folder(args.out)
    gh = (
        {}
        if args.kind != "gh"
        else {
            "distance": args.distance,
            "lower_bounds": args.lower_bounds,
            **({"p": args.p} if args.p is not None else {}),
        }
    )
    settings = dict(
        kind=args.kind, n_samples=args.n_samples, normalize=args.normalize, batch_size=args.batch_size, threads=args.threads,
        loss=None if args.kind == "cf" else args.loss,
        block_size=args.block_size, devices=args.devices, **gh,
    )  # fmt: skip
    with _prepared(paths, args, gj.pairwise.prepared_samples(args.kind, args.n_samples)) as shapes:
        if args.estimate:
            gj.pairwise._prepared_infos(shapes, progress=True)
            plan = gj.pairwise.estimate(shapes, **settings)
            # one sampling calibrated; each further sampling solves every pair again
            plan.update(samplings=args.samplings, expected_s=plan["expected_s"] * args.samplings)
            _print_estimate(plan)
            return 0
        D = gj.pairwise_distances(
            shapes, checkpoint=None if args.no_resume else chunks, samplings=args.samplings,
            **settings,
        )  # fmt: skip
        if args.refine:
            refined = gj.refine_matrix(
                shapes, D[0] if args.lower_bounds else D, passes=args.refine,
                **{k: settings[k] for k in ("n_samples", "normalize", "loss")},
                **{k: v for k, v in gh.items() if k != "lower_bounds"},
            )  # fmt: skip
            D = (refined, D[1]) if args.lower_bounds else refined
    if jax.process_index() != 0:  # every process has the matrix; the first writes it
        return 0
    names = [os.path.basename(p) for p in paths]
    if args.lower_bounds:
        D, L = D
        _save_npy(L, _lower_path(args.out))
        print(
            f"wrote {_lower_path(args.out)} (certified lower bounds of the GH distances)",
            file=sys.stderr,
        )
    names_path = _save_matrix(D, names, args.out)
    shutil.rmtree(
        chunks, ignore_errors=True
    )  # the matrix is written: its chunks are no longer needed
    said = "gh L∞" if value == "linf" else f"gh L_p, p = {p:g}" if value == "lp" else value
    print(
        f"wrote {args.out} ({len(names)}×{len(names)}, {said}) and {names_path} in {time.perf_counter() - t0:.1f} s"
    )
    if args.plot:
        from gmds_jax.plot import _pyplot, plot_shape_space, save_figure

        plt = _pyplot()
        fig, ax = plt.subplots(figsize=(8, 7))
        plot_shape_space(D, names=[os.path.splitext(n)[0] for n in names], ax=ax)
        save_figure(fig, args.plot)
        print(f"wrote {args.plot}", file=sys.stderr)
    return 0


def _matrix_labels(matrix_path: str, rule: str | None):
    """The row names of a matrix file (its ``.names.txt``) and their labels by ``rule``:
    None or "prefix" (``metrics.labels_from_names``), "prefix:SEP", or a CSV file."""
    from gmds_jax.metrics import labels_from_names, read_labels

    names_path = _names_path(matrix_path)
    if not os.path.isfile(names_path):
        raise ValueError(
            f"{matrix_path}: no row names beside it ({names_path}); gmds-jax matrix writes them"
        )
    with open(names_path) as fh:
        names = [line.strip() for line in fh if line.strip()]
    if rule is None or rule == "prefix":
        return names, labels_from_names(names)
    if rule.startswith("prefix:"):
        separator = rule[len("prefix:") :]
        if not separator:
            raise ValueError("--labels prefix:SEP needs a separator, e.g. prefix:_")
        return names, labels_from_names(names, separator)
    if not os.path.isfile(rule):
        raise ValueError(
            f"--labels {rule!r}: neither 'prefix', 'prefix:SEP' nor an existing CSV file"
        )
    return names, read_labels(rule, names)


def _cmd_evaluate(args) -> int:
    import numpy as np

    from gmds_jax.metrics import evaluate, nearest_neighbor_confusion

    figure = _figure_path(args.plot)
    try:
        D = np.load(args.matrix, allow_pickle=False)
    except (ValueError, EOFError) as err:
        raise ValueError(f"{args.matrix}: not a readable .npy matrix ({err})") from None
    names, labels = _matrix_labels(args.matrix, args.labels)
    if D.ndim != 2 or D.shape != (len(names), len(names)):
        raise ValueError(
            f"{args.matrix}: a {D.shape} matrix for {len(names)} row names in {_names_path(args.matrix)}"
        )
    if not np.issubdtype(D.dtype, np.number) or not np.all(np.isfinite(D)):
        raise ValueError(f"{args.matrix}: the matrix has non-finite or non-numeric entries")
    scores = evaluate(D, labels, ranks=args.ranks)
    if args.json:
        print(json.dumps(scores))
    else:
        print(
            f"{scores['n']} shapes, {scores['classes']} classes (labels: {args.labels or 'prefix'})"
        )
        print(f"nearest neighbour  {scores['nn']:.3f}")
        print(f"bull's eye         {scores['bulls_eye']:.3f}")
        print(f"mean average prec. {scores['mean_average_precision']:.3f}")
        print(
            f"top-k (r = 1..{len(scores['top_k'])}) {' '.join(str(c) for c in scores['top_k'])} of {scores['n']}"
        )
    if figure:
        from gmds_jax.plot import plot_retrieval, save_figure

        classes, confusion = nearest_neighbor_confusion(D, labels)
        save_figure(plot_retrieval(scores, classes, confusion), figure)
        print(f"wrote {figure}", file=sys.stderr)
    return 0


def _cmd_demo(args) -> int:
    import numpy as np
    from tqdm import tqdm

    import gmds_jax as gj
    from gmds_jax._files import atomic_path, check_output_folder
    from gmds_jax.plot import _pyplot, plot_partial, plot_shape, plot_shape_space, save_figure

    unknown = [c for c in args.classes if c not in gj.datasets.CLASSES]
    if unknown:
        raise ValueError(
            f"unknown class(es) {', '.join(map(repr, unknown))} in --classes; choose from {', '.join(gj.datasets.CLASSES)}"
        )
    check_output_folder(args.out, "--out")
    os.makedirs(args.out, exist_ok=True)
    plt = _pyplot()
    rows = []
    classes = gj.datasets.CLASSES
    fig, axes = plt.subplots(
        2, (len(classes) + 1) // 2, figsize=(5 * ((len(classes) + 1) // 2), 10)
    )
    for k, (name, ax) in enumerate(
        tqdm(list(zip(classes, axes.ravel())), desc="demo shapes", unit="shape")
    ):
        art = gj.datasets.articulated_shape(name, seed=k)
        t0 = time.perf_counter()
        shape = gj.load_shape(art.mask, n_vertices=args.n_vertices)
        seconds = time.perf_counter() - t0
        samples = gj.farthest_point_sampling(shape.geodesics, 30)
        mu = gj.voronoi_areas(shape.geodesics, samples, shape.areas)
        plot_shape(
            shape,
            samples=samples,
            source=int(samples[1]),
            ax=ax,
            title=f"{name}: V={shape.n_vertices}",
        )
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

    # Distance matrix of a few poses per class, its shape space (Fig. 9) and a correspondence (Fig. 13).
    poses = gj.datasets.make_dataset(args.classes, args.poses, seed=1)
    posed = [
        gj.load_shape(p.mask, n_vertices=args.n_vertices)
        for p in tqdm(poses, desc="demo poses", unit="shape")
    ]
    labels = [p.class_name for p in poses]
    t0 = time.perf_counter()
    # The paper's L∞ value (the report's key), not the matrix default L_p: one GH program to compile.
    D = gj.pairwise_distances(posed, n_samples=args.n_samples, distance="linf")
    matrix_seconds = time.perf_counter() - t0
    names = [f"{lab}-{k % args.poses}" for k, lab in enumerate(labels)]
    _save_matrix(D, names, os.path.join(args.out, "distances.npy"))
    fig, ax = plt.subplots(figsize=(7, 6))
    plot_shape_space(
        D, labels=labels, ax=ax, title="shape space: 2-D MDS of Gromov-Hausdorff distances"
    )
    save_figure(fig, os.path.join(args.out, "shape_space.png"))
    a, b = posed[0], posed[1]
    result = gj.gromov_hausdorff(a, b, n_samples=args.n_samples)
    _correspondence_figure(
        a, b, result, os.path.join(args.out, "correspondence.png"), float(result.distance)
    )
    # Partial similarity (Fig. 12, 14): a shape against itself with an extra bar attached.
    mask = gj.datasets.articulated_shape("quadruped", seed=10).mask
    plain, barred = (
        gj.load_shape(m, n_vertices=args.n_vertices) for m in (mask, gj.datasets.with_bar(mask)[0])
    )
    partial = gj.partial_similarity(plain, barred, n_samples=args.n_samples)
    fig = plot_partial(plain, barred, partial)
    fig.suptitle(
        f"partial similarity: quadruped vs quadruped + bar, d_S = {float(partial.salukwadze):.3f}"
    )
    save_figure(fig, os.path.join(args.out, "partial.png"))
    nn = gj.metrics.nearest_neighbor_accuracy(D, labels)
    with atomic_path(os.path.join(args.out, "report.json")) as tmp:
        with open(tmp, "w") as fh:
            json.dump(
                {
                    "shapes": rows,
                    "matrix": {
                        "names": names,
                        "gromov_hausdorff_unit_area": D.tolist(),
                        "nearest_neighbor_accuracy": nn,
                        "seconds": matrix_seconds,
                    },
                    "correspondence": {
                        "a": names[0],
                        "b": names[1],
                        "gromov_hausdorff_pixels": float(result.distance),
                    },
                    "partial": {
                        "pair": "quadruped vs quadruped with an extra bar",
                        "salukwadze": float(partial.salukwadze),
                        "lambdas": [float(x) for x in partial.lambdas],
                        "epsilons_pixels": [float(x) for x in partial.epsilons],
                    },
                },
                fh,
                indent=2,
            )
    for r in rows:
        print(
            f"{r['class']:>10}: V={r['vertices']:5d}  min angle {r['min_angle_deg']:5.1f}°  "
            f"area {r['mesh_area']:8.1f} (mask {r['mask_pixels']})  diameter {r['diameter']:6.1f}  {r['seconds']:.2f} s"
        )
    print(
        f"Gromov-Hausdorff matrix ({len(names)} shapes, unit area, {matrix_seconds:.1f} s), nearest-neighbour accuracy {nn:.0%}:"
    )
    print("          " + " ".join(f"{n[:8]:>8}" for n in names))
    for n, row in zip(names, D):
        print(f"{n[:9]:>9} " + " ".join(f"{x:8.3f}" for x in row))
    eps = ", ".join(f"{e:.1f}" for e in np.asarray(partial.epsilons))
    print(
        f"partial similarity, quadruped vs quadruped + bar: frontier ε(λ = 0, 0.05, ...) = {eps} px, Salukwadze d_S = {float(partial.salukwadze):.3f}"
    )
    print(
        f"wrote {args.out}/: shapes.png, shape_space.png, correspondence.png, partial.png, distances.npy, distances.names.txt, report.json"
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gmds-jax",
        description="Non-rigid 2-D shape analysis (GMDS, Gromov-Hausdorff, partial similarity) in JAX.",
        epilog="Caches (per user, under ~/.cache/gmds_jax): compiled solvers (GMDS_JAX_COMPILATION_CACHE=DIR or off), "
        "meshes of image files (GMDS_JAX_MESH_CACHE=DIR or off) and, for matrix, prepared shapes with their geodesics "
        "(GMDS_JAX_SHAPE_CACHE=DIR or off, or --cache/--no-cache; ~4·V² bytes per shape); a second run over the same files "
        "compiles, meshes and computes no geodesics.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser(
        "shape",
        help="mesh a silhouette, report it and optionally plot mesh, samples and a geodesic field",
    )
    p.add_argument("image", help="image file (PNG, GIF, BMP, PGM, TIFF, ...)")
    p.add_argument(
        "--plot", metavar="OUT.png", help="write a figure of the mesh, samples and distance field"
    )
    p.add_argument(
        "--samples",
        type=_integer(1),
        default=50,
        help="farthest-point samples to draw (default 50)",
    )
    p.add_argument(
        "--source",
        type=_integer(0),
        default=None,
        help="vertex whose distance field is drawn (default: the last sample)",
    )
    _add_mesh_options(p)
    p.set_defaults(func=_cmd_shape)

    p = sub.add_parser(
        "compare", help="Gromov-Hausdorff and canonical-forms distances between two silhouettes"
    )
    _add_pair_arguments(p)
    p.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object (keys gromov_hausdorff, canonical_forms, salukwadze, seconds, ...)",
    )
    p.add_argument("--plot", metavar="OUT.png", help="also write the correspondence figure")
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser(
        "correspond",
        help="full correspondence between two silhouettes (figure: matching Voronoi cells)",
    )
    _add_pair_arguments(p)
    p.add_argument("--plot", metavar="OUT.png", required=True, help="figure to write")
    p.add_argument("--json", action="store_true", help="print the samples and their images as JSON")
    p.set_defaults(func=_cmd_correspond)

    p = sub.add_parser(
        "partial",
        help="partial similarity: Pareto frontier, Salukwadze distance, parts and partial correspondence",
    )
    _add_pair_arguments(p)
    p.add_argument(
        "--plot",
        metavar="OUT.png",
        help="write the frontier and the parts with the partial correspondence",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object (salukwadze, lambdas, epsilons, ...)",
    )
    p.add_argument(
        "--lambdas",
        type=_number(0.0, 1.0),
        nargs="+",
        default=None,
        help="partiality bounds, fractions of the total area (default 0, 0.05, ..., 0.4)",
    )
    p.add_argument(
        "--delta",
        type=_number(0.0, 1.0, low_open=True),
        default=0.5,
        help="membership threshold of the crisp parts (default 0.5)",
    )
    p.add_argument(
        "--crispness",
        type=_number(1.0),
        default=1.0,
        help="D / max diameter of the out-of-part terms (>= 1, default 1; larger: crisper parts)",
    )
    p.add_argument(
        "--ranked-start",
        type=_number(0.0),
        default=0.05,
        help="robust scale (fraction of the larger diameter) of the maps whose residuals rank "
        "the samples for one of the two starting parts at every lambda (the other ranks them "
        "by distance distributions; default 0.05; 0: both off)",
    )
    p.set_defaults(func=_cmd_partial)

    p = sub.add_parser(
        "matrix", help="distance matrix of all images in a folder (rows in sorted file-name order)"
    )
    p.add_argument("folder", help="folder of images")
    p.add_argument(
        "--out",
        required=True,
        metavar="D.npy",
        help="matrix file; names go to D.names.txt beside it",
    )
    p.add_argument(
        "--kind", choices=("gh", "cf", "partial"), default="gh",
        help="gh (default, Gromov-Hausdorff), cf (canonical forms), partial (Salukwadze distance; slow: a frontier per pair)",
    )  # fmt: skip
    p.add_argument(
        "--distance", choices=("linf", "lp"), default=None,
        help="gh value of each pair: lp (default: ½ measure-weighted L_p mean distortion at --p, of maps "
        "optimised for it; the best retrieval measured) or linf (default with --loss linf: ½ max distortion, the paper's)",
    )  # fmt: skip
    p.add_argument(
        "--p", type=_number(1.0), default=None, help="exponent of --distance lp (default 1; 2 with --loss l2)"
    )  # fmt: skip
    p.add_argument(
        "--lower-bounds",
        action="store_true",
        help="also write D.lower.npy: certified lower bounds of the GH distances (gh only)",
    )
    p.add_argument(
        "--samplings", type=_integer(1), default=1,
        help="gh, cf: solve each pair on this many intrinsic farthest-point samplings and keep the least value "
        "(that many times the time; better retrieval, see the README; default 1)",
    )  # fmt: skip
    p.add_argument(
        "--refine", type=_integer(0), default=0, metavar="PASSES",
        help="gh: then solve again every pair more than 5%% above its best two-leg path d(a,k) + d(k,b), "
        "from the maps composed along it, keeping the lower value (gmds_jax.refine_matrix; PASSES rounds, "
        "default 0: off; 1 is about twice the matrix's time on Kimia-99, for better retrieval: see the README)",
    )  # fmt: skip
    p.add_argument(
        "--plot",
        metavar="SPACE.png",
        help="also write the shape-space figure (2-D MDS of the matrix)",
    )
    p.add_argument(
        "--batch-size", type=_integer(1), default=16, help="pairs per vmapped chunk (default 16)"
    )
    p.add_argument(
        "--no-resume", action="store_true",
        help="solve every pair (by default finished chunks are kept in .D.npy.chunks/ beside --out until the matrix is written, "
        "and a rerun of an interrupted command continues from them)",
    )  # fmt: skip
    p.add_argument(
        "--threads",
        type=_integer(1),
        default=None,
        help="chunks solved at once (default: 2 on a multi-core CPU with one device, else 1)",
    )
    p.add_argument(
        "--cache",
        metavar="DIR",
        default=None,
        help="prepared-shape cache (default: $GMDS_JAX_SHAPE_CACHE, else ~/.cache/gmds_jax/shapes)",
    )
    p.add_argument("--no-cache", action="store_true", help="keep no prepared shapes after the run")
    p.add_argument(
        "--block-size",
        type=_integer(2),
        default=None,
        help="shapes per block in memory (default: as many as fit 1 GiB)",
    )
    p.add_argument(
        "--devices",
        type=_integer(1),
        default=None,
        help="local devices that share each chunk (default: all)",
    )
    p.add_argument(
        "--estimate",
        action="store_true",
        help="prepare the shapes, time one chunk, print the expected time and memory (JSON) and stop",
    )
    p.add_argument(
        "--coordinator",
        metavar="HOST:PORT",
        default=None,
        help="several processes: the coordinator's address (jax.distributed), or auto",
    )
    p.add_argument(
        "--num-processes",
        type=_integer(1),
        default=None,
        help="with --coordinator: how many processes take part",
    )
    p.add_argument(
        "--process-id",
        type=_integer(0),
        default=None,
        help="with --coordinator: this process's rank (0 writes the outputs)",
    )
    _add_mesh_options(p)
    _add_gh_options(p, matrix=True)
    p.set_defaults(func=_cmd_matrix)

    p = sub.add_parser(
        "evaluate",
        help="retrieval scores of a distance matrix (nearest neighbour, top-k, bull's eye, precision-recall)",
    )
    p.add_argument(
        "matrix",
        metavar="D.npy",
        help="matrix from gmds-jax matrix (its row names D.names.txt beside it)",
    )
    p.add_argument(
        "--labels", default=None, metavar="prefix|prefix:SEP|FILE.csv",
        help="class of each row: prefix (default: the file name before its last '-' or '_', else before its trailing digits), "
        "prefix:SEP (before the last SEP), or a CSV file of name,label rows",
    )  # fmt: skip
    p.add_argument(
        "--ranks", type=_integer(1), default=10, help="ranks of the top-k table (default 10)"
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object (keys nn, top_k, bulls_eye, n, ...)",
    )
    p.add_argument(
        "--plot",
        metavar="PR.png",
        help="write the precision-recall curve and the nearest-neighbour confusion",
    )
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser(
        "demo", help="run on the built-in articulated shapes and write a small report with figures"
    )
    p.add_argument("--out", default="demo-out", help="output folder (default ./demo-out)")
    p.add_argument(
        "--n-vertices", type=_integer(3), default=800, help="mesh size per shape (default 800)"
    )
    p.add_argument(
        "--classes",
        nargs="+",
        default=["human", "quadruped", "star"],
        help="classes in the distance matrix",
    )
    p.add_argument(
        "--poses",
        type=_integer(1),
        default=2,
        help="poses per class in the distance matrix (default 2)",
    )
    p.add_argument(
        "--n-samples", type=_integer(3), default=50, help="samples per shape (default 50)"
    )
    p.set_defaults(func=_cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except (
        SystemExit
    ) as exit_:  # --help (0) or a refused argument (2): a return code, as for every other error
        return exit_.code

    def one_line_warning(message, category, filename, lineno, file=None, line=None):
        # a warning as one line above the progress bar (tqdm.write), not the library's source
        from tqdm import tqdm

        tqdm.write(
            f"gmds-jax {args.command}: {category.__name__}: {message}", file=file or sys.stderr
        )

    show_warning, warnings.showwarning = warnings.showwarning, one_line_warning
    try:
        return args.func(args)
    except (
        ValueError,
        OSError,
        FloatingPointError,
    ) as err:  # bad input or a file problem: one clear line, no traceback
        if isinstance(err, OSError) and err.filename is not None:
            err = f"{err.filename}: {err.strerror}"
        elif isinstance(err, OSError) and err.strerror:
            err = err.strerror
        print(f"gmds-jax {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"gmds-jax {args.command}: interrupted (files already written are complete)",
            file=sys.stderr,
        )
        return 130
    finally:
        warnings.showwarning = show_warning


if __name__ == "__main__":
    sys.exit(main())
