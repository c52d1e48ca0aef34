"""Writing a run's recording: one MCAP file in ROS 2 encoding (ros2msg schemas, CDR payloads).

Written with ``mcap-ros2-support``'s writer (pure Python, no ROS install; docs/recording.md
says why this library). What goes in (the channels: :mod:`inhand.hub.recording.schemas`):

- every frame a gather returned, per sensor (``/<sensor>/pins``), stamped with its capture
  time, with its epoch and the move it was gathered for; the sensor's rest pins
  (``/<sensor>/reference``) before its first frame and again whenever the hub fetches new ones;
- the servos after each gather (``/joint_states``, ``sensor_msgs/msg/JointState``);
- each manipulation decision (``/manipulation/move``): target, estimate with its spread,
  command, posterior, the epoch of the frames it used;
- the sensors' camera previews where their agents send them (``/<sensor>/preview``);
- metadata: the format, the versions, the hub config, and, for a manipulation, what a replay
  needs (method, filter, trajectory, class values; the training files as attachments).

Crash safety: the file is written unbuffered, so every chunk the writer completes is in the
operating system at once; a chunk closes at ``[record] chunk_kib``, or with the first message
written ``flush_s`` after the last one closed. A recording cut off by a crash is readable up
to its last complete chunk (the ``mcap`` reader reads it in file order). A recording never
takes its run down: a write that fails (disk full) is logged once and ends the recording, the
run goes on.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import platform
import threading
import time
from collections import deque
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from inhand.common import __version__
from inhand.hub.config import HubConfig, RecordSection
from inhand.hub.fusion import Gathered
from inhand.hub.gripper.base import GripperState
from inhand.hub.manipulation.loop import FilterConfig, Step
from inhand.hub.recording import schemas
from inhand.hub.rig import Rig

log = logging.getLogger(__name__)

__all__ = ["Recorder", "open_recording", "record_rig", "versions"]

#: Dynamixel MX-28: 4096 ticks per turn
RAD_PER_TICK = 2.0 * math.pi / 4096.0
MAX_QUEUED_PREVIEWS = 8  # per recording, drop-oldest: previews come at <= 2 Hz per sensor


class _DirectFile:
    """A file whose every write goes to the operating system at once: a chunk the writer
    completes survives the process (a killed hub loses only the chunk in progress). Not an
    ``io.RawIOBase``: mcap's writer would put a buffer in front of one, which it never flushes."""

    def __init__(self, path: Path) -> None:
        self._f = open(path, "wb", buffering=0)  # noqa: SIM115 - closed by close()

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            n = self._f.write(view)
            view = view[n or 0:]
        return len(data)

    def tell(self) -> int:
        return self._f.tell()

    def flush(self) -> None:
        """Nothing is buffered here."""

    def close(self) -> None:
        self._f.close()


def versions() -> dict[str, str]:
    """The software that wrote a recording."""
    out = {"inhand": __version__, "python": platform.python_version(), "numpy": np.__version__}
    for name in ("mcap", "mcap_ros2", "zenoh"):
        try:
            mod = __import__(name)
            out[name] = str(getattr(mod, "__version__", "?"))
        except ImportError:  # pragma: no cover - the hub extra installs them
            out[name] = "absent"
    return out


def _json(obj: Any) -> str:
    return json.dumps(obj, default=lambda o: o.tolist() if isinstance(o, np.ndarray) else str(o))


