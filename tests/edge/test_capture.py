"""``inhand-edge capture``: raw frames from a live source into a new folder, never half of one."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from inhand.edge.cli import main
from tests.conftest import REPO


def _config(tmp: Path, folder: Path) -> Path:
    cfg = tmp / "edge.toml"
    cfg.write_text(f'rig = "m2"\nsensor = "thumb"\n[source]\nkind = "images"\n'
                   f'[source.images]\nfolder = "{folder}"\nfps = 0.0\n')
    return cfg


@pytest.fixture
def frames(tmp_path: Path, real_data: Path) -> Path:
    """Five real TacTip frames as a camera's replay."""
    folder = tmp_path / "camera"
    folder.mkdir()
    for p in sorted((real_data / "frames_bw").glob("*.png"))[:5]:
        shutil.copy(p, folder / p.name)
    return folder


def test_capture_saves_the_frames_and_a_manifest(tmp_path: Path, frames: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "rest"
    assert main(["capture", "--config", str(_config(tmp_path, frames)), "--frames", "3", "--out", str(out)]) == 0
    assert "3 frames of m2/thumb" in capsys.readouterr().out
    doc = json.loads((out / "capture.json").read_text())
    assert (doc["format"], doc["frames"], doc["interrupted"], doc["source"]) == ("inhand-capture", 3, False, "images")
    saved = sorted(out.glob("frame_*.png"))
    assert [p.name for p in saved] == ["frame_0001.png", "frame_0002.png", "frame_0003.png"]
    original = sorted(frames.glob("*.png"), key=lambda p: int(p.stem.split("_")[1]))[0]
    first = cv2.imread(str(saved[0]), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(first, cv2.imread(str(original), cv2.IMREAD_GRAYSCALE))  # lossless
    assert sorted(p.name for p in out.iterdir()) == ["capture.json", *[p.name for p in saved]]
    assert not list(tmp_path.glob(".rest.partial*"))
    assert [r["capture_ns"] for r in doc["files"]] == sorted(r["capture_ns"] for r in doc["files"])


def test_a_replay_that_runs_out_keeps_what_it_took(tmp_path: Path, frames: Path) -> None:
    out = tmp_path / "rest"
    assert main(["capture", "--config", str(_config(tmp_path, frames)), "--frames", "9", "--out", str(out)]) == 0
    doc = json.loads((out / "capture.json").read_text())
    assert (doc["frames"], doc["asked"], doc["interrupted"]) == (5, 9, True)


@pytest.mark.system  # runs the program: not in make test-fast
def test_bad_output_and_a_missing_camera_are_one_line_and_exit_2(tmp_path: Path, frames: Path) -> None:
    out = tmp_path / "taken"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()
    cases = [
        (_config(tmp_path / "a", frames), out, "exists and is not an empty folder"),
        (_config(tmp_path / "b", tmp_path / "no-such-camera"), tmp_path / "new", "not found"),
    ]
    for cfg, dest, says in cases:
        r = subprocess.run([sys.executable, "-m", "inhand.edge.cli", "capture", "--config", str(cfg),
                            "--frames", "2", "--out", str(dest)], cwd=REPO, capture_output=True, text=True,
                           timeout=60, env={"PATH": "/usr/bin:/bin", "ZENOH_CONFIG": ""})
        assert r.returncode == 2 and says in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert (out / "keep.txt").read_text() == "mine" and not (tmp_path / "new").exists()
    assert not list(tmp_path.glob(".*.partial"))
