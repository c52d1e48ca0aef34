"""One rig: ``open_rig`` brings up session, gripper (with the saved calibration) and sensors on the
twin, and releases them once, also when the task fails."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from inhand.hub.config import load_hub_config, load_rig_gripper
from inhand.hub.gripper.calibration import Calibration, save_calibration
from inhand.hub.rig import open_rig, saved_calibration
from inhand.twin.rig import TwinRig
from tests.conftest import REPO

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast

M2 = REPO / "deploy/rigs/m2"


def _narrower(gcfg, path: Path) -> Calibration:  # type: ignore[no-untyped-def]
    """A calibration whose limits are 100 ticks inside the config's at the top of each servo."""
    base = Calibration.from_config(gcfg)
    servos = {role: dataclasses.replace(s, max_ticks=s.max_ticks - 100) for role, s in base.servos.items()}
    cal = base.with_servos(servos)
    save_calibration(cal, path)
    return cal


def test_saved_calibration_is_the_configs_file_or_none(tmp_path: Path) -> None:
    gcfg = load_rig_gripper(load_hub_config(M2 / "hub.toml"))
    missing = dataclasses.replace(gcfg, calibration=str(tmp_path / "none.toml"))
    assert saved_calibration(missing) is None
    there = dataclasses.replace(gcfg, calibration=str(tmp_path / "cal.toml"))
    cal = _narrower(gcfg, tmp_path / "cal.toml")
    assert saved_calibration(there) == cal


def test_open_rig_uses_the_saved_calibration_and_releases_everything_on_error(tmp_path: Path) -> None:
    cfg = load_hub_config(M2 / "hub.toml")
    cfg = dataclasses.replace(cfg, collect=dataclasses.replace(cfg.collect, frames_per_class=2))
    with TwinRig(M2 / "twin.toml", [M2 / "edge-thumb.toml"], tmp_path / "logs") as twin:
        gcfg = twin.gripper_config(load_rig_gripper(cfg))
        cal = _narrower(gcfg, tmp_path / "cal.toml")
        gcfg = dataclasses.replace(gcfg, calibration=str(tmp_path / "cal.toml"))
        with pytest.raises(RuntimeError, match="the task failed"), open_rig(cfg, twin.zenoh_config(), gcfg) as rig:
            assert rig.gripper.is_connected
            assert rig.gripper.calibration.servos == cal.servos  # narrower than the config's
            assert set(rig.references) == {"thumb"} and rig.truth is not None
            held = rig
            raise RuntimeError("the task failed")
        assert not held.gripper.is_connected
        # released once and completely: the same rig opens again on the same twin
        with open_rig(cfg, twin.zenoh_config(), gcfg) as again:
            assert again.gripper.is_connected and again.references["thumb"].shape == held.references["thumb"].shape
