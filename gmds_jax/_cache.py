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

The folder is bounded: every library version (and every new size of shapes) adds programs, so
at import, once gmds_jax's folder holds more than ``GMDS_JAX_COMPILATION_CACHE_MAX_SIZE``
(default 4G; a number of bytes with an optional K/M/G/T suffix, or ``unlimited``), its oldest
entries are removed until it holds three quarters of that (``prune_cache``): JAX's compiled
programs by the time they were written, the traced programs by the time they were last used.
A removed program is compiled again when next needed.  A folder the user configured for JAX
itself is never pruned.
"""

from __future__ import annotations

import os
import warnings

import jax

from ._exported import FOLDER_NAME

__all__ = [
    "ENV",
    "MAX_SIZE_ENV",
    "default_cache_dir",
    "configure_compilation_cache",
    "max_cache_bytes",
    "prune_cache",
]

ENV = "GMDS_JAX_COMPILATION_CACHE"
MAX_SIZE_ENV = "GMDS_JAX_COMPILATION_CACHE_MAX_SIZE"
DEFAULT_MAX_BYTES = 4 * 2**30
_OFF = {"0", "off", "false", "no", "none", "disabled"}
_UNITS = {"": 1, "B": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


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
    try:
        prune_cache(path, max_cache_bytes())
    except OSError as err:  # an unreadable folder: leave it as it is
        warnings.warn(f"gmds_jax: could not check the size of {path}: {err}", stacklevel=2)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    # JAX decides once per process whether to use the cache, at the first compilation: if
    # anything compiled before gmds_jax was imported, let it decide again.
    from jax.experimental.compilation_cache import compilation_cache

    compilation_cache.reset_cache()
    return path


def max_cache_bytes() -> int | None:
    """The size bound of gmds_jax's compilation cache folder in bytes (``MAX_SIZE_ENV``;
    default 4 GiB), or None for ``unlimited``; an unreadable setting warns and gives the default."""
    setting = os.environ.get(MAX_SIZE_ENV, "").strip().upper()
    if not setting:
        return DEFAULT_MAX_BYTES
    if setting in ("UNLIMITED", "-1", "INF"):
        return None
    number, unit = setting.rstrip("IB"), ""
    if number and number[-1] in _UNITS:
        number, unit = number[:-1], number[-1]
    try:
        size = float(number) * _UNITS[unit]
    except ValueError:
        size = -1.0
    if not size >= 0:
        warnings.warn(
            f"gmds_jax: {MAX_SIZE_ENV} must be a size such as 4G, 500M or 1000000 (bytes), or "
            f"'unlimited'; got {os.environ[MAX_SIZE_ENV]!r}: using 4G",
            stacklevel=2,
        )
        return DEFAULT_MAX_BYTES
    return int(size)


def _entries(path: str) -> list[tuple[float, int, list[str]]]:
    """(time, bytes, files) of each entry of a cache folder that pruning may remove: JAX's
    ``<key>-cache`` files (with the ``<key>-atime`` of JAX's own LRU eviction, if any, removed
    together) and the traced programs ``FOLDER_NAME/*.bin``."""
    found = []
    for folder, suffix in ((path, "-cache"), (os.path.join(path, FOLDER_NAME), ".bin")):
        if not os.path.isdir(folder):
            continue
        with os.scandir(folder) as it:
            for e in it:
                if e.is_file() and e.name.endswith(suffix):
                    st = e.stat()
                    atime = e.path[: -len(suffix)] + "-atime"
                    files = [e.path] + (
                        [atime] if suffix == "-cache" and os.path.exists(atime) else []
                    )
                    found.append((st.st_mtime, st.st_size, files))
    return found


def prune_cache(path: str, max_bytes: int | None) -> int:
    """Remove the oldest entries of a gmds_jax cache folder once it holds more than
    ``max_bytes`` (None: never), down to three quarters of it; returns the bytes removed.
    Only JAX's entries and the traced programs are touched, never other files; an entry
    another process removes first, or one that cannot be removed, is skipped."""
    if max_bytes is None or not os.path.isdir(path):
        return 0
    entries = _entries(path)
    total = sum(size for _, size, _ in entries)
    if total <= max_bytes:
        return 0
    removed = 0
    for _, size, files in sorted(entries, key=lambda e: e[0]):
        if total - removed <= 0.75 * max_bytes:
            break
        try:
            for f in files:
                os.remove(f)
        except FileNotFoundError:
            pass
        except OSError:
            continue
        removed += size
    return removed
