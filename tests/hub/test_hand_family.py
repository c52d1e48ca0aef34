"""Hands as a family: the table of hands, and a third hand defined here alone.

``Pinch`` is a one-servo hand that squeezes an object: it closes under the grasp torque until
the object stops it, and location class k is k steps of ``[pinch] step`` further in. Nothing
outside this file knows it; it is registered, configured from its own TOML table, calibrated
and driven by the real dynamixel-sdk through the twin's emulated bus on a pseudo-terminal.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from inhand.common.config import ConfigError, setting
from inhand.hub.config import load_hub_config
from inhand.hub.gripper import make_gripper
from inhand.hub.gripper.base import load_gripper_config
from inhand.hub.gripper.calibration import Calibration, load_calibration, save_calibration
from inhand.hub.gripper.driver import ServoGripper
from inhand.hub.gripper.hand import BUILTIN, Hand, UnknownHandError, get_hand, hand_names, register_hand
from inhand.hub.gripper.motion import Drive, Plan, Reading
from inhand.hub.gripper.settings import ClassMap, ServoConfig
from inhand.twin.hand import TwinError, twin_hand
from inhand.twin.servo_emulator import EmulatorConfig, ServoEmulator
from tests.conftest import REPO

pytestmark = pytest.mark.system  # a pty and the SDK: not in make test-fast

SERVO = 7
CONTACT_TICKS = 2000  # where the finger meets the object
STIFFNESS = 0.0005  # load fraction per tick pressed into it


@dataclass(frozen=True)
class PinchConfig:
    """The hand's own table, ``[pinch]``."""

    step: float = setting(0.01, lo=1e-4, hi=0.2)
    open: float = setting(0.0, lo=0.0, hi=1.0)


@dataclass(frozen=True)
class PinchClasses(ClassMap):
    step: float = setting(0.0, lo=0.0, hi=0.2)


class PinchGripper(ServoGripper):
    hand = "pinch"

    def _step(self) -> float:
        c = self._cal.classes
        assert isinstance(c, PinchClasses)
        return c.step

    def _pose_at(self, c: float) -> dict[str, float]:
        return {"finger": self.start_pose()["finger"] + c * self._step()}

    def _class_of(self, norm: Mapping[str, float]) -> float:
        return (norm["finger"] - self.start_pose()["finger"]) / self._step()

    def _plan_segment(self, c_from: float, c_to: float) -> Plan:
        pose = self._pose_at(c_to)
        return Plan((Drive("finger", pose["finger"], self.config.torque.max, "position"),), pose)

    def _ticks_per_class(self) -> dict[str, float]:
        return {"finger": self._step() * abs(self._servo("finger").ticks_per_unit)}

    def _grasp_plan(self) -> Plan:
        return Plan((Drive("finger", 1.0, self.config.torque.grasp, "press"),), {})

    def _after_contact(self, readings: Mapping[str, Reading]) -> Plan:
        here = {"finger": self._servo("finger").to_norm(readings["finger"].position)}
        return Plan((Drive("finger", here["finger"], self.config.torque.max, "position"),), here)

    def _start_pose(self, plan: Plan, readings: Mapping[str, Reading]) -> dict[str, float]:
        return {"finger": self._servo("finger").to_norm(self._servo("finger").to_ticks(plan.nominal["finger"]))}

    def _open_plan(self) -> Plan:
        pose = {"finger": self.config.params.open}
        return Plan((Drive("finger", pose["finger"], self.config.torque.max, "position"),), pose)

    def _home_class(self) -> float:
        return 0.0

    def _nominal_from(self, goals: Mapping[str, float], present: Mapping[str, float]) -> dict[str, float]:
        return dict(goals)


class Pinch(Hand):
    name = "pinch"
    roles = ("finger",)
    default_servos = {"finger": ServoConfig(SERVO, 0.1, 0.65)}
    params = PinchConfig
    classes = PinchClasses
    driver = PinchGripper
    units = "mm"
    label = "squeeze"

    def class_map(self, params: Any, n_classes: int) -> PinchClasses:
        return PinchClasses(n_classes, step=params.step)

    def check_classes(self, classes: ClassMap) -> None:
        if not isinstance(classes, PinchClasses) or classes.step <= 0:
            raise ValueError("classes: the pinch needs step > 0")


register_hand(Pinch(), replace=True)


