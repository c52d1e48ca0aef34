"""The GR2 driver on the emulated bus (real dynamixel-sdk, both protocols) with the twin's plant."""

from __future__ import annotations

import math

import pytest

from inhand.hub.gripper.calibration import Calibration
from inhand.hub.hands.gr2 import Gr2Gripper
from inhand.twin.config import load_twin_config
from inhand.twin.gr2_plant import GR2_RANGES_DEG, gr2_range_deg
from inhand.twin.plant import ServoMap
from tests.gripper_rig import REPO, TORQUE, gripper_config, twin_rig

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast


both = pytest.mark.parametrize("protocol", [1, 2])


def test_shipped_config_agrees_with_the_twin():
    cfg = gripper_config("gr2", "/dev/ttyUSB0", 2)
    twin = load_twin_config(REPO / "deploy" / "rigs" / "gr2" / "twin.toml")
    p = twin.plant
    cal = Calibration.from_config(cfg)
    for role, m in (("left", p.left), ("right", p.right)):
        s = cfg.servos[role]
        assert (s.id, s.lo, s.hi, s.reversed) == (m.id, m.lo, m.hi, m.reversed)
        for a in (0.0, 0.37, 0.69, 1.0):
            assert cal.servos[role].to_ticks(a) == ServoMap(m.id, m.lo, m.hi, m.reversed).to_ticks(a)
    # the configured motor-space range is the twin's for its cylinder (Table I through its geometry)
    lo, hi = gr2_range_deg(twin.object.diameter_mm)
    r = twin.object.diameter_mm / 2
    assert cfg.params.range_lo == pytest.approx(math.radians(lo) * r / p.roll_mm, abs=5e-4)
    assert cfg.params.range_hi == pytest.approx(math.radians(hi) * r / p.roll_mm, abs=5e-4)
    assert (cfg.torque.hold, cfg.params.overshoot, cfg.servos["left"].hi) == (0.2, 0.15, 0.7)  # OpenHand's


@both
def test_grasp_then_one_finger_pushes_and_the_other_keeps_the_grasp(protocol):
    name, full = TORQUE[protocol]
    with twin_rig("gr2", protocol, speed=6.0) as rig, Gr2Gripper(rig.config) as g:
        emu, cal = rig.emu, g.calibration
        left, right = cal.servos["left"], cal.servos["right"]
        mark = emu.mark()
        state = g.grasp()
        writes = emu.writes[mark:]
        # both fingers closed under the grasp torque, goals at their closed limits
        for s, closed in ((left, left.max_ticks), (right, right.min_ticks)):
            assert writes.index((s.id, name, round(0.2 * full))) < writes.index((s.id, "Goal Position", closed))
        truth = rig.plant.state()
        assert truth.in_contact and abs(truth.pose) < 1.0  # grasped in the centre
        assert state.class_position == pytest.approx(-cal.classes.range_lo / cal.classes.increment, abs=1e-6)
        # holding: left position-controlled, right torque-limited with its goal beyond the object
        start = g.start_pose()
        assert emu.read_register(left.id, name) == round(0.4 * full)
        assert emu.read_register(right.id, name) == round(0.2 * full)
        # (set from where it stopped at contact; the start pose is where it settled, a little on)
        beyond_ticks = abs(emu.read_register(right.id, "Goal Position") - right.to_ticks(start["right"]))
        assert beyond_ticks == pytest.approx(0.15 * abs(right.ticks_per_unit), abs=0.01 * abs(right.ticks_per_unit))

        c0 = state.class_position
        assert c0 is not None
        inc = cal.classes.increment
        poses, forces = [truth.pose], []
        for n in (1, 1, -1, -1, -1):
            mark = emu.mark()
            state = g.step(n)
            c = state.class_position
            assert c is not None
            dd = cal.classes.range_lo + c * inc
            pusher, follower = (left, right) if n > 0 else (right, left)
            nominal = {left.id: left.to_ticks(start["left"] + dd), right.id: right.to_ticks(start["right"] - dd)}
            f_role = "right" if n > 0 else "left"
            beyond = cal.servos[f_role].to_ticks(min(1.0, (start[f_role] - dd if n > 0 else start[f_role] + dd) + 0.15))
            sent = emu.writes[mark:]
            goals = {i: v for i, r, v in sent if r == "Goal Position"}
            assert goals == {pusher.id: nominal[pusher.id], follower.id: beyond}
            assert emu.read_register(pusher.id, name) == round(0.4 * full)
            assert emu.read_register(follower.id, name) == round(0.2 * full)
            assert abs(emu.read_register(pusher.id, "Present Position") - nominal[pusher.id]) <= 3
            # the finger whose torque goes down is switched before the goals, the other after
            i_goal = next(k for k, w in enumerate(sent) if w[1] == "Goal Position")
            for k, (i, r, v) in enumerate(sent):
                if r == name and v == round(0.2 * full):
                    assert i == follower.id and k < i_goal
                if r == name and v == round(0.4 * full):
                    assert i == pusher.id and k > i_goal
            poses.append(rig.plant.state().pose)
            forces.append(rig.plant.state().grip_force_n)
        assert state.class_position == pytest.approx(c0 - 1, abs=1e-6)
        moves = [b - a for a, b in zip(poses, poses[1:], strict=False)]
        per_class = (32.3 + 34.4) / 39
        assert all(0.6 * per_class < m < 1.4 * per_class for m in moves[:2])  # + : towards positive
        assert all(-1.4 * per_class < m < 0.0 for m in moves[2:])  # roles swapped, back again
        assert all(f > 1.0 for f in forces)  # the torque-limited finger kept the grasp


@both
def test_forty_increments_span_the_table_one_range(protocol):
    with twin_rig("gr2", protocol, speed=6.0) as rig, Gr2Gripper(rig.config) as g:
        g.grasp()
        poses = []
        for c in range(40):
            g.move_to_class(c)
            poses.append(rig.plant.state().pose)
        lo, hi = GR2_RANGES_DEG[20.0]
        assert poses[0] == pytest.approx(lo, abs=1.0)
        assert poses[-1] == pytest.approx(hi, abs=1.0)
        steps = [b - a for a, b in zip(poses, poses[1:], strict=False)]
        assert all(s > 0 for s in steps)  # monotonic in orientation
        assert max(steps) < 2.5 * min(steps)  # equal in motor space -> roughly equal in angle
        g.home()
        assert abs(rig.plant.state().pose) < 1.5
