"""Figures: correspondence colours that follow the shape, numbered matches joined by lines."""

import numpy as np
import pytest

import gmds_jax as gj
from gmds_jax import datasets
from gmds_jax.plot import _intrinsic_colors, _pyplot, plot_correspondence


@pytest.mark.parametrize(
    "name, seed", [("human", 1), ("quadruped", 4), ("snake", 2), ("antler", 3)]
)
def test_cell_colours_follow_the_shape(name, seed):
    """Colours are a smooth function of position on the shape: the colour difference of two
    samples grows with their geodesic distance (rank correlation), and the two ends of the
    shape (its farthest pair) differ in colour far more than neighbouring samples do."""
    from scipy.stats import spearmanr

    shape = gj.load_shape(datasets.articulated_shape(name, seed=seed).mask, n_vertices=400)
    D = np.asarray(shape.geodesics)
    samples = np.asarray(gj.farthest_point_sampling(D, 40))
    Ds = D[np.ix_(samples, samples)]
    colors = _intrinsic_colors(Ds)
    assert colors.shape == (40, 3) and colors.min() >= 0 and colors.max() <= 1
    dc = np.linalg.norm(colors[:, None] - colors[None], axis=-1)
    iu = np.triu_indices(40, 1)
    assert spearmanr(Ds[iu], dc[iu]).statistic > 0.6
    i, j = np.unravel_index(np.argmax(Ds), Ds.shape)
    nearest = np.argsort(Ds, axis=1)[:, 1]  # each sample's geodesically nearest other sample
    assert dc[i, j] > 2 * dc[np.arange(40), nearest].mean()


def test_correspondence_figure_joins_the_highlighted_samples(tmp_path):
    from matplotlib.patches import ConnectionPatch

    a, b = (
        gj.load_shape(datasets.articulated_shape("star", seed=s).mask, n_vertices=300)
        for s in (1, 2)
    )
    result = gj.gromov_hausdorff(a, b, n_samples=20)
    fig, axes = _pyplot().subplots(1, 2)
    plot_correspondence(a, b, result, axes=axes, n_highlight=4)
    lines = [x for x in fig.artists if isinstance(x, ConnectionPatch)]
    assert len(lines) == 4
    np.testing.assert_allclose(
        [line.xy1 for line in lines], np.asarray(result.points_a)[:4], rtol=1e-6
    )
    np.testing.assert_allclose(
        [line.xy2 for line in lines], np.asarray(result.f_points)[:4], rtol=1e-6
    )
    gj.plot.save_figure(fig, tmp_path / "corr.png")
    assert (tmp_path / "corr.png").stat().st_size > 10_000
