"""The edge agent: capture -> detect -> track -> PinFrame on Zenoh, at the camera's rate.

One agent serves one sensor. On its one Zenoh session it declares:

- ``keys.pins``: the PinFrame stream (congestion control DROP, priority DATA_HIGH, express:
  a late frame is worth less than the next one, and nothing may queue behind it);
- ``keys.sensor_token``: a liveliness token, up while the agent runs;
- ``keys.health``: a queryable answering :class:`inhand.common.wire.SensorHealth` (fps, processing
  time, pins seen, camera state, drops, reconnects), also put every ``health_period_s`` and
  at once when the camera state changes;
- ``keys.reference``: a queryable answering the rest pins (:class:`inhand.common.wire.Reference`);
  an error reply while the agent is still calibrating;
- ``keys.preview``: a JPEG with the pins drawn, at most 2 Hz, encoded off the frame path;
- a subscriber to ``keys.hub_epoch``: each frame is stamped with the newest epoch received
  *before the frame was captured*, so a frame stamped E was captured after move E settled.

When the camera fails the source is closed and reopened with exponential backoff; health
says "lost"/"reconnecting" meanwhile. A frame is published only if it is newer than the last
one published and younger than ``max_frame_age_s`` (checked here as well as in the source),
so no stale frame is ever published as fresh. SIGTERM/SIGINT stop the loop; the token,
queryables and publishers are undeclared and the session closed within a bound.

Zenoh callbacks only decode an epoch or queue a query; queries are answered by one service
thread. The frame loop allocates only what the detector, tracker and message need.

Run it::

    inhand-edge run --config deploy/rigs/gr2/edge-left.toml
"""

from __future__ import annotations

import argparse
import logging
import queue
import threading
import time
from typing import Any, Protocol

import cv2
import numpy as np
import zenoh

from inhand.common import keys
from inhand.common.errors import WireError
from inhand.common.logs import OncePerKind
from inhand.common.session import (
    StopFlag,
    ZenohOptions,
    add_zenoh_arguments,
    make_config,
    open_session,
)
from inhand.common.wire import Epoch, PinFrame, Reference, SensorHealth, capture_stamp, decode, encode
from inhand.edge.calibrate import read_reference_file
from inhand.edge.config import EdgeConfig, load_edge_config
from inhand.edge.detect import PinDetector
from inhand.edge.sources import (
    EndOfStream,
    Frame,
    FrameSource,
    FrameTimeout,
    SourceError,
    StaleFrameError,
    make_source,
)
from inhand.edge.track import PinTracker, ReferencePinsError, reference_from_frames

log = logging.getLogger(__name__)

__all__ = ["AgentStats", "Backoff", "EdgeAgent", "epoch_at", "load_initial_reference", "run_agent"]

EPOCH_HISTORY = 8
FPS_WINDOW_S = 2.0
READ_SLICE_S = 0.25  # longest wait in one read: bounds the reaction to SIGTERM


class Stopper(Protocol):
    def is_set(self) -> bool: ...
    def wait(self, timeout: float | None = None) -> bool: ...


# ----------------------------------------------------------------------------- small parts
class Backoff:
    """Exponential backoff: ``next()`` gives ``lo, 2 lo, 4 lo, ...`` capped at ``hi`` (s)."""

    def __init__(self, lo: float, hi: float) -> None:
        self.lo, self.hi = lo, hi
        self._next = lo

    def next(self) -> float:
        d = self._next
        self._next = min(self._next * 2.0, self.hi)
        return d

    def reset(self) -> None:
        self._next = self.lo


def epoch_at(history: tuple[tuple[int, int], ...], floor: int, capture_ns: int) -> int:
    """The epoch to stamp a frame captured at ``capture_ns`` with.

    ``history``: ``(epoch, received_ns)`` newest first. The newest epoch received at or
    before the capture; ``floor`` (the epoch before the oldest kept) when none was.
    """
    for epoch, received_ns in history:
        if received_ns <= capture_ns:
            return epoch
    return floor


