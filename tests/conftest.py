import os

import numpy as np
import pytest


@pytest.fixture(scope="session", autouse=True)
def _mesh_cache_in_a_temporary_folder(tmp_path_factory):
    """Tests store meshes in their own folder, not the user's cache."""
    from gmds_jax.preprocess import mesh_cache

    previous = os.environ.get(mesh_cache.ENV)
    os.environ[mesh_cache.ENV] = str(tmp_path_factory.mktemp("meshes"))
    yield
    if previous is None:
        os.environ.pop(mesh_cache.ENV, None)
    else:
        os.environ[mesh_cache.ENV] = previous


def regular_polygon(n: int, radius: float = 1.0, center=(0.0, 0.0), phase: float = 0.0) -> np.ndarray:
    t = phase + 2 * np.pi * np.arange(n) / n
    return np.stack([center[0] + radius * np.cos(t), center[1] + radius * np.sin(t)], 1)


@pytest.fixture(scope="session")
def horse_mask():
    import skimage.data

    from gmds_jax.preprocess import binarize

    return binarize(skimage.data.horse())


@pytest.fixture(scope="session")
def human():
    from gmds_jax import datasets

    return datasets.articulated_shape("human", seed=3)


#: three small shapes (two poses of one class, one of another) shared by the tests of the
#: distance values, so that they compile the same few solver programs.
SMALL_SHAPES = (("quadruped", 1), ("quadruped", 2), ("star", 3))


def small_mask(k: int):
    from gmds_jax import datasets

    c, seed = SMALL_SHAPES[k]
    return datasets.articulated_shape(c, seed=seed, size=100).mask


@pytest.fixture(scope="session")
def small_shapes():
    import gmds_jax as gj

    return [gj.load_shape(small_mask(k), n_vertices=300) for k in range(len(SMALL_SHAPES))]
