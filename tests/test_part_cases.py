"""The generated partial-similarity family (``datasets.part_cases``): extra parts (spear, sword,
whip) attached once and clear of the shape elsewhere, limbs cut off at a joint, ground truth
on mesh vertices, reproducibility, bad input."""

import numpy as np
import pytest
import skimage.data
from scipy import ndimage

import gmds_jax as gj
from gmds_jax import datasets


def _extent(pixels: np.ndarray) -> float:
    """Largest distance between two of the (n, 2) pixel positions."""
    if len(pixels) > 400:
        pixels = pixels[np.random.default_rng(0).choice(len(pixels), 400, replace=False)]
    return float(np.max(np.linalg.norm(pixels[:, None] - pixels[None], axis=-1)))


@pytest.mark.parametrize("kind", datasets.EXTRA_KINDS)
def test_extra_parts_attach_once_and_keep_clear_of_the_shape(kind):
    lo, hi = datasets._WIDTHS[kind]
    for seed in range(8):
        base = datasets.articulated_shape(datasets.CLASSES[seed % 6], seed=seed, size=250).mask
        case = datasets.extra_part(base, kind, seed=seed)
        assert case.kind == kind and lo <= case.width <= hi
        assert ndimage.label(case.mask)[1] == 1
        assert np.array_equal(case.part, case.mask & ~case.base) and case.part.any()
        assert np.array_equal(case.base | case.part, case.mask)
        assert case.base.sum() == base.sum()  # the same shape, only cropped and shifted
        # Where the part comes within 2 pixels of the shape, it is its attachment: one small spot.
        near = np.argwhere(case.part & ndimage.binary_dilation(case.base, iterations=2))
        assert _extent(near) <= 2 * case.width + 10
        # Width (twice the largest inscribed radius) and length as asked.
        width = 2 * ndimage.distance_transform_edt(np.pad(case.part, 1)).max()
        assert case.width - 2.5 <= width <= case.width + 2.5
        chord = _extent(np.argwhere(case.part))
        straight = 0.9 if kind != "whip" else 0.55  # a whip turns by up to 150°
        assert straight * case.length <= chord <= case.length + case.width + 4
        diameter = datasets._diameter(base)
        assert 0.2 * diameter - 1 <= case.length <= 0.8 * diameter + 1


def test_missing_parts_are_whole_limbs():
    for seed in range(12):
        art = datasets.articulated_shape(datasets.CLASSES[seed % 6], seed=seed, size=220)
        case = datasets.missing_part(art, seed=seed)
        assert ndimage.label(case.mask)[1] == 1
        assert not (case.mask & case.part).any()
        assert np.array_equal(case.mask | case.part, case.base)
        assert 0.03 <= case.part.sum() / case.base.sum() <= 0.36
        assert np.isclose(case.share, case.part.sum() / (case.mask.sum() + case.base.sum()))
        for twin in case.twins:  # another limb of the same parts: as large, elsewhere
            assert twin.shape == case.base.shape and not (twin & case.part).any()
            assert not (twin & ~case.base).any()
            assert abs(twin.sum() - case.part.sum()) <= 0.1 * case.part.sum()


@pytest.mark.parametrize(
    "class_name, twins", [("human", 1), ("star", 4), ("tongs", 1), ("quadruped", 0)]
)
def test_missing_limb_twins_are_the_limbs_of_the_same_parts(class_name, twins):
    """The other arm (or leg) is the human's twin of a cut one, the star's other four rays are
    twins, the quadruped's front and hind legs hang at different places: no twins."""
    art = datasets.articulated_shape(class_name, seed=1, size=200)
    counts = {len(datasets.missing_part(art, seed=s).twins) for s in range(6)}
    assert twins in counts and max(counts) == twins


def test_part_cases_are_a_reproducible_family():
    first = list(datasets.part_cases(5, seed=4))
    again = list(datasets.part_cases(5, seed=4))
    assert [c.kind for c in first] == [*datasets.EXTRA_KINDS, "missing", "spear"]
    for a, b in zip(first, again):
        assert np.array_equal(a.mask, b.mask) and np.array_equal(a.part, b.part)
    for k, case in enumerate(first):  # the class each case's generator drew first
        rng = np.random.default_rng([4, k])
        assert case.class_name == datasets.CLASSES[rng.integers(len(datasets.CLASSES))]
    other = next(datasets.part_cases(1, seed=5))
    assert not np.array_equal(other.mask, first[0].mask)
    horse = ~skimage.data.horse()  # scikit-image's horse: black on white
    cases = list(datasets.part_cases(3, seed=1, bases=[horse], kinds=datasets.EXTRA_KINDS))
    assert all(c.base.sum() == horse.sum() and c.class_name == "" for c in cases)
    with pytest.raises(ValueError, match="articulated"):
        next(datasets.part_cases(1, bases=[horse], kinds=("missing",)))
    for bad in (-1, 2.5):  # refused at the call, not later at the first case
        with pytest.raises(ValueError, match="n must be"):
            datasets.part_cases(bad)


def test_ground_truth_on_mesh_vertices():
    """``in_part`` labels a loaded mesh's vertices (xy pixels): the labelled vertices lie on
    the part, a share of the vertices comparable to the part's share of the boundary."""
    base = datasets.articulated_shape("quadruped", seed=3, size=260).mask
    case = datasets.extra_part(base, "sword", seed=2, width=9.0, length_fraction=0.5)
    shape = gj.load_shape(case.mask, n_vertices=500)
    v = np.asarray(shape.vertices, np.float64)
    inside = datasets.in_part(case, v)
    assert 0 < inside.sum() < len(v) / 2
    part_xy = np.argwhere(case.part)[:, ::-1].astype(float)
    dist = np.min(np.linalg.norm(v[inside][:, None] - part_xy[None], axis=-1), axis=1)
    assert dist.max() <= 1.5  # on the part's pixels (boundary vertices lie between pixels)
    rest = np.min(np.linalg.norm(v[~inside][:, None] - part_xy[None], axis=-1), axis=1)
    assert np.median(rest) > 10 * case.width


def test_bad_input():
    square = np.zeros((60, 60), bool)
    square[10:50, 10:50] = True
    with pytest.raises(ValueError, match="kind must be one of"):
        datasets.extra_part(square, "axe")
    two = square.copy()
    two[52:58, 52:58] = True
    with pytest.raises(ValueError, match="one component"):
        datasets.extra_part(two, "spear")
    with pytest.raises(ValueError, match="width"):
        datasets.extra_part(square, "spear", width=0.2)