def _object_load(servo_id: int, position: float) -> float:
    """The object pushes back like a spring once the finger touches it."""
    return STIFFNESS * max(0.0, position - CONTACT_TICKS) if servo_id == SERVO else 0.0


def _config(tmp_path: Path, port: str, extra: str = "") -> Path:
    path = tmp_path / "pinch.toml"
    path.write_text(f'''hand = "pinch"
calibration = "pinch.calibration.toml"
[bus]
port = "{port}"
protocol = 2
timeout_ms = 100.0
[motion]
n_classes = 10
[pinch]
step = 0.01
{extra}''')
    return path


def test_the_table_holds_the_built_in_hands_and_the_registered_one() -> None:
    assert set(BUILTIN) == {"m2", "gr2"}
    assert {"m2", "gr2", "pinch"} <= set(hand_names())
    assert get_hand("m2").roles == ("antagonist", "agonist") and get_hand("gr2").units == "deg"
    with pytest.raises(UnknownHandError, match=r"no hand called 'm3' \(known: .*gr2, m2"):
        get_hand("m3")
    with pytest.raises(ValueError, match="registered already"):
        register_hand(Pinch())


def test_a_config_names_its_hand_and_holds_only_that_hands_table(tmp_path: Path) -> None:
    cfg = load_gripper_config(_config(tmp_path, "/dev/null"))
    assert cfg.roles == ("finger",) and cfg.params == PinchConfig(step=0.01)
    assert cfg.servos["finger"].id == SERVO
    with pytest.raises(ConfigError, match=r"pinch\.toml: unknown key 'pinch\.squeeze'"):
        load_gripper_config(_config(tmp_path, "/dev/null", "squeeze = 1.0\n"))
    with pytest.raises(ConfigError, match=r"\[gr2\] is the gr2's table, but this file's hand is the pinch"):
        load_gripper_config(_config(tmp_path, "/dev/null", "[gr2]\noverhoot = 0.1\n"))
    bad = tmp_path / "m3.toml"
    bad.write_text('hand = "m3"\n')
    with pytest.raises(ConfigError, match=r"m3\.toml: key 'hand': no hand called 'm3'"):
        load_gripper_config(bad)
    hub = tmp_path / "hub.toml"
    hub.write_text('sensors = ["a"]\n[rig]\nname = "r"\nhand = "m3"\n')
    with pytest.raises(ConfigError, match="no hand called 'm3'"):
        load_hub_config(hub)


def test_a_hand_without_a_twin_says_so(tmp_path: Path) -> None:
    with pytest.raises(TwinError, match="the pinch has no digital twin"):
        twin_hand("pinch")
    from inhand.twin.config import load_twin_config

    twin = tmp_path / "twin.toml"
    twin.write_text((REPO / "deploy/rigs/m2/twin.toml").read_text().replace('hand = "m2"', 'hand = "pinch"'))
    with pytest.raises(ConfigError, match="rig.hand'.*the pinch has no digital twin"):
        load_twin_config(twin)


def test_the_third_hand_is_calibrated_and_driven_on_the_emulated_bus(tmp_path: Path) -> None:
    emu_cfg = EmulatorConfig(protocol=2, ids=(SERVO,), initial_positions=(400,), return_delay_time=0,
                             speed=4.0, tick_s=0.004)
    with ServoEmulator(emu_cfg, external_load=_object_load) as emu:
        cfg = load_gripper_config(_config(tmp_path, emu.port_path))
        cal = Calibration.from_config(cfg)
        assert cal.classes == PinchClasses(10, step=0.01)
        path = save_calibration(cal, cfg.calibration)
        assert "[classes]" in path.read_text() and load_calibration(path) == cal
        with make_gripper(cfg, load_calibration(path)) as g:
            assert isinstance(g, PinchGripper)
            state = g.grasp()
            assert state.grasped and state.class_position == pytest.approx(0.0, abs=0.05)
            touched = emu.positions()[SERVO]
            # stopped by the object, where its load reached the grasp torque's contact fraction
            assert CONTACT_TICKS < touched < CONTACT_TICKS + cfg.torque.grasp / STIFFNESS + 10
            state = g.step(+3)
            assert state.class_position == pytest.approx(3.0, abs=0.1)
            per_class = 0.01 * abs(g._servo("finger").ticks_per_unit)
            assert emu.positions()[SERVO] == pytest.approx(touched + 3 * per_class, abs=4)
            assert g.move_to_class(1).class_position == pytest.approx(1.0, abs=0.1)
            assert not g.release().grasped
