"""Atomic writes: the old file or the new one, never half of one, and no temporary left."""

from __future__ import annotations

from pathlib import Path

import pytest

from inhand.common.atomic import atomic_file, write_text_atomic


def test_a_write_replaces_the_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    p = tmp_path / "a.json"
    p.write_text("old")
    write_text_atomic(p, "new")
    assert p.read_text() == "new" and sorted(tmp_path.iterdir()) == [p]


def test_a_failed_write_keeps_the_old_file_and_removes_the_temporary(tmp_path: Path) -> None:
    p = tmp_path / "a.bin"
    p.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="boom"), atomic_file(p, "wb", suffix=".partial") as f:
        f.write(b"half")
        raise RuntimeError("boom")
    assert p.read_bytes() == b"old" and sorted(tmp_path.iterdir()) == [p]


def test_only_write_modes_are_taken(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="mode"), atomic_file(tmp_path / "x", "a"):
        pass
