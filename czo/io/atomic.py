"""Atomic file writes with the user's umask.

Every file czo writes (results, map files, benchmark reports, pictures, cache entries,
generated datasets) goes through :func:`atomic_write`: the bytes go to a hidden temporary
file in the destination folder, which is flushed, given the permissions an ordinary
``open(path, "w")`` would give (``0o666 & ~umask``) and renamed over ``path``.  Readers
never see a partial file under the final name, and the temporary file is removed when the
write fails or is interrupted.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

__all__ = ["atomic_write", "atomic_write_text", "current_umask", "unwritable_reason"]


def current_umask() -> int:
    """The process umask, read without changing it where ``/proc`` allows."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)  # no /proc: the only portable read sets it, so set it back
    os.umask(mask)
    return mask


def unwritable_reason(folder: str | os.PathLike) -> str | None:
    """Why no file can be created in ``folder``, or ``None`` when one can.

    A folder without any write permission bit counts as read-only even for root, who could
    write there anyway: a folder marked read-only is not written to.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return "is not a folder" if folder.exists() else "does not exist"
    mode = folder.stat().st_mode
    if not mode & 0o222:
        return f"is read-only (mode {mode & 0o777:04o})"
    if not os.access(folder, os.W_OK | os.X_OK):
        return "is not writable"
    return None


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], None]) -> Path:
    """Create or replace ``path`` with what ``write(fh)`` writes to a binary file object.

    Parameters
    ----------
    path : destination; its folder must exist.
    write : called once with the open temporary file.

    Returns
    -------
    The path written.
    """
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise OSError(exc.errno, f"cannot write {path}: {exc.strerror}") from None
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, path)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.errno is not None:
            raise OSError(exc.errno, f"cannot write {path}: {exc.strerror}") from None
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """:func:`atomic_write` of ``text`` encoded as UTF-8."""
    return atomic_write(path, lambda fh: fh.write(text.encode("utf-8")))
