"""Ground truth from the digital twin's world, for evaluation only (never for perception).

On hardware nothing publishes it and :meth:`WorldTruth.latest` stays None: collect and
manipulate then record nominal class locations only, as the papers' rigs did.
"""

from __future__ import annotations

import logging
import threading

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
