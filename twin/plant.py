"""The simulated hands: servo encoder positions -> object pose, grip force and contacts.

What both hands share is here (:class:`PlantBase`); each hand's plant is its own module,
:mod:`inhand.twin.m2_plant` and :mod:`inhand.twin.gr2_plant`.

Units and conventions:

- Servo positions are **encoder ticks 0..4095** (what the emulated MX-28s report and what
  :class:`inhand.common.wire.WorldState` carries). Each servo maps ticks to the OpenHand software's
  normalised position ``a`` in 0..1: ``ticks = 4095 * (lo + a * (hi - lo))``, or from ``hi``
  down for a reversed servo (:class:`ServoMap`). ``a`` increasing = that tendon or finger
  tightening / closing.
- M2 (seed 000): pose = the cylinder's position along the TacThumb in **mm**, 0 at the grasp
  (15 mm from the thumb's tip), + towards the palm ("rolling down"). One paper step = the
  antagonist released by ``step_antagonist`` and the agonist tightened by ``step_agonist``
  (normalised), ~0.5 mm.
- GR2 (seed 001): pose = the cylinder's orientation in **degrees** relative to the central
  grasp, + clockwise seen from above (the paper's "positive" end), within the per-cylinder
  ranges of Table I. ``d = (a_left - a_right) / 2`` is the motor-space coordinate; 40 equal
  increments of ``d`` span the range (:meth:`Gr2Plant.range_positions`).

Physics hook for the servo-bus emulator: :meth:`Plant.on_tick` takes the present positions of
all servos (``{id: ticks}``) and :meth:`Plant.external_load` answers, for one servo at a
candidate position (the others as last reported), the object's load on it as a fraction of
the servo's full torque in -1..1. Sign: **positive = the object pushes the servo towards
lower ticks** (it resists motion to higher ticks). The load is continuous and, while in
contact, grows monotonically as the servo moves into the object, so the emulator can stop a
torque-limited finger where ``|load| = limit`` (:meth:`Plant.yield_position` finds that
position by bisection). Both methods are thread-safe.

The model (numbers in the parameter classes, all from config):

- M2: roll ``r = (da_ago / step_ago - da_ant / step_ant) / 2`` (paper steps; one calibrated
  step changes it by exactly 1) and squeeze ``m = (da_ago / step_ago + da_ant / step_ant) / 2``
  (unchanged by calibrated steps; > 0 when the tendons are pulled tighter than the finger's
  motion needs), both relative to the grasp positions. Pose = ``mm_per_step * r`` through a play
  operator (backlash), plus a small sinusoidal nonlinearity that vanishes at both ends of the
  20 mm range, plus slip. Grip ``F = hold_force + grip_n_per_step * m`` (> 0: in contact).
- GR2: fingertip gap ``gap_open - closure_mm * (a_left + a_right)``; grip ``F = grip_n_per_mm *
  (D - gap) * wave(u)`` (u = position along the range; :func:`inhand.twin.contact.grip_wave`);
  orientation ``theta = roll_mm * d / r`` (rad; rolling), clipped to the cylinder's Table I range
  (beyond it the finger is at its kinematic limit and the object stops turning).
- Slip: a random walk over travel: each paper step of travel adds ``N(bias, sigma^2)`` (pose
  units; sigma per step, so a one-step move slips by ``sigma`` rms however the emulator slices
  it), decaying by ``recovery`` per step; a new grasp (contact regained) starts from
  ``N(0, regrasp_sigma^2)``. Seeded.
- Grasp and grip noise (off by default): each new grasp puts the object ``N(0,
  placement_sigma_mm^2)`` mm off its configured placement (M2: along the thumb; GR2: along the
  palm axis, both contacts alike; the plant's ``placement_sigma_mm`` attribute, which a session
  may change between grasps); the grip force carries a relative deviation, a stationary
  random process over travel with rms ``force_rms`` and correlation ``force_corr_steps`` paper
  steps (an exact Ornstein-Uhlenbeck step per update, so however finely a move is sliced its
  statistics are the same; redrawn at each grasp; it changes the contacts, not the servos'
  load). Both are what differs between two training runs of the same hand and object.
- Friction state (Dahl): ``friction`` moves towards sign(pose motion) over ``friction_travel``
  pose units; it drives the contact model's shear and hysteresis.
"""

from __future__ import annotations

import abc
import logging
import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from inhand.common.config import setting
from inhand.twin.contact import (
    ContactParams,
    ContactState,
    no_contact,
)

log = logging.getLogger(__name__)

