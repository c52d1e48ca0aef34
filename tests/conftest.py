"""Shared fixtures: free loopback ports, the real-data folder, seeded generators."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from inhand.common.session import free_loopback_port

REPO = Path(__file__).resolve().parents[1]
_SHARED = [Path(os.environ["INHAND_SHARED"])] if os.environ.get("INHAND_SHARED") else []
_SHARED += [REPO.parent / "shared", Path("/work/shared")]  # beside the checkout, or the workplace's
REAL_DATA = next(
    (p / "data" / "tactip-127-surface2d" for p in _SHARED if (p / "data" / "tactip-127-surface2d").is_dir()),
    _SHARED[0] / "data" / "tactip-127-surface2d",
)


def m2_twin_hub_config(tmp: Path, frames_per_class: int | None = None) -> Path:
    """The shipped M2 hub config in ``tmp``, pointing at a copy of its gripper file that waits
    longer for the emulated bus (a process on a loaded 2-core machine, not a servo: see
    twin/rig.py); optionally with another number of frames per class."""
    m2 = REPO / "deploy" / "rigs" / "m2"
    g = (m2 / "gripper.toml").read_text()
    for old, new in (("retries = 2 ", "retries = 3 "),
                     ("timeout_ms = 34.0", "timeout_ms = 150.0\ncall_timeout_s = 5.0")):
        assert old in g, old
        g = g.replace(old, new)
    (tmp / "gripper.toml").write_text(g)
    h = (m2 / "hub.toml").read_text()
    edits = [('gripper = "gripper.toml"', f'gripper = "{tmp / "gripper.toml"}"')]
    if frames_per_class is not None:
        edits.append(("frames_per_class = 15", f"frames_per_class = {frames_per_class}"))
    for old, new in edits:
        assert old in h, old
        h = h.replace(old, new)
    (tmp / "hub.toml").write_text(h)
    return tmp / "hub.toml"




@pytest.fixture
def port() -> int:
    return free_loopback_port()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def real_data() -> Path:
    """The 1,000 real TacTip frames; tests that need them skip with a reason when absent."""
    if not (REAL_DATA / "targets.csv").is_file():
        pytest.skip(f"real TacTip data not found at {REAL_DATA} (set INHAND_SHARED)")
    return REAL_DATA


FRANKA_DATA = next(
    (p / "data" / "tactip-331-franka" for p in _SHARED if (p / "data" / "tactip-331-franka").is_dir()),
    _SHARED[0] / "data" / "tactip-331-franka",
)


@pytest.fixture(scope="session")
def franka_data() -> Path:
    """The 331-pin TacTip's published splits (train/, val/, test/); skip with a reason when absent."""
    if not (FRANKA_DATA / "train" / "targets.csv").is_file():
        pytest.skip(f"real 331-pin TacTip data not found at {FRANKA_DATA} (set INHAND_SHARED)")
    return FRANKA_DATA


@pytest.fixture(scope="session")
def python() -> str:
    return sys.executable


def stop_process(p: subprocess.Popen, timeout: float = 20.0) -> int | None:  # type: ignore[type-arg]
    """SIGTERM (the programs close their session and exit 0), then SIGKILL if it hangs; the
    exit status, None when it had to be killed."""
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
    try:
        return p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait(timeout=5)
        return None
