"""The Yale OpenHand GR2 (seed 001): two fingers, a shifting position-torque scheme.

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

from collections.abc import Mapping

from inhand.hub.gripper.driver import ServoGripper
from inhand.hub.gripper.motion import Drive, Plan, Reading

__all__ = ["Gr2Gripper"]


class Gr2Gripper(ServoGripper):
    """The GR2 on dynamixel-sdk (see the module docstring)."""

    hand = "gr2"

    def _offset(self, c: float) -> float:
        """Motor-space d of class ``c`` relative to the grasp."""
        m = self._cal.classes
        return m.range_lo + c * m.increment

    def _pose_at(self, c: float) -> dict[str, float]:
        g = self.start_pose()
        dd = self._offset(c)
        return {"left": g["left"] + dd, "right": g["right"] - dd}

    def _class_of(self, norm: Mapping[str, float]) -> float:
        g = self.start_pose()
        m = self._cal.classes
        dd = (norm["left"] - norm["right"]) / 2.0 - (g["left"] - g["right"]) / 2.0
        return (dd - m.range_lo) / m.increment

    def _plan_segment(self, c_from: float, c_to: float) -> Plan:
        pose = self._pose_at(c_to)
        pusher, follower = ("left", "right") if c_to >= c_from else ("right", "left")
        t = self.config.torque
        beyond = min(1.0, pose[follower] + self.config.gr2.overshoot)
        return Plan((Drive(follower, beyond, t.hold, "press"), Drive(pusher, pose[pusher], t.max, "position")), pose)

    def _ticks_per_class(self) -> dict[str, float]:
        inc = self._cal.classes.increment
        return {role: inc * abs(self._servo(role).ticks_per_unit) for role in ("left", "right")}

    def _grasp_plan(self) -> Plan:
        g = self.config.torque.grasp
        return Plan((Drive("left", 1.0, g, "press"), Drive("right", 1.0, g, "press")), {})

    def _after_contact(self, readings: Mapping[str, Reading]) -> Plan:
        t = self.config.torque
        here = {role: self._servo(role).to_norm(r.position) for role, r in readings.items()}
        beyond = min(1.0, here["right"] + self.config.gr2.overshoot)
        return Plan((Drive("right", beyond, t.hold, "press"), Drive("left", here["left"], t.max, "position")), here)

    def _start_pose(self, plan: Plan, readings: Mapping[str, Reading]) -> dict[str, float]:
        # where the fingers settled: the torque-limited one is not at its goal (that is beyond)
        return {role: self._servo(role).to_norm(r.position) for role, r in readings.items()}

    def _open_plan(self) -> Plan:
        a, top = self.config.gr2.open, self.config.torque.max
        pose = {"left": a, "right": a}
        return Plan(tuple(Drive(role, x, top, "position") for role, x in pose.items()), pose)

    def _home_class(self) -> float:
        return -self._cal.classes.range_lo / self._cal.classes.increment

    def _nominal_from(self, goals: Mapping[str, float], present: Mapping[str, float]) -> dict[str, float]:
        return dict(present)
