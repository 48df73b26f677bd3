import os
import traceback

import jax
import jaxtyping
import numpy as np
import pytest

# The package's jaxtyping annotations (array dtypes and shapes, consistent dimension names
# within a call) are checked by beartype in the tests: every gmds_jax module imported from
# here on is decorated.  Python ints count as floats (PEP 484's numeric tower).
# GMDS_JAX_TYPECHECK=0 turns the checks off (quicker everyday runs; CI keeps them on).
if os.environ.get("GMDS_JAX_TYPECHECK", "1") != "0":
    jaxtyping.install_import_hook(
        ["gmds_jax"], "beartype.beartype(conf=beartype.BeartypeConf(is_pep484_tower=True))"
    )

# Strict dtype promotion: an implicit float32/float64 or int/float mix inside the library is
# an error in the tests (Python scalars stay weakly typed).
jax.config.update("jax_numpy_dtype_promotion", "strict")

import gmds_jax  # noqa: E402  (after the hook, so that its modules are checked)

# Every compiled program goes to the persistent cache, the small ones of eager calls too (the
# library keeps only those that took over 0.2 s to compile): a second run compiles little.
if gmds_jax.COMPILATION_CACHE:
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


@pytest.fixture(scope="session", autouse=True)
def _caches_in_temporary_folders(tmp_path_factory):
    """Tests store meshes and prepared shapes in their own folders, not the user's cache."""
    from gmds_jax import store
    from gmds_jax.preprocess import mesh_cache

    previous = {env: os.environ.get(env) for env in (mesh_cache.ENV, store.ENV)}
    os.environ[mesh_cache.ENV] = str(tmp_path_factory.mktemp("meshes"))
    os.environ[store.ENV] = str(tmp_path_factory.mktemp("shapes"))
    yield
    for env, value in previous.items():
        if value is None:
            os.environ.pop(env, None)
        else:
            os.environ[env] = value


def regular_polygon(
    n: int, radius: float = 1.0, center=(0.0, 0.0), phase: float = 0.0
) -> np.ndarray:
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


def record_program_keys(cache, monkeypatch) -> dict:
    """The program keys an ``ExportedCache`` (``gmds_jax._exported``) binds from now on, by
    caller: {"warm": keys compiled or loaded ahead, "call": keys called}."""
    keys, bind = {"warm": set(), "call": set()}, cache._bind

    def recording(args, kwargs):
        out = bind(args, kwargs)
        caller = "warm" if any(f.name == "warm" for f in traceback.extract_stack()) else "call"
        keys[caller].add(out[3])
        return out

    monkeypatch.setattr(cache, "_bind", recording)
    return keys
