"""The Yale OpenHand M2 (seed 000): one finger on an antagonist/agonist tendon pair.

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

from collections.abc import Mapping

from inhand.hub.gripper.driver import ServoGripper
from inhand.hub.gripper.motion import Drive, Plan, Reading

__all__ = ["M2Gripper"]


class M2Gripper(ServoGripper):
    """The M2 on dynamixel-sdk (see the module docstring)."""

    hand = "m2"

    def _steps(self) -> tuple[float, float]:
        c = self._cal.classes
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
        return Plan((Drive("antagonist", self.config.m2.open_antagonist, t.max, "position"),
                     Drive("agonist", 1.0, t.grasp, "press")), {})

    def _after_contact(self, readings: Mapping[str, Reading]) -> Plan:
        top = self.config.torque.max
        pose = {"antagonist": self.config.m2.open_antagonist,
                "agonist": self._servo("agonist").to_norm(readings["agonist"].position)}
        return Plan(tuple(Drive(role, a, top, "position") for role, a in pose.items()), pose)

    def _start_pose(self, plan: Plan, readings: Mapping[str, Reading]) -> dict[str, float]:
        # the commanded goals, not the readings: class 0 is then exactly where the servos were told
        return {role: self._servo(role).to_norm(self._servo(role).to_ticks(a)) for role, a in plan.nominal.items()}

    def _open_plan(self) -> Plan:
        m2, top = self.config.m2, self.config.torque.max
        pose = {"antagonist": m2.open_antagonist, "agonist": m2.open_agonist}
        return Plan(tuple(Drive(role, a, top, "position") for role, a in pose.items()), pose)

    def _home_class(self) -> float:
        return 0.0

    def _nominal_from(self, goals: Mapping[str, float], present: Mapping[str, float]) -> dict[str, float]:
        return dict(goals)
