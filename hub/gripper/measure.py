"""Measuring a real hand's class map on the hand itself (``inhand-hub gripper measure``).

The shipped class maps are the twin's: the M2's step (the normalised servo travel per class)
and the GR2's range (the motor-space span of the object's orientations). On a real hand they
must be found by moving it and watching the object: with a truth source (a truth camera, or
the twin's world) or, for the M2, a person reading a ruler. Each hand says how
(:meth:`inhand.hub.gripper.hand.Hand.measure`); this module gives it the room to move:

- while it measures, the hard limits are the servos' own position limits (their limit
  registers), not the configured range, so a hand can be measured out to what its servos
  allow; the calibration saved afterwards keeps the limits it had, widened only as far as the
  measured classes need (every goal of a move between neighbouring classes), never beyond the
  servos' own;
- the hand is grasped first (if it is not), and brought back to the start pose at the end.

Every move still goes through the goal guard, the per-move bound, the watchdog and the fault
policy of the driver.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from typing import Any

from inhand.hub.gripper.base import CalibrationError
from inhand.hub.gripper.calibration import TICKS_MAX, Calibration
from inhand.hub.gripper.driver import ServoGripper
from inhand.hub.gripper.hand import get_hand

log = logging.getLogger(__name__)

__all__ = ["MeasureError", "ReadPose", "measure", "needed_limits", "servo_limited"]

#: The object's pose now (mm along the thumb, degrees of orientation: the hand's label units),
#: or None when it cannot be read.
ReadPose = Callable[[], "float | None"]


class MeasureError(CalibrationError):
    """The measurement cannot be made or makes no sense; the message says what to do."""


def servo_limited(cal: Calibration, limits: dict[str, tuple[int, int]]) -> Calibration:
    """``cal`` with each servo's hard limits its own position limits ``{role: (lo, hi)}`` ticks."""
    servos = {}
    for role, s in cal.servos.items():
        lo, hi = limits[role]
        if lo >= hi:
            raise MeasureError(f"servo {s.id} ({role}): its position limits {lo}..{hi} ticks leave no range")
        servos[role] = dataclasses.replace(s, min_ticks=int(lo), max_ticks=int(hi))
    return cal.with_servos(servos)


def needed_limits(gripper: ServoGripper, cal: Calibration, before: Calibration) -> Calibration:
    """``cal`` with each servo's hard limits those of ``before`` widened to every position goal
    a move between neighbouring classes of ``cal`` sends, plus a margin where it widens
    (``cal``'s own limits, the servos', bound them; a torque-limited goal is clamped to the
    limits by the guard)."""
    gripper.set_calibration(cal, keep_grasp=True)
    n = cal.classes.n_classes
    lo = {r: s.min_ticks for r, s in before.servos.items()}
    hi = {r: s.max_ticks for r, s in before.servos.items()}
    for c in range(n):
        for c_from in (c - 1, c + 1):
            if 0 <= c_from < n:
                plan = gripper._plan_segment(c_from, c)
                goals = gripper._goal_ticks(plan)
                for d in plan.drives:
                    if d.mode == "position":  # a torque-limited goal is clamped to the limits anyway
                        lo[d.role], hi[d.role] = min(lo[d.role], goals[d.role]), max(hi[d.role], goals[d.role])
    servos = {}
    for r, s in cal.servos.items():
        b = before.servos[r]
        # a later grasp sits a little elsewhere: where the classes need more than before, a
        # margin of 2 % of the servo's normalised range beyond them
        margin = round(0.02 * TICKS_MAX * abs(s.hi - s.lo))
        low = lo[r] - margin if lo[r] < b.min_ticks else lo[r]
        high = hi[r] + margin if hi[r] > b.max_ticks else hi[r]
        servos[r] = dataclasses.replace(s, min_ticks=max(s.min_ticks, low), max_ticks=min(s.max_ticks, high))
    return cal.with_servos(servos)


def measure(gripper: ServoGripper, read_pose: ReadPose, **options: Any) -> tuple[Calibration, dict[str, Any]]:
    """Measure the class map of ``gripper``'s hand with ``read_pose`` (hand-specific
    ``options``, e.g. the M2's ``per_class``); returns the new calibration (also installed in
    ``gripper``, the hand back at its start pose) and a report of what was found."""
    hand = get_hand(gripper.hand)
    narrow = gripper.calibration
    wide = servo_limited(narrow, gripper.servo_position_limits())
    keep = gripper.state().grasped
    gripper.set_calibration(wide, keep_grasp=keep)
    if not keep:
        gripper.grasp()
    wide = wide.with_grasp(gripper.start_pose())
    try:
        classes, report = hand.measure(gripper, read_pose, **options)
    except NotImplementedError as exc:
        raise MeasureError(str(exc)) from None
    except BaseException:
        gripper.set_calibration(wide, keep_grasp=True)  # the class map walked with is not kept
        raise
    cal = needed_limits(gripper, dataclasses.replace(wide, classes=classes, source="bus"), narrow)
    gripper.set_calibration(cal, keep_grasp=True)
    gripper.home()
    log.info("measured the %s: %s", gripper.hand, report)
    return cal, report
