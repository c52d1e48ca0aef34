"""Transient faults on a live rig, and redoing a step of a task from a safe state.

A busy host or a marginal cable makes a servo miss a status packet now and then, a move miss
its settle time, or a sensor's frames come late. The gripper driver has already held the hand
when it raises (:class:`~inhand.hub.gripper.base.GripperCommError`,
:class:`~inhand.hub.gripper.base.GripperMotionError`); a task that moves the hand (collect,
manipulate, the demo, the daemon's jobs) then redoes the step with :func:`redo`: hold, re-read
every servo (a servo that is really gone fails here, named), wait for the sensors, and run the
step again; each redo is logged and counted in :class:`Retries`, which the task reports. A
fault that persists through :data:`ATTEMPTS` attempts is raised as it came, naming the servo,
with the hand held. Hardware faults (:class:`~inhand.hub.gripper.base.GripperFault`), limits and a
lost sensor are not transient: they are raised at once (a lost sensor has its own policy,
``[manipulate] on_sensor_lost``).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

from inhand.hub.fusion import GatherError, SensorFusion
from inhand.hub.gripper.base import Gripper, GripperCommError, GripperError, GripperMotionError

log = logging.getLogger(__name__)

T = TypeVar("T")

#: What is worth redoing: the bus failed after its own retries, a move did not settle in time,
#: a sensor's frames did not all arrive in time.
TRANSIENT: tuple[type[Exception], ...] = (GripperCommError, GripperMotionError, GatherError)

#: Attempts of one step, the first included.
ATTEMPTS = 3

# Pause before a redo: a starved process or a glitching cable gets a moment to recover.
_BACKOFF_S = 0.2
_EVENTS_KEPT = 20


@dataclass
class Retries:
    """The redos of one task: ``count`` and the last few ``events`` ("what: why")."""

    count: int = 0
    events: list[str] = field(default_factory=list)

    def note(self, what: str, exc: BaseException) -> None:
        self.count += 1
        self.events.append(f"{what}: {exc}")
        del self.events[:-_EVENTS_KEPT]

    def as_dict(self) -> dict[str, object]:
        return {"retries": self.count, "retry_events": list(self.events)}


def redo(what: str, step: Callable[[], T], *, gripper: Gripper, retries: Retries,
         fusion: SensorFusion | None = None, alive_timeout_s: float = 10.0,
         attempts: int = ATTEMPTS, should_stop: Callable[[], bool] | None = None) -> T:
    """``step()``, redone from a safe state after a transient fault (:data:`TRANSIENT`).

    Before each redo: hold the hand, re-read every servo (:meth:`Gripper.state`: a servo that
    cannot be read raises here, named), wait up to ``alive_timeout_s`` for every sensor of
    ``fusion``. The last attempt's fault is raised unchanged, the hand held. ``should_stop()``
    true ends the redos (the fault is raised).
    """
    for k in range(1, attempts + 1):
        try:
            if k > 1:
                _recover(gripper, fusion, alive_timeout_s)
            return step()
        except TRANSIENT as exc:
            if k == attempts or (should_stop is not None and should_stop()):
                _hold(gripper, what)
                raise
            retries.note(what, exc)
            log.warning("%s: %s; the hand is held, re-reading the servos and redoing it (attempt %d "
                        "of %d)", what, exc, k + 1, attempts)
    raise AssertionError("unreachable")


def _hold(gripper: Gripper, what: str) -> None:
    try:
        gripper.hold()
    except GripperError as exc:  # the step's own fault is the one to raise; this one is logged
        log.error("%s: holding the hand failed too: %s", what, exc)


def _recover(gripper: Gripper, fusion: SensorFusion | None, alive_timeout_s: float) -> None:
    """The safe state a redo starts from; raises (a transient fault: the attempt failed) if a
    servo does not answer or a sensor is not back in time."""
    time.sleep(_BACKOFF_S)
    gripper.hold()
    for role, servo in gripper.state().servos.items():
        if servo.error:
            raise GripperCommError(f"servo {servo.id} ({role}) cannot be read after a bus fault: {servo.error}",
                                   servo_id=servo.id, role=role)
    if fusion is not None:
        fusion.wait_alive(alive_timeout_s, on_wait=gripper.feed)
