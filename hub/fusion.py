"""Sensor fusion on the hub: every sensor of a rig, their liveliness, and per-move gathers.

After a move has settled the hub publishes a new :class:`~inhand.common.wire.Epoch`; every edge stamps
its frames with the latest epoch it saw, so frames stamped ``E`` were captured after move ``E``
settled, whatever the machines' clocks say. :meth:`SensorFusion.gather` then waits for ``K``
such frames from each sensor and returns them stacked; a sensor that is gone or too slow ends
the gather with a :class:`GatherError` naming it and what arrived.

Threading: Zenoh callbacks only decode and append under a lock (they never block); the
thread calling :meth:`gather` waits on a condition variable.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import zenoh

from inhand.common import keys, wire
from inhand.common.errors import InhandError, WireError
from inhand.common.logs import OncePerKind

log = logging.getLogger(__name__)


class GatherError(InhandError, TimeoutError):
    """Not every sensor delivered K frames of the current epoch in time."""

    def __init__(self, message: str, missing: Sequence[str], arrived: dict[str, int]) -> None:
        super().__init__(message)
        self.missing = tuple(missing)
        self.arrived = dict(arrived)


class SensorLostError(InhandError, ConnectionError):
    """A sensor's liveliness token disappeared (agent stopped, crashed or cut off)."""

    def __init__(self, sensor: str, detail: str = "") -> None:
        super().__init__(
            f"sensor {sensor!r} is gone (its liveliness token disappeared): check its Pi, "
            "its network link and `systemctl status inhand-edge` there" + detail
        )
        self.sensor = sensor


@dataclass(frozen=True)
class Gathered:
    """K frames per sensor, all captured after one move settled.

    ``pins[s]``: (K, N_s, 2) float32 px; ``seen[s]``: (K, N_s) bool; ``capture_ns[s]``: (K,)
    int64 edge clock; ``seqs[s]``: (K,) int64.
    """

    epoch: int
    pins: dict[str, np.ndarray]
    seen: dict[str, np.ndarray]
    capture_ns: dict[str, np.ndarray]
    seqs: dict[str, np.ndarray]


