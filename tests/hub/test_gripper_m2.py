"""The M2 driver on the emulated bus (real dynamixel-sdk, both protocols) with the twin's plant."""

from __future__ import annotations

import dataclasses
import math

import pytest

from inhand.common.config import ConfigError, from_dict
from inhand.hub.gripper import make_gripper
from inhand.hub.gripper.base import (
    GripperConfig,
    GripperLimitError,
    GripperStateError,
    ServoConfig,
)
from inhand.hub.gripper.calibrate import calibrate
from inhand.hub.gripper.calibration import (
    Calibration,
    load_calibration,
    save_calibration,
)
from inhand.hub.hands.m2 import M2Config, M2Gripper
from inhand.twin.config import load_twin_config
from inhand.twin.plant import ServoMap
from tests.gripper_rig import REPO, TORQUE, gripper_config, twin_rig

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast


both = pytest.mark.parametrize("protocol", [1, 2])


# ---------------------------------------------------------------------------- config
def test_shipped_config_agrees_with_the_twin():
    cfg = gripper_config("m2", "/dev/ttyUSB0", 2)
    twin = load_twin_config(REPO / "deploy" / "rigs" / "m2" / "twin.toml").plant
    assert cfg.bus.port == "/dev/ttyUSB0" and cfg.bus.baudrate == 1_000_000
    for role, m in (("antagonist", twin.antagonist), ("agonist", twin.agonist)):
        s = cfg.servos[role]
        assert (s.id, s.lo, s.hi, s.reversed) == (m.id, m.lo, m.hi, m.reversed)
    assert (cfg.params.step_antagonist, cfg.params.step_agonist) == (twin.step_antagonist, twin.step_agonist)
    # the driver's tick mapping is the twin's, tick for tick
    cal = Calibration.from_config(cfg)
    for role, m in (("antagonist", twin.antagonist), ("agonist", twin.agonist)):
        for a in (0.0, 0.123, 0.5, 0.7, 1.0):
            assert cal.servos[role].to_ticks(a) == ServoMap(m.id, m.lo, m.hi, m.reversed).to_ticks(a)


def test_paper_step_is_the_default_and_cannot_make_40_classes():
    assert (M2Config().step_antagonist, M2Config().step_agonist) == (0.05, 0.025)  # seed 000
    with pytest.raises(ConfigError, match=r"span 1\.95 normalised.*2\.0"):
        from_dict(GripperConfig, {"hand": "m2"}, source="m2.toml")
    ten = from_dict(GripperConfig, {"hand": "m2", "motion": {"n_classes": 10}}, source="m2.toml")
    assert ten.params.step_antagonist == 0.05  # fits: 9 x 0.05


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match=r"servos\.agonist\.lo"):
        from_dict(GripperConfig, {"hand": "m2", "servos": {"agonist": {"id": 2, "lo": 1.5}}}, source="x.toml")
    with pytest.raises(ConfigError, match="servos antagonist, agonist|antagonist"):
        from_dict(GripperConfig, {"hand": "m2", "servos": {"left": {"id": 1}}}, source="x.toml")
    with pytest.raises(ValueError, match="share servo id"):
        GripperConfig(hand="gr2", servos={"left": ServoConfig(1), "right": ServoConfig(1)})


# ---------------------------------------------------------------------------- grasp
@both
def test_grasp_closes_under_the_grasp_torque_until_contact(protocol):
    name, full = TORQUE[protocol]
    with twin_rig("m2", protocol) as rig, M2Gripper(rig.config) as g:
        emu = rig.emu
        ant, ago = rig.config.servos["antagonist"].id, rig.config.servos["agonist"].id
        limit_ago = Calibration.from_config(rig.config).servos["agonist"].max_ticks
        mark = emu.mark()
        state = g.grasp()
        writes = emu.writes[mark:]
        # the agonist closes with its torque limited and its goal at its closed limit ...
        i_torque = writes.index((ago, name, round(0.2 * full)))
        i_close = writes.index((ago, "Goal Position", limit_ago))
        assert i_torque < i_close
        # ... is stopped by the object, and then holds there at the full position torque
        contact = [v for i, n, v in writes[i_close + 1:] if i == ago and n == "Goal Position"]
        assert contact and contact[-1] < limit_ago - 50
        assert emu.read_register(ago, name) == emu.read_register(ant, name) == round(0.4 * full)
        assert abs(emu.read_register(ago, "Present Position") - contact[-1]) <= 3
        truth = rig.plant.state()
        assert truth.in_contact and truth.grip_force_n == pytest.approx(0.2 * 15.0, abs=0.5)
        assert state.grasped and state.class_position == 0.0
        assert abs(truth.pose) < 0.5  # the twin's grasp: pose 0 mm
        assert g.start_pose()["antagonist"] == pytest.approx(rig.config.params.open_antagonist, abs=1e-3)


def test_grasp_with_the_wrong_direction_says_so():
    with twin_rig("m2", 2) as rig:
        wrong = dataclasses.replace(rig.config, servos={**rig.config.servos, "agonist": dataclasses.replace(
            rig.config.servos["agonist"], reversed=True)})
        with M2Gripper(wrong) as g:
            with pytest.raises(GripperStateError, match=r"servo 2 \(agonist\).*reversed"):
                g.grasp()
            assert not g.state().grasped


