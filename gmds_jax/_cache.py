"""JAX's persistent compilation cache, on by default for gmds_jax.

Compiling a GMDS solver takes seconds to tens of seconds per group of shape sizes; with the
cache a second process (a second ``gmds-jax matrix``, a restarted notebook) loads the
compiled programs from disk instead.  At import, gmds_jax points JAX's cache at a per-user
folder unless the user has configured one (``JAX_COMPILATION_CACHE_DIR`` or
``jax.config.update("jax_compilation_cache_dir", ...)``, which are left alone):

* ``GMDS_JAX_COMPILATION_CACHE=/some/dir``: use that folder;
* ``GMDS_JAX_COMPILATION_CACHE=off`` (or ``0``, ``false``, ``no``, ``none``): no cache;
* otherwise ``$XDG_CACHE_HOME/gmds_jax/xla`` (default ``~/.cache/gmds_jax/xla``).

Programs that took at least 0.2 s to compile are stored (with gmds_jax's own folder only;
JAX's default threshold is 1 s): the exact geodesics compile in about half a second per size
bucket, and a folder of shapes needs several.  Setting the folder starts no JAX backend.  The cache is trusted code: do not point it at a
folder others can write to.
"""

from __future__ import annotations

import os
import warnings

import jax

__all__ = ["ENV", "default_cache_dir", "configure_compilation_cache"]

ENV = "GMDS_JAX_COMPILATION_CACHE"
_OFF = {"0", "off", "false", "no", "none", "disabled"}


def user_cache_dir(kind: str) -> str:
    """``$XDG_CACHE_HOME/gmds_jax/<kind>`` (default ``~/.cache/gmds_jax/<kind>``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "gmds_jax", kind)


def is_off(setting: str) -> bool:
    """Whether an environment setting switches a cache off."""
    return setting.strip().lower() in _OFF


def folder_from_env(env: str, kind: str) -> str | None:
    """The folder an environment variable ``env`` names (``off`` and the like: None), else
    the per-user ``user_cache_dir(kind)``."""
    setting = os.environ.get(env, "").strip()
    if is_off(setting):
        return None
    return os.path.abspath(os.path.expanduser(setting)) if setting else user_cache_dir(kind)


def default_cache_dir() -> str:
    """The per-user folder used when nothing else is configured."""
    return user_cache_dir("xla")


def configure_compilation_cache() -> str | None:
    """Point JAX's persistent compilation cache at gmds_jax's folder (see the module
    docstring); returns the folder in use, or None when the cache is off."""
    configured = jax.config.jax_compilation_cache_dir
    if configured:  # the user's own setting wins
        return configured
    setting = os.environ.get(ENV, "").strip()
    if is_off(setting):
        return None
    path = os.path.abspath(os.path.expanduser(setting)) if setting else default_cache_dir()
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as err:  # e.g. a read-only home: run without the cache
        warnings.warn(
            f"gmds_jax: compilation cache disabled, cannot create {path}: {err.strerror}",
            stacklevel=2,
        )
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    # JAX decides once per process whether to use the cache, at the first compilation: if
    # anything compiled before gmds_jax was imported, let it decide again.
    from jax.experimental.compilation_cache import compilation_cache

    compilation_cache.reset_cache()
    return path