class SensorFusion:
    """Subscribes to the pin streams and liveliness of ``sensors`` of ``rig``; publishes epochs.

    One instance per hub process and rig, on the process's one Zenoh session.
    ``on_liveliness(sensor, alive)`` is called from a Zenoh thread: keep it short.
    """

    def __init__(
        self,
        session: zenoh.Session,
        rig: str,
        sensors: Sequence[str],
        *,
        buffer: int = 256,
        on_liveliness: Callable[[str, bool], None] | None = None,
    ) -> None:
        if not sensors:
            raise ValueError("a rig needs at least one sensor")
        self.rig = keys.check_name(rig, "rig")
        self.sensors = tuple(keys.check_name(s, "sensor") for s in sensors)
        self._session = session
        self._cond = threading.Condition()
        self._frames: dict[str, deque[wire.PinFrame]] = {s: deque(maxlen=buffer) for s in self.sensors}
        self.alive: dict[str, bool | None] = dict.fromkeys(self.sensors)
        self.lost_at: dict[str, float] = {}
        self.received: dict[str, int] = dict.fromkeys(self.sensors, 0)
        self.bad: dict[str, int] = dict.fromkeys(self.sensors, 0)
        self.problems = OncePerKind(log)
        self._on_liveliness = on_liveliness
        # called with every completed gather, in the gathering thread (a recording)
        self._taps: list[Callable[[Gathered], None]] = []
        self.epoch = 0
        self._epoch_pub = session.declare_publisher(
            keys.hub_epoch(rig), congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.INTERACTIVE_HIGH, express=True,
        )
        self._subs = [
            session.declare_subscriber(keys.pins(rig, s), self._make_cb(s)) for s in self.sensors
        ]
        self._subs.append(
            session.liveliness().declare_subscriber(
                keys.all_sensor_tokens(rig), self._on_token, history=True
            )
        )

    # -------------------------------------------------------------- callbacks (Zenoh threads)
    def _make_cb(self, sensor: str) -> Callable[[zenoh.Sample], None]:
        def on_pins(sample: zenoh.Sample) -> None:
            try:
                msg = wire.decode(sample.payload.to_bytes(), wire.PinFrame)
                if msg.sensor != sensor or msg.rig != self.rig:
                    raise WireError(f"frame of another rig or sensor: it names {msg.rig}/{msg.sensor}")
            except WireError as exc:
                with self._cond:
                    self.bad[sensor] += 1
                self.problems(wire.problem_kind(exc), "dropping bad frame from %s: %s", sensor, exc)
                return
            with self._cond:
                self._frames[sensor].append(msg)
                self.received[sensor] += 1
                self._cond.notify_all()

        return on_pins

    def _on_token(self, sample: zenoh.Sample) -> None:
        sensor = keys.sensor_of(str(sample.key_expr))
        if sensor not in self.alive or str(sample.key_expr) != keys.sensor_token(self.rig, sensor):
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._cond:
            self.alive[sensor] = alive
            if alive:
                self.lost_at.pop(sensor, None)
            else:
                self.lost_at[sensor] = time.monotonic()
            self._cond.notify_all()
        log.log(logging.INFO if alive else logging.WARNING, "sensor %s %s", sensor,
                "is up" if alive else "is GONE")
        if self._on_liveliness is not None:
            self._on_liveliness(sensor, alive)

    # -------------------------------------------------------------- hub thread API
    def wait_alive(self, timeout: float, on_wait: Callable[[], None] | None = None) -> None:
        """Block until every sensor's liveliness token is present, or raise GatherError.

        ``on_wait`` is called at least every 0.2 s while waiting (feed a watchdog; it may
        raise to give up early, e.g. when the job is cancelled).
        """
        t_end = time.monotonic() + timeout
        with self._cond:
            while not all(self.alive.values()):
                if on_wait is not None:
                    self._cond.release()  # a callback that talks to the servos must not hold the lock
                    try:
                        on_wait()
                    finally:
                        self._cond.acquire()
                    if all(self.alive.values()):
                        break
                left = t_end - time.monotonic()
                if left <= 0:
                    missing = [s for s, a in self.alive.items() if not a]
                    raise GatherError(
                        f"sensor(s) {', '.join(missing)} not online after {timeout:.1f} s: start "
                        "their edge agents (inhand-edge run) and check --connect endpoints",
                        missing, dict(self.received),
                    )
                self._cond.wait(left if on_wait is None else min(left, 0.2))

    def publish_epoch(self, move: float = 0.0, note: str = "") -> int:
        """Announce that a move has settled; returns the new epoch number."""
        with self._cond:
            self.epoch += 1
            epoch = self.epoch
        self._epoch_pub.put(wire.encode(wire.Epoch(
            rig=self.rig, epoch=epoch, time_ns=time.time_ns(), move=move, note=note)))
        return epoch

    def gather(self, k: int, timeout: float, epoch: int | None = None,
               on_wait: Callable[[], None] | None = None) -> Gathered:
        """The first ``k`` frames of each sensor stamped with ``epoch`` (default: the current).

        ``on_wait`` is called at least every 0.2 s while waiting (e.g. to feed the gripper's
        watchdog: the loop is alive, only waiting for its sensors). Raises :class:`SensorLostError`
        if a sensor's token disappears while waiting and :class:`GatherError` naming the slow
        sensors and what arrived on timeout.
        """
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        epoch = self.epoch if epoch is None else epoch
        t_end = time.monotonic() + timeout
        with self._cond:
            while True:
                for s in self.sensors:
                    if self.alive[s] is False:
                        raise SensorLostError(s)
                got = {s: [f for f in self._frames[s] if f.epoch == epoch][:k] for s in self.sensors}
                if all(len(v) == k for v in got.values()):
                    break
                left = t_end - time.monotonic()
                if left <= 0:
                    missing = [s for s, v in got.items() if len(v) < k]
                    counts = {s: len(v) for s, v in got.items()}
                    newest = {s: (self._frames[s][-1].epoch if self._frames[s] else None) for s in missing}
                    raise GatherError(
                        f"gather of epoch {epoch} timed out after {timeout:.2f} s: "
                        + ", ".join(f"{s} sent {counts[s]}/{k} frames (newest epoch seen "
                                    f"{newest[s]})" for s in missing),
                        missing, counts,
                    )
                self._cond.wait(min(left, 0.2))
                if on_wait is not None:
                    on_wait()
        out = Gathered(
            epoch=epoch,
            pins={s: np.stack([f.pins for f in v]) for s, v in got.items()},
            seen={s: np.stack([f.seen.astype(bool) for f in v]) for s, v in got.items()},
            capture_ns={s: np.array([f.capture_ns for f in v], np.int64) for s, v in got.items()},
            seqs={s: np.array([f.seq for f in v], np.int64) for s, v in got.items()},
        )
        for tap in list(self._taps):
            tap(out)
        return out

    def add_gather_tap(self, tap: Callable[[Gathered], None]) -> Callable[[], None]:
        """Call ``tap(gathered)`` after every gather (in the gathering thread, which it must not
        hold up for long: a recording writes the frames); returns the function that removes it."""
        self._taps.append(tap)
        return lambda: self._taps.remove(tap) if tap in self._taps else None

    def watch_previews(self, on_preview: Callable[[str, bytes, int], None]) -> Callable[[], None]:
        """Subscribe to every sensor's camera preview (JPEG bytes, ``keys.preview``) on this
        fusion's session: ``on_preview(sensor, jpeg, stamp_ns)`` from a Zenoh thread (keep it
        short); ``stamp_ns`` is the frame's capture time the agent attached
        (:func:`inhand.common.wire.capture_stamp`), else the time it arrived here. Returns the
        function that undeclares the subscribers."""
        def make(sensor: str) -> Callable[[zenoh.Sample], None]:
            def cb(sample: zenoh.Sample) -> None:
                att = sample.attachment
                stamp = wire.stamp_of(None if att is None else att.to_bytes())
                on_preview(sensor, sample.payload.to_bytes(), time.time_ns() if stamp is None else stamp)
            return cb

        subs = [self._session.declare_subscriber(keys.preview(self.rig, s), make(s)) for s in self.sensors]

        def close() -> None:
            while subs:
                subs.pop().undeclare()
        return close

    def latest(self, sensor: str) -> wire.PinFrame | None:
        with self._cond:
            q = self._frames[sensor]
            return q[-1] if q else None

    def fetch_references(self, timeout: float = 5.0) -> dict[str, wire.Reference]:
        """Ask every sensor's agent for its reference (rest) pins over its queryable.

        An agent that calibrates at start answers "no reference yet" for its first frames,
        so sensors still missing are asked again until ``timeout``.
        """
        out: dict[str, wire.Reference] = {}
        last_err: dict[str, str] = {}
        t_end = time.monotonic() + timeout
        while True:
            for s in [s for s in self.sensors if s not in out]:
                left = max(0.1, min(2.0, t_end - time.monotonic()))
                for reply in self._session.get(keys.reference(self.rig, s), timeout=left):
                    if reply.ok is None:
                        if reply.err is not None:
                            last_err[s] = reply.err.payload.to_string()[:200]
                        continue
                    try:
                        ref = wire.decode(reply.ok.payload.to_bytes(), wire.Reference)
                    except WireError as exc:
                        self.problems("bad reference", "bad reference reply from %s: %s", s, exc)
                        continue
                    if ref.sensor == s and ref.rig == self.rig:
                        out[s] = ref
            missing = [s for s in self.sensors if s not in out]
            if not missing:
                return out
            if time.monotonic() >= t_end:
                why = "; ".join(f"{s}: {last_err[s]}" for s in missing if s in last_err)
                raise GatherError(
                    f"no reference pins from {', '.join(missing)} within {timeout:.1f} s"
                    + (f" ({why})" if why else ": is the agent running and calibrated "
                       "(inhand-edge calibrate)?"),
                    missing, {},
                )
            time.sleep(0.2)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._subs.clear()
        self._epoch_pub.undeclare()
