"""The plan engine both hands share; a hand only says *where* its servos go.

A hand (:mod:`inhand.hub.hands.m2`, :mod:`inhand.hub.hands.gr2`, ...) turns a move into a :class:`Plan`:
per servo a normalised goal, a torque limit and a mode ("position": the servo must arrive;
"press": torque-limited with the goal beyond the object, it stops where the object pushes
back with that torque). This module (:class:`PlanEngine`, the base of :class:`~inhand.hub.gripper.driver.ServoGripper`)
executes plans the same way for both:

1. poll the servos (fresh positions for the jump check; a hardware error shows up here);
2. compute goal ticks; "press" goals are clamped inside the hard limits (they only say
   "beyond the object"); all goals are checked by :class:`~inhand.hub.gripper.safety.GoalGuard`
   before anything is written;
3. torque limits that go *down* are written first, then all goals in one SYNC_WRITE, then
   the torque limits that go *up* (so no servo ever pushes a goal beyond the object with
   more than the torque meant for it);
4. wait until every position-controlled servo is within ``settle_ticks`` of its goal and no
   servo moved for ``settle_polls`` polls (grasp: until the pressing servos stop).

Moves between classes are split into segments of at most ``motion.max_steps_per_move`` classes
(each settled before the next); a position-controlled goal may not jump further than that
from where the servo is (the guard refuses it). Any bus error during a command stops the
hand (every servo held at its present position) and becomes a
:class:`~inhand.hub.gripper.base.GripperCommError`, or a :class:`~inhand.hub.gripper.base.GripperFault` for
a hardware condition, after which ``safety.fault_policy`` applies and motion is refused until
:meth:`~inhand.hub.gripper.driver.ServoGripper.clear_fault`. The watchdog holds the hand when
``feed()`` (or any command) has not come for ``safety.watchdog_s``; between commands it polls
for hardware errors.
"""

from __future__ import annotations

import abc
import collections
import logging
import math
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal, Protocol

from inhand.common.logs import OncePerKind
from inhand.hub.dynamixel.bus import ServoBus
from inhand.hub.dynamixel.errors import ServoError, ServoHardwareError
from inhand.hub.gripper.base import (
    GripperConfig,
    GripperError,
    GripperInterrupted,
    GripperLimitError,
    GripperMotionError,
    GripperStateError,
)
from inhand.hub.gripper.calibration import Calibration, ServoCalibration
from inhand.hub.gripper.safety import GoalGuard

log = logging.getLogger(__name__)

__all__ = ["TORQUE_REGISTER", "Drive", "Plan", "PlanEngine", "Reading", "StopSignal"]

#: Torque register and its full-scale value per protocol (the MX-28 has no current mode).
TORQUE_REGISTER = {1: ("Torque Limit", 1023), 2: ("Goal PWM", 885)}
# How old (s) the last poll of the positions may be to serve as a move's jump-guard reference.
_REFERENCE_AGE_S = 0.25
_POLL = ("Present Position", "Present Load", "Moving")
# The speed register of each protocol (1.0, 2.0); it lies inside the span the poll reads already,
# so reading it costs no byte on the bus.
_SPEED = ("Present Speed", "Present Velocity")
_SNAP = 0.25  # classes: a hold this close to the commanded pose keeps the commanded pose



class StopSignal(Protocol):
    """Anything with ``is_set()``: a ``threading.Event`` or ``inhand.common.session.StopFlag``."""

    def is_set(self) -> bool: ...


@dataclass(frozen=True)
class Drive:
    """One servo's part of a plan: normalised ``goal``, ``torque`` (fraction), ``mode``."""

    role: str
    goal: float
    torque: float
    mode: Literal["position", "press"]


@dataclass(frozen=True)
class Plan:
    """What to do (``drives``) and where the hand is meant to be afterwards (``nominal``,
    normalised per role; empty for plans that do not define a pose, e.g. the grasp's close)."""

    drives: tuple[Drive, ...]
    nominal: Mapping[str, float]


