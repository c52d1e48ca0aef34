"""What the live view knows about one rig: its Zenoh traffic reduced to a bounded snapshot.

:class:`ViewState` subscribes, read-only, to the rig's pin streams, its sensors' liveliness
tokens, the hub daemon's state, job status and servos, and the hub's token. The Zenoh callbacks
only decode, check names and keep the newest message (plus bounded running figures): they never
block, never call Zenoh and never wait for a browser. A poller thread asks each sensor for its
reference pins and its health over their queryables (a ``get`` must not run in a callback).

Everything is bounded whatever arrives: at most :data:`MAX_SENSORS` sensors (other names are
counted as strangers), fixed-length histories, and bad messages counted and logged once per
kind (:class:`inhand.common.logs.OncePerKind`), as in :mod:`inhand.hub.monitor`.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, TypeVar, cast

import numpy as np
import zenoh

from inhand.common import keys, wire
from inhand.common.errors import WireError
from inhand.common.logs import OncePerKind

log = logging.getLogger(__name__)

MAX_SENSORS = 16  # a rig has a handful; names beyond this are strangers, counted not shown
HISTORY = 300  # points of target/estimate and of servo positions kept for the page's plots
M = TypeVar("M", wire.HubState, wire.JobStatus, wire.ServoStates)

STALLED_S = 2.0  # a live token but no frame for this long: the page says "stalled"
REFERENCE_REFRESH_S = 15.0  # an agent may recalibrate: its reference is asked again this often


@dataclass
class SensorView:
    """One sensor as heard (mutated under the state's lock)."""

    name: str
    alive: bool | None = None  # None: no liveliness information yet
    frame: wire.PinFrame | None = None
    frames: int = 0  # accepted frames; the pump sends a frame when this changes
    drops: int = 0
    bad: int = 0
    restarts: int = 0
    last_seq: int | None = None
    last_frame_at: float | None = None  # monotonic
    arrivals: deque[float] = field(default_factory=lambda: deque(maxlen=256))
    latencies_ms: deque[float] = field(default_factory=lambda: deque(maxlen=256))
    reference: wire.Reference | None = None
    reference_at: float = 0.0
    reference_error: str = ""
    health: wire.SensorHealth | None = None
    health_error: str = ""

    def add(self, msg: wire.PinFrame, recv_ns: int, mono: float) -> None:
        if self.last_seq is not None:
            gap = msg.seq - self.last_seq - 1
            if gap > 0:
                self.drops += gap
            elif msg.seq <= self.last_seq:
                self.restarts += 1
        self.last_seq = msg.seq
        self.frame = msg
        self.frames += 1
        self.last_frame_at = mono
        self.arrivals.append(mono)
        self.latencies_ms.append((recv_ns - msg.capture_ns) / 1e6)

    def status(self, now: float) -> str:
        """live, stalled (token up, no recent frame), stopped (token gone) or waiting."""
        if self.alive is False:
            return "stopped"
        recent = self.last_frame_at is not None and now - self.last_frame_at <= STALLED_S
        if recent:
            return "live"
        return "stalled" if self.alive or self.last_frame_at is not None else "waiting"

    def summary(self, now: float, window_s: float = 2.0) -> dict[str, Any]:
        recent = [t for t in self.arrivals if now - t <= window_s]
        rate = (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) > 2 and recent[-1] > recent[0] else 0.0
        lat = np.array(self.latencies_ms) if self.latencies_ms else None
        h = self.health
        return {
            "sensor": self.name,
            "status": self.status(now),
            "alive": self.alive,
            "rate_hz": round(rate, 1),
            "latency_p50_ms": None if lat is None else round(float(np.percentile(lat, 50)), 2),
            "latency_p99_ms": None if lat is None else round(float(np.percentile(lat, 99)), 2),
            "frames": self.frames,
            "drops": self.drops,
            "bad": self.bad,
            "restarts": self.restarts,
            "pins": 0 if self.frame is None else int(self.frame.pins.shape[0]),
            "seen": 0 if self.frame is None else int(np.count_nonzero(self.frame.seen)),
            "reference": self.reference is not None,
            "reference_error": self.reference_error,
            "health": None if h is None else {
                "camera": h.camera, "fps": round(h.fps, 1), "proc_ms_mean": round(h.proc_ms_mean, 2),
                "proc_ms_p99": round(h.proc_ms_p99, 2), "pins_seen": h.pins_seen, "pins_total": h.pins_total,
                "frames": h.frames, "drops": h.drops, "reconnects": h.reconnects,
                "uptime_s": round(h.uptime_s, 1), "message": h.message,
            },
            "health_error": self.health_error,
        }


def _points(pins: np.ndarray) -> list[float]:
    """(N, 2) px as a flat list rounded to 0.1 px: what the page draws (a third of the JSON)."""
    return np.round(pins.astype(np.float64).ravel(), 1).tolist()  # type: ignore[no-any-return]


def _opt(x: float | None, nd: int = 3) -> float | None:
    return None if x is None else round(float(x), nd)


class ViewState:
    """The rig's traffic on ``session``, read by the page's pump (:mod:`inhand.hub.view.pump`).

    ``poll_s``: how often each sensor's health is asked (and a missing reference). :meth:`close`
    undeclares everything and stops the poller (the caller closes the session).
    """

    def __init__(self, session: zenoh.Session, rig: str, *, poll_s: float = 1.0, query_timeout_s: float = 1.0) -> None:
        self.rig = keys.check_name(rig, "rig")
        self.session = session
        self.poll_s = poll_s
        self.query_timeout_s = query_timeout_s
        self.problems = OncePerKind(log)
        self.strangers = 0  # frames or tokens of sensors beyond MAX_SENSORS
        self.hub_bad = 0
        self._lock = threading.Lock()
        self._sensors: dict[str, SensorView] = {}
        self.hub_alive: bool | None = None
        self.hub_state: wire.HubState | None = None
        self.job: wire.JobStatus | None = None
        self.servos: wire.ServoStates | None = None
        self.hub_version = 0  # bumped on every hub message: the pump sends "hub" when it changes
        self._track: deque[tuple[float, int, float | None, float | None]] = deque(maxlen=HISTORY)
        self._track_job = ""
        self._servo_track: deque[tuple[float, list[float], list[float]]] = deque(maxlen=HISTORY)
        self._stop = threading.Event()
        self._subs: list[Any] = []
        live = session.liveliness()
        self._subs = [
            session.declare_subscriber(keys.all_pins(self.rig), self._on_pins),
            live.declare_subscriber(keys.all_sensor_tokens(self.rig), self._on_token, history=True),
            live.declare_subscriber(keys.hub_token(self.rig), self._on_hub_token, history=True),
            session.declare_subscriber(keys.hub_state(self.rig), self._on_hub_state),
            session.declare_subscriber(keys.hub_job_status(self.rig), self._on_job),
            session.declare_subscriber(keys.hub_servos(self.rig), self._on_servos),
        ]
        self._poller = threading.Thread(target=self._poll, name="view-poll", daemon=True)
        self._poller.start()

    # ------------------------------------------------------------------ callbacks (Zenoh threads)
    def _sensor(self, name: str) -> SensorView | None:
        """The sensor's record, made on first sight; None for a stranger (bad name, table full)."""
        sv = self._sensors.get(name)
        if sv is None:
            if not keys.is_name(name) or len(self._sensors) >= MAX_SENSORS:
                self.strangers += 1
                return None
            sv = self._sensors[name] = SensorView(name)
        return sv

    def _bad_sensor_message(self, sensor: str, key: str, exc: WireError) -> None:
        with self._lock:
            sv = self._sensors.get(sensor)
            if sv is not None:
                sv.bad += 1
            else:
                self.strangers += 1
        self.problems(wire.problem_kind(exc), "bad message on %s: %s", key, exc)

    def _on_pins(self, sample: zenoh.Sample) -> None:
        recv_ns, mono = time.time_ns(), time.monotonic()
        key = str(sample.key_expr)
        names = keys.rig_sensor_of(key)
        sensor = names[1] if names else "?"
        try:
            msg = wire.decode(sample.payload.to_bytes(), wire.PinFrame)
            if msg.sensor != sensor or msg.rig != self.rig:
                raise WireError(f"frame of another rig or sensor: it names {msg.rig}/{msg.sensor}")
        except WireError as exc:
            self._bad_sensor_message(sensor, key, exc)
            return
        with self._lock:
            sv = self._sensor(sensor)
            if sv is not None:
                sv.add(msg, recv_ns, mono)

    def _on_token(self, sample: zenoh.Sample) -> None:
        names = keys.rig_sensor_of(str(sample.key_expr))
        if names is None or names[0] != self.rig:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            sv = self._sensor(names[1])
            if sv is None:
                return
            changed = sv.alive != alive
            sv.alive = alive
            if alive:
                sv.reference_at = 0.0  # a restarted agent may have a new reference: ask again
        if changed and len(self._sensors) <= MAX_SENSORS // 2:
            log.info("sensor %s %s", names[1], "up" if alive else "gone")

    def _on_hub_token(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.hub_alive = sample.kind == zenoh.SampleKind.PUT
            self.hub_version += 1

    def _hub_message(self, sample: zenoh.Sample, cls: type[M]) -> M | None:
        try:
            msg = wire.decode(sample.payload.to_bytes(), cls)
            if msg.rig != self.rig:
                raise WireError(f"{cls.KIND} of another rig: it names {msg.rig}")
        except WireError as exc:
            with self._lock:
                self.hub_bad += 1
            self.problems(wire.problem_kind(exc), "bad message on %s: %s", str(sample.key_expr), exc)
            return None
        return msg

    def _on_hub_state(self, sample: zenoh.Sample) -> None:
        msg = self._hub_message(sample, wire.HubState)
        if msg is None:
            return
        with self._lock:
            self.hub_state = msg
            self.hub_version += 1
            if msg.job != self._track_job:  # a new job's plot starts empty
                self._track.clear()
                self._track_job = msg.job
            if msg.target is not None or msg.estimate is not None:
                point = (msg.time_ns / 1e9, msg.epoch, msg.target, msg.estimate)
                last = self._track[-1] if self._track else None
                # one point per decision: the daemon republishes its belief at its rate and on
                # every epoch, and a decision sets a new target (the next one)
                if last is None or last[2:] != point[2:]:
                    self._track.append(point)

    def _on_job(self, sample: zenoh.Sample) -> None:
        msg = self._hub_message(sample, wire.JobStatus)
        if msg is None or not msg.job_id:  # a refusal or "idle" is about no job
            return
        with self._lock:
            self.job = msg
            self.hub_version += 1

    def _on_servos(self, sample: zenoh.Sample) -> None:
        msg = self._hub_message(sample, wire.ServoStates)
        if msg is None:
            return
        with self._lock:
            self.servos = msg
            self.hub_version += 1
            t = msg.time_ns / 1e9
            if msg.fresh and (not self._servo_track or self._servo_track[-1][0] != t):
                self._servo_track.append((t, np.round(msg.norm.astype(np.float64), 4).tolist(),
                                          np.round(msg.load.astype(np.float64), 4).tolist()))

    # ------------------------------------------------------------------ queryables (poller thread)
    def _poll(self) -> None:
        while not self._stop.wait(self.poll_s):
            with self._lock:
                now = time.monotonic()
                todo = [(s.name, s.reference is None or now - s.reference_at > REFERENCE_REFRESH_S)
                        for s in self._sensors.values() if s.alive is not False]
            for name, want_reference in todo:
                if self._stop.is_set():
                    return
                if want_reference:
                    self._ask(name, keys.reference(self.rig, name), wire.Reference)
                self._ask(name, keys.health(self.rig, name), wire.SensorHealth)

    def _ask(self, sensor: str, key: str, cls: type[wire.Reference] | type[wire.SensorHealth]) -> None:
        got: wire.Reference | wire.SensorHealth | None = None
        error = "no reply"
        try:
            for reply in self.session.get(key, timeout=self.query_timeout_s):
                if reply.ok is None:
                    if reply.err is not None:
                        error = reply.err.payload.to_string()[:200]
                    continue
                try:
                    msg = cast("wire.Reference | wire.SensorHealth", wire.decode(reply.ok.payload.to_bytes(), cls))
                except WireError as exc:
                    error = f"bad reply: {exc}"[:200]
                    self.problems(wire.problem_kind(exc), "bad %s reply from %s: %s", cls.KIND, sensor, exc)
                    continue
                if msg.rig == self.rig and msg.sensor == sensor:
                    got = msg
        except Exception as exc:  # the session closing under us, or a transport error: try later
            error = f"query failed: {exc}"[:200]
        with self._lock:
            sv = self._sensors.get(sensor)
            if sv is None:
                return
            if cls is wire.Reference:
                if got is not None:
                    sv.reference, sv.reference_at, sv.reference_error = got, time.monotonic(), ""  # type: ignore[assignment]
                else:
                    sv.reference_error = error
            elif got is not None:
                sv.health, sv.health_error = got, ""  # type: ignore[assignment]
            else:
                sv.health_error = error

    # ------------------------------------------------------------------ reading (the pump's thread)
    def sensor_names(self) -> list[str]:
        with self._lock:
            return sorted(self._sensors)

    def frame_count(self, sensor: str) -> int:
        with self._lock:
            sv = self._sensors.get(sensor)
            return 0 if sv is None else sv.frames

    def frame(self, sensor: str) -> dict[str, Any] | None:
        """The newest frame of ``sensor`` as the page draws it, or None."""
        with self._lock:
            sv = self._sensors.get(sensor)
            f = None if sv is None else sv.frame
            n = 0 if sv is None else sv.frames
        if f is None:
            return None
        return {"sensor": sensor, "seq": f.seq, "epoch": f.epoch, "n": n, "width": f.width, "height": f.height,
                "capture_ns": f.capture_ns, "pins": _points(f.pins), "seen": f.seen.astype(np.int8).tolist()}

    def reference_at(self, sensor: str) -> float:
        """When ``sensor``'s reference was fetched (0: not yet): cheap, for change checks."""
        with self._lock:
            sv = self._sensors.get(sensor)
            return 0.0 if sv is None or sv.reference is None else sv.reference_at

    def reference(self, sensor: str) -> tuple[float, dict[str, Any] | None]:
        """(when fetched, the reference as the page draws it) of ``sensor``."""
        with self._lock:
            sv = self._sensors.get(sensor)
            ref = None if sv is None else sv.reference
            at = 0.0 if sv is None else sv.reference_at
        if ref is None:
            return at, None
        return at, {"sensor": sensor, "width": ref.width, "height": ref.height, "frames": ref.frames,
                    "pins": _points(ref.pins)}

    def sensors(self) -> dict[str, Any]:
        now = time.monotonic()
        with self._lock:
            rows = [self._sensors[s].summary(now) for s in sorted(self._sensors)]
            return {"rig": self.rig, "sensors": rows, "strangers": self.strangers,
                    "problems": dict(self.problems.counts)}

    def hub(self) -> dict[str, Any]:
        with self._lock:
            st, job, sv = self.hub_state, self.job, self.servos
            track = list(self._track)
            servo_track = list(self._servo_track)
            alive, bad = self.hub_alive, self.hub_bad
        out: dict[str, Any] = {"rig": self.rig, "alive": alive, "bad": bad, "state": None, "job": None,
                               "servos": None}
        if st is not None:
            out["state"] = {
                "state": st.state, "epoch": st.epoch, "job": st.job, "units": st.units,
                "posterior": np.round(st.posterior.astype(np.float64), 5).tolist(),
                "estimate": _opt(st.estimate), "target": _opt(st.target), "sensors": st.sensors,
                "progress": round(st.progress, 4), "message": st.message, "time_ns": st.time_ns,
                "track": [{"t": round(t, 3), "epoch": e, "target": _opt(tg), "estimate": _opt(es)}
                          for t, e, tg, es in track],
            }
        if job is not None:
            out["job"] = {"job_id": job.job_id, "kind": job.kind, "state": job.state,
                          "progress": round(job.progress, 4), "done": job.done, "total": job.total,
                          "message": job.message, "queued": job.queued, "out": job.out}
        if sv is not None:
            out["servos"] = {
                "hand": sv.hand, "fresh": sv.fresh, "grasped": sv.grasped, "faulted": sv.faulted,
                "class_position": _opt(sv.class_position), "measured_class": _opt(sv.measured_class),
                "time_ns": sv.time_ns,
                "servos": [{"role": r, "position": round(float(p), 1), "norm": round(float(n), 4),
                            "load": round(float(ld), 4), "ok": bool(ok), "error": sv.errors[i] if sv.errors else ""}
                           for i, (r, p, n, ld, ok) in enumerate(zip(sv.roles, sv.position, sv.norm, sv.load, sv.ok,
                                                                       strict=True))],
                "track": [{"t": round(t, 3), "norm": n, "load": ld} for t, n, ld in servo_track],
            }
        return out

    def close(self) -> None:
        self._stop.set()
        for s in self._subs:
            try:
                s.undeclare()
            except Exception as exc:  # the session may already be closing
                log.debug("undeclare: %s", exc)
        self._subs.clear()
        self._poller.join(self.query_timeout_s + 2.0)
