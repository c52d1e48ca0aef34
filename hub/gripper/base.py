"""The ``Gripper`` interface, its errors, its state and its configuration.

A gripper moves a grasped object along one manipulation axis in **location classes**
(0..C-1, C = ``motion.n_classes``, 40 in both seed papers): the M2 rolls a cylinder along the
TacThumb (class k = k rolling steps down from the grasp, ~0.5 mm each), the GR2 reorients it
(class 0 = the most negative orientation, C-1 the most positive, equal increments in motor
space). Each kind of hand is in :mod:`inhand.hub.hands` (:mod:`~inhand.hub.hands.m2`,
:mod:`~inhand.hub.hands.gr2`, or one registered by a plug-in).

Servo positions are **normalised 0..1 per servo** as in the OpenHand software: ``ticks =
4095 * (lo + a * (hi - lo))``, or from ``hi`` down for a reversed servo; ``a`` increasing =
that tendon/finger tightening/closing. Torques are **fractions of full torque** (0..1),
written as Torque Limit (Protocol 1.0, x1023) or Goal PWM (Protocol 2.0, x885): the MX-28
has no current mode, so "torque control" is a torque limit with the goal beyond the object.

Configuration (one TOML file per rig, ``deploy/rigs/<rig>/gripper.toml``, loaded by
:func:`load_gripper_config`; every key optional except ``hand``)::

    hand = "m2"                     # a registered hand: "m2", "gr2", or a plug-in's
    calibration = ""                # calibration file (relative to this file); "" = default path
    [bus]        inhand.hub.dynamixel.bus.BusConfig: port, protocol, baudrate, retries, timeout_ms, ...
    [servos.<role>]  id, lo, hi, reversed   (the hand's roles; M2: antagonist, agonist; GR2: left, right)
    [torque]     max, grasp, hold, contact  (fractions of full torque)
    [motion]     n_classes, max_steps_per_move, speed_rpm, settle_ticks, settle_polls, poll_s,
                 move_timeout_s, grasp_timeout_s
    [safety]     watchdog_s, exit_policy, fault_policy, monitor_hz
    [<hand>]     the hand's own table, e.g. [m2] (inhand.hub.hands.m2.M2Config) or [gr2]
                 (inhand.hub.hands.gr2.Gr2Config); held in ``GripperConfig.params``
"""

from __future__ import annotations

import abc
import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Self

from inhand.common.config import ConfigError, chosen_table, from_dict, load
from inhand.common.errors import InhandError
from inhand.hub.dynamixel.bus import BusConfig
from inhand.hub.gripper.hand import BUILTIN, UnknownHandError, get_hand
from inhand.hub.gripper.settings import MotionConfig, SafetyConfig, ServoConfig, TorqueConfig

__all__ = [
    "CalibrationError",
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
    "MotionConfig",
    "SafetyConfig",
    "ServoConfig",
    "ServoState",
    "TorqueConfig",
    "load_gripper_config",
]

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
def _default_bus() -> BusConfig:
    return BusConfig(port="/dev/ttyUSB0")


def _hand_table(data: Mapping[str, Any], source: str, prefix: str) -> tuple[frozenset[str], Any]:
    """The table named by ``hand`` (``[m2]``, ``[gr2]``, ...) as that hand's config class."""
    name = data.get("hand")
    if not isinstance(name, str):
        return frozenset(), None  # GripperConfig reports the missing or bad hand
    try:
        hand = get_hand(name)
    except UnknownHandError as exc:
        raise ConfigError(f"{source}: key {prefix + 'hand'!r}: {exc}") from None
    others = sorted(k for k in data if k != name and k in BUILTIN)
    if others:
        raise ConfigError(f"{source}: [{prefix}{others[0]}] is the {others[0]}'s table, but this file's hand "
                          f"is the {name}: remove it or fix `hand`")
    if name not in data:
        return frozenset({name}), None
    return frozenset({name}), from_dict(hand.params, data[name], source=source, prefix=f"{prefix}{name}.")


@dataclass(frozen=True)
class GripperConfig:
    """One hand on one servo bus (see the module docstring for the file layout).

    ``params`` is the hand's own table (``[m2]``, ``[gr2]``, ...) as its config class
    (:attr:`inhand.hub.gripper.hand.Hand.params`); left out, the hand's defaults."""

    hand: str
    calibration: str = ""
    bus: BusConfig = field(default_factory=_default_bus)
    servos: dict[str, ServoConfig] = field(default_factory=dict)
    torque: TorqueConfig = field(default_factory=TorqueConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    params: Any = chosen_table(_hand_table)

    def __post_init__(self) -> None:
        hand = get_hand(self.hand)
        roles = hand.roles
        params = hand.params() if self.params is None else self.params
        if not isinstance(params, hand.params):
            raise ValueError(f"{self.hand}: params must be a {hand.params.__name__}, got {type(params).__name__}")
        object.__setattr__(self, "params", params)
        servos = dict(self.servos) or dict(hand.default_servos)
        if set(servos) != set(roles):
            raise ValueError(f"servos: the {self.hand} has servos {list(roles)}, got {sorted(servos)}")
        by_id: dict[int, str] = {}
        for r in roles:
            if servos[r].id in by_id:
                raise ValueError(f"servos: {by_id[servos[r].id]} and {r} share servo id {servos[r].id}")
            by_id[servos[r].id] = r
        object.__setattr__(self, "servos", {r: servos[r] for r in roles})
        hand.check_params(params, self.motion)

    @property
    def roles(self) -> tuple[str, ...]:
        """The hand's servo roles, in OpenHand servo-index order."""
        return get_hand(self.hand).roles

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

    def last_servos(self) -> tuple[int, dict[str, ServoState]] | None:
        """``(time_ns, servos by role)`` as the driver last read them (a move's settle polls
        included), without touching the bus or waiting for a command: what a status display may
        show while a job drives the hand. None when the driver keeps no such reading."""
        return None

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
