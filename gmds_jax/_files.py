"""Files written completely or not at all (temporary file + atomic rename)."""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import tempfile

__all__ = [
    "atomic_path",
    "check_output_folder",
    "check_output_path",
    "file_digest",
    "source_digest",
]


@functools.cache
def source_digest(root: str) -> str:
    """Hash of the ``.py`` files below the folder ``root``: what was stored by other code is
    never reused."""
    h = hashlib.sha256()
    for folder, _, files in sorted(os.walk(root)):
        for name in sorted(files):
            if name.endswith(".py"):
                with open(os.path.join(folder, name), "rb") as fh:
                    h.update(name.encode() + fh.read())
    return h.hexdigest()


def file_digest(path: str) -> str:
    """SHA-256 of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _nearest_existing(folder: str) -> str:
    while not os.path.exists(folder):
        parent = os.path.dirname(folder)
        if parent == folder:
            break
        folder = parent
    return folder


def check_output_path(path, what: str = "output", suffixes: tuple[str, ...] | None = None) -> str:
    """``path`` as a string, checked before any work: not empty, not an existing directory,
    its extension (if it has one) among ``suffixes`` when given, and in a folder that exists or can be
    made, where a file can be created.  ``ValueError`` naming the user's path otherwise."""
    path = os.fspath(path)
    if not path.strip():
        raise ValueError(f"{what}: the path is empty")
    if os.path.isdir(path):
        raise ValueError(f"{what} {path!r} is a directory; give a file name")
    ext = os.path.splitext(path)[1].lower().lstrip(".")
    if suffixes is not None and ext and ext not in suffixes:
        raise ValueError(
            f"{what} {path!r}: unsupported file type .{ext}; use one of {', '.join('.' + s for s in suffixes)}"
        )
    check_output_folder(os.path.dirname(os.path.abspath(path)), what, path)
    return path


def check_output_folder(folder, what: str = "output folder", named: str | None = None) -> str:
    """``folder`` as a string if it is, or can be made, a writable folder; ``ValueError``
    naming ``named`` (default the folder) otherwise.  Creates nothing."""
    folder = os.fspath(folder)
    named = folder if named is None else named
    if not folder.strip():
        raise ValueError(f"{what}: the path is empty")
    if os.path.exists(folder) and not os.path.isdir(folder):
        raise ValueError(f"{what} {named!r}: {folder!r} exists and is not a folder")
    existing = _nearest_existing(os.path.abspath(folder))
    if not os.path.isdir(existing):
        raise ValueError(f"{what} {named!r}: {existing!r} is a file, not a folder")
    try:  # os.access says yes to root even where nothing can be created (/proc)
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as err:
        raise ValueError(
            f"{what} {named!r}: cannot write in {existing!r} ({err.strerror})"
        ) from None
    return folder


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside ``path``; rename it onto ``path`` only on success.

    The file gets the permissions a plain ``open`` would give it (0666 less the umask, not
    the temporary file's 0600).  OS errors name ``path``, not the temporary file."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    stem, ext = os.path.splitext(os.path.basename(path))
    tmp = None
    try:
        try:
            os.makedirs(folder, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{stem}.", suffix=ext, dir=folder)
            os.close(fd)
        except OSError as err:
            raise OSError(err.errno, f"cannot write {path!r}: {err.strerror}") from None
        yield tmp
        try:
            os.chmod(tmp, 0o666 & ~_umask())
            os.replace(tmp, path)
        except OSError as err:
            raise OSError(err.errno, f"cannot write {path!r}: {err.strerror}") from None
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.remove(tmp)
