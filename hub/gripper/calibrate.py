"""Finding a hand's calibration on its bus (``inhand-hub gripper calibrate``).

:func:`calibrate` pings the servos, intersects the configured range with each servo's own
position limits (Min/Max Position Limit on 2.0, CW/CCW Angle Limit on 1.0), closes on the
object under the grasp torque to find contact (which also checks each servo's direction: a
closing servo must be stopped by a load in its closing direction), and checks that the whole
class range fits inside the limits from that grasp pose. The result is a
:class:`inhand.hub.gripper.calibration.Calibration`, saved with ``save_calibration``.
"""

from __future__ import annotations

import dataclasses
import datetime
import logging

from inhand.hub.gripper.base import CalibrationError
from inhand.hub.gripper.calibration import Calibration
from inhand.hub.gripper.driver import ServoGripper

log = logging.getLogger(__name__)

__all__ = ["calibrate"]


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def calibrate(gripper: ServoGripper) -> Calibration:
    """Find limits, directions and the grasp pose on the bus; the class map from the config.

    The gripper must be connected with an object between the fingers: the routine opens the
    hand, then grasps (closing under the grasp torque until contact). Returns the new
    calibration (also installed in ``gripper``); save it with :func:`save_calibration`.
    """
    cfg = gripper.config
    base = Calibration.from_config(cfg)
    servos = {}
    for role, (lo_t, hi_t) in gripper.servo_position_limits().items():
        s = base.servos[role]
        lo, hi = max(s.min_ticks, lo_t), min(s.max_ticks, hi_t)
        if lo >= hi:
            raise CalibrationError(
                f"servo {s.id} ({role}): its own position limits {lo_t}..{hi_t} ticks do not overlap the "
                f"configured range {s.min_ticks}..{s.max_ticks}; fix the servo's limit registers or the config"
            )
        if (lo, hi) != (s.min_ticks, s.max_ticks):
            log.info("servo %d (%s): limits narrowed to %d..%d ticks by the servo's own", s.id, role, lo, hi)
        servos[role] = dataclasses.replace(s, min_ticks=lo, max_ticks=hi)
    cal = dataclasses.replace(base.with_servos(servos), source="bus", created=_now(),
                              protocol=cfg.bus.protocol)
    gripper.set_calibration(cal)
    gripper.release()
    gripper.grasp()  # checks contact and directions, and that the class range fits
    cal = cal.with_grasp(gripper.start_pose())
    gripper.set_calibration(cal, keep_grasp=True)
    log.info("calibrated the %s: grasp %s", cfg.hand, {k: round(v, 4) for k, v in cal.grasp.items()})
    return cal
