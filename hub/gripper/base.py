"""The ``Gripper`` interface, its errors, its state and its configuration.

A gripper moves a grasped object along one manipulation axis in **location classes**
(0..C-1, C = ``motion.n_classes``, 40 in both seed papers): the M2 rolls a cylinder along the
TacThumb (class k = k rolling steps down from the grasp, ~0.5 mm each), the GR2 reorients it
(class 0 = the most negative orientation, C-1 the most positive, equal increments in motor
space). Implementations: :class:`inhand.hub.gripper.m2.M2Gripper`, :class:`inhand.hub.gripper.gr2.Gr2Gripper`.

Servo positions are **normalised 0..1 per servo** as in the OpenHand software: ``ticks =
4095 * (lo + a * (hi - lo))``, or from ``hi`` down for a reversed servo; ``a`` increasing =
that tendon/finger tightening/closing. Torques are **fractions of full torque** (0..1),
written as Torque Limit (Protocol 1.0, x1023) or Goal PWM (Protocol 2.0, x885): the MX-28
has no current mode, so "torque control" is a torque limit with the goal beyond the object.

Configuration (one TOML file per rig, ``deploy/rigs/<rig>/gripper.toml``, loaded by
:func:`load_gripper_config`; every key optional except ``hand``)::

    hand = "m2"                     # or "gr2"
    calibration = ""                # calibration file (relative to this file); "" = default path
    [bus]        inhand.hub.dynamixel.bus.BusConfig: port, protocol, baudrate, retries, timeout_ms, ...
    [servos.<role>]  id, lo, hi, reversed   (M2: antagonist, agonist; GR2: left, right)
    [torque]     max, grasp, hold, contact  (fractions of full torque)
    [motion]     n_classes, max_steps_per_move, speed_rpm, settle_ticks, settle_polls, poll_s,
                 move_timeout_s, grasp_timeout_s
    [safety]     watchdog_s, exit_policy, fault_policy, monitor_hz
    [m2]         step_antagonist, step_agonist, open_antagonist, open_agonist
    [gr2]        overshoot, range_lo, range_hi, open
"""

from __future__ import annotations

import abc
import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Literal, Self

from inhand.common.config import load, setting
from inhand.common.errors import InhandError
from inhand.hub.dynamixel.bus import BusConfig

__all__ = [
    "CalibrationError",
    "Gr2Config",
    "Gripper",
    "GripperCommError",
    "GripperConfig",
    "GripperError",
    "GripperFault",
    "GripperInterrupted",
    "GripperLimitError",
    "GripperMotionError",
    "GripperNotConnectedError",
    "GripperState",
    "GripperStateError",
    "M2Config",
    "MotionConfig",
    "ROLES",
    "SafetyConfig",
    "ServoConfig",
    "ServoState",
    "TorqueConfig",
    "load_gripper_config",
]

#: The servo roles of each hand, in OpenHand servo-index order (servo 0, servo 1).
ROLES: dict[str, tuple[str, str]] = {"m2": ("antagonist", "agonist"), "gr2": ("left", "right")}


# ----------------------------------------------------------------------------- errors
class GripperError(InhandError):
    """Base of the gripper's errors; ``servo_id``/``role`` name the servo when one is to blame."""

    def __init__(self, message: str, *, servo_id: int | None = None, role: str | None = None) -> None:
        super().__init__(message)
        self.servo_id = servo_id
        self.role = role


class GripperNotConnectedError(GripperError, ConnectionError):
    """A command was given before ``connect()`` or after ``disconnect()``."""


class GripperLimitError(GripperError, ValueError):
    """A command would leave the calibrated limits, the class range or the per-move bound.

    Raised before anything moves: the hand stays where it was.
    """


class GripperStateError(GripperError):
    """The command does not fit the hand's state (not grasped, no contact, wrong mode, ...)."""


class GripperMotionError(GripperError):
    """A servo did not reach or settle at its goal in time; the hand was stopped (held)."""


class GripperInterrupted(GripperError):
    """The stop flag (SIGTERM/SIGINT in the CLI) was set during a move; the hand was held."""


class GripperCommError(GripperError, ConnectionError):
    """The servo bus failed (no reply, damaged reply, port gone) after its retries.

    The message names the servo, the register and the SDK's reason; the hand was held as far
    as the bus still allowed. ``cause`` is the :class:`inhand.hub.dynamixel.errors.ServoError`.
    """


