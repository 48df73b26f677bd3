"""Traced solver programs kept on disk (``jax.export``), so that a new process skips tracing.

JAX's persistent compilation cache (``gmds_jax._cache``) stores compiled programs, but every
process still traces and lowers the Python solver before it can look the program up: about
5 s for the pairwise GMDS chunk.  For the entry points that use it, the lowered program is
also serialised (``jax.export``) next to the compilation cache, keyed by everything that
changes it: the function, the library's source code, the JAX version, the backend, the
compiler options, the static arguments and the shapes and dtypes of the inputs.  A later
process deserialises it (milliseconds) and compiles it, which the compilation cache answers.

Files are written completely or not at all (a temporary file, then a rename); one that does
not deserialise is ignored and rewritten.  Off whenever the compilation cache is off.
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import os
import pickle
import tempfile
import warnings

import jax

from ._files import source_digest

__all__ = ["ExportedCache", "folder", "FOLDER_NAME"]

#: the subfolder of the compilation cache that holds the traced programs.
FOLDER_NAME = "gmds_jax_exported"


def folder() -> str | None:
    """Where programs are exported (inside the compilation cache), or None when it is off
    or ``jax.export`` cannot serialise here (it needs the flatbuffers package)."""
    cache = jax.config.jax_compilation_cache_dir
    if not cache or importlib.util.find_spec("flatbuffers") is None:
        return None
    return os.path.join(cache, FOLDER_NAME)


class ExportedCache:
    """Calls of ``fun`` (jitted with ``jit_kwargs``) through programs exported to disk.

    Only for functions whose outputs are arrays or built-in containers of arrays (their
    structure is pickled beside the program)."""

    def __init__(self, fun, jit_kwargs: dict, options):
        self._fun, self._options = fun, options
        self._static = set(jit_kwargs.get("static_argnames", ()))
        self._signature = inspect.signature(fun)
        self._calls: dict[str, object] = {}  # key -> jitted exported call (in memory)
        self._compiled: dict[str, object] = {}  # key -> Future of a compiled call (``warm``)

    def calls(self):
        return list(self._calls.values())

    def n_warmed(self) -> int:
        return len(self._compiled)

    def clear(self):
        self._calls.clear()
        self._compiled.clear()

    def _bind(self, args, kwargs):
        bound = self._signature.bind(*args, **kwargs)
        bound.apply_defaults()
        static = {k: v for k, v in bound.arguments.items() if k in self._static}
        dynamic = {k: v for k, v in bound.arguments.items() if k not in self._static}
        leaves, treedef = jax.tree.flatten(dynamic)
        return static, leaves, treedef, self._key(static, treedef, leaves)

    def _call_for(self, key, static, treedef, leaves):
        call = self._calls.get(key)
        if call is None:
            call = self._calls[key] = self._load_or_export(key, static, treedef, leaves)
        return call

    def warm(self, *args, **kwargs):
        """Start loading (or tracing) and compiling the program for these arguments (arrays or
        ``jax.ShapeDtypeStruct``s on the default device) in a background thread, so that it
        overlaps the caller's preparation of the real inputs; a later call with inputs of those
        shapes waits for it instead of compiling again.  Returns the ``Future`` of that work
        (its result is not the caller's to use: ``result()`` only waits)."""
        from concurrent.futures import ThreadPoolExecutor

        static, leaves, treedef, key = self._bind(args, kwargs)
        if key not in self._compiled:

            def compile_():
                flat, out_tree = self._call_for(key, static, treedef, leaves)
                return flat.lower(*leaves).compile(), out_tree

            pool = ThreadPoolExecutor(1)
            self._compiled[key] = pool.submit(compile_)
            pool.shutdown(wait=False)  # the thread runs on; the caller does not wait
        return self._compiled[key]

    def stored(self, *args, **kwargs) -> bool:
        """Whether the program for these arguments is in memory or on disk already (a process
        traced and compiled it before, so the compilation cache holds it too)."""
        *_, key = self._bind(args, kwargs)
        return key in self._calls or os.path.exists(os.path.join(folder(), key + ".bin"))

    def __call__(self, *args, **kwargs):
        static, leaves, treedef, key = self._bind(args, kwargs)
        warmed = self._compiled.get(key)
        home = {jax.local_devices()[0]}  # where ``warm`` compiled
        if warmed is not None and all(
            x.devices() == home for x in leaves if isinstance(x, jax.Array)
        ):
            try:
                compiled, out_tree = warmed.result()
                return jax.tree.unflatten(out_tree, compiled(*leaves))
            except Exception:  # a failed warm-up (or inputs it did not foresee): the usual path
                self._compiled.pop(key, None)
        flat, out_tree = self._call_for(key, static, treedef, leaves)
        return jax.tree.unflatten(out_tree, flat(*leaves))

    def _key(self, static, treedef, leaves) -> str:
        h = hashlib.sha256()
        for part in (
            self._fun.__module__, self._fun.__qualname__, source_digest(os.path.dirname(os.path.abspath(__file__))), jax.__version__, jax.default_backend(),
            repr(sorted(self._options().items())), repr(sorted(static.items())), str(treedef),
            # shapes as Python ints: a numpy dimension (np.int64(30)) would key another program
            repr([(tuple(map(int, getattr(x, "shape", ()))), str(getattr(x, "dtype", type(x).__name__))) for x in leaves]),
        ):  # fmt: skip
            h.update(str(part).encode() + b"\0")
        return h.hexdigest()

    def _load_or_export(self, key, static, treedef, leaves):
        path = os.path.join(folder(), key + ".bin")
        try:
            with open(path, "rb") as fh:
                blob, out_tree = pickle.load(fh)
            exported = jax.export.deserialize(blob)
        except Exception:  # absent, truncated, or from an incompatible JAX: export (again)
            exported = None
        else:
            try:  # last used now: the cache's pruning removes the longest unused first
                os.utime(path)
            except OSError:
                pass
        if exported is None:
            exported, out_tree = self._export(static, treedef, leaves)
            self._store(path, exported, out_tree)
        return jax.jit(exported.call, compiler_options=self._options()), out_tree

    def _export(self, static, treedef, leaves):
        out_tree = []

        def flat(*leaves):
            out = self._fun(**jax.tree.unflatten(treedef, leaves), **static)
            out_leaves, tree = jax.tree.flatten(out)
            out_tree.append(tree)
            return out_leaves

        exported = jax.export.export(jax.jit(flat))(*leaves)
        return exported, out_tree[0]

    @staticmethod
    def _store(path, exported, out_tree):
        tmp = None
        try:
            os.makedirs(os.path.dirname(path), exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), suffix=".tmp")
            with os.fdopen(fd, "wb") as fh:
                pickle.dump((exported.serialize(), out_tree), fh)
            os.replace(tmp, path)
        except Exception as err:  # an unwritable cache costs only the next process's tracing
            if tmp is not None and os.path.exists(tmp):
                os.remove(tmp)
            warnings.warn(
                f"gmds_jax: could not store a traced program in {os.path.dirname(path)}: {err}",
                stacklevel=3,
            )
