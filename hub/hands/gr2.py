"""The Yale OpenHand GR2 (seed 001): two fingers, a shifting position-torque scheme.

Everything the software knows of the GR2 is here: its table of the gripper config (``[gr2]``,
:class:`Gr2Config`), its class map (:class:`Gr2Classes`), its plans (:class:`Gr2Gripper`) and
the hand (:class:`Gr2Hand`: roles, defaults, units, the paper's regions, the grasp in the
centre of the range). Its twin is :mod:`inhand.twin.gr2_plant`.

Servos: ``left`` and ``right`` (the right one usually mirrored: ``reversed = true``). The
motor-space coordinate is ``d = (a_left - a_right) / 2`` (normalised); the grasp's ``d`` is
the origin of the class map. Class k lies at ``d = range_lo + k (range_hi - range_lo) / (C-1)``
relative to the grasp: 40 equal increments in motor space span the object's range (the
range is calibrated or from config, ``gr2.range_lo/range_hi``), class 0 the most negative
orientation.

- **Grasp**: both fingers close under ``torque.grasp``, goals at their closed limits, until
  the object stops them. Then the holding configuration: the left finger is position-
  controlled where it stopped, the right is torque-limited at ``torque.hold`` with its goal
  ``overshoot`` beyond; once settled that pose is the start pose.
- **Move** (toward higher classes: the left finger pushes; toward lower: the right): the
  pushing finger is position-controlled at ``torque.max`` to its nominal position
  (``a_left = grasp_left + Δd``, ``a_right = grasp_right - Δd``), the other is torque-limited
  at ``torque.hold`` with its goal ``gr2.overshoot`` (OpenHand ~0.15) beyond its nominal
  position, so it yields while keeping the grasp. Roles swap with the direction of motion;
  the finger whose torque goes down is switched first (see :mod:`inhand.hub.gripper.driver`).
- **Release**: both fingers position-controlled to ``gr2.open``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from inhand.common.config import setting
from inhand.hub.gripper.driver import ServoGripper
from inhand.hub.gripper.hand import Hand, register_hand
from inhand.hub.gripper.motion import Drive, Plan, Reading
from inhand.hub.gripper.settings import ClassMap, ServoConfig

__all__ = ["HAND", "Gr2Classes", "Gr2Config", "Gr2Gripper", "Gr2Hand"]


@dataclass(frozen=True)
class Gr2Config:
    """The GR2's table of the gripper config (``[gr2]``), its position-torque scheme:
    ``overshoot`` (normalised) puts the torque-limited finger's goal beyond the object
    (OpenHand ~0.15); ``range_lo``/``range_hi``: the object's range in motor space
    ``d = (a_left - a_right) / 2`` relative to the grasp (defaults: a 20 mm cylinder's
    -34.4..32.3 deg, seed 001 Table I, in the twin's geometry); ``open``: both fingers'
    normalised position when released."""

    overshoot: float = setting(0.15, lo=0.0, hi=1.0)
    range_lo: float = setting(-0.150, lo=-1.0, hi=0.0)
    range_hi: float = setting(0.141, lo=0.0, hi=1.0)
    open: float = setting(0.0, lo=0.0, hi=1.0)

    def __post_init__(self) -> None:
        if not self.range_lo < self.range_hi:
            raise ValueError(f"range_lo ({self.range_lo}) must be below range_hi ({self.range_hi})")


@dataclass(frozen=True)
class Gr2Classes(ClassMap):
    """The GR2's class map: ``range_lo``/``range_hi`` in motor space relative to the grasp,
    class 0 at ``range_lo``, C-1 at ``range_hi``."""

    range_lo: float = setting(0.0, lo=-1.0, hi=0.0)
    range_hi: float = setting(0.0, lo=0.0, hi=1.0)

    @property
    def increment(self) -> float:
        """Motor-space d per class."""
        return (self.range_hi - self.range_lo) / (self.n_classes - 1)


class Gr2Gripper(ServoGripper):
    """The GR2 on dynamixel-sdk (see the module docstring)."""

    hand = "gr2"

    @property
    def _params(self) -> Gr2Config:
        p: Gr2Config = self.config.params
        return p

    @property
    def _classes(self) -> Gr2Classes:
        c = self._cal.classes
        assert isinstance(c, Gr2Classes)
        return c

    def _offset(self, c: float) -> float:
        """Motor-space d of class ``c`` relative to the grasp."""
        m = self._classes
        return m.range_lo + c * m.increment

    def _pose_at(self, c: float) -> dict[str, float]:
        g = self.start_pose()
        dd = self._offset(c)
        return {"left": g["left"] + dd, "right": g["right"] - dd}

    def _class_of(self, norm: Mapping[str, float]) -> float:
        g = self.start_pose()
        m = self._classes
        dd = (norm["left"] - norm["right"]) / 2.0 - (g["left"] - g["right"]) / 2.0
        return (dd - m.range_lo) / m.increment

    def _plan_segment(self, c_from: float, c_to: float) -> Plan:
        pose = self._pose_at(c_to)
        pusher, follower = ("left", "right") if c_to >= c_from else ("right", "left")
        t = self.config.torque
        beyond = min(1.0, pose[follower] + self._params.overshoot)
        return Plan((Drive(follower, beyond, t.hold, "press"), Drive(pusher, pose[pusher], t.max, "position")), pose)

    def _ticks_per_class(self) -> dict[str, float]:
        inc = self._classes.increment
        return {role: inc * abs(self._servo(role).ticks_per_unit) for role in ("left", "right")}

    def _grasp_plan(self) -> Plan:
        g = self.config.torque.grasp
        return Plan((Drive("left", 1.0, g, "press"), Drive("right", 1.0, g, "press")), {})

    def _after_contact(self, readings: Mapping[str, Reading]) -> Plan:
        t = self.config.torque
        here = {role: self._servo(role).to_norm(r.position) for role, r in readings.items()}
        beyond = min(1.0, here["right"] + self._params.overshoot)
        return Plan((Drive("right", beyond, t.hold, "press"), Drive("left", here["left"], t.max, "position")), here)

    def _start_pose(self, plan: Plan, readings: Mapping[str, Reading]) -> dict[str, float]:
        # where the fingers settled: the torque-limited one is not at its goal (that is beyond)
        return {role: self._servo(role).to_norm(r.position) for role, r in readings.items()}

    def _open_plan(self) -> Plan:
        a, top = self._params.open, self.config.torque.max
        pose = {"left": a, "right": a}
        return Plan(tuple(Drive(role, x, top, "position") for role, x in pose.items()), pose)

    def _home_class(self) -> float:
        return -self._classes.range_lo / self._classes.increment

    def _nominal_from(self, goals: Mapping[str, float], present: Mapping[str, float]) -> dict[str, float]:
        return dict(present)


class Gr2Hand(Hand):
    """The GR2 as the software knows it (see the module docstring)."""

    name = "gr2"
    roles = ("left", "right")
    default_servos = {"left": ServoConfig(1, 0.05, 0.7), "right": ServoConfig(2, 0.05, 0.7, reversed=True)}
    params = Gr2Config
    classes = Gr2Classes
    driver = Gr2Gripper
    units = "deg"
    label = "orientation"
    # Seed 001 Sec. IV-B (the 20 mm cylinder, deg): the harder mid range and the rest.
    regions = {"-34 to -6 deg": (-math.inf, -6.0), "-6 to 18 deg": (-6.0, 18.0), "18 to 32 deg": (18.0, math.inf)}
    twin = "inhand.twin.gr2_plant"

    def class_map(self, params: Any, n_classes: int) -> Gr2Classes:
        return Gr2Classes(n_classes, range_lo=params.range_lo, range_hi=params.range_hi)

    def check_classes(self, classes: ClassMap) -> None:
        lo, hi = getattr(classes, "range_lo", 0.0), getattr(classes, "range_hi", 0.0)
        if not isinstance(classes, Gr2Classes) or not lo < hi:
            raise ValueError(f"classes: the gr2 needs range_lo < range_hi, got {lo}, {hi}")

    def grasp_class(self, n_classes: int) -> int:
        # the fingers close on the object in the middle of its range of orientations
        return n_classes // 2

    def measure(self, gripper: Any, read_pose: Callable[[], float | None], *, increment: float | None = None,
                margin: float = 0.02, by_hand: bool = False, **_: Any) -> tuple[Gr2Classes, dict[str, Any]]:
        """The usable range: turn the object from the grasp one small step at a time, each way,
        until it stops turning (the fingertips' travel: two steps that each turn it less than a
        quarter of the first steps' turn), a servo's own limit or a fault ends the walk; the
        range is where it still turned, ``margin`` (a fraction) inside. Needs a truth source:
        turning by eye is not a measurement."""
        from inhand.hub.gripper.base import GripperError
        from inhand.hub.gripper.measure import MeasureError

        if by_hand:
            raise MeasureError("the gr2's range is found by watching the object turn, some 40 readings: give "
                               "--truth HUB.toml (a truth camera, or the twin); by hand, step it to its ends and "
                               "read `status` (docs/hardware.md)")
        cal = gripper.calibration
        old = cal.classes
        assert isinstance(old, Gr2Classes)
        n = old.n_classes
        inc = increment or old.increment
        ends: dict[int, tuple[float, float, str]] = {}
        base = read_pose()
        if base is None:
            raise MeasureError("the gr2 is measured by watching the object turn: no pose was read (give "
                               "--truth HUB.toml: a truth camera, or the twin); by hand, step it to its ends "
                               "and read `status` (docs/hardware.md)")
        for way in (-1, 1):
            # a walking map of n classes from the grasp outward, one increment apart
            span = (n - 1) * inc
            walk = Gr2Classes(n, range_lo=-span if way < 0 else 0.0, range_hi=0.0 if way < 0 else span)
            gripper.set_calibration(dataclasses.replace(cal, classes=walk), keep_grasp=True)
            home = n - 1 if way < 0 else 0
            gripper.move_to_class(home)
            last, slow, why = read_pose(), 0, "no end within the walk"
            first_turns: list[float] = []
            d_good, last_good_pose = 0.0, base
            for k in range(1, n):
                try:
                    gripper.move_to_class(home + way * k)
                except GripperError as exc:  # a servo's own limit, an overload: the end of the hand's reach
                    why = f"stopped by the hand: {exc}"
                    break
                pose = read_pose()
                if pose is None or last is None:
                    why = "the pose could not be read"
                    break
                turn = abs(pose - last)
                if len(first_turns) < 3:
                    first_turns.append(turn)
                expect = float(np.median(first_turns))
                if expect <= 0:
                    raise MeasureError("the object did not turn at all in the first steps: is it held?")
                slow = slow + 1 if turn < 0.25 * expect else 0
                if slow >= 2:
                    why = "the object stopped turning"
                    break
                if slow == 0:
                    d_good, last_good_pose = way * k * inc, pose
                last = pose
            ends[way] = (d_good, last_good_pose, why)
            gripper.set_calibration(cal, keep_grasp=True)
            gripper.home()
        lo, hi = ends[-1][0] * (1 - margin), ends[1][0] * (1 - margin)
        if not lo < 0 < hi:
            raise MeasureError(f"no range on one side of the grasp (motor space {lo:.4f}..{hi:.4f}): "
                               f"{ends[-1][2]}; {ends[1][2]}")
        new = Gr2Classes(n, range_lo=lo, range_hi=hi)
        return new, {"range_lo": round(lo, 5), "range_hi": round(hi, 5),
                     "pose_lo": round(ends[-1][1], 3), "pose_hi": round(ends[1][1], 3), "pose_grasp": round(base, 3),
                     "end_lo": ends[-1][2], "end_hi": ends[1][2]}


HAND = register_hand(Gr2Hand())
