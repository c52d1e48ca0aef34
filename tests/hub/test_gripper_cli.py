"""``inhand-hub gripper`` in a subprocess, on the pty of an emulated bus in this process."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from inhand.hub.gripper.calibration import load_calibration
from inhand.twin.servo_emulator import ServoEmulator
from tests.gripper_rig import REPO, twin_rig, wait_for

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast


both = pytest.mark.parametrize("protocol", [1, 2])
ENV = {**os.environ, "INHAND_LOG": "WARNING", "PYTHONPATH": str(REPO)}


def _config(tmp_path: Path, hand: str, **replace: str) -> Path:
    """The shipped config, with a longer reply timeout (a shared test machine) and edits."""
    text = (REPO / "deploy" / "rigs" / hand / "gripper.toml").read_text()
    text = text.replace("timeout_ms = 34.0", "timeout_ms = 100.0")
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / f"{hand}-{len(replace)}.toml"
    path.write_text(text)
    return path


def _argv(config: Path, port: str, protocol: int, cal: Path, *action: str) -> list[str]:
    return [sys.executable, "-m", "inhand.hub.gripper.cli", "--config", str(config), "--port", port,
            "--protocol", str(protocol), "--calibration", str(cal), *action]


def _run(argv: list[str]) -> tuple[int, dict, str]:  # type: ignore[type-arg]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=60, env=ENV, cwd=REPO)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    return p.returncode, (json.loads(lines[-1]) if lines else {}), p.stderr


def test_ping_through_the_hub_entry_point_and_a_missing_servo():
    with ServoEmulator.with_servos([1], protocol=2, return_delay_time=0) as emu:
        p = subprocess.run([sys.executable, "-m", "inhand.hub.cli", "gripper", "--config",
                            str(REPO / "deploy" / "rigs" / "m2" / "gripper.toml"), "--port", emu.port_path,
                            "ping", "--json"], capture_output=True, text=True, timeout=60, env=ENV, cwd=REPO)
        assert p.returncode == 1, p.stderr  # servo 2 is missing
        out = json.loads(p.stdout.splitlines()[-1])
        assert out["servos"]["antagonist"]["model"] == 30 and out["servos"]["antagonist"]["return_delay_us"] == 0
        assert "no status packet" in out["servos"]["agonist"]["error"].lower()
        assert "servo 2" in out["servos"]["agonist"]["error"]


@both
def test_bring_up_sequence_on_the_m2(protocol, tmp_path):
    with twin_rig("m2", protocol) as rig:
        emu = rig.emu
        cfg = _config(tmp_path, "m2")
        cal_path = tmp_path / "m2.calibration.toml"

        def cli(*action: str) -> tuple[int, dict, str]:  # type: ignore[type-arg]
            return _run(_argv(cfg, rig.port, protocol, cal_path, "--json", *action))

        rc, out, err = cli("ping")
        assert rc == 0, err
        assert out["servos"]["agonist"]["model"] == {1: 29, 2: 30}[protocol]
        rc, out, err = cli("status")
        assert rc == 0, err
        assert out["state"]["grasped"] is False and out["state"]["class_position"] is None
        rc, out, err = cli("grasp")
        assert rc == 0, err
        assert out["state"]["grasped"] and out["state"]["class_position"] == 0.0
        cal = load_calibration(cal_path)
        assert set(cal.grasp) == {"antagonist", "agonist"} and rig.plant.state().in_contact
        start = cal.grasp
        rc, out, err = cli("step", "3")
        assert rc == 0, err
        assert out["state"]["class_position"] == pytest.approx(3.0, abs=1e-6)
        assert emu.read_register(1, "Goal Position") == cal.servos["antagonist"].to_ticks(start["antagonist"] - 0.03)
        assert emu.read_register(2, "Goal Position") == cal.servos["agonist"].to_ticks(start["agonist"] + 0.015)
        rc, out, err = cli("step", "-7")
        assert rc == 2 and "outside the range 0..39" in err
        rc, out, err = cli("step", "8")  # beyond the per-move bound: the CLI makes it 5 + 3
        assert rc == 0, err
        assert out["state"]["class_position"] == pytest.approx(11.0, abs=1e-6)
        rc, out, err = cli("status")
        assert out["state"]["measured_class"] == pytest.approx(11.0, abs=0.2)
        rc, out, err = cli("home")
        assert rc == 0 and out["state"]["class_position"] == pytest.approx(0.0, abs=1e-6)
        rc, out, err = cli("release")
        assert rc == 0, err
        assert out["state"]["grasped"] is False and not rig.plant.state().in_contact


def test_calibrate_on_the_gr2(tmp_path):
    with twin_rig("gr2", 2, speed=6.0) as rig:
        cal_path = tmp_path / "gr2.calibration.toml"
        rc, out, err = _run(_argv(_config(tmp_path, "gr2"), rig.port, 2, cal_path, "--json", "calibrate"))
        assert rc == 0, err
        cal = load_calibration(cal_path)
        assert cal.source == "bus" and cal.hand == "gr2" and set(cal.grasp) == {"left", "right"}
        assert out["calibration"] == str(cal_path) and out["state"]["grasped"]
        assert abs(rig.plant.state().pose) < 1.0


@pytest.mark.parametrize("policy", ["hold", "release"])
def test_sigterm_mid_move_applies_the_exit_policy(policy, tmp_path):
    with twin_rig("m2", 2) as rig:
        emu = rig.emu
        cal_path = tmp_path / "m2.calibration.toml"
        rc, _, err = _run(_argv(_config(tmp_path, "m2"), rig.port, 2, cal_path, "grasp"))
        assert rc == 0, err
        cal = load_calibration(cal_path)
        target = cal.servos["antagonist"].to_ticks(cal.grasp["antagonist"] - 5 * 0.01)
        slow = _config(tmp_path, "m2", **{"speed_rpm = 0.0": "speed_rpm = 0.3"})
        mark = emu.mark()
        proc = subprocess.Popen(_argv(slow, rig.port, 2, cal_path, "--exit-policy", policy, "step", "5"),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV, cwd=REPO)
        try:
            assert wait_for(lambda: (1, target) in emu.since(mark, "Goal Position"), within_s=20.0)
            assert wait_for(lambda: emu.read_register(1, "Present Position") < emu.read_register(1, "Goal Position")
                            + 60, within_s=5.0)  # under way
            proc.send_signal(signal.SIGTERM)
            _, err = proc.communicate(timeout=20)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == 128 + signal.SIGTERM, err
        assert "stopped by a signal" in err and f"exit policy {policy!r}" in err
        torque = [emu.read_register(i, "Torque Enable") for i in (1, 2)]
        if policy == "hold":
            assert torque == [1, 1]
            for sid in (1, 2):
                assert abs(emu.read_register(sid, "Goal Position") - emu.read_register(sid, "Present Position")) <= 3
            assert emu.read_register(1, "Goal Position") > target + 3  # stopped short of the step
        else:
            assert torque == [0, 0]
