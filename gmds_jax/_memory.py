"""Freed arrays go back to the operating system (glibc's malloc, Linux).

glibc serves allocations above its mmap threshold (128 KiB at start) with their own
mappings, returned to the system when freed; but each time such a block is freed it raises
the threshold to that block's size (up to 32 MiB).  After the first few-MB geodesic matrix is
freed, every later one comes from the heap, and freed heap memory stays in the process: a
matrix over 80 shapes of 1000 vertices ended at 1.7 GB resident instead of 0.7 GB, its peak
2.2 GB instead of 1.24 GB (``python benchmarks/matrix_memory.py``; 1.33 GB with a 1 MiB
threshold, which leaves a shape's 200 KB sample columns in the heap).  Fixing the threshold at
glibc's initial 128 KiB keeps arrays of that size and above in their own mappings (small ones
are unaffected; a mapping costs a system call per array, nothing per element).

Small blocks freed in bulk (XLA's compiler, the prepared shapes' bookkeeping) stay in the
heap as free pages until ``malloc_trim`` hands them back; ``return_free_memory`` does so where a
matrix has just freed much (after a compilation, after a block pair's stacks): a 40-shape
Tari-1000 matrix in blocks of 20 (1000 vertices, compiling) peaked at 1,330 MB instead of
1,657.

Left alone when the user set ``MALLOC_MMAP_THRESHOLD_`` (glibc's own variable) or
``GMDS_JAX_MALLOC=default``, and on other C libraries and systems.
"""

from __future__ import annotations

import ctypes
import functools
import os
import sys

__all__ = ["MMAP_THRESHOLD", "release_freed_arrays", "return_free_memory"]

MMAP_THRESHOLD = 128 << 10  # bytes: glibc's initial value, kept from rising
_M_MMAP_THRESHOLD = -3  # glibc's mallopt parameter


@functools.cache
def _glibc():
    """glibc, unless the user keeps its defaults (see the module docstring) or it is absent;
    looked up once per process."""
    if not sys.platform.startswith("linux") or "MALLOC_MMAP_THRESHOLD_" in os.environ:
        return None
    if os.environ.get("GMDS_JAX_MALLOC", "").strip().lower() == "default":
        return None
    try:
        libc = ctypes.CDLL("libc.so.6")
        return libc if hasattr(libc, "mallopt") and hasattr(libc, "malloc_trim") else None
    except OSError:  # not glibc
        return None


def release_freed_arrays() -> bool:
    """Fix glibc's mmap threshold at ``MMAP_THRESHOLD`` (see the module docstring); True if set."""
    libc = _glibc()
    return libc is not None and bool(libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD))


def return_free_memory() -> bool:
    """Hand the heap's free pages back to the system (glibc's ``malloc_trim(0)``; a few ms);
    True if any were."""
    libc = _glibc()
    return libc is not None and bool(libc.malloc_trim(0))
