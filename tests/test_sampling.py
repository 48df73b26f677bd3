"""Farthest-point sampling and Voronoi-cell areas (paper §2.1, §6.4)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gmds_jax as gj


@pytest.fixture(scope="module")
def shape(human):
    return gj.load_shape(human.mask, n_vertices=500)


def test_fps_is_a_farthest_point_sequence(shape):
    D = np.asarray(shape.geodesics)
    idx = np.asarray(gj.farthest_point_sampling(shape.geodesics, 40, start=7))
    assert idx[0] == 7 and len(set(idx.tolist())) == 40
    radii = [D[idx[:k]].min(axis=0).max() for k in range(1, 41)]  # covering radius r_k
    assert np.all(np.diff(radii) <= 1e-6)
    for k in range(1, 40):  # each new sample is the farthest from the previous ones
        assert D[idx[:k], idx[k]].min() == pytest.approx(radii[k - 1])


def test_fps_never_picks_padding(shape):
    D = np.asarray(shape.geodesics)
    V = len(D)
    padded = np.full((V + 60, V + 60), 1e6, dtype=np.float32)
    padded[:V, :V] = D
    mask = np.arange(V + 60) < V
    idx = gj.farthest_point_sampling(jnp.asarray(padded), 30, mask=jnp.asarray(mask))
    np.testing.assert_array_equal(idx, gj.farthest_point_sampling(shape.geodesics, 30))
    with pytest.raises(ValueError, match="n must be"):
        gj.farthest_point_sampling(shape.geodesics, V + 1)


def test_voronoi_areas_sum_to_the_area(shape):
    idx = gj.farthest_point_sampling(shape.geodesics, 25)
    mu = np.asarray(gj.voronoi_areas(shape.geodesics, idx, shape.areas))
    assert mu.shape == (25,) and np.all(mu > 0)
    assert mu.sum() == pytest.approx(float(shape.area), rel=1e-5)
    # well-spread samples: no cell is wildly larger than average (uniform-ish r-covering)
    assert mu.max() < 4 * mu.mean()


def test_sampling_vmaps_over_shapes(shape):
    D = jnp.stack([shape.geodesics, shape.geodesics * 2.0])
    idx = jax.vmap(lambda d: gj.farthest_point_sampling(d, 10))(D)
    np.testing.assert_array_equal(idx[0], idx[1])  # FPS is scale invariant
