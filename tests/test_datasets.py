"""Built-in articulated shapes: topology, reproducibility, ground-truth correspondence."""

import numpy as np
import pytest
from scipy import ndimage

from gmds_jax import datasets


@pytest.mark.parametrize("name", datasets.CLASSES)
def test_one_component_without_holes(name):
    for seed in range(3):
        s = datasets.articulated_shape(name, seed=seed)
        assert ndimage.label(s.mask)[1] == 1
        assert np.array_equal(ndimage.binary_fill_holes(s.mask), s.mask)
        assert np.all((s.labels >= 0) == s.mask)
        assert s.labels.max() == len(s.transforms) - 1


def test_reproducible_and_varied():
    a = datasets.articulated_shape("human", seed=5)
    b = datasets.articulated_shape("human", seed=5)
    c = datasets.articulated_shape("human", seed=6)
    assert np.array_equal(a.mask, b.mask)
    assert not np.array_equal(a.angles, c.angles)
    ds = datasets.make_dataset(("star", "snake"), n_poses=3, seed=1)
    assert [s.class_name for s in ds] == ["star"] * 3 + ["snake"] * 3


def test_correspondence_is_rigid_per_part():
    a = datasets.articulated_shape("quadruped", seed=1, reflect=False)
    b = datasets.articulated_shape("quadruped", seed=2, reflect=True)
    ys, xs = np.nonzero(a.mask)
    pts = np.c_[xs, ys][::37].astype(float)
    mapped = datasets.correspondence(a, b, pts)
    # identity on the same shape
    np.testing.assert_allclose(datasets.correspondence(a, a, pts), pts, atol=1e-9)
    # inside the target shape (up to a pixel at the border)
    inside = ndimage.binary_dilation(b.mask, iterations=2)[
        np.rint(mapped[:, 1]).astype(int), np.rint(mapped[:, 0]).astype(int)
    ]
    assert inside.mean() > 0.98
    # distances between points of the same part are preserved (isometric parts)
    part = a.labels[pts[:, 1].astype(int), pts[:, 0].astype(int)]
    for k in np.unique(part):
        sel = part == k
        da = np.linalg.norm(pts[sel][:, None] - pts[sel][None], axis=-1)
        db = np.linalg.norm(mapped[sel][:, None] - mapped[sel][None], axis=-1)
        np.testing.assert_allclose(db, da, atol=1e-6 * max(1, da.max()))
    with pytest.raises(ValueError, match="no correspondence"):
        datasets.correspondence(a, datasets.articulated_shape("star"), pts)


def test_unknown_class_and_folder_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown class"):
        datasets.articulated_shape("dragon")
    with pytest.raises(ValueError, match="no image files"):
        datasets.image_paths(tmp_path)
    with pytest.raises(ValueError, match="not a directory"):
        datasets.image_paths(tmp_path / "missing")
