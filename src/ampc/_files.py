"""One atomic, durable file write for every result and figure file of ampc.

:func:`atomic_write` lets a callback write the content to a new temporary file in the
target's own folder, flushes and ``fsync``\\ s it, then moves it onto the target with
:func:`os.replace` (atomic on POSIX and Windows within one file system). A reader sees
either the old file or the complete new one, never a partial one; a failure or Ctrl-C
while writing removes the temporary file and leaves the old file untouched. The
``fsync`` makes the content reach the disk before the rename, so a power loss right
after the rename cannot leave an empty file under the final name.

This module imports nothing of ampc, so every layer (plots, experiments) may use it.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

__all__ = ["atomic_write", "atomic_write_bytes", "atomic_write_text"]


def atomic_write(path: str | os.PathLike[str], write: Callable[[BinaryIO], object]) -> Path:
    """Create or replace ``path`` atomically with what ``write(handle)`` writes.

    Parameters
    ----------
    path
        The file to create or replace; its folder must exist.
    write
        Called once with a binary file handle open for writing (e.g.
        ``lambda h: numpy.savez_compressed(h, **arrays)``).

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    OSError
        When the folder cannot be written; whatever ``write`` raises. In every case no
        temporary file is left behind and an earlier ``path`` is unchanged.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}")
    try:
        # "xb": the temporary name is new; the umask gives ordinary permissions.
        with open(tmp, "xb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Create or replace ``path`` atomically with ``data`` (see :func:`atomic_write`)."""
    return atomic_write(path, lambda handle: handle.write(data))


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Create or replace ``path`` atomically with the UTF-8 encoding of ``text``."""
    return atomic_write_bytes(path, text.encode("utf-8"))
