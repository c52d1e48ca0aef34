"""Ground truth, for evaluation only (never for perception): the twin's exact pose
(:class:`WorldTruth`) or a truth camera's measurement of a marker on the object
(:class:`CameraTruth`, from ``inhand-edge truth``), chosen by the hub config's
``[truth] source``.

Without one (hardware with no truth camera) :meth:`latest` stays None: collect and manipulate
then record nominal class locations only, as the papers' rigs did.
"""

from __future__ import annotations

import logging
import threading
import time

import zenoh

from inhand.common import keys, wire
from inhand.common.errors import WireError
from inhand.common.logs import OncePerKind

log = logging.getLogger(__name__)


class WorldTruth:
    """Keeps the newest :class:`~inhand.common.wire.WorldState` of ``rig``."""

    FIELDS = ("pose", "grip_force", "placement_mm", "world_seq")

    def __init__(self, session: zenoh.Session, rig: str) -> None:
        self.rig = keys.check_name(rig, "rig")
        self._lock = threading.Lock()
        self._latest: wire.WorldState | None = None
        self.received = 0
        self.refused = 0
        self.problems = OncePerKind(log)
        self._sub = session.declare_subscriber(keys.sim_world(rig), self._on_world)

    def _on_world(self, sample: zenoh.Sample) -> None:
        try:
            msg = wire.decode(sample.payload.to_bytes(), wire.WorldState)
            if msg.rig != self.rig:
                raise WireError(f"world state of another rig: it names {msg.rig}")
        except WireError as exc:
            with self._lock:
                self.refused += 1
            self.problems(wire.problem_kind(exc), "bad world state: %s", exc)
            return
        # One publisher (the twin's world) puts in order and Zenoh keeps that order, so the
        # newest arrival is the newest state; trusting a sequence number instead would let a
        # single state with a huge one freeze the truth.
        with self._lock:
            self._latest = msg
            self.received += 1

    def latest(self) -> wire.WorldState | None:
        with self._lock:
            return self._latest

    def row(self) -> tuple[float, float, float, float] | None:
        """(pose, grip_force, placement_mm, world seq) of the newest state, or None."""
        w = self.latest()
        if w is None:
            return None
        return (w.pose, w.grip_force, w.placement_mm, float(w.seq))

    def close(self) -> None:
        self._sub.undeclare()

    def settled_row(self) -> tuple[float, float, float, float] | None:
        """:meth:`row` once a class's frames are gathered (the world already holds the pose)."""
        return self.row()

    def settled_pose(self) -> float | None:
        """The pose just after a move settled: the world publishes a change within
        milliseconds of the servos stopping."""
        time.sleep(0.02)
        w = self.latest()
        return None if w is None else float(w.pose)


class CameraTruth:
    """Keeps the newest :class:`~inhand.common.wire.TruthPose` of ``rig``'s truth ``camera``."""

    FIELDS = ("pose", "truth_seq")  # what a camera sees (no grip force, no placement)

    def __init__(self, session: zenoh.Session, rig: str, camera: str, *, wait_s: float = 1.0) -> None:
        self.rig = keys.check_name(rig, "rig")
        self.camera = keys.check_name(camera, "camera")
        self.wait_s = wait_s
        self._cond = threading.Condition()
        self._latest: wire.TruthPose | None = None
        self.received = 0
        self.refused = 0
        self.problems = OncePerKind(log)
        self._sub = session.declare_subscriber(keys.truth(rig, camera), self._on_pose)

    def _on_pose(self, sample: zenoh.Sample) -> None:
        try:
            msg = wire.decode(sample.payload.to_bytes(), wire.TruthPose)
            if msg.rig != self.rig or msg.camera != self.camera:
                raise WireError(f"truth of another camera: it names {msg.rig}/{msg.camera}")
        except WireError as exc:
            with self._cond:
                self.refused += 1
            self.problems(wire.problem_kind(exc), "bad truth pose: %s", exc)
            return
        with self._cond:
            self._latest = msg
            self.received += 1
            self._cond.notify_all()

    def latest(self) -> wire.TruthPose | None:
        with self._cond:
            return self._latest

    def row(self) -> tuple[float, float] | None:
        """(pose, truth seq) of the newest measurement, or None."""
        p = self.latest()
        return None if p is None else (p.pose, float(p.seq))

    def _after_now(self) -> wire.TruthPose | None:
        """The first measurement of a frame captured after now, waiting up to ``wait_s``: the
        newest one may predate the move (a camera's frame and its processing take tens of
        ms); None when none comes (the marker not seen)."""
        since = time.time_ns()
        deadline = time.monotonic() + self.wait_s
        with self._cond:
            while self._latest is None or self._latest.time_ns < since:
                left = deadline - time.monotonic()
                if left <= 0:
                    log.warning("no truth pose from camera %s within %.1f s", self.camera, self.wait_s)
                    return None
                self._cond.wait(left)
            return self._latest

    def settled_row(self) -> tuple[float, float] | None:
        """:meth:`row` of a frame captured after now (a class's frames are gathered: it holds still)."""
        p = self._after_now()
        return None if p is None else (p.pose, float(p.seq))

    def settled_pose(self) -> float | None:
        """The pose in a frame captured after now (the move has settled), or None."""
        p = self._after_now()
        return None if p is None else float(p.pose)

    def close(self) -> None:
        self._sub.undeclare()


Truth = WorldTruth | CameraTruth


def open_truth(session: zenoh.Session, rig: str, source: str, camera: str, wait_s: float = 1.0,
               ) -> tuple[Truth, WorldTruth | None]:
    """The rig's truth from ``source`` ("world" or "camera"), and with a camera the twin's
    world beside it (its ``latest()`` stays None on hardware) to score the camera against."""
    if source == "camera":
        return CameraTruth(session, rig, camera, wait_s=wait_s), WorldTruth(session, rig)
    return WorldTruth(session, rig), None