class AgentStats:
    """What the frame loop counts and the health thread reports.

    The loop writes, the service thread reads, without a lock: a health record may mix two
    consecutive frames' values, which monitoring tolerates; the loop never waits.
    """

    RING = 256

    def __init__(self) -> None:
        self.started = time.monotonic()
        self.proc_ms = np.zeros(self.RING)
        self.times = np.full(self.RING, -np.inf)  # monotonic s of the last published frames
        self.frames = 0  # published
        self.drops = 0  # stale, out of order, failed to publish or to process
        self.skipped = 0  # over [publish] max_rate_hz, on purpose
        self.reconnects = 0
        self.pins_seen = 0
        self.pins_total = 0
        self.camera = "starting"
        self.message = ""

    def record(self, t: float, proc_ms: float, seen: int) -> None:
        i = self.frames % self.RING
        self.times[i] = t
        self.proc_ms[i] = proc_ms
        self.pins_seen = seen
        self.frames += 1

    def rates(self, now: float) -> tuple[float, float, float]:
        """(fps over the last FPS_WINDOW_S, mean and p99 processing time ms of the last frames)."""
        n = min(self.frames, self.RING)
        if n == 0:
            return 0.0, 0.0, 0.0
        times = self.times.copy()
        proc = self.proc_ms[:n].copy()
        recent = int(np.count_nonzero(times > now - FPS_WINDOW_S))
        window = min(FPS_WINDOW_S, max(now - self.started, 1e-3))
        if recent == self.RING:  # faster than the ring holds: use its span
            fps = (self.RING - 1) / max(float(times.max() - times.min()), 1e-9)
        else:
            fps = recent / window
        return fps, float(proc.mean()), float(np.percentile(proc, 99))


class PreviewPublisher:
    """JPEG previews with the pins drawn, at most ``hz``, encoded in their own thread.

    The frame loop calls :meth:`offer` (a copy of the frame when one is due and the encoder
    is idle, nothing otherwise), so encoding never delays a PinFrame.
    """

    def __init__(self, session: zenoh.Session, key: str, hz: float, quality: int) -> None:
        self.period = 1.0 / hz
        self.quality = quality
        self._pub = session.declare_publisher(
            key, encoding=zenoh.Encoding.IMAGE_JPEG, congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.BACKGROUND,
        )
        self._next = 0.0
        self._image: np.ndarray | None = None
        self._pins = np.zeros((0, 2), np.float32)
        self._seen, self._capture_ns = np.zeros(0, bool), 0
        self._ready = threading.Event()
        self._busy = False
        self._stop = False
        self.sent = 0
        self._thread = threading.Thread(target=self._run, name="preview", daemon=True)
        self._thread.start()

    def offer(self, now: float, image: np.ndarray, pins: np.ndarray, seen: np.ndarray, capture_ns: int = 0) -> None:
        if now < self._next or self._busy:
            return
        self._next = now + self.period
        if self._image is None or self._image.shape != image.shape:
            self._image = np.empty_like(image)
        np.copyto(self._image, image)
        self._pins, self._seen, self._capture_ns = pins.copy(), seen.copy(), capture_ns
        self._busy = True
        self._ready.set()

    def _run(self) -> None:
        while True:
            self._ready.wait()
            self._ready.clear()
            if self._stop:
                return
            try:
                if self._image is not None:
                    self._pub.put(self.render(self._image, self._pins, self._seen, self.quality),
                                  attachment=capture_stamp(self._capture_ns or time.time_ns()))
                    self.sent += 1
            except Exception as exc:  # a preview must never take the agent down
                log.debug("preview failed: %s", exc)
            finally:
                self._busy = False

    @staticmethod
    def render(image: np.ndarray, pins: np.ndarray, seen: np.ndarray, quality: int) -> bytes:
        """JPEG bytes of ``image`` with seen pins (N, 2) px in green, unseen in red."""
        bgr = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
        for (x, y), ok in zip(pins, seen, strict=True):
            cv2.circle(bgr, (int(round(x)), int(round(y))), 3, (0, 200, 0) if ok else (0, 0, 255), 1,
                       cv2.LINE_AA)
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        return buf.tobytes()

    def close(self) -> None:
        self._stop = True
        self._ready.set()
        self._thread.join(timeout=2.0)
        self._pub.undeclare()


