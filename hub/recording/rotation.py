"""The daemon's recordings folder, bounded: at most ``[record] max_files`` files and
``max_bytes`` bytes, the oldest deleted first.

Only regular ``*.mcap`` files directly in the folder are counted and deleted (never a link,
a folder or another file), never the recording being written, and each delete is one
``unlink``: a reader holding the file open keeps reading it, and a file another process
deleted first is simply gone.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Sequence
from pathlib import Path

log = logging.getLogger(__name__)

__all__ = ["recordings", "rotate"]


def recordings(folder: Path) -> list[tuple[Path, int]]:
    """The recordings in ``folder``, oldest first (by modification time, then name), with sizes."""
    out = []
    with contextlib.suppress(FileNotFoundError):
        for entry in os.scandir(folder):
            if not entry.name.endswith(".mcap") or not entry.is_file(follow_symlinks=False):
                continue
            with contextlib.suppress(FileNotFoundError):
                st = entry.stat(follow_symlinks=False)
                out.append((st.st_mtime_ns, entry.name, Path(entry.path), st.st_size))
    out.sort()
    return [(p, size) for _, _, p, size in out]


def rotate(folder: Path, max_files: int, max_bytes: int, *, keep: Sequence[Path] = (), room: int = 0) -> list[Path]:
    """Delete the oldest recordings of ``folder`` until at most ``max_files - room`` files and
    ``max_bytes`` bytes are left (0: no bound); ``keep`` is never deleted (the file being
    written). ``room``: files about to be added. Returns what was deleted."""
    kept = {Path(k).resolve() for k in keep}
    files = recordings(folder)
    count, total = len(files), sum(size for _, size in files)
    deleted = []
    for path, size in files:
        over_files = max_files > 0 and count > max_files - room
        over_bytes = max_bytes > 0 and total > max_bytes
        if not (over_files or over_bytes):
            break
        if path.resolve() in kept:
            continue
        try:
            path.unlink()
        except FileNotFoundError:
            pass  # deleted by someone else: gone all the same
        except OSError as exc:
            log.warning("could not delete old recording %s: %s", path, exc)
            continue
        count, total = count - 1, total - size
        deleted.append(path)
    if deleted:
        log.info("recordings: deleted the %d oldest in %s ([record] max_files %d, max_bytes %d)",
                 len(deleted), folder, max_files, max_bytes)
    return deleted