TICKS_MAX = 4095

__all__ = ["TICKS_MAX", "Plant", "PlantBase", "PlantState", "ServoMap", "SlipParams"]


# ----------------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class ServoMap:
    """One servo: Dynamixel ``id`` and the OpenHand mapping of ticks to normalised 0..1.

    ``lo``/``hi``: fractions of the encoder's full scale at normalised 0 and 1; ``reversed``:
    normalised 0 at ``hi`` (a mirrored servo).
    """

    id: int = setting(1, lo=0, hi=252)
    lo: float = setting(0.05, lo=0.0, hi=1.0)
    hi: float = setting(0.7, lo=0.0, hi=1.0)
    reversed: bool = False

    def __post_init__(self) -> None:
        if not self.lo < self.hi:
            raise ValueError(f"servo {self.id}: lo ({self.lo}) must be below hi ({self.hi})")

    def to_norm(self, ticks: float) -> float:
        f = ticks / TICKS_MAX
        a = (self.hi - f) if self.reversed else (f - self.lo)
        return a / (self.hi - self.lo)

    def to_ticks(self, a: float) -> int:
        f = self.hi - a * (self.hi - self.lo) if self.reversed else self.lo + a * (self.hi - self.lo)
        return int(round(min(max(f, 0.0), 1.0) * TICKS_MAX))

    @property
    def ticks_per_unit(self) -> float:
        """Encoder ticks per unit of normalised position (sign: + if a and ticks rise together)."""
        return (-1.0 if self.reversed else 1.0) * (self.hi - self.lo) * TICKS_MAX


@dataclass(frozen=True)
class SlipParams:
    """Random slip of the object in the hand, in pose units (mm or deg) per paper step of travel."""

    sigma: float = setting(0.03, lo=0.0, hi=100.0)
    bias: float = setting(0.0, lo=-100.0, hi=100.0)
    recovery: float = setting(0.05, lo=0.0, hi=1.0)
    regrasp_sigma: float = setting(0.1, lo=0.0, hi=100.0)
    placement_sigma_mm: float = setting(0.0, lo=0.0, hi=10.0)  # per grasp, mm
    force_rms: float = setting(0.0, lo=0.0, hi=0.5)  # relative grip force deviation
    force_corr_steps: float = setting(1.0, lo=0.01, hi=1000.0)  # its correlation, paper steps
    # The object's placement wandering while it rolls: an Ornstein-Uhlenbeck process of this rms
    # (mm) and correlation (paper steps of travel) about the grasp's placement, reset at each
    # grasp; off by default.
    placement_walk_mm: float = setting(0.0, lo=0.0, hi=5.0)
    placement_walk_steps: float = setting(3.0, lo=0.01, hi=1000.0)


# ----------------------------------------------------------------------------- state
@dataclass(frozen=True)
class PlantState:
    """What a hand does with its object at one instant.

    ``pose`` in ``units`` ("mm" M2, "deg" GR2); ``grip_force_n``; ``in_contact``;
    ``friction`` -1..1 (direction of recent pose motion); ``slip`` (pose units, included in
    ``pose``); ``progress`` 0..1 along the nominal range; ``positions`` {servo id: ticks};
    ``contacts`` {sensor name: ContactState}.
    """

    hand: str
    pose: float
    units: str
    grip_force_n: float
    in_contact: bool
    friction: float
    slip: float
    progress: float
    diameter_mm: float
    placement_mm: float
    positions: Mapping[int, int]
    contacts: Mapping[str, ContactState]


class Plant(Protocol):
    """A simulated hand (M2 or GR2) driven by servo positions."""

    hand: str
    servo_ids: tuple[int, ...]

    def update(self, positions: Mapping[int, int]) -> PlantState: ...
    def state(self) -> PlantState: ...
    def on_tick(self, positions: Mapping[int, int]) -> None: ...
    def external_load(self, servo_id: int, position_ticks: float) -> float: ...
    def yield_position(self, servo_id: int, load_limit: float) -> int: ...
    def grasp_positions(self) -> dict[int, int]: ...
    def open_positions(self) -> dict[int, int]: ...
    def range_positions(self, count: int = 40) -> list[dict[int, int]]: ...


def _play(prev: float, target: float, width: float) -> float:
    """Backlash (play operator): the output follows only once the input leaves a dead band."""
    half = width / 2.0
    return min(max(prev, target - half), target + half)