_PUT_HEALTH = object()
_STOP = object()


# ----------------------------------------------------------------------------- the agent
class EdgeAgent:
    """One sensor's agent on an open session, reading an unopened ``source``.

    ``run()`` declares everything, loops until ``stop`` is set (or a replay ends) and
    undeclares; it returns 0. ``reference``: the rest pins, else ``cfg.reference_file`` is
    loaded, else the first ``cfg.calibrate.frames`` frames are used (when allowed).
    Tests run it in a thread with any :class:`FrameSource` and a ``threading.Event``.
    """

    def __init__(self, cfg: EdgeConfig, session: zenoh.Session, source: FrameSource, *,
                 stop: Stopper | None = None, reference: Reference | None = None) -> None:
        self.cfg = cfg
        self.session = session
        self.source = source
        self.stop: Stopper = stop if stop is not None else threading.Event()
        self.rig, self.sensor = cfg.rig, cfg.sensor
        self.stats = AgentStats()
        self.detector = PinDetector(cfg.detect)
        self.reference: Reference | None = None
        self.tracker: PinTracker | None = None
        self._calib: list[np.ndarray] | None = None
        self._bad = OncePerKind(log)
        self._frame_errors = 0
        self._problem = ""  # the camera problem last logged
        self._epochs: tuple[tuple[tuple[int, int], ...], int] = ((), 0)
        self._queries: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._seq = 0
        self._last_capture_ns = -1
        self._last_pub_t = -np.inf
        self._max_age_ns = int(cfg.max_frame_age_s * 1e9)
        self._min_period = 1.0 / cfg.publish.max_rate_hz if cfg.publish.max_rate_hz else 0.0
        ref = reference if reference is not None else load_initial_reference(cfg)
        if ref is not None:
            self._use_reference(ref)
        else:
            self._calib = []

    # ------------------------------------------------------------------ lifecycle
    def run(self) -> int:
        cfg = self.cfg
        s = self.session
        epoch_sub = s.declare_subscriber(keys.hub_epoch(self.rig), self._on_epoch)
        self._pins_pub = s.declare_publisher(
            keys.pins(self.rig, self.sensor), congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.DATA_HIGH, express=True,
        )
        self._health_pub = s.declare_publisher(
            keys.health(self.rig, self.sensor), congestion_control=zenoh.CongestionControl.DROP,
        )
        health_q = s.declare_queryable(keys.health(self.rig, self.sensor),
                                       lambda q: self._queries.put(("health", q)))
        ref_q = s.declare_queryable(keys.reference(self.rig, self.sensor),
                                    lambda q: self._queries.put(("reference", q)))
        service = threading.Thread(target=self._serve, name="edge-queries", daemon=True)
        service.start()
        # Liveliness last: a hub that sees the token (e.g. resuming after this agent restarted)
        # at once asks for the reference and announces an epoch; both must find us listening.
        token = s.liveliness().declare_token(keys.sensor_token(self.rig, self.sensor))
        preview = (PreviewPublisher(s, keys.preview(self.rig, self.sensor), cfg.publish.preview_hz,
                                    cfg.publish.jpeg_quality) if cfg.publish.preview_hz > 0 else None)
        self._preview = preview
        log.info("agent %s/%s: %s; publishing on %s", self.rig, self.sensor, self.source.describe(),
                 keys.pins(self.rig, self.sensor))
        try:
            self._loop()
        finally:
            self.source.close()
            self._set_camera("stopped", "agent stopped")
            self._queries.put(_STOP)
            service.join(timeout=2.0)  # it puts the final "stopped" health first
            for decl in (token, ref_q, health_q, epoch_sub):
                _undeclare(decl)
            if preview is not None:
                preview.close()
            _undeclare(self._pins_pub)
            _undeclare(self._health_pub)
            self._drain_queries()
            log.info("agent %s/%s: stopped after %d frames (%d dropped, %d reconnects)",
                     self.rig, self.sensor, self.stats.frames, self.drops, self.stats.reconnects)
        return 0

    def _loop(self) -> None:
        cfg = self.cfg
        backoff = Backoff(cfg.reconnect.backoff_min_s, cfg.reconnect.backoff_max_s)
        last_frame = time.monotonic()
        lost = False
        while not self.stop.is_set():
            if not self.source.is_open:
                try:
                    self.source.open()
                except SourceError as exc:
                    self._set_camera("reconnecting" if lost else "lost", str(exc))
                    lost = True
                    self._wait(backoff.next())
                    continue
                last_frame = time.monotonic()
            try:
                frame = self.source.read(timeout=min(READ_SLICE_S, cfg.frame_timeout_s),
                                         max_age=cfg.max_frame_age_s)
            except StaleFrameError:
                continue  # counted by the source
            except FrameTimeout as exc:
                if time.monotonic() - last_frame < cfg.frame_timeout_s:
                    continue
                self._lose(f"no frame for {cfg.frame_timeout_s:g} s: {exc}", backoff)
                lost = True
                continue
            except EndOfStream as exc:
                log.info("%s; stopping", exc)
                return
            except SourceError as exc:
                self._lose(str(exc), backoff)
                lost = True
                continue
            last_frame = time.monotonic()
            if self.stats.camera != "ok":
                if lost:
                    self.stats.reconnects += 1
                lost = False
                backoff.reset()
                self._set_camera("ok", "")
            self._handle(frame, last_frame)

    def _lose(self, why: str, backoff: Backoff) -> None:
        self.source.close()
        self._set_camera("lost", why)
        # A tracker's last positions belong to before the loss: start again from rest.
        if self.tracker is not None:
            self.tracker.reset()
        self._wait(backoff.next())
        if not self.stop.is_set():
            self._set_camera("reconnecting", why)

    def _wait(self, delay: float) -> None:
        log.debug("%s: next camera attempt in %.2f s", self.sensor, delay)
        self.stop.wait(delay)

    def _set_camera(self, state: str, message: str) -> None:
        """Change the camera state (health is put at once); log each problem once per outage."""
        st = self.stats
        if st.camera == state and st.message == message:
            return
        prev, st.camera, st.message = st.camera, state, message
        self._queries.put(_PUT_HEALTH)
        if state in ("lost", "reconnecting"):
            if message != self._problem:  # an outage retried every few seconds logs once
                log.warning("%s: camera %s: %s", self.sensor, state, message)
                self._problem = message
            else:
                log.debug("%s: camera %s: %s", self.sensor, state, message)
        elif state != prev:
            back = f" again (reconnect {st.reconnects})" if self._problem else ""
            log.info("%s: camera %s%s", self.sensor, state, back if state == "ok" else "")
            self._problem = ""

    # ------------------------------------------------------------------ per frame
    def _handle(self, frame: Frame, now: float) -> None:
        # Never publish a frame that is not newer than the last one, or too old, whatever
        # the source promised: the hub would take it for the present.
        if frame.capture_ns <= self._last_capture_ns or time.time_ns() - frame.capture_ns > self._max_age_ns:
            self.stats.drops += 1
            return
        if self._min_period and now - self._last_pub_t < self._min_period:
            self.stats.skipped += 1
            return
        try:
            if self.tracker is None:
                self._calibrating(frame)
                return
            self._publish(frame, now)
        except ReferencePinsError:
            raise  # a wrong reference file is the operator's to fix
        except Exception:  # one bad frame must not stop the sensor
            self.stats.drops += 1
            self._frame_errors += 1
            if self._frame_errors == 1:
                log.exception("%s: frame #%d could not be processed (further failures are only "
                              "counted as drops)", self.sensor, frame.index)

    def _publish(self, frame: Frame, now: float) -> None:
        assert self.tracker is not None and self.reference is not None
        image = frame.image
        h, w = image.shape[0], image.shape[1]
        ref = self.reference
        if w != ref.width or h != ref.height:
            raise ReferencePinsError(
                f"the camera delivers {w}x{h} px but the reference pins were taken at "
                f"{ref.width}x{ref.height}: recalibrate (inhand-edge calibrate) or fix the size"
            )
        t0 = time.perf_counter_ns()
        det = self.detector.detect(image)
        res = self.tracker.update(det)
        proc_ns = time.perf_counter_ns() - t0
        hist, floor = self._epochs
        msg = PinFrame(
            rig=self.rig, sensor=self.sensor, seq=self._seq, epoch=epoch_at(hist, floor, frame.capture_ns),
            capture_ns=frame.capture_ns, width=w, height=h, pins=res.pins, seen=res.seen.view(np.uint8),
            detected=len(det), proc_us=proc_ns // 1000, publish_ns=time.time_ns(),
        )
        self._pins_pub.put(encode(msg))
        self._seq += 1
        self._last_capture_ns = frame.capture_ns
        self._last_pub_t = now
        self.stats.record(now, proc_ns * 1e-6, res.matched)
        if self._preview is not None:
            self._preview.offer(now, image, res.pins, res.seen, frame.capture_ns)
        if log.isEnabledFor(logging.DEBUG):
            log.debug("frame %d: %d blobs, %d/%d pins, %.2f ms", self._seq - 1, len(det),
                      res.matched, len(res.pins), proc_ns * 1e-6)

    def _calibrating(self, frame: Frame) -> None:
        assert self._calib is not None
        n = self.cfg.calibrate.frames
        if not self._calib:
            log.info("%s: no reference_file: taking the reference pins from the first %d frames "
                     "(do not touch the sensor)", self.sensor, n)
        self._calib.append(self.detector.detect(frame.image).centres)  # not the label image
        self._last_capture_ns = frame.capture_ns
        self.stats.message = f"calibrating ({len(self._calib)}/{n} frames)"
        if len(self._calib) < n:
            return
        h, w = frame.image.shape[:2]
        try:
            pins = reference_from_frames(self._calib, self.cfg.track)
        except ReferencePinsError as exc:
            log.warning("%s: calibration failed (%s); trying again", self.sensor, exc)
            self._calib = []
            self.stats.message = f"calibration failed: {exc}"
            return
        self._use_reference(Reference(rig=self.rig, sensor=self.sensor, time_ns=time.time_ns(),
                                      width=w, height=h, pins=pins, frames=n))
        log.info("%s: calibrated at start: %d reference pins from %d frames", self.sensor, len(pins), n)
        self._calib = None
        self.stats.message = ""

    def _use_reference(self, ref: Reference) -> None:
        self.tracker = PinTracker(ref.pins, self.cfg.track)
        self.reference = ref
        self.stats.pins_total = len(ref.pins)

    # ------------------------------------------------------------------ network side
    def _on_epoch(self, sample: zenoh.Sample) -> None:
        """Zenoh callback: decode, keep, return (nothing blocking here)."""
        received = time.time_ns()
        try:
            msg = decode(sample.payload.to_bytes(), Epoch)
        except WireError as exc:
            self._bad("epoch", "%s: dropped a bad epoch message: %s", self.sensor, exc)
            return
        if msg.rig != self.rig:
            self._bad("epoch-rig", "%s: dropped an epoch of rig %r", self.sensor, msg.rig)
            return
        hist, floor = self._epochs
        hist = ((msg.epoch, received), *hist)
        if len(hist) > EPOCH_HISTORY:
            floor = hist[-1][0]
            hist = hist[:EPOCH_HISTORY]
        self._epochs = (hist, floor)  # one reference swap: the frame loop sees old or new

    @property
    def epoch(self) -> int:
        """The newest epoch received."""
        hist, floor = self._epochs
        return hist[0][0] if hist else floor

    @property
    def drops(self) -> int:
        return self.stats.drops + self.source.dropped

    def health(self) -> SensorHealth:
        st = self.stats
        now = time.monotonic()
        fps, mean, p99 = st.rates(now)
        if st.camera != "ok":
            fps = 0.0
        return SensorHealth(
            rig=self.rig, sensor=self.sensor, time_ns=time.time_ns(), camera=st.camera, fps=fps,
            proc_ms_mean=mean, proc_ms_p99=p99, pins_seen=st.pins_seen, pins_total=st.pins_total,
            frames=st.frames, drops=self.drops, reconnects=st.reconnects,
            uptime_s=now - st.started, message=st.message[:1024],
        )

    def _serve(self) -> None:
        """The service thread: answer queries, put health periodically and on changes."""
        period = self.cfg.health_period_s
        next_put = time.monotonic() + period if period else None
        while True:
            timeout = None if next_put is None else max(next_put - time.monotonic(), 0.0)
            try:
                item = self._queries.get(timeout=timeout)
            except queue.Empty:
                item = _PUT_HEALTH
            if item is _STOP:
                return
            try:
                if item is _PUT_HEALTH:
                    self._health_pub.put(encode(self.health()))
                    if period:
                        next_put = time.monotonic() + period
                    continue
                kind, query = item
                self._answer(kind, query)
            except Exception as exc:  # a failed reply must not stop the service
                log.debug("%s: query service: %s", self.sensor, exc)

    def _answer(self, kind: str, query: zenoh.Query) -> None:
        try:
            if kind == "health":
                query.reply(keys.health(self.rig, self.sensor), encode(self.health()))
            elif self.reference is not None:
                query.reply(keys.reference(self.rig, self.sensor), encode(self.reference))
            else:
                query.reply_err(f"{self.rig}/{self.sensor} has no reference pins yet: "
                                f"{self.stats.message or 'waiting for the camera'}")
        finally:
            query.drop()  # the asking side's get() ends only when every Query is dropped

    def _drain_queries(self) -> None:
        while True:
            try:
                item = self._queries.get_nowait()
            except queue.Empty:
                return
            if isinstance(item, tuple):
                item[1].drop()


