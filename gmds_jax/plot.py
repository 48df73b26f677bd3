"""Matplotlib figures: meshes, samples and geodesic distance fields."""

from __future__ import annotations

import operator
import os

import numpy as np

from ._files import atomic_path

__all__ = [
    "plot_shape",
    "plot_correspondence",
    "plot_partial",
    "plot_frontier",
    "plot_shape_space",
    "plot_retrieval",
    "save_figure",
]


def _pyplot():
    import matplotlib

    if os.environ.get("MPLBACKEND") is None and matplotlib.get_backend().lower() not in (
        "agg",
        "module://matplotlib_inline.backend_inline",
    ):
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_shape(shape, *, samples=None, source=0, ax=None, title: str | None = None):
    """Mesh, farthest-point samples and the geodesic distance field from vertex ``source`` (an
    integer or a 0-d integer array; checked).

    Image convention: y grows downwards, as in the input picture.  Returns the axes.
    """
    plt = _pyplot()
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 6))
    v = np.asarray(shape.vertices)
    f = np.asarray(shape.faces)
    V = len(v)
    try:
        index = (
            None if isinstance(source, (bool, np.bool_)) else operator.index(source)
        )  # ints, 0-d integer arrays
    except TypeError:
        index = None
    if index is None or not 0 <= index < V:
        raise ValueError(
            f"plot_shape: source must be a vertex index in [0, {V - 1}], got {source!r}"
        )
    source = index
    if samples is not None:
        samples = np.asarray(samples)
        if (
            samples.ndim != 1
            or not np.issubdtype(samples.dtype, np.integer)
            or (samples.size and not (0 <= samples.min() and samples.max() < V))
        ):
            raise ValueError(
                f"plot_shape: samples must be a 1-D array of vertex indices in [0, {V - 1}]"
            )
    d = np.asarray(shape.geodesics[source])
    tpc = ax.tripcolor(v[:, 0], v[:, 1], f, d, shading="gouraud", cmap="viridis")
    ax.tricontour(v[:, 0], v[:, 1], f, d, levels=12, colors="white", linewidths=0.6)
    ax.triplot(v[:, 0], v[:, 1], f, color="k", lw=0.15, alpha=0.5)
    ax.plot(*v[source], marker="*", color="red", ms=14, mec="white", label="source")
    if samples is not None:
        s = v[samples]
        ax.scatter(
            s[:, 0],
            s[:, 1],
            s=18,
            c="orange",
            edgecolors="k",
            linewidths=0.5,
            zorder=3,
            label="FPS samples",
        )
    ax.set_aspect("equal")
    ax.invert_yaxis()
    ax.set_axis_off()
    ax.figure.colorbar(tpc, ax=ax, shrink=0.7, label="geodesic distance")
    ax.set_title(title or f"V={v.shape[0]}, F={f.shape[0]}, min angle {shape.min_angle:.1f}°")
    ax.legend(loc="lower right", fontsize=8)
    return ax


def _intrinsic_colors(sample_geodesics) -> np.ndarray:
    """(N, 3) RGB colours of N samples that vary smoothly over the shape: hue along the first
    axis of a 2-D classical MDS of the samples' geodesic distances (N, N), brightness along the
    second.  Neighbouring cells get similar colours and distant parts (the two ends of a body,
    a left and a right limb) different ones, so a reader can follow where each part went."""
    import jax.numpy as jnp
    from matplotlib.colors import hsv_to_rgb

    from .solvers.mds import classical_mds

    X = np.asarray(
        classical_mds(jnp.asarray(sample_geodesics), 2), np.float64
    )  # (N, 2), first axis the longest
    n = len(X)
    unit = (X - X.min(0)) / np.where(np.ptp(X, 0) > 0, np.ptp(X, 0), 1.0)
    hsv = np.stack([0.8 * unit[:, 0], np.full(n, 0.85), 0.5 + 0.5 * unit[:, 1]], 1)
    return hsv_to_rgb(hsv)


