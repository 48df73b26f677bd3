"""Matplotlib figures: meshes, samples and geodesic distance fields."""

from __future__ import annotations

import os

import numpy as np

from ._files import atomic_path

__all__ = ["plot_shape", "save_figure"]


def _pyplot():
    import matplotlib

    if os.environ.get("MPLBACKEND") is None and matplotlib.get_backend().lower() not in ("agg", "module://matplotlib_inline.backend_inline"):
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_shape(shape, *, samples=None, source: int = 0, ax=None, title: str | None = None):
    """Mesh, farthest-point samples and the geodesic distance field from vertex ``source``.

    Image convention: y grows downwards, as in the input picture.  Returns the axes.
    """
    plt = _pyplot()
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 6))
    v = np.asarray(shape.vertices)
    f = np.asarray(shape.faces)
    d = np.asarray(shape.geodesics[source])
    tpc = ax.tripcolor(v[:, 0], v[:, 1], f, d, shading="gouraud", cmap="viridis")
    ax.tricontour(v[:, 0], v[:, 1], f, d, levels=12, colors="white", linewidths=0.6)
    ax.triplot(v[:, 0], v[:, 1], f, color="k", lw=0.15, alpha=0.5)
    ax.plot(*v[source], marker="*", color="red", ms=14, mec="white", label="source")
    if samples is not None:
        s = v[np.asarray(samples)]
        ax.scatter(s[:, 0], s[:, 1], s=18, c="orange", edgecolors="k", linewidths=0.5, zorder=3, label="FPS samples")
    ax.set_aspect("equal")
    ax.invert_yaxis()
    ax.set_axis_off()
    ax.figure.colorbar(tpc, ax=ax, shrink=0.7, label="geodesic distance")
    ax.set_title(title or f"V={v.shape[0]}, F={f.shape[0]}, min angle {shape.min_angle:.1f}°")
    ax.legend(loc="lower right", fontsize=8)
    return ax


def save_figure(fig, path: str | os.PathLike, dpi: int = 120) -> None:
    """Save a figure atomically (complete file or none) and close it."""
    plt = _pyplot()
    ext = os.path.splitext(os.fspath(path))[1].lstrip(".") or "png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight", format=ext)
    plt.close(fig)
