"""Calibration: each servo's mapping, hard limits and direction, the grasp pose, and the
mapping from motor steps to location classes; stored in a TOML file the hub loads.

The file (written atomically by :func:`save_calibration`, read by :func:`load_calibration`
with errors naming file and key)::

    hand = "m2"
    source = "bus"                    # "bus": found by `gripper calibrate`; "config": taken from it
    created = "2025-01-01T12:00:00+00:00"
    protocol = 2

    [servos.antagonist]               # one table per role (GR2: left, right)
    id = 1
    lo = 0.05                         # normalisation: ticks = 4095 * (lo + a * (hi - lo))
    hi = 0.6
    reversed = false                  # true: a = 0 at hi (a mirrored servo)
    min_ticks = 205                   # hard limits: no Goal Position outside, ever
    max_ticks = 2457

    [grasp]                           # normalised positions of the start pose (may be empty)
    antagonist = 0.7
    agonist = 0.3

    [classes]                         # motor steps -> location classes: the hand's ClassMap
    n_classes = 40
    step_antagonist = 0.01            # M2: class k = k steps down from the grasp
    step_agonist = 0.005
    # GR2 instead: range_lo / range_hi, motor-space d = (a_left - a_right)/2 relative to the
    # grasp; class k at d = range_lo + k (range_hi - range_lo) / (n_classes - 1).
    # Each hand's keys: inhand.hub.hands.m2.M2Classes, inhand.hub.hands.gr2.Gr2Classes, ...

:func:`inhand.hub.gripper.calibrate.calibrate` finds the values on the bus;
:meth:`Calibration.from_config` takes everything from the config instead (no grasp pose).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from inhand.common.atomic import write_text_atomic
from inhand.common.config import ConfigError, chosen_table, from_dict, load, setting
from inhand.hub.gripper.base import CalibrationError, GripperConfig
from inhand.hub.gripper.hand import UnknownHandError, get_hand
from inhand.hub.gripper.settings import ClassMap

log = logging.getLogger(__name__)

__all__ = [
    "Calibration",
    "ClassMap",
    "ServoCalibration",
    "TICKS_MAX",
    "calibration_path",
    "default_calibration_path",
    "dump_toml",
    "load_calibration",
    "save_calibration",
]

TICKS_MAX = 4095


@dataclass(frozen=True)
class ServoCalibration:
    """One servo: id, normalisation (``lo``/``hi`` fractions of 4095, ``reversed``) and the
    hard limits ``min_ticks``..``max_ticks`` that no Goal Position may leave."""

    id: int = setting(1, lo=0, hi=252)
    lo: float = setting(0.05, lo=0.0, hi=1.0)
    hi: float = setting(0.6, lo=0.0, hi=1.0)
    reversed: bool = False
    min_ticks: int = setting(0, lo=0, hi=TICKS_MAX)
    max_ticks: int = setting(TICKS_MAX, lo=0, hi=TICKS_MAX)

    def __post_init__(self) -> None:
        if not self.lo < self.hi:
            raise ValueError(f"servo {self.id}: lo ({self.lo}) must be below hi ({self.hi})")
        if not self.min_ticks < self.max_ticks:
            raise ValueError(f"servo {self.id}: min_ticks ({self.min_ticks}) must be below max_ticks "
                             f"({self.max_ticks})")

    def to_ticks(self, a: float) -> int:
        """Normalised position -> encoder ticks (not clamped to the hard limits)."""
        f = self.hi - a * (self.hi - self.lo) if self.reversed else self.lo + a * (self.hi - self.lo)
        return int(round(min(max(f, 0.0), 1.0) * TICKS_MAX))

    def to_norm(self, ticks: float) -> float:
        """Encoder ticks -> normalised position."""
        f = ticks / TICKS_MAX
        return ((self.hi - f) if self.reversed else (f - self.lo)) / (self.hi - self.lo)

    @property
    def ticks_per_unit(self) -> float:
        """Ticks per unit of normalised position; negative for a reversed servo."""
        return (-1.0 if self.reversed else 1.0) * (self.hi - self.lo) * TICKS_MAX

    @property
    def norm_limits(self) -> tuple[float, float]:
        """The hard limits in normalised units, ``(low, high)``."""
        a, b = self.to_norm(self.min_ticks), self.to_norm(self.max_ticks)
        return (min(a, b), max(a, b))

    def within(self, ticks: int) -> bool:
        return self.min_ticks <= ticks <= self.max_ticks

    def clamp_ticks(self, ticks: int) -> int:
        return min(max(int(ticks), self.min_ticks), self.max_ticks)


def _class_table(data: Mapping[str, Any], source: str, prefix: str) -> tuple[frozenset[str], Any]:
    """``[classes]`` as the class map of the file's hand."""
    name = data.get("hand")
    if not isinstance(name, str) or "classes" not in data:
        return frozenset({"classes"}), None  # Calibration reports what is missing
    try:
        hand = get_hand(name)
    except UnknownHandError as exc:
        raise ConfigError(f"{source}: key {prefix + 'hand'!r}: {exc}") from None
    return frozenset({"classes"}), from_dict(hand.classes, data["classes"], source=source, prefix=f"{prefix}classes.")


