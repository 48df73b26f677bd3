"""Meshes of image files kept on disk, so that a second run over a folder skips meshing.

Reading, binarising, tracing and triangulating a silhouette takes ~0.2 s per image on a
CPU, most of a ``gmds-jax matrix`` run's preparation; the geodesics are recomputed (tens of
ms, exact) because they are V² numbers (4 MB at 1000 vertices) where the mesh is a few KB.
``load_shape`` looks an image file up by the SHA-256 of its bytes, the meshing options and a
hash of the meshing code, so an edited image, other options or another library version mesh
anew.  Warnings raised while meshing (e.g. several components) are stored with their
category and raised again (deprecations, which are about library code, are not).

* ``GMDS_JAX_MESH_CACHE=/some/dir``: use that folder;
* ``GMDS_JAX_MESH_CACHE=off`` (or ``0``, ``false``, ``no``, ``none``): no cache;
* otherwise ``$XDG_CACHE_HOME/gmds_jax/meshes`` (default ``~/.cache/gmds_jax/meshes``).

Files are written completely or not at all; one that does not read back is ignored and
rewritten, and a folder that cannot be written costs only the caching.
"""

from __future__ import annotations

import builtins
import hashlib
import os
import warnings

import numpy as np

from .._cache import folder_from_env
from .._files import atomic_path, file_digest, source_digest

__all__ = ["ENV", "mesh_cache_dir", "cached_mesh"]

ENV = "GMDS_JAX_MESH_CACHE"


def mesh_cache_dir() -> str | None:
    """The folder in use (``ENV``, else the per-user default), or None when off."""
    return folder_from_env(ENV, "meshes")


def _key(path: str, options: dict) -> str:
    h = hashlib.sha256(file_digest(path).encode())
    h.update(
        repr(sorted(options.items())).encode()
        + source_digest(os.path.dirname(os.path.abspath(__file__))).encode()
    )
    return h.hexdigest()


def cached_mesh(path, options: dict, build):
    """``build()`` → (vertices (V, 2) float64, faces (F, 3) int), through the cache for the
    image file ``path`` meshed with ``options`` (a dict of plain values).  Without a cache
    folder, or for a file that cannot be read, it is just ``build()``."""
    folder = mesh_cache_dir()
    if folder is None:
        return build()
    try:
        file = os.path.join(folder, _key(os.fspath(path), options) + ".npz")
    except OSError:  # unreadable file: let build() raise its own error
        return build()
    try:
        with np.load(file, allow_pickle=False) as z:
            vertices, faces = z["vertices"], z["faces"]
            stored = list(zip(z["warning_categories"].tolist(), z["warnings"].tolist()))
        for category, message in stored:
            warnings.warn(message, warning_category(category), stacklevel=3)
        return vertices, faces
    except Exception:  # absent, truncated or from another format: mesh (again)
        pass
    caught = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            vertices, faces = build()
    finally:
        for w in caught:  # raised as usual, and stored for the next load
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    about_image = [
        w
        for w in caught
        if not issubclass(w.category, (DeprecationWarning, PendingDeprecationWarning))
    ]
    try:
        with atomic_path(file) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(
                    fh,
                    vertices=vertices,
                    faces=faces,
                    warnings=np.array([str(w.message) for w in about_image], dtype=str),
                    warning_categories=np.array(
                        [w.category.__name__ for w in about_image], dtype=str
                    ),
                )
    except OSError as err:
        warnings.warn(f"gmds_jax: could not store a mesh in {folder}: {err}", stacklevel=3)
    return vertices, faces


def warning_category(name: str) -> type[Warning]:
    """A built-in warning class by name (others, e.g. PIL's, come back as UserWarning)."""
    category = getattr(builtins, name, None)
    return category if isinstance(category, type) and issubclass(category, Warning) else UserWarning