class GripperFault(GripperError):
    """A servo reports a hardware condition (overload, overheating, input voltage, ...).

    Motion stopped (every servo held, then ``safety.fault_policy`` applied) and the gripper
    refuses to move until :meth:`Gripper.clear_fault`. ``causes`` are the keywords of
    :mod:`inhand.hub.dynamixel.errors` (``"overload"``, ``"overheating"``, ``"input voltage"``, ...).
    """

    def __init__(self, message: str, *, servo_id: int | None = None, role: str | None = None,
                 causes: tuple[str, ...] = ()) -> None:
        super().__init__(message, servo_id=servo_id, role=role)
        self.causes = causes


class CalibrationError(GripperError, ValueError):
    """Calibration could not be found, loaded or does not fit the hand (file and key named)."""


# ----------------------------------------------------------------------------- config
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
class M2Config:
    """The M2's rolling step and open pose (normalised).

    The defaults are seed 000's step (antagonist released by 0.05, agonist tightened by 0.025
    per step down). 40 of those need 2.0 normalised, more than one servo's 0..1 range, so a
    40-class config must scale them (the shipped one and the twin use 0.01 / 0.005, same 2:1
    ratio): the check in :class:`GripperConfig` says so.
    """

    step_antagonist: float = setting(0.05, lo=1e-4, hi=0.5)
    step_agonist: float = setting(0.025, lo=1e-4, hi=0.5)
    open_antagonist: float = setting(0.7, lo=0.0, hi=1.0)
    open_agonist: float = setting(0.25, lo=0.0, hi=1.0)


@dataclass(frozen=True)
class Gr2Config:
    """The GR2's position-torque scheme: ``overshoot`` (normalised) puts the torque-limited
    finger's goal beyond the object (OpenHand ~0.15); ``range_lo``/``range_hi``: the object's
    range in motor space ``d = (a_left - a_right) / 2`` relative to the grasp (defaults: a 20 mm
    cylinder's -34.4..32.3 deg, seed 001 Table I, in the twin's geometry); ``open``: both
    fingers' normalised position when released."""

    overshoot: float = setting(0.15, lo=0.0, hi=1.0)
    range_lo: float = setting(-0.150, lo=-1.0, hi=0.0)
    range_hi: float = setting(0.141, lo=0.0, hi=1.0)
    open: float = setting(0.0, lo=0.0, hi=1.0)

    def __post_init__(self) -> None:
        if not self.range_lo < self.range_hi:
            raise ValueError(f"range_lo ({self.range_lo}) must be below range_hi ({self.range_hi})")


_DEFAULT_SERVOS = {
    "m2": {"antagonist": ServoConfig(1, 0.05, 0.6), "agonist": ServoConfig(2, 0.05, 0.6)},
    "gr2": {"left": ServoConfig(1, 0.05, 0.7), "right": ServoConfig(2, 0.05, 0.7, reversed=True)},
}


def _default_bus() -> BusConfig:
    return BusConfig(port="/dev/ttyUSB0")