def _matching_lines(axes, points_a, points_b, colors, chosen) -> None:
    """Numbered markers at a few samples (``chosen`` indices) on ``axes[0]`` and at their
    images on ``axes[1]``, joined by lines across the two axes."""
    from matplotlib.patches import ConnectionPatch

    points_a, points_b = np.asarray(points_a), np.asarray(points_b)
    for number, i in enumerate(chosen, 1):
        for ax, (x, y) in ((axes[0], points_a[i]), (axes[1], points_b[i])):
            ax.scatter([x], [y], s=140, color=colors[i], edgecolors="k", linewidths=1.5, zorder=5)
            ax.annotate(
                str(number),
                (x, y),
                ha="center",
                va="center",
                fontsize=7,
                fontweight="bold",
                zorder=6,
            )
        line = ConnectionPatch(
            points_a[i],
            points_b[i],
            "data",
            "data",
            axesA=axes[0],
            axesB=axes[1],
            color="k",
            lw=0.8,
            alpha=0.45,
        )
        axes[0].figure.add_artist(line)


def _first_samples(n_samples: int, n_highlight: int, among=None) -> list[int]:
    """The first ``n_highlight`` of ``n_samples`` samples in farthest-point order (a shape's
    extremities come first), among the True entries of ``among`` (N,) if given."""
    chosen = np.arange(n_samples) if among is None else np.flatnonzero(np.asarray(among))
    return chosen[:n_highlight].tolist()


def _sample_geodesics(shape, samples) -> np.ndarray:
    s = np.asarray(samples)
    return np.asarray(shape.geodesics)[np.ix_(s, s)]


def _draw_cells(ax, vertices, faces, labels, colors, points, title, shown=None, grey_vertices=None):
    """Faces coloured by the cell label of their first vertex; cells not ``shown`` (and their
    points), and faces whose first vertex is in ``grey_vertices`` (V,) bool, in light grey."""
    v = np.asarray(vertices)
    f = np.asarray(faces)
    face_label = np.asarray(labels)[f[:, 0]]
    from matplotlib.collections import PolyCollection

    shown = np.ones(len(colors), bool) if shown is None else np.asarray(shown)
    visible = shown[face_label] & (
        True if grey_vertices is None else ~np.asarray(grey_vertices)[f[:, 0]]
    )
    face_colors = np.where(visible[:, None], colors[face_label], 0.88)
    ax.add_collection(PolyCollection(v[f], facecolors=face_colors, edgecolors="none"))
    p = np.asarray(points)[shown]
    ax.scatter(p[:, 0], p[:, 1], s=14, c=colors[shown], edgecolors="k", linewidths=0.6, zorder=3)
    ax.set_xlim(v[:, 0].min() - 2, v[:, 0].max() + 2)
    ax.set_ylim(v[:, 1].max() + 2, v[:, 1].min() - 2)  # image convention: y down
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.set_title(title)


def _image_cells(b, result, among=None):
    """(V,) for each vertex of b the index of the nearest image f(s_i) (interpolated geodesics),
    among the samples ``among`` (bool (N,)) if given."""
    import jax.numpy as jnp

    from .solvers.embedding import MeshPoints, field

    d = field(b, MeshPoints(result.f_triangles, result.f_barycentric))  # (V, N)
    if among is not None:
        d = jnp.where(jnp.asarray(among)[None, :], d, jnp.inf)
    return np.asarray(jnp.argmin(d, axis=1))


def plot_correspondence(
    a,
    b,
    result,
    *,
    axes=None,
    titles=("shape a: samples", "shape b: images f(samples)"),
    n_highlight: int = 6,
):
    """Full correspondence as in the paper's Fig. 13: the Voronoi cells of a's samples and the
    cells of their images on b in the same colours, which vary smoothly over a (hue along a's
    length, brightness across it: ``_intrinsic_colors``), so legs going to legs reads at a
    glance; ``n_highlight`` extremal samples are numbered on both shapes and joined by lines.
    ``a``, ``b`` are ``Shape``s; ``result`` a ``GHResult`` of ``gromov_hausdorff(a, b)``.
    Returns the two axes."""
    from .geometry.sampling import voronoi_cells

    plt = _pyplot()
    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(11, 5.5))
    colors = _intrinsic_colors(_sample_geodesics(a, result.samples_a))
    cells_a = voronoi_cells(a.geodesics, result.samples_a)
    _draw_cells(axes[0], a.vertices, a.faces, cells_a, colors, result.points_a, titles[0])
    _draw_cells(
        axes[1], b.vertices, b.faces, _image_cells(b, result), colors, result.f_points, titles[1]
    )
    _matching_lines(
        axes, result.points_a, result.f_points, colors, _first_samples(len(colors), n_highlight)
    )
    return axes