# ---------------------------------------------------------------------------- steps
@both
def test_one_step_down_releases_the_antagonist_and_tightens_the_agonist(protocol):
    name, full = TORQUE[protocol]
    with twin_rig("m2", protocol) as rig, M2Gripper(rig.config) as g:
        emu, cal = rig.emu, g.calibration
        ids = {r: s.id for r, s in rig.config.servos.items()}
        g.grasp()
        start = g.start_pose()
        goals = {r: [cal.servos[r].to_ticks(start[r])] for r in ids}
        poses = [rig.plant.state().pose]
        for n, k in ((1, 1), (1, 2), (1, 3), (-1, 2), (-1, 1)):
            mark = emu.mark()
            state = g.step(n)
            sent = dict(emu.since(mark, "Goal Position"))
            assert sent == {ids["antagonist"]: cal.servos["antagonist"].to_ticks(start["antagonist"] - k * 0.01),
                            ids["agonist"]: cal.servos["agonist"].to_ticks(start["agonist"] + k * 0.005)}
            for r in ids:
                goals[r].append(sent[ids[r]])
            assert state.class_position == k
            assert emu.read_register(ids["antagonist"], name) == emu.read_register(ids["agonist"], name) \
                == round(0.4 * full)
            poses.append(rig.plant.state().pose)
        d_ant = [b - a for a, b in zip(goals["antagonist"], goals["antagonist"][1:], strict=False)]
        d_ago = [b - a for a, b in zip(goals["agonist"], goals["agonist"][1:], strict=False)]
        per_ant, per_ago = 0.01 * 0.55 * 4095, 0.005 * 0.55 * 4095  # 22.5 and 11.3 ticks
        assert all(abs(abs(d) - per_ant) <= 1 for d in d_ant) and all(abs(abs(d) - per_ago) <= 1 for d in d_ago)
        assert [math.copysign(1, d) for d in d_ant] == [-1, -1, -1, 1, 1]  # down releases the antagonist
        assert [math.copysign(1, d) for d in d_ago] == [1, 1, 1, -1, -1]  # and tightens the agonist
        moves = [b - a for a, b in zip(poses, poses[1:], strict=False)]
        assert all(0.3 < m < 0.7 for m in moves[:3])  # ~0.5 mm down the thumb per step
        assert all(-0.7 < m < 0.0 for m in moves[3:])  # back up (backlash eats a little of the first)


@both
def test_forty_classes_roll_the_object_over_twenty_mm(protocol):
    with twin_rig("m2", protocol) as rig, M2Gripper(rig.config) as g:
        g.grasp()
        poses = []
        for c in range(40):
            g.move_to_class(c)
            poses.append(rig.plant.state().pose)
        steps = [b - a for a, b in zip(poses, poses[1:], strict=False)]
        assert all(s > 0 for s in steps)  # monotonic
        assert poses[-1] - poses[0] == pytest.approx(39 * 0.5, abs=1.0)
        assert sum(steps) / len(steps) == pytest.approx(0.5, abs=0.05)
        assert g.state().class_position == 39
        with pytest.raises(GripperLimitError, match="outside the range 0..39"):
            g.step(1)
        with pytest.raises(GripperLimitError, match="per-move bound"):
            g.step(-6)
        before = rig.emu.mark()
        g.move_to_class(0)  # 39 classes in bounded segments
        jumps = [v for _, v in rig.emu.since(before, "Goal Position")]
        assert len(jumps) == 2 * 8  # ceil(39 / 5) segments of both servos
        assert rig.plant.state().pose == pytest.approx(poses[0], abs=0.6)


def test_reconnect_resumes_a_held_grasp():
    with twin_rig("m2", 2) as rig:
        with M2Gripper(rig.config) as g:
            g.grasp()
            g.step(3)
            cal = g.calibration.with_grasp(g.start_pose())
        # exit policy "hold": torque stays on, so a new session continues from class 3
        assert rig.emu.read_register(1, "Torque Enable") == rig.emu.read_register(2, "Torque Enable") == 1
        with make_gripper(rig.config, cal) as g:
            assert g.state().class_position == pytest.approx(3.0, abs=1e-6)
            assert g.step(-2).class_position == pytest.approx(1.0, abs=1e-6)
        # no saved grasp pose: nothing to resume
        with make_gripper(rig.config) as g, pytest.raises(GripperStateError, match="not grasped"):
            g.step(1)


# ---------------------------------------------------------------------------- calibration
@both
def test_calibrate_finds_limits_and_grasp_and_round_trips(protocol, tmp_path):
    lo_reg, hi_reg = (("CW Angle Limit", "CCW Angle Limit") if protocol == 1
                      else ("Min Position Limit", "Max Position Limit"))
    with twin_rig("m2", protocol) as rig:
        rig.emu.write_register(2, hi_reg, 2000)  # the agonist's own limit is tighter than the config's
        with M2Gripper(rig.config) as g:
            cal = calibrate(g)
            assert cal.source == "bus" and cal.created and cal.protocol == protocol
            assert cal.servos["agonist"].max_ticks == 2000 and cal.servos["agonist"].min_ticks == 205
            assert (cal.servos["antagonist"].min_ticks, cal.servos["antagonist"].max_ticks) == (205, 2457)
            assert set(cal.grasp) == {"antagonist", "agonist"}
            assert cal.grasp == g.start_pose() and g.state().class_position == 0.0
            assert (rig.emu.received("Goal Position", 2)
                    and max(v for _, v in rig.emu.received("Goal Position", 2)) <= 2000)
        path = save_calibration(cal, tmp_path / "sub" / "m2.calibration.toml")
        assert [p.name for p in path.parent.iterdir()] == ["m2.calibration.toml"]  # no temporary left
        assert load_calibration(path) == cal
        assert 'hand = "m2"' in path.read_text() and "[servos.agonist]" in path.read_text()