@dataclass(frozen=True)
class Calibration:
    """Everything the driver needs to map classes to ticks safely (see the module docstring)."""

    hand: str
    servos: dict[str, ServoCalibration]
    classes: ClassMap = chosen_table(_class_table)  # the hand's own ClassMap subclass
    grasp: dict[str, float] = field(default_factory=dict)
    source: Literal["bus", "config"] = "config"
    created: str = ""
    protocol: int = setting(2, lo=1, hi=2)

    def __post_init__(self) -> None:
        hand = get_hand(self.hand)
        roles = hand.roles
        if self.classes is None:
            raise ValueError("missing required table [classes]")
        if not isinstance(self.classes, hand.classes):
            raise ValueError(f"classes: the {self.hand}'s class map is a {hand.classes.__name__}, "
                             f"got {type(self.classes).__name__}")
        object.__setattr__(self, "servos", dict(self.servos))
        object.__setattr__(self, "grasp", dict(self.grasp))
        if set(self.servos) != set(roles):
            raise ValueError(f"servos: the {self.hand} has servos {list(roles)}, got {sorted(self.servos)}")
        if self.grasp and set(self.grasp) != set(roles):
            raise ValueError(f"grasp: give a position for each of {list(roles)}, got {sorted(self.grasp)}")
        hand.check_classes(self.classes)

    @classmethod
    def from_config(cls, cfg: GripperConfig) -> Calibration:
        """Limits, directions and the class map from the config; no grasp pose."""
        servos = {}
        for role, s in cfg.servos.items():
            ends = sorted((round(s.lo * TICKS_MAX), round(s.hi * TICKS_MAX)))
            servos[role] = ServoCalibration(s.id, s.lo, s.hi, s.reversed, ends[0], ends[1])
        classes = get_hand(cfg.hand).class_map(cfg.params, cfg.motion.n_classes)
        return cls(cfg.hand, servos, classes, source="config", protocol=cfg.bus.protocol)

    def with_grasp(self, grasp: Mapping[str, float]) -> Calibration:
        return dataclasses.replace(self, grasp=dict(grasp))

    def with_servos(self, servos: Mapping[str, ServoCalibration]) -> Calibration:
        return dataclasses.replace(self, servos=dict(servos))

    def check_matches(self, cfg: GripperConfig, where: str = "calibration") -> None:
        """Raise :class:`CalibrationError` if this calibration is for another hand or servos."""
        if self.hand != cfg.hand:
            raise CalibrationError(f"{where}: calibrated for the {self.hand}, but the config is for the {cfg.hand}")
        for role, s in cfg.servos.items():
            c = self.servos[role]
            if (c.id, c.lo, c.hi, c.reversed) != (s.id, s.lo, s.hi, s.reversed):
                raise CalibrationError(
                    f"{where}: servo {role} is id {c.id} lo {c.lo} hi {c.hi} reversed {c.reversed} there but "
                    f"id {s.id} lo {s.lo} hi {s.hi} reversed {s.reversed} in the config; recalibrate "
                    "(`inhand-hub gripper calibrate`) or fix the config"
                )
        if self.classes.n_classes != cfg.motion.n_classes:
            raise CalibrationError(
                f"{where}: {self.classes.n_classes} classes there, {cfg.motion.n_classes} in the config; recalibrate"
            )


# ----------------------------------------------------------------------------- file
def default_calibration_path(hand: str) -> Path:
    """``$XDG_STATE_HOME/inhand/gripper-<hand>.calibration.toml`` (``~/.local/state`` by default)."""
    base = Path(os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state")
    return base / "inhand" / f"gripper-{hand}.calibration.toml"


def calibration_path(cfg: GripperConfig, override: str | Path | None = None) -> Path:
    """Where this hand's calibration lives: ``override``, else the config's ``calibration``,
    else :func:`default_calibration_path`."""
    return Path(override or cfg.calibration or default_calibration_path(cfg.hand)).expanduser()


def load_calibration(path: str | Path) -> Calibration:
    """Read a calibration file; :class:`CalibrationError` names the file and key."""
    try:
        return load(Calibration, path)
    except ConfigError as exc:
        raise CalibrationError(str(exc)) from None


def save_calibration(cal: Calibration, path: str | Path) -> Path:
    """Write ``cal`` to ``path`` atomically (a temporary file in the same folder, then rename)."""
    path = Path(path).expanduser()
    path.parent.mkdir(parents=True, exist_ok=True)
    text = (
        "# inhand gripper calibration (hub/gripper/calibration.py documents every key).\n"
        "# Written by `inhand-hub gripper calibrate` / `grasp`; edit with care.\n"
        + dump_toml(dataclasses.asdict(cal))
    )
    write_text_atomic(path, text)
    log.info("calibration written to %s", path)
    return path


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"TOML cannot hold {v}")
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def dump_toml(data: Mapping[str, object], prefix: str = "") -> str:
    """A nested mapping of scalars, arrays and tables as TOML (tables after the scalars)."""
    lines = []
    tables = []
    for key, value in data.items():
        if value is None:
            continue
        if isinstance(value, Mapping):
            tables.append((key, value))
        else:
            lines.append(f"{key} = {_toml_value(value)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for key, value in tables:
        name = f"{prefix}{key}"
        scalars = {k: v for k, v in value.items() if not isinstance(v, Mapping)}
        nested = {k: v for k, v in value.items() if isinstance(v, Mapping)}
        if scalars or not nested:
            out += f"\n[{name}]\n" + dump_toml(scalars)
        if nested:
            out += dump_toml(nested, prefix=f"{name}.")
    return out