def plot_frontier(results, labels=None, *, ax=None, title="Pareto frontiers ε(λ)"):
    """Frontiers ε(λ) of one or more ``ParetoResult``s (the paper's Fig. 12), each with its
    Salukwadze point marked.  Returns the axes."""
    plt = _pyplot()
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 4.5))
    results = results if isinstance(results, (list, tuple)) else [results]
    labels = labels or [None] * len(results)
    for r, lab in zip(results, labels):
        lam, eps = np.asarray(r.lambdas), np.asarray(r.epsilons)
        k = int(r.index)
        line = ax.plot(
            lam,
            eps,
            marker="o",
            ms=4,
            label=f"{lab + ': ' if lab else ''}d_S = {float(r.salukwadze):.3f}",
        )[0]
        ax.plot(
            np.asarray(r.partialities)[k],
            eps[k],
            marker="*",
            ms=14,
            color=line.get_color(),
            mec="k",
        )
    ax.set_xlabel("partiality λ (fraction of the total area)")
    ax.set_ylabel("fuzzy distortion ε")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, title="★ Salukwadze point", title_fontsize=8)
    ax.set_title(title)
    return ax


def plot_partial(a, b, result, *, fig=None, n_highlight: int = 5):
    """Partial similarity at a glance: the frontier (Fig. 12) and the crisp parts with the
    partial correspondence on both shapes (Fig. 14): a's part cells and the cells of their
    images f on b in matching colours, b's samples outside its part in grey.  ``a``, ``b``
    are ``Shape``s in the units ``result`` (a ``ParetoResult``) was computed in.  Returns the figure."""
    from .geometry.sampling import voronoi_cells

    plt = _pyplot()
    if fig is None:
        fig = plt.figure(figsize=(16, 5))
    axes = fig.subplots(1, 3, gridspec_kw={"width_ratios": [1.1, 1, 1]})
    plot_frontier(result, ax=axes[0])
    n = result.samples_a.shape[0]
    colors = _intrinsic_colors(_sample_geodesics(a, result.samples_a))
    part_a, part_b = np.asarray(result.part_a), np.asarray(result.part_b)
    cells_a = voronoi_cells(a.geodesics, result.samples_a)
    # On b: each vertex takes the colour of the nearest image f(s_i) of a part sample of a,
    # where b's own nearest sample is in b's part (grey elsewhere).
    cells_b = _image_cells(b, result, part_a)
    b_outside = ~part_b[np.asarray(voronoi_cells(b.geodesics, result.samples_b))]
    k = int(result.index)
    lam = float(np.asarray(result.partialities)[k])
    _draw_cells(
        axes[1],
        a.vertices,
        a.faces,
        cells_a,
        colors,
        result.points_a,
        f"a: crisp part (m ≥ {result.delta:g}), {part_a.sum()}/{n} samples",
        part_a,
    )
    title_b = f"b: part ({part_b.sum()}/{part_b.size}) and images f, λ = {lam:.2f}"
    _draw_cells(
        axes[2],
        b.vertices,
        b.faces,
        cells_b,
        colors,
        result.f_points,
        title_b,
        part_a,
        grey_vertices=b_outside,
    )
    _matching_lines(
        axes[1:], result.points_a, result.f_points, colors, _first_samples(n, n_highlight, part_a)
    )
    return fig


