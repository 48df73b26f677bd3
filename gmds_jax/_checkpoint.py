"""Finished chunks of a distance matrix kept on disk, so an interrupted run resumes.

Each chunk of pairs is stored as it finishes, atomically (complete or absent), in a folder
beside the output, under a key of everything that determines its values: the prepared
shapes' fingerprints in order, the kind, the options, the chunk size and the library's
source.  A rerun with the same key reads the chunks back instead of solving them; since a
chunk's values depend only on its pairs and the compiled program, the resumed matrix equals
an uninterrupted run's exactly.  Entries under another key, or unreadable, are ignored (and
stale ones removed).
"""

from __future__ import annotations

import hashlib
import os

import numpy as np

from ._files import atomic_path, source_digest

__all__ = ["ChunkStore"]


class ChunkStore:
    """Chunks of (rows, cols, values) stored under ``folder`` for one ``key``."""

    def __init__(self, folder: str | os.PathLike, *parts):
        self.folder = os.fspath(folder)
        h = hashlib.sha256(source_digest(os.path.dirname(__file__)).encode())
        for part in parts:
            h.update(repr(part).encode() + b"\0")
        self.key = h.hexdigest()[:24]
        os.makedirs(self.folder, exist_ok=True)
        for name in os.listdir(self.folder):  # another matrix's chunks: never reused
            if name.endswith(".npz") and not name.startswith(self.key):
                os.remove(os.path.join(self.folder, name))

    def _path(self, index: int) -> str:
        return os.path.join(self.folder, f"{self.key}-{index:07d}.npz")

    def load(self, index: int, rows: np.ndarray, cols: np.ndarray) -> np.ndarray | None:
        """The stored values (n, ...) of chunk ``index`` if present, whole and for these pairs."""
        path = self._path(index)
        if not os.path.exists(path):
            return None
        try:
            # our handle: closed even when np.load fails
            with open(path, "rb") as fh, np.load(fh) as z:
                stored_rows, stored_cols, values = z["rows"], z["cols"], z["values"]
        except Exception:  # truncated or corrupt (atomic writes make this rare): recompute
            return None
        if not (
            np.array_equal(stored_rows, rows)
            and np.array_equal(stored_cols, cols)
            and values.shape[:1] == rows.shape
            and np.all(np.isfinite(values))
        ):
            return None
        return values

    def save(self, index: int, rows: np.ndarray, cols: np.ndarray, values: np.ndarray) -> None:
        with atomic_path(self._path(index)) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, rows=rows, cols=cols, values=values)
