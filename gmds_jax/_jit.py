"""``jit``: ``jax.jit`` with the compiler options of the solvers' entry points.

XLA's CPU backend hands small dots and reductions to YNNPACK library calls.  In the solvers'
inner loops (3×3 systems and rows of ~100 terms, thousands of sequential block steps per
pair) each such call costs far more than its arithmetic: with them switched off, batched
GMDS runs about 3× faster on a 2-core CPU (``benchmarks/pairwise.py``).  The option is an
XLA CPU debug option, applied per compiled function (``compiler_options``), never process
wide; other backends ignore it, and a JAX whose XLA does not know it gets no options.

Memory: every distinct input shape compiles a program that stays in memory.  A loop over
many pairs of differently sized shapes would accumulate them without bound (each a few tens of
MB of machine code), so when the solvers' entry points together hold more than
``MAX_PROGRAMS`` programs, JAX's in-memory caches are cleared (``jax.clear_caches``); the
programs then come back from the persistent compilation cache (``gmds_jax._cache``) when
needed again.
"""

from __future__ import annotations

import functools

import jax

from ._exported import ExportedCache
from ._exported import folder as exported_folder
from ._memory import return_free_memory

__all__ = ["jit", "compiler_options", "MAX_PROGRAMS", "programs_in_memory"]

#: compiled solver programs kept in memory before JAX's caches are cleared.
MAX_PROGRAMS = 8

_ENTRY_POINTS: list = []  # every ``_Jitted``, to count their programs

_OPTIONS = {"xla_cpu_experimental_ynn_fusion_type": ""}  # empty list: no YNNPACK fusions


#: on a CPU, LLVM's -O1 instead of -O2: about 1.5 s less compilation per solver program and
#: no slower code (measured on GMDS's chunk solver: 10.4 against 12.0 s, 6.0 against 6.8 ms/pair).
_CPU_OPTIONS = {"xla_backend_optimization_level": 1}


@functools.cache
def compiler_options() -> dict:
    """The options if this JAX accepts them (probed once, on first use), else {}."""
    options = dict(_OPTIONS, **(_CPU_OPTIONS if jax.default_backend() == "cpu" else {}))
    try:
        jax.jit(lambda x: x + 1, compiler_options=options).lower(1.0).compile()
    except Exception:  # an XLA without the options: compile as usual
        return {}
    return options


class _Jitted:
    """A function jitted on first call (so importing gmds_jax initialises no backend); with
    ``exported``, called through programs kept on disk (``gmds_jax._exported``) when the
    compilation cache is on."""

    def __init__(self, fun, kwargs, exported: bool = False):
        functools.update_wrapper(self, fun)
        self._fun, self._kwargs, self._jitted = fun, kwargs, None
        self._exported = ExportedCache(fun, kwargs, compiler_options) if exported else None
        _ENTRY_POINTS.append(self)

    def _get(self):
        if self._jitted is None:
            self._jitted = jax.jit(self._fun, compiler_options=compiler_options(), **self._kwargs)
        return self._jitted

    def __call__(self, *args, **kwargs):
        if self._exported is not None and exported_folder() is not None:
            out = self._exported(*args, **kwargs)
        else:
            out = self._get()(*args, **kwargs)
        if programs_in_memory() > MAX_PROGRAMS:
            jax.clear_caches()  # also frees the lowerings that a per-function clear keeps
            for f in _ENTRY_POINTS:
                if f._exported is not None:
                    f._exported.clear()
            return_free_memory()
        return out

    def _programs(self) -> list:
        jitted = [self._jitted] if self._jitted is not None else []
        return jitted + (
            [call for call, _ in self._exported.calls()] if self._exported is not None else []
        )

    def warm(self, *args, **kwargs):
        """Compile for these (abstract) arguments in the background (``ExportedCache.warm``)
        and return its ``Future``; nothing (None) without the on-disk programs."""
        if self._exported is not None and exported_folder() is not None:
            return self._exported.warm(*args, **kwargs)
        return None

    def stored(self, *args, **kwargs) -> bool | None:
        """Whether the program for these arguments is kept already (``ExportedCache.stored``);
        None without the on-disk programs."""
        if self._exported is not None and exported_folder() is not None:
            return self._exported.stored(*args, **kwargs)
        return None

    def lower(self, *args, **kwargs):
        return self._get().lower(*args, **kwargs)


def programs_in_memory() -> int:
    """Compiled programs currently held by the solvers' entry points."""
    jitted = sum(
        p._cache_size() for f in _ENTRY_POINTS for p in f._programs() if hasattr(p, "_cache_size")
    )
    return jitted + sum(f._exported.n_warmed() for f in _ENTRY_POINTS if f._exported is not None)


def jit(fun=None, *, exported: bool = False, **kwargs):
    """``jax.jit(fun, **kwargs)`` with ``compiler_options()``; usable as ``@jit`` or
    ``@jit(...)``.  ``exported=True`` (functions returning arrays or built-in containers of
    them): also keep the traced program on disk, so that new processes skip tracing."""
    if fun is None:
        return functools.partial(jit, exported=exported, **kwargs)
    return _Jitted(fun, kwargs, exported)