@dataclass(frozen=True)
class Reading:
    """One servo polled: ``position`` ticks, ``load`` signed fraction, ``moving``, ``velocity``
    rad/s (None: the servo's table has no speed register)."""

    position: int
    load: float
    moving: bool
    velocity: float | None = None


class PlanEngine(abc.ABC):
    """Executes a hand's plans on its servos, settles them, holds the hand, stops it safely.

    The state is :class:`~inhand.hub.gripper.driver.ServoGripper`'s (which connects the bus and
    runs the commands); a hand's subclass provides the plans (the abstract methods).
    """

    hand: str
    config: GripperConfig
    _cal: Calibration
    _stop: StopSignal | None
    _lock: threading.RLock
    _bus: ServoBus | None
    _guard: GoalGuard | None
    _grasp: dict[str, float] | None
    _nominal: dict[str, float] | None
    _present: dict[str, int]
    _polled_at: float
    _last_poll: tuple[int, dict[str, Reading]] | None
    _torque_set: dict[str, int]
    _events: collections.deque[str]
    _complain: OncePerKind

    @property
    @abc.abstractmethod
    def class_position(self) -> float | None:
        """Commanded class position, None when not grasped."""

    # ------------------------------------------------------------------ what a hand provides
    @abc.abstractmethod
    def _class_of(self, norm: Mapping[str, float]) -> float:
        """Class position (0..C-1) of normalised servo positions, relative to the grasp pose."""

    @abc.abstractmethod
    def _pose_at(self, c: float) -> dict[str, float]:
        """Normalised servo positions (per role) of class ``c``."""

    @abc.abstractmethod
    def _plan_segment(self, c_from: float, c_to: float) -> Plan:
        """The plan that moves the object from class ``c_from`` to ``c_to``."""

    @abc.abstractmethod
    def _ticks_per_class(self) -> dict[str, float]:
        """Per role, how far (ticks, >= 0) its goal moves per class."""

    @abc.abstractmethod
    def _grasp_plan(self) -> Plan:
        """Close on the object: at least one "press" drive at the grasp torque."""

    @abc.abstractmethod
    def _after_contact(self, readings: Mapping[str, Reading]) -> Plan:
        """The holding configuration once the grasp has made contact."""

    @abc.abstractmethod
    def _start_pose(self, plan: Plan, readings: Mapping[str, Reading]) -> dict[str, float]:
        """The start pose (normalised per role) after the holding plan settled."""

    @abc.abstractmethod
    def _open_plan(self) -> Plan:
        """Open the hand (release the object)."""

    @abc.abstractmethod
    def _home_class(self) -> float:
        """The class position of the start pose."""

    @abc.abstractmethod
    def _nominal_from(self, goals: Mapping[str, float], present: Mapping[str, float]) -> dict[str, float]:
        """The commanded pose of a hand found holding (torque on) at connect."""

    @property
    def _protocol(self) -> int:
        return self.config.bus.protocol

    def _servo(self, role: str) -> ServoCalibration:
        return self._cal.servos[role]

    @property
    def _ids(self) -> dict[str, int]:
        return {role: s.id for role, s in self._cal.servos.items()}

    @property
    def _roles_by_id(self) -> dict[int, str]:
        return {s.id: role for role, s in self._cal.servos.items()}

    def _event(self, text: str) -> None:
        self._events.append(text)

    def _require_class(self) -> float:
        c = self.class_position
        if c is None:
            raise GripperStateError(f"{self.hand}: not grasped: grasp() first (or after release/clear_fault)")
        return c

    def _go_to(self, target: float) -> None:
        """Move to class ``target`` in bounded, settled segments; limits checked before moving."""
        last = self._cal.classes.n_classes - 1
        if not -1e-9 <= target <= last + 1e-9:
            raise GripperLimitError(f"class {target:g} is outside the range 0..{last}")
        current = self._require_class()
        if abs(target - current) < 1e-9:
            return
        self._check_positions(self._plan_segment(current, target))
        bound = self.config.motion.max_steps_per_move
        while abs(target - current) > 1e-9:
            nxt = current + max(-bound, min(bound, target - current))
            if abs(nxt - round(nxt)) < 1e-9:
                nxt = float(round(nxt))
            plan = self._plan_segment(current, nxt)
            self._execute(plan, bounded=True, timeout=self.config.motion.move_timeout_s)
            self._nominal = dict(plan.nominal)
            current = nxt

    def _goal_ticks(self, plan: Plan) -> dict[str, int]:
        assert self._guard is not None
        goals = {}
        for d in plan.drives:
            ticks = self._servo(d.role).to_ticks(d.goal)
            goals[d.role] = self._guard.clamp(d.role, ticks) if d.mode == "press" else ticks
        return goals

    def _check_positions(self, plan: Plan) -> None:
        """:class:`GripperLimitError` if the pose ``plan`` ends in is outside the limits."""
        assert self._guard is not None
        self._guard.check({role: self._servo(role).to_ticks(a) for role, a in plan.nominal.items()})

    def _jump_bounds(self) -> dict[str, int]:
        m = self.config.motion
        return {role: math.ceil(m.max_steps_per_move * tpc) + 2 * m.settle_ticks + 4
                for role, tpc in self._ticks_per_class().items()}

    def _execute(self, plan: Plan, *, bounded: bool, timeout: float,
                 until: Literal["settled", "contact"] = "settled") -> dict[str, Reading]:
        assert self._bus is not None and self._guard is not None
        # The jump guard's reference: the positions the last move's settling read, when that
        # was a moment ago (the loop's next move follows its sensing at once); a fresh read
        # otherwise. Every bus transaction here lies between the decision and the goal.
        if time.monotonic() - self._polled_at <= _REFERENCE_AGE_S and set(self._present) == set(self._ids):
            reference = dict(self._present)
        else:
            reference = {role: r.position for role, r in self._poll().items()}
        goals = self._goal_ticks(plan)
        position = {d.role for d in plan.drives if d.mode == "position"}
        jump = {r: b for r, b in self._jump_bounds().items() if r in position} if bounded else None
        self._guard.check(goals, reference=reference, max_jump=jump)
        name, full = TORQUE_REGISTER[self._protocol]
        for role in goals:
            if role not in self._torque_set:
                self._torque_set[role] = self._bus.read(self._ids[role], name)
        current = {role: self._torque_set[role] / full for role in goals}
        down = [d for d in plan.drives if d.torque < current[d.role] - 1e-9]
        up = [d for d in plan.drives if d.torque > current[d.role] + 1e-9]
        for d in down:
            self._write_torque(d.role, round(d.torque * full))
        self._guard.write(goals, reference=reference, max_jump=jump)
        for d in up:
            self._write_torque(d.role, round(d.torque * full))
        return self._wait(plan, goals, timeout, until)

    def _write_torque(self, role: str, raw: int) -> None:
        assert self._bus is not None
        self._torque_set.pop(role, None)  # unknown until the servo acknowledged it
        self._bus.write(self._ids[role], TORQUE_REGISTER[self._protocol][0], raw)
        self._torque_set[role] = raw

    def _forget_bus_state(self) -> None:
        """What the driver remembers of the servos' registers no longer holds: read it again."""
        self._torque_set.clear()
        self._polled_at = -math.inf
        self._last_poll = None

    def _wait(self, plan: Plan, goals: Mapping[str, int], timeout: float,
              until: Literal["settled", "contact"]) -> dict[str, Reading]:
        m = self.config.motion
        deadline = time.monotonic() + timeout
        # Stillness from positions over a window, not the Moving flag: two fingers pressing on
        # one object jitter by a tick and keep that flag set.
        window: collections.deque[dict[str, Reading]] = collections.deque(maxlen=m.settle_polls + 1)
        while True:
            if self._stop is not None and self._stop.is_set():
                raise GripperInterrupted(f"{self.hand}: stopped by a signal during a move; the hand is held")
            now = self._poll()
            window.append(now)
            still = len(window) == window.maxlen and all(
                max(w[r].position for w in window) - min(w[r].position for w in window) <= 2 for r in now)
            arrived = True
            for d in plan.drives:
                near = abs(now[d.role].position - goals[d.role]) <= m.settle_ticks
                if d.mode == "position" and not near:
                    arrived = False
                if until == "contact" and d.mode == "press" and not near:
                    contact = abs(now[d.role].load) >= self.config.torque.contact * d.torque
                    arrived = arrived and contact
            if arrived and still:
                return now
            if time.monotonic() > deadline:
                raise GripperMotionError(self._not_settled(plan, goals, now, timeout))
            time.sleep(m.poll_s)

    def _not_settled(self, plan: Plan, goals: Mapping[str, int], now: Mapping[str, Reading], timeout: float) -> str:
        parts = []
        for d in plan.drives:
            r, s = now[d.role], self._servo(d.role)
            parts.append(f"servo {s.id} ({d.role}, {d.mode}) at {r.position} ticks, goal {goals[d.role]}, "
                         f"load {r.load:+.2f}{', moving' if r.moving else ''}")
        return (f"{self.hand}: the move did not settle within {timeout:g} s: " + "; ".join(parts)
                + ". Blocked or too slow? Check the mechanism, torque.max and motion.move_timeout_s; "
                "the hand is held")

    def _poll(self) -> dict[str, Reading]:
        assert self._bus is not None
        table = self._bus.table
        speed = next((n for n in _SPEED if n in table), None)
        regs = self._bus.sync_read(list(self._ids.values()), *_POLL, *((speed,) if speed else ()))
        # rad/s per unit: the register's unit is "<k> rpm"
        per_unit = float(table[speed].unit.split()[0]) * 2 * math.pi / 60.0 if speed else 0.0
        out = {}
        for role, sid in self._ids.items():
            r = regs[sid]
            out[role] = Reading(r["Present Position"], r["Present Load"] / 1000.0, bool(r["Moving"]),
                                r[speed] * per_unit if speed else None)
            self._present[role] = r["Present Position"]
        self._polled_at = time.monotonic()
        # kept for a recording and for status displays, which must not wait for the move's lock
        self._last_poll = (time.time_ns(), out)
        return out

    def last_poll(self) -> tuple[int, dict[str, Reading]] | None:
        """The servos as a move last polled them, by role, and when (wall clock ns); None before
        any. No bus traffic: after a move, its settled pose (what a recording writes)."""
        return self._last_poll

    def _check_contact(self, plan: Plan, readings: Mapping[str, Reading]) -> None:
        goals = self._goal_ticks(plan)
        for d in plan.drives:
            if d.mode != "press":
                continue
            s, r = self._servo(d.role), readings[d.role]
            if abs(r.position - goals[d.role]) <= self.config.motion.settle_ticks:
                raise GripperStateError(
                    f"servo {s.id} ({d.role}) closed to {r.position} ticks (its limit) without meeting the "
                    f"object: is an object in the hand, and is servos.{d.role}.reversed right?",
                    servo_id=s.id, role=d.role)
            if r.load * s.ticks_per_unit < 0:
                raise GripperStateError(
                    f"servo {s.id} ({d.role}) stopped with its load pushing away from closing ({r.load:+.2f}): "
                    f"servos.{d.role}.reversed is probably wrong", servo_id=s.id, role=d.role)

    def _event_range(self) -> None:
        """After a grasp: note (and log) if part of the class range falls outside the limits."""
        bad = []
        for c in (0.0, float(self._cal.classes.n_classes - 1)):
            try:
                self._check_positions(self._plan_segment(self._home_class(), c))
            except GripperLimitError as exc:
                bad.append(f"class {c:g}: {exc}")
        if bad:
            text = f"{self.hand}: from this grasp part of the class range is outside the limits ({'; '.join(bad)})"
            log.warning("%s", text)
            self._event(text)

    def _ensure_torque(self) -> None:
        """Torque on for every servo, each first told to stay where it is."""
        assert self._bus is not None and self._guard is not None
        ids = list(self._ids.values())
        on = self._bus.sync_read(ids, "Torque Enable")
        off = [role for role, sid in self._ids.items() if not on[sid]["Torque Enable"]]
        if not off:
            return
        present = self._poll()
        self._guard.write({role: self._guard.clamp(role, present[role].position) for role in off})
        for role in off:
            self._bus.write(self._ids[role], "Torque Enable", 1)

    def _hold_now(self) -> None:
        """Goal := present position for every servo (inside the limits); keep the commanded
        pose when the hand is where it was told to be."""
        assert self._guard is not None and self._bus is not None
        present = self._poll()
        goals = {role: self._guard.clamp(role, r.position) for role, r in present.items()}
        self._guard.write(goals)
        self._adopt({role: r.position for role, r in present.items()})
        # SYNC_WRITE has no status packet: read the goals back, so the hold is known to have
        # arrived (and is done before a disconnect closes the port)
        back = self._bus.sync_read(list(self._ids.values()), "Goal Position")
        wrong = {role: back[sid]["Goal Position"] for role, sid in self._ids.items()
                 if back[sid]["Goal Position"] != goals[role]}
        if wrong:
            log.error("%s: hold: the servos report goals %s, not %s", self.hand, wrong, goals)

    def _adopt(self, present: Mapping[str, int]) -> None:
        if self._grasp is None or len(present) != len(self._ids):
            return
        self._adopt_norm({role: self._servo(role).to_norm(p) for role, p in present.items()})

    def _adopt_norm(self, norm: Mapping[str, float]) -> None:
        """Take ``norm`` as the commanded pose, unless it is within tracking error of the pose
        commanded before, of a whole class or of the start pose: then that pose."""
        here = self._class_of(norm)
        if self._nominal is not None and abs(here - self._class_of(self._nominal)) <= _SNAP:
            return
        near = min((float(round(here)), self._home_class()), key=lambda c: abs(c - here))
        self._nominal = self._pose_at(near) if abs(near - here) <= _SNAP else dict(norm)

    def _safe_stop(self, policy: str, suspect: int | None = None) -> None:
        """Hold every servo where it is, then apply ``policy``; never raises (logs instead).

        ``suspect``: a servo whose replies just failed is not read again: a reply of its that
        comes in late would be taken for the answer (the SDK matches replies by ID only), so
        it is held at its last good position.
        """
        if self._bus is None or self._guard is None:
            return
        present: dict[str, int] = {}
        try:
            if suspect is not None:
                raise ServoError("suspect servo", servo_id=suspect)
            present = {role: r.position for role, r in self._poll().items()}
        except ServoError:
            for role, sid in self._ids.items():
                try:
                    if sid == suspect:
                        raise ServoError("suspect servo", servo_id=sid)
                    present[role] = self._bus.read(sid, "Present Position")
                except ServoError:
                    if role in self._present:
                        present[role] = self._present[role]  # last known: better than no goal
        try:
            self._guard.write({role: self._guard.clamp(role, p) for role, p in present.items()})
        except (ServoError, GripperError) as exc:
            log.error("%s: could not hold the servos: %s", self.hand, exc)
        self._adopt(present)
        if policy == "release":
            self._torque_off()

    def _torque_off(self) -> None:
        assert self._bus is not None
        for role, sid in self._ids.items():
            try:
                self._bus.write(sid, "Torque Enable", 0)
            except ServoHardwareError:
                pass  # the servo reports its condition but carried the write out
            except ServoError as exc:
                log.error("%s: torque off failed on servo %d (%s): %s", self.hand, sid, role, exc)
        self._grasp = self._nominal = None

    def _apply_policy(self, policy: str, why: str) -> None:
        log.info("%s: %s policy %r", self.hand, why, policy)
        if policy == "release":
            self._torque_off()
            return
        try:
            self._hold_now()
        except ServoError as exc:
            log.error("%s: %s hold failed: %s", self.hand, why, exc)
            self._safe_stop("hold")
