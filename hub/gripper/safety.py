"""Safety by construction: the one writer of Goal Position, the watchdog, fault translation.

- :class:`GoalGuard` is the only code in the gripper package that writes Goal Position. Every
  goal is checked against the calibrated hard limits (``min_ticks..max_ticks`` per servo) and,
  for position-controlled manipulation moves, against the per-move jump bound; a goal that
  fails is never sent (:class:`~inhand.hub.gripper.base.GripperLimitError`, nothing of that command
  is written). Goals go out in one SYNC_WRITE so the servos start together.
- :class:`Watchdog` runs one thread: if the controlling loop has not fed it for longer than
  ``timeout_s`` while armed, it calls ``on_stall`` once (the driver holds the hand: goal :=
  present position) and disarms until the next feed; it also calls ``on_idle`` at
  ``monitor_hz`` (the driver polls the servos for hardware errors while nothing else runs).
- :func:`translate` turns a :class:`~inhand.hub.dynamixel.errors.ServoError` into the gripper's error
  naming the servo (by id and role), the register and the cause.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager

from inhand.hub.dynamixel.bus import ServoBus
from inhand.hub.dynamixel.errors import ServoError, ServoHardwareError, describe
from inhand.hub.gripper.base import GripperCommError, GripperError, GripperFault, GripperLimitError
from inhand.hub.gripper.calibration import ServoCalibration

log = logging.getLogger(__name__)

__all__ = ["GoalGuard", "Watchdog", "translate"]


class GoalGuard:
    """The single choke point for Goal Position writes (see the module docstring).

    ``servos``: role -> :class:`ServoCalibration` (ids and hard limits); replace them with
    :meth:`set_limits` after a calibration. ``written`` keeps the last goal sent per servo id.
    """

    def __init__(self, bus: ServoBus, servos: Mapping[str, ServoCalibration]) -> None:
        self._bus = bus
        self._lock = threading.Lock()
        self._servos = dict(servos)
        self.written: dict[int, int] = {}

    def set_limits(self, servos: Mapping[str, ServoCalibration]) -> None:
        with self._lock:
            self._servos = dict(servos)

    def limits(self, role: str) -> ServoCalibration:
        return self._servos[role]

    def check(self, goals: Mapping[str, int], *, reference: Mapping[str, int] | None = None,
              max_jump: Mapping[str, int] | None = None) -> dict[int, int]:
        """``{servo id: goal}`` for ``goals`` (role -> ticks) or :class:`GripperLimitError`."""
        out = {}
        for role, goal in goals.items():
            s = self._servos.get(role)
            if s is None:
                raise GripperLimitError(f"no servo with role {role!r} (roles: {sorted(self._servos)})", role=role)
            if isinstance(goal, bool) or not isinstance(goal, int):
                raise GripperLimitError(f"servo {s.id} ({role}): goal {goal!r} is not a whole number of ticks",
                                        servo_id=s.id, role=role)
            if not s.within(goal):
                raise GripperLimitError(
                    f"servo {s.id} ({role}): goal {goal} ticks is outside the calibrated limits "
                    f"{s.min_ticks}..{s.max_ticks}; nothing was sent",
                    servo_id=s.id, role=role,
                )
            if max_jump is not None and role in max_jump and reference is not None and role in reference:
                jump = abs(goal - reference[role])
                if jump > max_jump[role]:
                    raise GripperLimitError(
                        f"servo {s.id} ({role}): goal {goal} is {jump} ticks from {reference[role]}, beyond "
                        f"the per-move bound of {max_jump[role]} ticks; nothing was sent",
                        servo_id=s.id, role=role,
                    )
            out[s.id] = goal
        return out

    def write(self, goals: Mapping[str, int], *, reference: Mapping[str, int] | None = None,
              max_jump: Mapping[str, int] | None = None) -> None:
        """Check every goal (all or nothing), then send them in one SYNC_WRITE."""
        with self._lock:
            by_id = self.check(goals, reference=reference, max_jump=max_jump)
            if not by_id:
                return
            self._bus.sync_write("Goal Position", by_id)
            self.written.update(by_id)
        log.debug("goals %s", by_id)

    def clamp(self, role: str, ticks: int) -> int:
        """``ticks`` moved inside ``role``'s hard limits (for holds where a servo was pushed out)."""
        return self._servos[role].clamp_ticks(ticks)


