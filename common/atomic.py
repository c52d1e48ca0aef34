"""Atomic file writes: a crash leaves the old file or none, never half of one.

The data go to a hidden ``.<name>.<random><suffix>`` file in the same folder (same file
system, so the rename is atomic), are flushed and fsynced, then renamed over the target; the
folder is fsynced so that the rename itself survives a power cut. On any error the temporary
is removed and the error propagates unchanged (callers translate it: disk full, ...).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

__all__ = ["atomic_file", "write_text_atomic"]


@contextlib.contextmanager
def atomic_file(path: str | Path, mode: str = "w", *, suffix: str = ".tmp") -> Iterator[IO[Any]]:
    """``with atomic_file(path, "wb") as f: ...``: ``f`` is the temporary; on a clean exit it
    replaces ``path``. ``mode`` is ``"w"`` (UTF-8 text) or ``"wb"``."""
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.", suffix=suffix)
    try:
        with os.fdopen(fd, mode, encoding=None if "b" in mode else "utf-8") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):  # some file systems refuse to fsync a folder
        dir_fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)


def write_text_atomic(path: str | Path, text: str, *, suffix: str = ".tmp") -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_file`)."""
    with atomic_file(path, "w", suffix=suffix) as f:
        f.write(text)