class PlantBase(abc.ABC):
    """Shared bookkeeping: positions, slip random walk, friction, contact onset, thread safety."""

    hand = ""
    units = ""
    servo_ids: tuple[int, ...] = ()
    sensors: dict[str, ContactParams]
    _step = 1.0  # motion coordinate per paper step (slip is counted per step of travel)

    def __init__(self, diameter_mm: float, placement_mm: float, slip: SlipParams,
                 friction_travel: float, seed: int) -> None:
        self.diameter_mm = float(diameter_mm)
        self.placement_mm = float(placement_mm)
        # per grasp, mm; public like placement_mm so that a session can place its grasps more
        # tightly (an online session's jig) than its slip parameters' training grasps
        self.placement_sigma_mm = float(slip.placement_sigma_mm)
        # the placement's walk while the object rolls (SlipParams); public too, so that a session
        # can turn it on for its online runs only
        self.placement_walk_mm = float(slip.placement_walk_mm)
        self.placement_walk_steps = float(slip.placement_walk_steps)
        self._slip_params = slip
        self._friction_travel = friction_travel
        self._rng = np.random.default_rng(seed)
        self._lock = threading.RLock()
        self._positions: dict[int, int] = {}
        self._coord: float | None = None  # backlash-filtered motion coordinate, paper steps
        self._slip = 0.0
        self._placement_err = 0.0  # mm, drawn at each grasp
        self._placement_walk = 0.0  # mm, see placement_walk_mm
        self._force_dev = 0.0  # relative, see SlipParams.force_rms
        self._friction = 0.0
        self._contact = False
        self._pose: float | None = None
        self._state: PlantState | None = None
        self._force_now = 0.0  # N, the last update's grip force (with its deviation)

    @property
    def placement_now(self) -> float:
        """Where the object sits now along the rolling / palm axis, mm: the configured
        placement plus this grasp's error (plus the wander, when a session turns it on)."""
        return self.placement_mm + self._placement_err + self._placement_walk

    # hooks for subclasses -------------------------------------------------------
    @abc.abstractmethod
    def _coordinate(self, pos: Mapping[int, float]) -> float:
        """The motion coordinate (paper steps) before backlash."""
        ...

    @abc.abstractmethod
    def _backlash(self) -> float:
        ...

    @abc.abstractmethod
    def _force(self, pos: Mapping[int, float], coord: float) -> float:
        ...

    @abc.abstractmethod
    def _nominal_pose(self, coord: float) -> float:
        ...

    @abc.abstractmethod
    def _clip_pose(self, pose: float) -> float:
        ...

    @abc.abstractmethod
    def _progress(self, pose: float) -> float:
        ...

    @abc.abstractmethod
    def _contacts(self, pose: float, force: float, friction: float) -> dict[str, ContactState]:
        ...

    @abc.abstractmethod
    def _load(self, servo_id: int, pos: Mapping[int, float]) -> float:
        ...

    # public ------------------------------------------------------------------------
    @abc.abstractmethod
    def grasp_positions(self) -> dict[int, int]:
        ...

    def _check(self, positions: Mapping[int, int]) -> dict[int, int]:
        missing = [i for i in self.servo_ids if i not in positions]
        if missing:
            raise ValueError(f"{self.hand} plant: no position for servo id(s) {missing}; "
                             f"it needs ids {list(self.servo_ids)}")
        out = {}
        for i in self.servo_ids:
            v = positions[i]
            if not 0 <= v <= TICKS_MAX:
                raise ValueError(f"{self.hand} plant: servo {i} position {v} outside 0..{TICKS_MAX} ticks")
            out[i] = int(v)
        return out

    def update(self, positions: Mapping[int, int]) -> PlantState:
        """Advance the plant to the servos' new positions and return its state."""
        with self._lock:
            self._advance(positions)
            return self.state()

    def _advance(self, positions: Mapping[int, int]) -> None:
        """The physics of :meth:`update`; the state (with its contacts, the costly part) is
        built when :meth:`state` is next asked for. The emulator moves the plant at every
        1 ms motion tick, the world reads it at its poll rate (200 Hz): building the contacts
        at every tick would cost the bus time it needs for its replies."""
        with self._lock:
            pos = self._check(positions)
            raw = self._coordinate(pos)
            prev = raw if self._coord is None else self._coord
            coord = _play(prev, raw, self._backlash())
            travel = coord - prev
            force = self._force(pos, coord)
            contact = force > 0.0
            s = self._slip_params
            if contact and not self._contact:
                self._slip = float(self._rng.normal(0.0, s.regrasp_sigma)) if s.regrasp_sigma else 0.0
                if self.placement_sigma_mm:
                    self._placement_err = float(self._rng.normal(0.0, self.placement_sigma_mm))
                else:
                    self._placement_err = 0.0
                self._placement_walk = 0.0
                if s.force_rms:
                    self._force_dev = float(self._rng.normal(0.0, s.force_rms))
                log.debug("%s: grasp, placement error %.3f %s, %.3f mm", self.hand, self._slip, self.units,
                          self._placement_err)
                force = self._force(pos, coord)  # the force depends on the new placement (GR2)
            elif contact and travel:
                steps = abs(travel) / self._step
                self._slip *= (1.0 - s.recovery) ** steps
                noise = self._rng.normal(0.0, s.sigma * math.sqrt(steps)) if s.sigma else 0.0
                self._slip += s.bias * travel / self._step + noise
                if self.placement_walk_mm or self._placement_walk:  # turned off, it dies out
                    a = math.exp(-steps / self.placement_walk_steps)
                    self._placement_walk = a * self._placement_walk + self.placement_walk_mm * math.sqrt(
                        1.0 - a * a) * float(self._rng.standard_normal())
                if s.force_rms:
                    a = math.exp(-steps / s.force_corr_steps)
                    self._force_dev = a * self._force_dev + s.force_rms * math.sqrt(1.0 - a * a) * float(
                        self._rng.standard_normal())
            self._contact = contact
            self._coord = coord
            if contact or self._pose is None:
                pose = self._clip_pose(self._nominal_pose(coord) + self._slip)
            else:
                pose = self._pose  # released: the object stays where it was
            if self._pose is not None:
                dp = pose - self._pose
                if dp:
                    k = min(1.0, abs(dp) / self._friction_travel)
                    self._friction += (math.copysign(1.0, dp) - self._friction) * k
            self._pose = pose
            self._positions = pos
            if contact and self._force_dev:
                force = force * max(0.0, 1.0 + self._force_dev)
            self._force_now = force
            self._state = None

    def state(self) -> PlantState:
        """The plant's state after the last update (the central grasp before any)."""
        with self._lock:
            if self._state is not None:
                return self._state
            if self._pose is None:
                self._advance(self.grasp_positions())
            pose, force, contact, pos = self._pose, self._force_now, self._contact, self._positions
            assert pose is not None
            state = PlantState(
                hand=self.hand, pose=pose, units=self.units, grip_force_n=max(force, 0.0),
                in_contact=contact, friction=self._friction, slip=self._slip,
                progress=self._progress(pose), diameter_mm=self.diameter_mm,
                placement_mm=self.placement_now, positions=dict(pos),
                contacts=self._contacts(pose, force, self._friction) if contact
                else {name: no_contact() for name in self.sensors},
            )
            self._state = state
            return state

    def on_tick(self, positions: Mapping[int, int]) -> None:
        """Emulator callback: the servos' present positions after a motion tick."""
        with self._lock:
            merged = dict(self._positions or self.grasp_positions())
            merged.update({int(k): int(v) for k, v in positions.items() if k in self.servo_ids})
            self._advance(merged)

    def external_load(self, servo_id: int, position_ticks: float) -> float:
        """The object's load on ``servo_id`` at ``position_ticks`` (others as last reported),
        as a fraction of full torque in -1..1; positive pushes towards lower ticks."""
        with self._lock:
            if servo_id not in self.servo_ids:
                return 0.0
            pos: dict[int, float] = dict(self._positions or self.grasp_positions())
            pos[servo_id] = min(max(float(position_ticks), 0.0), float(TICKS_MAX))  # may be fractional
            return max(-1.0, min(1.0, self._load(servo_id, pos)))

    def yield_position(self, servo_id: int, load_limit: float) -> int:
        """Where ``servo_id`` comes to rest when it presses on the object with a torque limit of
        ``load_limit`` (0..1 of full), moving towards the object: the first tick (searching
        from its open side) at which ``|external_load| >= load_limit``; its closed end if none."""
        with self._lock:
            m = self._servo_map(servo_id)
            open_t, shut_t = m.to_ticks(0.0), m.to_ticks(1.0)
            lo, hi = open_t, shut_t
            if abs(self.external_load(servo_id, shut_t)) < load_limit:
                return shut_t
            while abs(hi - lo) > 1:
                mid = (lo + hi) // 2
                if abs(self.external_load(servo_id, mid)) >= load_limit:
                    hi = mid
                else:
                    lo = mid
            return hi

    @abc.abstractmethod
    def _servo_map(self, servo_id: int) -> ServoMap:
        ...