@dataclass(frozen=True)
class GripperConfig:
    """One hand on one servo bus (see the module docstring for the file layout)."""

    hand: Literal["m2", "gr2"]
    calibration: str = ""
    bus: BusConfig = field(default_factory=_default_bus)
    servos: dict[str, ServoConfig] = field(default_factory=dict)
    torque: TorqueConfig = field(default_factory=TorqueConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    m2: M2Config = field(default_factory=M2Config)
    gr2: Gr2Config = field(default_factory=Gr2Config)

    def __post_init__(self) -> None:
        roles = ROLES[self.hand]
        servos = dict(self.servos) or dict(_DEFAULT_SERVOS[self.hand])
        if set(servos) != set(roles):
            raise ValueError(f"servos: the {self.hand} has servos {list(roles)}, got {sorted(servos)}")
        ids = [servos[r].id for r in roles]
        if len(set(ids)) != len(ids):
            raise ValueError(f"servos: {roles[0]} and {roles[1]} share servo id {ids[0]}")
        object.__setattr__(self, "servos", {r: servos[r] for r in roles})
        if self.hand == "m2":
            span = (self.motion.n_classes - 1) * max(self.m2.step_antagonist, self.m2.step_agonist)
            if span > 1.0:
                raise ValueError(
                    f"m2: {self.motion.n_classes} classes of step_antagonist {self.m2.step_antagonist} / "
                    f"step_agonist {self.m2.step_agonist} span {span:.2f} normalised, more than a servo's "
                    "0..1 range (seed 000's 0.05/0.025 would need 2.0); keep the 2:1 ratio and scale "
                    "them down, e.g. 0.01/0.005 as the twin does (docs/hardware.md)"
                )

    @property
    def roles(self) -> tuple[str, str]:
        return ROLES[self.hand]

    def with_overrides(self, *, port: str | None = None, protocol: int | None = None,
                       exit_policy: str | None = None) -> GripperConfig:
        """A copy with the command line's ``--port`` / ``--protocol`` / ``--exit-policy``."""
        cfg = self
        if port is not None or protocol is not None:
            if protocol not in (None, 1, 2):
                raise ValueError(f"protocol is 1 or 2, not {protocol!r}")
            bus = dataclasses.replace(cfg.bus, port=port or cfg.bus.port,
                                      protocol=protocol or cfg.bus.protocol)  # type: ignore[arg-type]
            cfg = dataclasses.replace(cfg, bus=bus)
        if exit_policy is not None:
            if exit_policy not in ("hold", "release"):
                raise ValueError(f"exit policy is 'hold' or 'release', not {exit_policy!r}")
            cfg = dataclasses.replace(cfg, safety=dataclasses.replace(cfg.safety, exit_policy=exit_policy))  # type: ignore[arg-type]
        return cfg


def load_gripper_config(path: str | Path) -> GripperConfig:
    """Read a gripper TOML file (errors name file and key); ``calibration`` is made absolute
    relative to the file's folder."""
    path = Path(path)
    cfg = load(GripperConfig, path)
    if cfg.calibration and not Path(cfg.calibration).expanduser().is_absolute():
        cfg = dataclasses.replace(cfg, calibration=str((path.parent / cfg.calibration).resolve()))
    return cfg


# ----------------------------------------------------------------------------- state
@dataclass(frozen=True)
class ServoState:
    """One servo as last read: ``position``/``goal`` in ticks, ``norm`` the normalised
    position, ``load`` a signed fraction of full torque (+ = pushing toward higher ticks),
    ``torque_on``, ``moving``, ``error`` ("" when healthy)."""

    role: str
    id: int
    position: int | None
    goal: int | None
    norm: float | None
    load: float | None
    torque_on: bool | None
    moving: bool | None
    error: str = ""


@dataclass(frozen=True)
class GripperState:
    """The hand: ``grasped``; ``class_position`` (commanded, class units 0..C-1, None if not
    grasped); ``measured_class`` (from the present positions); ``servos`` by role;
    ``faulted`` and ``errors`` (recent problems, newest last); ``watchdog_holds`` so far."""

    hand: str
    connected: bool
    grasped: bool
    class_position: float | None
    measured_class: float | None
    n_classes: int
    servos: dict[str, ServoState]
    faulted: bool
    errors: tuple[str, ...]
    watchdog_holds: int

    def as_dict(self) -> dict[str, object]:
        """Plain data for JSON (the CLI's ``--json``)."""
        out = dataclasses.asdict(self)
        for key in ("class_position", "measured_class"):
            v = out[key]
            if isinstance(v, float) and not math.isfinite(v):
                out[key] = None
        return out


# ----------------------------------------------------------------------------- interface
class Gripper(abc.ABC):
    """A hand that grasps an object and moves it along its manipulation axis in classes.

    Every method may raise :class:`GripperError` subclasses; :class:`GripperLimitError` is
    raised before anything moves. Use as a context manager: ``with make_gripper(cfg) as g:``
    connects, and on leaving (normally, by an exception or by SIGTERM in the CLI) applies
    ``safety.exit_policy`` and closes the bus.
    """

    hand: str = ""

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the bus, find the servos, check their health; resume a held grasp if any."""

    @abc.abstractmethod
    def disconnect(self) -> None:
        """Apply the exit policy and close the bus (idempotent)."""

    @abc.abstractmethod
    def grasp(self) -> GripperState:
        """Close on the object under the grasp torque until contact; save the start pose."""

    @abc.abstractmethod
    def step(self, n: int) -> GripperState:
        """Move ``n`` classes along the axis (M2: + = rolling down; GR2: + = toward positive)."""

    @abc.abstractmethod
    def move_to_class(self, c: int) -> GripperState:
        """Move to location class ``c`` (0..C-1)."""

    @abc.abstractmethod
    def home(self) -> GripperState:
        """Move back to the start pose saved at the grasp."""

    @abc.abstractmethod
    def hold(self) -> GripperState:
        """Stop where the servos are now (goal := present position), torque on; the watchdog
        stops watching until the next command or feed (the hand is already held)."""

    @abc.abstractmethod
    def release(self) -> GripperState:
        """Open the hand (the object is let go); a new grasp is needed to move again."""

    @abc.abstractmethod
    def state(self) -> GripperState:
        """Positions, loads, class position and errors, read from the servos now."""

    @abc.abstractmethod
    def feed(self) -> None:
        """Tell the watchdog the controlling loop is alive (at least every ``watchdog_s``)."""

    @abc.abstractmethod
    def clear_fault(self) -> GripperState:
        """After a hardware error: reset the servos' alarms (2.0: REBOOT); a new grasp is needed."""

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.disconnect()
