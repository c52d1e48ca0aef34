"""The Yale OpenHand M2 (seed 000): one finger on an antagonist/agonist tendon pair.

Everything the software knows of the M2 is here: its table of the gripper config (``[m2]``,
:class:`M2Config`), its class map (:class:`M2Classes`), its plans (:class:`M2Gripper`) and
the hand (:class:`M2Hand`: roles, defaults, units, the paper's regions). Its twin is
:mod:`inhand.twin.m2_plant`.

Servo 0 is the antagonist, servo 1 the agonist (their IDs come from the config). Both are
position-controlled at ``torque.max`` (OpenHand 0.4) while the object rolls.

- **Grasp**: the antagonist goes to ``m2.open_antagonist``; the agonist closes under
  ``torque.grasp`` with its goal at its closed limit until the object stops it (no motion,
  load at the limit); then its goal := where it stopped, torque back to ``torque.max``, and
  that pose is the **start pose**: class 0. Every move is relative to it.
- **Step**: class k means k steps down (towards the palm) from the start pose: antagonist at
  ``start - k * step_antagonist`` (released), agonist at ``start + k * step_agonist``
  (tightened), normalised; ``step(+1)`` rolls down one class, ``step(-1)`` up. Seed 000's step
  is 0.05 / 0.025 (the config's defaults); 40 classes need the 2:1 ratio scaled to fit one
  servo's 0..1 range (0.01 / 0.005 in the shipped config and the twin), ~0.5 mm per step.
- **Release**: both servos to the open pose (``m2.open_antagonist``, ``m2.open_agonist``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from inhand.common.config import setting
from inhand.hub.gripper.driver import ServoGripper
from inhand.hub.gripper.hand import Hand, register_hand
from inhand.hub.gripper.motion import Drive, Plan, Reading
from inhand.hub.gripper.settings import ClassMap, MotionConfig, ServoConfig

__all__ = ["HAND", "M2Classes", "M2Config", "M2Gripper", "M2Hand"]


@dataclass(frozen=True)
class M2Config:
    """The M2's table of the gripper config (``[m2]``): its rolling step and open pose
    (normalised).

    The defaults are seed 000's step (antagonist released by 0.05, agonist tightened by 0.025
    per step down). 40 of those need 2.0 normalised, more than one servo's 0..1 range, so a
    40-class config must scale them (the shipped one and the twin use 0.01 / 0.005, same 2:1
    ratio): :meth:`M2Hand.check_params` says so.
    """

    step_antagonist: float = setting(0.05, lo=1e-4, hi=0.5)
    step_agonist: float = setting(0.025, lo=1e-4, hi=0.5)
    open_antagonist: float = setting(0.7, lo=0.0, hi=1.0)
    open_agonist: float = setting(0.25, lo=0.0, hi=1.0)


@dataclass(frozen=True)
class M2Classes(ClassMap):
    """The M2's class map: ``step_antagonist``/``step_agonist`` normalised per class, class 0 =
    the grasp, class k = k steps down the thumb."""

    step_antagonist: float = setting(0.0, lo=0.0, hi=0.5)
    step_agonist: float = setting(0.0, lo=0.0, hi=0.5)


class M2Gripper(ServoGripper):
    """The M2 on dynamixel-sdk (see the module docstring)."""

    hand = "m2"

    @property
    def _params(self) -> M2Config:
        p: M2Config = self.config.params
        return p

    def _steps(self) -> tuple[float, float]:
        c = self._cal.classes
        assert isinstance(c, M2Classes)
        return c.step_antagonist, c.step_agonist

    def _pose_at(self, c: float) -> dict[str, float]:
        """Normalised servo positions of class ``c``."""
        g = self.start_pose()
        s_ant, s_ago = self._steps()
        return {"antagonist": g["antagonist"] - c * s_ant, "agonist": g["agonist"] + c * s_ago}

    def _class_of(self, norm: Mapping[str, float]) -> float:
        g = self.start_pose()
        s_ant, s_ago = self._steps()
        return ((norm["agonist"] - g["agonist"]) / s_ago - (norm["antagonist"] - g["antagonist"]) / s_ant) / 2.0

    def _plan_segment(self, c_from: float, c_to: float) -> Plan:
        pose = self._pose_at(c_to)
        top = self.config.torque.max
        return Plan(tuple(Drive(role, a, top, "position") for role, a in pose.items()), pose)

    def _ticks_per_class(self) -> dict[str, float]:
        s_ant, s_ago = self._steps()
        return {"antagonist": s_ant * abs(self._servo("antagonist").ticks_per_unit),
                "agonist": s_ago * abs(self._servo("agonist").ticks_per_unit)}

    def _grasp_plan(self) -> Plan:
        t = self.config.torque
        return Plan((Drive("antagonist", self._params.open_antagonist, t.max, "position"),
                     Drive("agonist", 1.0, t.grasp, "press")), {})

    def _after_contact(self, readings: Mapping[str, Reading]) -> Plan:
        top = self.config.torque.max
        pose = {"antagonist": self._params.open_antagonist,
                "agonist": self._servo("agonist").to_norm(readings["agonist"].position)}
        return Plan(tuple(Drive(role, a, top, "position") for role, a in pose.items()), pose)

    def _start_pose(self, plan: Plan, readings: Mapping[str, Reading]) -> dict[str, float]:
        # the commanded goals, not the readings: class 0 is then exactly where the servos were told
        return {role: self._servo(role).to_norm(self._servo(role).to_ticks(a)) for role, a in plan.nominal.items()}

    def _open_plan(self) -> Plan:
        m2, top = self._params, self.config.torque.max
        pose = {"antagonist": m2.open_antagonist, "agonist": m2.open_agonist}
        return Plan(tuple(Drive(role, a, top, "position") for role, a in pose.items()), pose)

    def _home_class(self) -> float:
        return 0.0

    def _nominal_from(self, goals: Mapping[str, float], present: Mapping[str, float]) -> dict[str, float]:
        return dict(goals)


class M2Hand(Hand):
    """The M2 as the software knows it (see the module docstring)."""

    name = "m2"
    roles = ("antagonist", "agonist")
    default_servos = {"antagonist": ServoConfig(1, 0.05, 0.6), "agonist": ServoConfig(2, 0.05, 0.6)}
    params = M2Config
    classes = M2Classes
    driver = M2Gripper
    units = "mm"
    label = "position along the thumb"
    # Seed 000 Sec. IV-B: mm from the start of the range, near the tip vs the rest.
    regions = {"0-5 mm": (0.0, 5.0), "5-20 mm": (5.0, math.inf)}
    twin = "inhand.twin.m2_plant"

    def class_map(self, params: Any, n_classes: int) -> M2Classes:
        return M2Classes(n_classes, step_antagonist=params.step_antagonist, step_agonist=params.step_agonist)

    def check_params(self, params: Any, motion: MotionConfig) -> None:
        span = (motion.n_classes - 1) * max(params.step_antagonist, params.step_agonist)
        if span > 1.0:
            raise ValueError(
                f"m2: {motion.n_classes} classes of step_antagonist {params.step_antagonist} / "
                f"step_agonist {params.step_agonist} span {span:.2f} normalised, more than a servo's "
                "0..1 range (seed 000's 0.05/0.025 would need 2.0); keep the 2:1 ratio and scale "
                "them down, e.g. 0.01/0.005 as the twin does (docs/hardware.md)"
            )

    def check_classes(self, classes: ClassMap) -> None:
        if not isinstance(classes, M2Classes) or classes.step_antagonist <= 0 or classes.step_agonist <= 0:
            raise ValueError("classes: the m2 needs step_antagonist and step_agonist > 0")

    def measure(self, gripper: Any, read_pose: Callable[[], float | None], *, per_class: float = 0.5,
                trial: int = 10, **_: Any) -> tuple[M2Classes, dict[str, Any]]:
        """The step that rolls the object ``per_class`` mm: roll ``trial`` classes with the
        present step, read how far the object went, scale both servos' steps by the same factor
        (their 2:1 ratio kept), and check that all classes fit in the servos' own limits."""
        from inhand.hub.gripper.measure import MeasureError  # the gripper package imports the hands

        cal = gripper.calibration
        old = cal.classes
        assert isinstance(old, M2Classes)
        n = old.n_classes
        if not 1 <= trial < n:
            raise MeasureError(f"the trial must be 1..{n - 1} classes, got {trial}")
        gripper.move_to_class(0)
        start = read_pose()
        gripper.move_to_class(trial)
        end = read_pose()
        gripper.move_to_class(0)
        if start is None or end is None:
            raise MeasureError("no pose was read at the start or the end of the trial roll: is the truth source "
                               "publishing (or the ruler readable)?")
        rolled = (end - start) / trial
        if rolled <= 0.05 * per_class:
            raise MeasureError(f"the object rolled {end - start:+.3f} mm over {trial} classes: it slipped, or it "
                               "rolls the other way (check the servos' reversed), or the reading is wrong")
        scale = per_class / rolled
        new = M2Classes(n, step_antagonist=old.step_antagonist * scale, step_agonist=old.step_agonist * scale)
        grasp = gripper.start_pose()
        ant, ago = cal.servos["antagonist"], cal.servos["agonist"]
        reach = {"antagonist": grasp["antagonist"] - ant.to_norm(ant.max_ticks if ant.reversed else ant.min_ticks),
                 "agonist": ago.to_norm(ago.min_ticks if ago.reversed else ago.max_ticks) - grasp["agonist"]}
        need = {"antagonist": (n - 1) * new.step_antagonist, "agonist": (n - 1) * new.step_agonist}
        short = [r for r in need if need[r] > reach[r] + 1e-9]
        if short:
            raise MeasureError(
                f"{n} classes of {per_class:g} mm need {', '.join(f'{r} {need[r]:.3f}' for r in short)} normalised "
                f"from the grasp, but the servos' own limits leave {', '.join(f'{reach[r]:.3f}' for r in short)}: "
                "grasp nearer the thumb's tip, widen the servos' limit registers, or use fewer classes")
        return new, {"rolled_mm_per_class": round(rolled, 4), "scale": round(scale, 4),
                     "step_antagonist": round(new.step_antagonist, 6), "step_agonist": round(new.step_agonist, 6),
                     "span_mm": round(per_class * (n - 1), 3)}


HAND = register_hand(M2Hand())