def _undeclare(decl: Any) -> None:
    try:
        decl.undeclare()
    except Exception as exc:  # the session may be closing already
        log.debug("undeclare failed: %s", exc)


def load_initial_reference(cfg: EdgeConfig) -> Reference | None:
    """The reference pins of ``cfg.reference_file``; None when the agent is to calibrate.

    Raises :class:`ReferencePinsError` (saying what to do) when neither is possible.
    """
    if cfg.reference_file:
        return read_reference_file(cfg.reference_file, rig=cfg.rig, sensor=cfg.sensor)
    if cfg.calibrate.at_start:
        return None
    raise ReferencePinsError(
        "no reference_file is configured and [calibrate] at_start = false: run "
        "`inhand-edge calibrate --config FILE --out REF.json` and set reference_file"
    )


# ----------------------------------------------------------------------------- command
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, metavar="FILE", help="the agent's TOML config")
    add_zenoh_arguments(parser)


def run_agent(cfg: EdgeConfig, options: ZenohOptions | None = None, stop: Stopper | None = None) -> int:
    """Open the session and the configured source and run the agent until ``stop``."""
    reference = load_initial_reference(cfg)  # fail before touching the network
    conf = make_config(cfg.zenoh, options)
    with open_session(conf) as session:
        source = make_source(cfg.source, rig=cfg.rig, sensor=cfg.sensor, session=session)
        return EdgeAgent(cfg, session, source, stop=stop, reference=reference).run()


def main(args: argparse.Namespace) -> int:
    cfg = load_edge_config(args.config)
    with StopFlag() as stop:
        return run_agent(cfg, ZenohOptions.from_args(args), stop)