class Recorder:
    """One recording: ``kind`` is "collect", "online" or "offline". Thread-safe; use as a
    context manager (or :meth:`close`)."""

    def __init__(self, path: str | Path, kind: str, *, cfg: HubConfig | None = None,
                 record: RecordSection | None = None) -> None:
        from mcap.writer import CompressionType
        from mcap_ros2.writer import Writer

        self.path = Path(path)
        self.kind = kind
        rec = record or (cfg.record if cfg is not None else RecordSection())
        self.flush_s = rec.flush_s
        self._lock = threading.Lock()
        self._previews: deque[tuple[str, bytes, int]] = deque(maxlen=MAX_QUEUED_PREVIEWS)
        self._refs: dict[str, np.ndarray] = {}
        self._last_flush = time.monotonic()
        self._last_epoch = 0
        self.moves = 0  # decisions recorded
        self.messages = 0
        self.busy_s = 0.0  # time the run spent recording (writing, and reading the servos for it)
        self.failed = False
        self.closed = False
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = _DirectFile(self.path)
        try:
            self._w = Writer(self._file, chunk_size=rec.chunk_kib * 1024,  # type: ignore[arg-type]  # write, tell, flush
                             compression=CompressionType.ZSTD)
            self._schemas = {name: self._w.register_msgdef(name, text) for name, text in schemas.SCHEMAS.items()}
            self._w.add_metadata("inhand.recording", {
                "format": schemas.FORMAT, "kind": kind,
                "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
            self._w.add_metadata("inhand.versions", versions())
            if cfg is not None:
                self._w.add_metadata("inhand.config", {"hub": _json(dataclasses.asdict(cfg))})
        except BaseException:
            self._file.close()
            raise

    # ------------------------------------------------------------------ plumbing
    def _guard(self, what: str, fn: Any) -> None:
        """Run one write under the lock; a failure ends the recording (logged once), never the run."""
        with self._lock:
            if self.failed or self.closed:
                return
            t0 = time.perf_counter()
            try:
                self._drain_previews()
                fn()
                if time.monotonic() - self._last_flush >= self.flush_s:
                    self._flush()
            except Exception as exc:
                self.failed = True
                log.error("recording %s: writing %s failed (%s); the recording ends here, the run goes on",
                          self.path, what, exc)
                with contextlib.suppress(Exception):
                    self._file.close()
            finally:
                self.busy_s += time.perf_counter() - t0

    def _flush(self) -> None:
        # ends the chunk in progress; mcap-ros2-support's writer keeps mcap's as _writer
        inner = getattr(self._w, "_writer", None)
        if inner is not None:
            inner.flush()
        self._last_flush = time.monotonic()

    def _write(self, topic: str, type_name: str, msg: Mapping[str, Any], stamp_ns: int) -> None:
        self._w.write_message(topic, self._schemas[type_name], msg, log_time=int(stamp_ns),
                              publish_time=int(stamp_ns), sequence=self.messages)
        self.messages += 1

    def _drain_previews(self) -> None:
        while self._previews:
            sensor, jpeg, stamp = self._previews.popleft()
            self._write(schemas.preview_topic(sensor), "sensor_msgs/msg/CompressedImage",
                        {"header": schemas.header(stamp, sensor), "format": "jpeg", "data": jpeg}, stamp)

    # ------------------------------------------------------------------ what is recorded
    def metadata(self, name: str, data: Mapping[str, object]) -> None:
        """A metadata record; values that are not strings are written as JSON."""
        self._guard(f"metadata {name}", lambda: self._w.add_metadata(
            name, {k: v if isinstance(v, str) else _json(v) for k, v in data.items()}))

    def attach(self, name: str, path: str | Path, media_type: str = "application/octet-stream") -> None:
        """A file as an MCAP attachment (e.g. a training set, for replay)."""
        p = Path(path)
        now = time.time_ns()
        self._guard(f"attachment {name}", lambda: self._w.add_attachment(
            create_time=int(p.stat().st_mtime_ns), log_time=now, name=name, media_type=media_type,
            data=p.read_bytes()))

    def preview(self, sensor: str, jpeg: bytes, stamp_ns: int) -> None:
        """A camera preview (from a Zenoh thread: only queued, written with the next message)."""
        if not (self.failed or self.closed):
            self._previews.append((sensor, bytes(jpeg), int(stamp_ns)))

    def reference(self, sensor: str, pins: np.ndarray, stamp_ns: int | None = None) -> None:
        """A sensor's rest pins, written when they differ from the last ones written."""
        ref = np.asarray(pins, np.float64)
        last = self._refs.get(sensor)
        if last is not None and last.shape == ref.shape and np.array_equal(last, ref):
            return
        self._refs[sensor] = ref.copy()
        stamp = time.time_ns() if stamp_ns is None else stamp_ns
        self._guard(f"{sensor}'s reference", lambda: self._write(
            schemas.reference_topic(sensor), "inhand_msgs/msg/Reference",
            {"header": schemas.header(stamp, sensor), "sensor": sensor,
             "x": ref[:, 0].tolist(), "y": ref[:, 1].tolist()}, stamp))

    def pins(self, sensor: str, pins: np.ndarray, *, epoch: int, move: int, capture_ns: Sequence[int] | np.ndarray,
             seqs: Sequence[int] | np.ndarray | None = None, seen: np.ndarray | None = None,
             deflection: bool = False) -> None:
        """K frames of one sensor: ``pins`` (K, N, 2) px, ``seen`` (K, N), stamped ``capture_ns``."""
        arr = np.asarray(pins, np.float64)
        self._last_epoch = int(epoch)  # a decision uses the newest frames

        def write() -> None:
            for k in range(arr.shape[0]):
                stamp = int(capture_ns[k])
                self._write(schemas.pins_topic(sensor), "inhand_msgs/msg/PinFrame", {
                    "header": schemas.header(stamp, sensor), "sensor": sensor,
                    "seq": int(seqs[k]) if seqs is not None else k, "epoch": int(epoch), "move": int(move),
                    "deflection": deflection, "x": arr[k, :, 0].tolist(), "y": arr[k, :, 1].tolist(),
                    "seen": [] if seen is None else np.asarray(seen[k], bool).tolist()}, stamp)

        self._guard(f"{sensor}'s pins", write)

    def joints(self, state: GripperState, stamp_ns: int) -> None:
        """The servos as read at ``stamp_ns``: position (rad), load as effort (signed fraction
        of full torque); no velocity (a status read has none: see :meth:`servo_readings`)."""
        self.servo_readings(state.hand, {r: (s.position, s.load, None) for r, s in state.servos.items()}, stamp_ns)

    def servo_readings(self, hand: str, readings: Mapping[str, tuple[int | None, float | None, float | None]],
                       stamp_ns: int) -> None:
        """``{role: (position ticks, load, velocity rad/s)}`` read at ``stamp_ns`` as a
        ``JointState``; ``velocity`` is left empty unless every servo has one (the message's rule:
        an array is empty or has a value per joint)."""
        roles = sorted(readings)
        nan = float("nan")
        pos = [readings[r][0] for r in roles]
        load = [readings[r][1] for r in roles]
        vel = [readings[r][2] for r in roles]
        msg = {"header": schemas.header(stamp_ns, hand), "name": roles,
               "position": [nan if v is None else v * RAD_PER_TICK for v in pos],
               "velocity": [] if any(v is None for v in vel) else [float(v) for v in vel],  # type: ignore[arg-type]
               "effort": [nan if v is None else float(v) for v in load]}
        self._guard("the servos", lambda: self._write(schemas.JOINTS_TOPIC, "sensor_msgs/msg/JointState",
                                                      msg, stamp_ns))

    def gathered(self, got: Gathered, references: Mapping[str, np.ndarray]) -> None:
        """A rig's gather: each sensor's reference (if new) and frames, for the move in progress
        (-1 outside a manipulation)."""
        move = self.moves if self.kind == "online" else -1
        for s in got.pins:
            if s in references:
                self.reference(s, references[s])
            self.pins(s, got.pins[s], epoch=got.epoch, move=move, capture_ns=got.capture_ns[s],
                      seqs=got.seqs[s], seen=got.seen[s])

    def begin_run(self, *, method: str, filt: FilterConfig, targets: np.ndarray, class_values: np.ndarray,
                  units: str, sensors: Sequence[str], pin_counts: Sequence[int], train: Sequence[str | Path] = (),
                  class_value_mode: str = "nominal", extra: Mapping[str, object] | None = None) -> None:
        """What a replay needs to re-run the filter: ``inhand.run`` metadata and the training
        files as attachments (``train/NN-<name>``, in order)."""
        names = [f"train/{i:02d}-{Path(p).name}" for i, p in enumerate(train)]
        self.metadata("inhand.run", {
            "mode": self.kind, "method": method, "filter": dataclasses.asdict(filt),
            "targets": np.asarray(targets, np.float64), "class_values": np.asarray(class_values, np.float64),
            "class_value_mode": class_value_mode, "units": units, "sensors": list(sensors),
            "pin_counts": [int(n) for n in pin_counts], "train_attachments": names,
            "train_files": [str(p) for p in train], **(extra or {})})
        for name, p in zip(names, train, strict=True):
            self.attach(name, p, "application/x-npz")

    def step(self, step: Step, *, units: str, pin_counts: Sequence[int] | None = None,
             sensors: Sequence[str] = ()) -> None:
        """One decision. Offline (``pin_counts`` given), its frames too: the test set's
        deflections, split per sensor."""
        epoch = self._last_epoch if self.kind == "online" else step.move
        if pin_counts is not None:
            frames = np.asarray(step.frames, np.float64).reshape(step.frames.shape[0], -1, 2)
            at = 0
            for s, n in zip(sensors, pin_counts, strict=True):
                stamps = [step.stamp_ns] * frames.shape[0]
                self.pins(s, frames[:, at:at + n], epoch=epoch, move=step.move, capture_ns=stamps, deflection=True)
                at += n
        msg = {"header": schemas.header(step.stamp_ns, "manipulation"), "move": int(step.move), "epoch": int(epoch),
               "units": units, "target": float(step.target), "estimate": float(step.estimate),
               "estimate_std": float(step.estimate_std), "position": int(step.position),
               "command": int(step.command), "direction": int(step.direction or 0),
               "true_location": float("nan") if step.true is None else float(step.true),
               "posterior": np.asarray(step.posterior, np.float64).tolist()}
        self._guard(f"move {step.move}", lambda: self._write(schemas.MOVE_TOPIC, "inhand_msgs/msg/Move", msg,
                                                             step.stamp_ns))
        self.moves += 1

    # ------------------------------------------------------------------ end
    def close(self) -> None:
        """Write what is queued and the file's summary; idempotent."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            if self.failed:
                return
            try:
                self._drain_previews()
                self._w.finish()
            except Exception as exc:
                log.error("recording %s: finishing failed (%s); it is readable up to its last complete chunk",
                          self.path, exc)
            finally:
                self._file.close()
        log.info("recorded %s (%d messages, %d moves, %.1f kB; %.2f s of the run spent recording)", self.path,
                 self.messages, self.moves, self.path.stat().st_size / 1024 if self.path.exists() else 0.0,
                 self.busy_s)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@contextlib.contextmanager
def record_rig(rig: Rig, recorder: Recorder | None) -> Iterator[Recorder | None]:
    """While the ``with`` lasts, ``recorder`` gets every gather of ``rig`` (with the servos read
    after it) and the sensors' previews; the taps and subscribers are removed at its end.
    ``recorder`` None: nothing is recorded."""
    if recorder is None:
        yield None
        return
    rec = recorder

    last_stamp = [0]

    def on_gather(got: Gathered) -> None:
        rec.gathered(got, rig.references)
        # the servos as the move before these frames left them: its last poll (no bus traffic);
        # a gripper that keeps none is read (a bus read per gather)
        last_poll = getattr(rig.gripper, "last_poll", None)
        polled = last_poll() if callable(last_poll) else None
        try:
            if polled is not None:
                stamp, readings = polled
                if stamp > last_stamp[0]:  # not again after a gather redone without a move
                    rec.servo_readings(rig.gripper.hand,
                                       {r: (v.position, v.load, v.velocity) for r, v in readings.items()}, stamp)
            else:
                stamp, t0 = time.time_ns(), time.perf_counter()
                state = rig.gripper.state()
                rec.busy_s += time.perf_counter() - t0
                rec.joints(state, stamp)
            last_stamp[0] = stamp
        except Exception as exc:  # a servo read that fails here is the run's to meet, not the recording's
            log.debug("recording: no servo state after the gather: %s", exc)

    remove = rig.fusion.add_gather_tap(on_gather)
    try:
        unwatch = rig.fusion.watch_previews(rec.preview)
        try:
            yield rec
        finally:
            unwatch()
    finally:
        remove()  # even when the preview subscribers could not be declared or undeclared


def open_recording(path: str | Path | None, kind: str, cfg: HubConfig) -> Recorder | None:
    """A recorder for ``path`` unless ``path`` is None or ``[record] enabled`` is false. A file
    that cannot be opened (disk full, no permission) is logged and the run goes on unrecorded:
    a recording never takes its run down, least of all with the object in the hand."""
    if path is None or not cfg.record.enabled:
        return None
    try:
        return Recorder(path, kind, cfg=cfg)
    except OSError as exc:
        log.error("cannot record to %s (%s): the run goes on without a recording", path, exc)
        return None


def recording_path(folder: str | Path, stem: str) -> Path:
    """``folder/stem.mcap``, or ``stem-2.mcap``, ... when that exists: a run never overwrites an
    earlier run's recording (a resumed collect records its own)."""
    folder = Path(folder)
    path = folder / f"{stem}.mcap"
    n = 2
    while path.exists() and n < 10_000:
        path = folder / f"{stem}-{n}.mcap"
        n += 1
    return path
