"""Argument checks shared by the public functions (clear ``ValueError``s before any work)."""

from __future__ import annotations

import math
import warnings

import jax
import numpy as np

__all__ = ["float_dtype", "positive_int", "finite_number"]

_warned_x64 = False


def float_dtype(dtype) -> np.dtype:
    """``dtype`` as float32 or float64, or ``ValueError``.

    float16/bfloat16 overflow on pixel-sized geodesics (inf diameters) and integer dtypes
    cannot hold distances, so both are refused.  float64 without ``jax_enable_x64`` runs in
    float32, as JAX does, with one warning per process (not one per array)."""
    global _warned_x64
    try:
        dt = np.dtype(dtype)
    except TypeError as err:
        raise ValueError(f"dtype must be float32 or float64, got {dtype!r}") from err
    if dt not in (np.float32, np.float64):
        raise ValueError(
            f"dtype must be float32 or float64, got {dt.name} (geodesic distances need a float type of at least 32 bits)"
        )
    if dt == np.float64 and not jax.config.jax_enable_x64:
        if not _warned_x64:
            _warned_x64 = True
            warnings.warn(
                "gmds_jax: dtype float64 needs jax.config.update('jax_enable_x64', True); computing in float32",
                stacklevel=3,
            )
        return np.dtype(np.float32)
    return dt


def positive_int(value, name: str, minimum: int = 1) -> int:
    """``value`` as a Python int >= ``minimum`` (ints, numpy and 0-d JAX integers; not bools
    or floats), or ``ValueError`` naming the argument."""
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if (
        isinstance(value, (jax.Array, np.ndarray))
        and value.ndim == 0
        and np.issubdtype(value.dtype, np.integer)
    ):
        value = int(value)
    if not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r} ({type(value).__name__})")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


def finite_number(value, name: str) -> float:
    """``value`` as a finite float (ints and floats, not strings or bools), or ``ValueError``."""
    if isinstance(value, (bool, np.bool_, str, bytes)) or not isinstance(
        value, (int, float, np.integer, np.floating)
    ):
        raise ValueError(f"{name} must be a number, got {value!r} ({type(value).__name__})")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return value