def plot_shape_space(
    D, names=None, labels=None, *, ax=None, title="shape space (2-D MDS of the distances)"
):
    """Points in the plane whose distances approximate the matrix D (classical MDS), as in the
    paper's Fig. 9; coloured by ``labels`` when given.  Returns the axes."""
    import jax.numpy as jnp

    from .solvers.mds import classical_mds

    plt = _pyplot()
    if ax is None:
        _, ax = plt.subplots(figsize=(7, 6))
    D = np.asarray(D, dtype=np.float64)
    if D.ndim != 2 or D.shape[0] != D.shape[1] or D.shape[0] < 2:
        raise ValueError(
            f"plot_shape_space needs a square (K, K) distance matrix with K >= 2, got shape {D.shape}"
        )
    if not np.all(np.isfinite(D)):
        raise ValueError("plot_shape_space: the distance matrix has non-finite entries")
    for what, seq in (("names", names), ("labels", labels)):
        if seq is not None and len(seq) != D.shape[0]:
            raise ValueError(
                f"plot_shape_space: {len(seq)} {what} for a {D.shape[0]}×{D.shape[0]} matrix"
            )
    X = np.asarray(classical_mds(jnp.asarray(D, jnp.float32), 2))
    if labels is not None:
        uniq = sorted(set(labels))
        cmap = plt.get_cmap("tab10" if len(uniq) <= 10 else "tab20")
        for k, u in enumerate(uniq):
            m = np.array([lab == u for lab in labels])
            ax.scatter(
                X[m, 0],
                X[m, 1],
                s=40,
                color=cmap(k % cmap.N),
                label=str(u),
                edgecolors="k",
                linewidths=0.4,
            )
        ax.legend(fontsize=8, loc="best")
    else:
        ax.scatter(X[:, 0], X[:, 1], s=40, edgecolors="k", linewidths=0.4)
    if names is not None and len(names) <= 40:
        for (x, y), nm in zip(X, names):
            ax.annotate(str(nm), (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set_aspect("equal")
    ax.set_title(title)
    return ax


def plot_retrieval(scores: dict, classes=None, confusion=None):
    """Figure of ``metrics.evaluate``'s scores: the interpolated precision-recall curve and,
    given ``classes`` (C,) and ``confusion`` (C, C) from ``metrics.nearest_neighbor_confusion``,
    the labels of each class's nearest neighbours (row-normalised).  Returns the figure."""
    plt = _pyplot()
    with_confusion = confusion is not None
    fig, axes = plt.subplots(
        1, 2 if with_confusion else 1, figsize=(11.5 if with_confusion else 5.5, 5), squeeze=False
    )
    ax = axes[0, 0]
    pr = scores["precision_recall"]
    ax.plot(pr["recall"], pr["precision"], "o-", color="C0")
    ax.set(xlim=(0, 1), ylim=(0, 1.02), xlabel="recall", ylabel="precision (interpolated)")
    ax.grid(alpha=0.3)
    ax.set_title(
        f"{scores['n']} shapes, {scores['classes']} classes: NN {scores['nn']:.3f}, "
        f"bull's eye {scores['bulls_eye']:.3f}, mAP {scores['mean_average_precision']:.3f}",
        fontsize=9,
    )
    if with_confusion:
        confusion = np.asarray(confusion, float)
        ax = axes[0, 1]
        share = confusion / np.maximum(confusion.sum(1, keepdims=True), 1)
        ax.imshow(share, cmap="Blues", vmin=0, vmax=1)
        ticks = np.arange(len(classes))
        fontsize = 8 if len(classes) <= 20 else 5
        ax.set_xticks(ticks, [str(c) for c in classes], rotation=90, fontsize=fontsize)
        ax.set_yticks(ticks, [str(c) for c in classes], fontsize=fontsize)
        ax.set(xlabel="class of the nearest other shape", ylabel="query class")
        if len(classes) <= 20:
            for i, j in zip(*np.nonzero(confusion)):
                ax.text(
                    j,
                    i,
                    int(confusion[i, j]),
                    ha="center",
                    va="center",
                    fontsize=7,
                    color="white" if share[i, j] > 0.5 else "black",
                )
        ax.set_title("nearest-neighbour confusion", fontsize=9)
    fig.tight_layout()
    return fig


def figure_suffixes() -> tuple[str, ...]:
    """File extensions (lower case, no dot) that ``save_figure`` can write."""
    from matplotlib.backend_bases import FigureCanvasBase

    return tuple(FigureCanvasBase.get_supported_filetypes())


def save_figure(fig, path: str | os.PathLike, dpi: int = 120) -> None:
    """Save a figure atomically (complete file or none) and close it.  The format comes
    from the extension (``figure_suffixes()``; none: PNG)."""
    plt = _pyplot()
    ext = os.path.splitext(os.fspath(path))[1].lstrip(".").lower() or "png"
    if ext not in figure_suffixes():
        plt.close(fig)
        raise ValueError(
            f"cannot write a figure as {os.fspath(path)!r}: unsupported extension .{ext}; use one of {', '.join(figure_suffixes())}"
        )
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight", format=ext)
    plt.close(fig)
