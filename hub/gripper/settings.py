"""The sections every hand's gripper config shares (servos, torque, motion, safety) and the
base of every hand's class map.

These are the parts of :class:`inhand.hub.gripper.base.GripperConfig` that do not depend on
the hand; a hand's own table (``[m2]``, ``[gr2]``, ...) and its class map are the hand's
(:mod:`inhand.hub.hands`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from inhand.common.config import setting

__all__ = ["ClassMap", "MotionConfig", "SafetyConfig", "ServoConfig", "TorqueConfig"]


@dataclass(frozen=True)
class ServoConfig:
    """One servo: Dynamixel ``id`` and its OpenHand normalisation (fractions of 4095 at a=0, 1)."""

    id: int = setting(1, lo=0, hi=252)
    lo: float = setting(0.05, lo=0.0, hi=1.0)
    hi: float = setting(0.6, lo=0.0, hi=1.0)
    reversed: bool = False

    def __post_init__(self) -> None:
        if not self.lo < self.hi:
            raise ValueError(f"servo {self.id}: lo ({self.lo}) must be below hi ({self.hi})")


@dataclass(frozen=True)
class TorqueConfig:
    """Torque limits, fractions of full torque: ``max`` for position moves (OpenHand 0.4),
    ``grasp`` while closing on the object, ``hold`` for the GR2 finger that keeps the grasp
    (OpenHand 0.2); ``contact``: the fraction of the grasp torque a closing servo's load must
    reach for the grasp to count as contact."""

    max: float = setting(0.4, lo=0.01, hi=1.0)
    grasp: float = setting(0.2, lo=0.01, hi=1.0)
    hold: float = setting(0.2, lo=0.01, hi=1.0)
    contact: float = setting(0.6, lo=0.1, hi=1.0)

    def __post_init__(self) -> None:
        if self.grasp > self.max or self.hold > self.max:
            raise ValueError(f"grasp ({self.grasp}) and hold ({self.hold}) torques must not exceed max ({self.max})")


@dataclass(frozen=True)
class MotionConfig:
    """``n_classes``: location classes along the range; ``max_steps_per_move``: the per-move
    bound (classes per motor command; longer moves are made of settled segments);
    ``speed_rpm``: Moving Speed / Profile Velocity (0 = the firmware's maximum);
    a move has settled when every position-controlled servo is within ``settle_ticks`` of its
    goal and no servo moved more than 1 tick for ``settle_polls`` polls ``poll_s`` apart."""

    n_classes: int = setting(40, lo=2, hi=1000)
    max_steps_per_move: int = setting(5, lo=1, hi=1000)
    speed_rpm: float = setting(0.0, lo=0.0, hi=55.0)
    settle_ticks: int = setting(3, lo=0, hi=100)
    settle_polls: int = setting(3, lo=1, hi=100)
    poll_s: float = setting(0.01, lo=0.001, hi=1.0)
    move_timeout_s: float = setting(5.0, lo=0.05, hi=600.0)
    grasp_timeout_s: float = setting(15.0, lo=0.05, hi=600.0)


@dataclass(frozen=True)
class SafetyConfig:
    """``watchdog_s``: hold the hand when the controlling loop has not called ``feed()`` (or any
    command) for this long; ``exit_policy``: on disconnect, exceptions and SIGTERM, "hold"
    (goal := present, torque stays on) or "release" (torque off: the hand goes limp);
    ``fault_policy``: the same choice after a hardware error; ``monitor_hz``: background polls
    for hardware errors while idle (0 = off)."""

    watchdog_s: float = setting(0.5, lo=0.05, hi=60.0)
    exit_policy: Literal["hold", "release"] = "hold"
    fault_policy: Literal["hold", "release"] = "hold"
    monitor_hz: float = setting(5.0, lo=0.0, hi=100.0)


@dataclass(frozen=True)
class ClassMap:
    """Motor steps -> location classes, the ``[classes]`` table of a calibration file: the part
    every hand has (``n_classes``); each hand subclasses it with its own keys (the M2's steps,
    the GR2's range)."""

    n_classes: int = setting(40, lo=2, hi=1000)