class Watchdog:
    """Calls ``on_stall(silence_s)`` once when armed and not fed for ``timeout_s``; ``on_idle()``
    every ``1/monitor_hz`` s (0: never). Busy periods (a command running) count as fed."""

    def __init__(self, timeout_s: float, on_stall: Callable[[float], None], *,
                 on_idle: Callable[[], None] | None = None, monitor_hz: float = 0.0,
                 name: str = "gripper-watchdog") -> None:
        self.timeout_s = timeout_s
        self._on_stall = on_stall
        self._on_idle = on_idle
        self._idle_period = 1.0 / monitor_hz if monitor_hz > 0 else None
        self._lock = threading.Lock()
        self._last_feed = time.monotonic()
        self._armed = False
        self._busy = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.stalls = 0

    def start(self) -> Watchdog:
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop and join the thread (idempotent; safe to call from a callback)."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=5.0)
            if self._thread.is_alive():
                log.warning("gripper watchdog thread did not stop within 5 s")

    def feed(self, arm: bool = True) -> None:
        with self._lock:
            self._last_feed = time.monotonic()
            if arm:
                self._armed = True

    def disarm(self) -> None:
        with self._lock:
            self._armed = False

    @property
    def armed(self) -> bool:
        with self._lock:
            return self._armed

    @contextmanager
    def busy(self) -> Iterator[None]:
        """A command is running: the loop is alive; fed again when it ends."""
        with self._lock:
            self._busy += 1
        try:
            yield
        finally:
            with self._lock:
                self._busy -= 1
                self._last_feed = time.monotonic()

    def _due(self) -> float | None:
        with self._lock:
            if not self._armed or self._busy:
                return None
            silence = time.monotonic() - self._last_feed
            if silence <= self.timeout_s:
                return None
            self._armed = False  # once per stall: the next feed re-arms
            self.stalls += 1
            return silence

    def _run(self) -> None:
        period = min(self.timeout_s / 10.0, self._idle_period or 1.0, 0.05)
        next_idle = time.monotonic() + (self._idle_period or 0.0)
        while not self._stop.wait(period):
            silence = self._due()
            if silence is not None:
                log.warning("gripper watchdog: no command or feed for %.2f s (> %.2f s); holding the hand",
                            silence, self.timeout_s)
                try:
                    self._on_stall(silence)
                except Exception:  # the watchdog must outlive a failed hold; the driver logged it
                    log.exception("gripper watchdog: holding the hand failed")
            if self._on_idle is not None and self._idle_period is not None and time.monotonic() >= next_idle:
                next_idle = time.monotonic() + self._idle_period
                try:
                    self._on_idle()
                except Exception:
                    log.exception("gripper monitor poll failed")


def translate(exc: ServoError, roles: Mapping[int, str]) -> GripperError:
    """The gripper error for a bus error: :class:`GripperFault` for a hardware condition,
    :class:`GripperCommError` otherwise; both name the servo id and role."""
    sid = exc.servo_id
    role = roles.get(sid) if sid is not None else None
    who = f"servo {sid} ({role})" if role else (f"servo {sid}" if sid is not None else "servo bus")
    if isinstance(exc, ServoHardwareError):
        hw = tuple(c for c in exc.causes if c in ("input voltage", "overheating", "overload", "encoder",
                                                   "electrical shock", "hardware alert"))
        causes = hw or exc.causes
        text = "; ".join(f"{c} ({describe(c)})" for c in causes) or str(exc)
        return GripperFault(f"{who} hardware error: {text}; motion stopped", servo_id=sid, role=role,
                            causes=causes)
    err = GripperCommError(f"{who}: {exc}", servo_id=sid, role=role)
    err.__cause__ = exc
    return err
