"""The edge agent over real Zenoh on loopback: as a separate process publishing to this one,
in-process with cameras that fail on purpose, calibration, SIGTERM and config errors.

Only the physics is faked (rendered pins, a scripted camera); detection, tracking, the wire
format, Zenoh and the process lifecycle are the real ones.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import zenoh

from inhand.common import keys, wire
from inhand.common.session import loopback_config, open_session
from inhand.edge.agent import Backoff, EdgeAgent, epoch_at
from inhand.edge.calibrate import read_reference_file, write_reference_file
from inhand.edge.config import (
    CalibrateSection,
    EdgeConfig,
    PublishSection,
    ReconnectSection,
)
from inhand.edge.sources import Frame, FrameSource, FrameTimeout, SourceError
from inhand.edge.track import ReferencePinsError
from inhand.twin.render import FrameRenderer, RenderParams
from tests.conftest import REPO, free_loopback_port

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast

RIG, SENSOR = "gr2", "left"
RENDER = RenderParams(width=320, height=240, pin_radius=3.0, surround=False, glints=0)


def grid_pins(n_side: int = 6, pitch: float = 36.0) -> np.ndarray:
    """(n_side², 2) float32 px: a grid in the middle of a 320x240 frame."""
    xs = (np.arange(n_side) - (n_side - 1) / 2) * pitch + 159.5
    ys = (np.arange(n_side) - (n_side - 1) / 2) * pitch * 0.8 + 119.5
    return np.array([(x, y) for y in ys for x in xs], np.float32)


def wait_for(cond: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.02)


# ----------------------------------------------------------------------------- small parts
def test_backoff_doubles_up_to_the_cap_and_resets() -> None:
    b = Backoff(0.5, 3.0)
    assert [b.next() for _ in range(5)] == [0.5, 1.0, 2.0, 3.0, 3.0]
    b.reset()
    assert b.next() == 0.5


def test_epoch_stamp_is_the_newest_epoch_received_before_capture() -> None:
    hist = ((3, 300), (2, 200), (1, 100))  # (epoch, received_ns), newest first
    naive = lambda c: max([e for e, r in hist if r <= c], default=0)  # noqa: E731
    for capture in (50, 100, 150, 200, 299, 300, 10**6):
        assert epoch_at(hist, 0, capture) == naive(capture)
    assert epoch_at((), 4, 10) == 4


# ----------------------------------------------------------------------------- the agent as a process
def agent_config(tmp_path: Path, port: int, extra: str = "", name: str = "edge.toml") -> Path:
    path = tmp_path / name
    path.write_text(f"""
rig = "{RIG}"
sensor = "{SENSOR}"
health_period_s = 0.5
frame_timeout_s = 2.0
[source]
kind = "synthetic"
[source.synthetic]
fps = 50.0
seed = 4
[source.synthetic.render]
width = 320
height = 240
pin_radius = 3.0
surround = false
glints = 0
[calibrate]
frames = 5
[publish]
preview_hz = 2.0
[zenoh]
mode = "peer"
connect = ["tcp/127.0.0.1:{port}"]
{extra}
""")
    return path


def spawn(args: list[str], tmp_path: Path, python: str) -> tuple[subprocess.Popen[bytes], Path]:
    log = tmp_path / f"{args[0]}-{time.monotonic_ns()}.log"
    env = {**os.environ, "INHAND_LOG": "INFO"}
    with log.open("wb") as out:
        proc = subprocess.Popen([python, "-m", "inhand.edge.cli", *args], cwd=REPO, env=env,
                                stdout=out, stderr=subprocess.STDOUT)
    return proc, log


class Hub:
    """This test process: the twin world (contacts) and the hub (subscribers, queries)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.s = session
        self.frames: list[wire.PinFrame] = []
        self.health: list[wire.SensorHealth] = []
        self.previews: list[bytes] = []
        self.preview_stamps: list[int | None] = []
        self.alive: list[str] = []
        self._decls = [
            session.declare_subscriber(keys.pins(RIG, SENSOR), lambda s: self.frames.append(
                wire.decode(s.payload.to_bytes(), wire.PinFrame))),
            session.declare_subscriber(keys.health(RIG, SENSOR), lambda s: self.health.append(
                wire.decode(s.payload.to_bytes(), wire.SensorHealth))),
            session.declare_subscriber(keys.preview(RIG, SENSOR), self._preview),
            session.liveliness().declare_subscriber(keys.sensor_token(RIG, SENSOR), lambda s: self.alive.append(
                str(s.kind)), history=True),
        ]
        self.pins = grid_pins()
        self._stop = threading.Event()
        self._world = threading.Thread(target=self._publish_contacts, daemon=True)
        self._world.start()

    def _preview(self, s: zenoh.Sample) -> None:
        self.preview_stamps.append(wire.stamp_of(None if s.attachment is None else s.attachment.to_bytes()))
        self.previews.append(s.payload.to_bytes())

    def _publish_contacts(self) -> None:
        pub = self.s.declare_publisher(keys.sim_contact(RIG, SENSOR))
        seq = 0
        while not self._stop.wait(0.02):
            pub.put(wire.encode(wire.SensorContact(
                rig=RIG, sensor=SENSOR, world_seq=seq, time_ns=time.time_ns(), width=320,
                height=240, pins=self.pins, pose=0.0)))
            seq += 1
        pub.undeclare()

    def get(self, key: str, cls: type[Any]) -> Any:
        replies = list(self.s.get(key, timeout=3.0))
        assert len(replies) == 1 and replies[0].ok is not None, replies
        return wire.decode(replies[0].ok.payload.to_bytes(), cls)

    def close(self) -> None:
        self._stop.set()
        self._world.join(2.0)
        for d in self._decls:
            d.undeclare()


@pytest.fixture
def hub() -> Iterator[tuple[Hub, int]]:
    port = free_loopback_port()
    with open_session(loopback_config(port)) as session:
        h = Hub(session)
        try:
            yield h, port
        finally:
            h.close()


def test_agent_process_publishes_tracked_pins_stamped_with_epochs_and_stops_on_sigterm(
    hub: tuple[Hub, int], tmp_path: Path, python: str
) -> None:
    h, port = hub
    proc, log = spawn(["run", "--config", str(agent_config(tmp_path, port))], tmp_path, python)
    try:
        wait_for(lambda: len(h.frames) >= 20, 30.0, f"PinFrames (agent log: {log.read_text()[-2000:]})")
        assert h.alive[:1] == ["SampleKind.PUT"]
        epoch_pub = h.s.declare_publisher(keys.hub_epoch(RIG))
        sent_ns = time.time_ns()
        epoch_pub.put(wire.encode(wire.Epoch(rig=RIG, epoch=7, time_ns=sent_ns)))
        wait_for(lambda: sum(f.epoch == 7 for f in h.frames) >= 10, 10.0, "frames of epoch 7")
        health = h.get(keys.health(RIG, SENSOR), wire.SensorHealth)
        ref = h.get(keys.reference(RIG, SENSOR), wire.Reference)
        wait_for(lambda: len(h.previews) >= 1, 5.0, "a preview")
        t_term = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=10.0)
        stop_s = time.monotonic() - t_term
        wait_for(lambda: "SampleKind.DELETE" in h.alive, 3.0, "the liveliness token to go")
        epoch_pub.undeclare()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = log.read_text()
    assert rc == 0, text
    assert stop_s < 10.0 and "stopped after" in text
    frames = list(h.frames)
    n = len(h.pins)
    # every frame: all pins, in the reference's order, where the twin put them
    assert all(f.pins.shape == (n, 2) and (f.width, f.height) == (320, 240) for f in frames)
    assert np.array_equal(frames[-1].pins.shape, ref.pins.shape)
    err = np.linalg.norm(frames[-1].pins[:, None] - h.pins[None], axis=2).min(axis=1)
    assert np.median(err) < 0.3 and frames[-1].seen.all()
    seqs = [f.seq for f in frames]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    caps = [f.capture_ns for f in frames]
    assert all(b > a for a, b in zip(caps, caps[1:], strict=False))
    assert all(f.publish_ns >= f.capture_ns for f in frames)
    # epoch stamping: a frame stamped 7 was captured after the epoch was sent, never before
    assert all(f.capture_ns > sent_ns for f in frames if f.epoch == 7)
    assert all(f.epoch == 0 for f in frames if f.capture_ns < sent_ns)
    assert {f.epoch for f in frames} == {0, 7}
    assert health.camera == "ok" and health.fps > 0 and health.pins_total == n and health.pins_seen == n
    assert (ref.rig, ref.sensor, ref.width, ref.height, ref.frames) == (RIG, SENSOR, 320, 240, 5)
    assert h.health and h.health[-1].camera == "stopped"  # the last word before leaving
    jpeg = cv2.imdecode(np.frombuffer(h.previews[-1], np.uint8), cv2.IMREAD_COLOR)
    assert jpeg is not None and jpeg.shape == (240, 320, 3)
    assert h.preview_stamps and all(t in caps for t in h.preview_stamps)  # each with its frame's capture time


@pytest.mark.parametrize(("extra", "words"), [
    ("[track]\ncolour = 1", ["edge.toml", "unknown key 'track.colour'"]),
    ('[source.images]\nfolder = "x"\n[source.opencv]\nfourcc = "H264x"', ["fourcc"]),
])
def test_agent_process_config_errors_exit_2_naming_file_and_key(
    tmp_path: Path, python: str, extra: str, words: list[str]
) -> None:
    proc, log = spawn(["run", "--config", str(agent_config(tmp_path, free_loopback_port(), extra))], tmp_path, python)
    assert proc.wait(timeout=30.0) == 2
    text = log.read_text()
    assert "inhand-edge: error:" in text and "Traceback" not in text
    for w in words:
        assert w in text, text


def test_agent_process_missing_reference_file_says_to_calibrate(tmp_path: Path, python: str) -> None:
    cfg = agent_config(tmp_path, free_loopback_port(), extra="")
    cfg.write_text(cfg.read_text().replace('health_period_s', 'reference_file = "absent.json"\nhealth_period_s'))
    proc, log = spawn(["run", "--config", str(cfg)], tmp_path, python)
    assert proc.wait(timeout=30.0) == 2
    text = log.read_text()
    assert "absent.json" in text and "inhand-edge calibrate" in text


# ----------------------------------------------------------------------------- real frames, end to end
def test_calibrate_then_run_on_the_real_tactip_frames(real_data: Path, tmp_path: Path, python: str) -> None:
    port = free_loopback_port()
    ref_file = tmp_path / "ref.json"
    cfg = tmp_path / "real.toml"
    cfg.write_text(f"""
rig = "{RIG}"
sensor = "{SENSOR}"
reference_file = "{ref_file}"
[source]
kind = "images"
[source.images]
folder = "{real_data / 'frames_bw'}"
pattern = "frame_1*_0.png"
fps = 100.0
[calibrate]
at_start = false
[zenoh]
mode = "peer"
connect = ["tcp/127.0.0.1:{port}"]
""")
    proc, log = spawn(["calibrate", "--config", str(cfg), "--frames", "10", "--out", str(ref_file)],
                      tmp_path, python)
    assert proc.wait(timeout=60.0) == 0, log.read_text()
    ref = read_reference_file(ref_file, rig=RIG, sensor=SENSOR)
    assert ref.pins.shape == (127, 2) and (ref.width, ref.height, ref.frames) == (256, 256, 10)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".ref.json")] == []  # atomic

    n_files = len(list((real_data / "frames_bw").glob("frame_1*_0.png")))
    with open_session(loopback_config(port)) as session:
        got: list[wire.PinFrame] = []
        sub = session.declare_subscriber(keys.pins(RIG, SENSOR), lambda s: got.append(
            wire.decode(s.payload.to_bytes(), wire.PinFrame)))
        proc, log = spawn(["run", "--config", str(cfg)], tmp_path, python)
        rc = proc.wait(timeout=60.0)  # the replay ends: the agent stops by itself
        time.sleep(0.2)
        sub.undeclare()
    assert rc == 0, log.read_text()
    assert f"all {n_files} images replayed" in log.read_text()
    assert len(got) >= 0.9 * n_files  # the agent may start publishing before we hear it
    assert got[-1].seq == n_files - 1
    seen = np.array([f.seen.mean() for f in got])
    assert all(f.pins.shape == (127, 2) and (f.width, f.height) == (256, 256) for f in got)
    # These are independent taps, not a continuous sequence, so frame-to-frame tracking loses
    # some pins on the hardest ones; most are still found in every frame.
    assert np.median(seen) > 0.85 and seen.max() == 1.0


# ----------------------------------------------------------------------------- cameras that fail
class FlakyCamera(FrameSource):
    """Renders the grid at ``fps``; unplugs itself after ``fail_after`` frames, refuses
    ``open_failures`` reopen attempts, then comes back and first replays two stale frames
    (one buffered from before the loss, one older than any max_age) as a bad driver might.
    Or, with ``stall``, stops delivering instead of failing (read times out)."""

    kind = "flaky"

    def __init__(self, *, fail_after: int = 15, open_failures: int = 2, stall: bool = False) -> None:
        super().__init__()
        self.renderer = FrameRenderer(RENDER, seed=2)
        self.pins = grid_pins()
        self.fail_after, self.open_failures, self.stall = fail_after, open_failures, stall
        self.opens: list[float] = []
        self.lost_ns: int | None = None
        self.lost_mono: float | None = None
        self.stale_ns: list[int] = []
        self._pending: list[Frame] = []
        self._open = False
        self._count = 0
        self._last: Frame | None = None

    @property
    def is_open(self) -> bool:
        return self._open

    def open(self) -> None:
        self.opens.append(time.monotonic())
        if self.lost_ns is not None:
            if self.open_failures > 0:
                self.open_failures -= 1
                raise SourceError("camera still unplugged (on purpose)")
            if self._last is not None and not self.stale_ns:
                old = Frame(self._last.image, time.time_ns() - 5_000_000_000, self._count)
                self._pending = [self._last, old]
                self.stale_ns = [self._last.capture_ns, old.capture_ns]
        self._open = True

    def read(self, timeout: float = 1.0, max_age: float | None = None) -> Frame:
        if self._pending:
            return self._pending.pop(0)  # handed out unchecked: the agent must catch them
        time.sleep(0.01)
        if self._count >= self.fail_after and self.lost_ns is None:
            self.lost_ns, self.lost_mono = time.time_ns(), time.monotonic()
            if not self.stall:
                self._open = False
                raise SourceError("camera unplugged (on purpose)")
        if self.stall and self.lost_ns is not None and len(self.opens) == 1:
            time.sleep(timeout)
            raise FrameTimeout("no frame")
        frame = Frame(self.renderer.render(self.pins).image, time.time_ns(), self._count)
        self._count += 1
        self._last = frame
        return frame

    def close(self) -> None:
        self._open = False


def run_agent_in_thread(source: FrameSource, edge: zenoh.Session,
                        **over: Any) -> tuple[EdgeAgent, threading.Event, threading.Thread]:
    settings: dict[str, Any] = dict(
        rig=RIG, sensor=SENSOR, frame_timeout_s=0.4, max_frame_age_s=0.2, health_period_s=0.0,
        reconnect=ReconnectSection(backoff_min_s=0.05, backoff_max_s=0.2),
        calibrate=CalibrateSection(frames=3), publish=PublishSection(preview_hz=0.0),
    )
    cfg = EdgeConfig(**{**settings, **over})
    stop = threading.Event()
    agent = EdgeAgent(cfg, edge, source, stop=stop)
    t = threading.Thread(target=agent.run, name="agent", daemon=True)
    t.start()
    return agent, stop, t


@pytest.fixture
def two_sessions() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    port = free_loopback_port()
    with open_session(loopback_config(port)) as hub_s, open_session(loopback_config(connect_ports=[port])) as edge_s:
        time.sleep(0.2)
        yield hub_s, edge_s


def collect(session: zenoh.Session) -> tuple[list[wire.PinFrame], list[wire.SensorHealth], list[Any]]:
    frames: list[wire.PinFrame] = []
    health: list[wire.SensorHealth] = []
    decls = [
        session.declare_subscriber(keys.pins(RIG, SENSOR), lambda s: frames.append(
            wire.decode(s.payload.to_bytes(), wire.PinFrame))),
        session.declare_subscriber(keys.health(RIG, SENSOR), lambda s: health.append(
            wire.decode(s.payload.to_bytes(), wire.SensorHealth))),
    ]
    return frames, health, decls


def test_camera_loss_reconnects_with_backoff_and_never_publishes_stale_frames(
    two_sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    hub_s, edge_s = two_sessions
    frames, health, decls = collect(hub_s)
    time.sleep(0.1)
    cam = FlakyCamera(fail_after=15, open_failures=2)
    agent, stop, thread = run_agent_in_thread(cam, edge_s)
    try:
        wait_for(lambda: cam.stale_ns != [] and len(frames) >= 20, 10.0, "recovery")
        wait_for(lambda: any(f.capture_ns > cam.stale_ns[0] for f in frames[-3:]), 5.0, "fresh frames")
        replies = list(hub_s.get(keys.health(RIG, SENSOR), timeout=3.0))
        assert replies[0].ok is not None
        during = wire.decode(replies[0].ok.payload.to_bytes(), wire.SensorHealth)
    finally:
        stop.set()
        thread.join(5.0)
        for d in decls:
            d.undeclare()
    assert not thread.is_alive()
    states = [h.camera for h in health]
    first_lost = states.index("lost")
    assert "reconnecting" in states[first_lost:] and "ok" in states[states.index("reconnecting"):]
    assert any("unplugged" in h.message for h in health if h.camera in ("lost", "reconnecting"))
    # four opens: the first, two refused, the one that worked; waits 0.05, 0.1, 0.2 s between
    assert len(cam.opens) == 4
    assert cam.lost_mono is not None
    waits = np.diff([cam.lost_mono, *cam.opens[1:]])
    assert (waits >= 0.9 * np.array([0.05, 0.1, 0.2])).all(), waits
    caps = [f.capture_ns for f in frames]
    assert all(b > a for a, b in zip(caps, caps[1:], strict=False))  # nothing old republished
    assert caps.count(cam.stale_ns[0]) == 1  # published before the loss, not again after it
    assert cam.stale_ns[1] not in caps
    assert during.camera == "ok" and during.reconnects == 1 and during.drops >= 2
    assert agent.stats.reconnects == 1


def test_a_stalled_camera_is_declared_lost_after_the_frame_timeout(
    two_sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    hub_s, edge_s = two_sessions
    frames, health, decls = collect(hub_s)
    time.sleep(0.1)
    cam = FlakyCamera(fail_after=10, open_failures=0, stall=True)
    agent, stop, thread = run_agent_in_thread(cam, edge_s)
    try:
        wait_for(lambda: len(cam.opens) >= 2 and len(frames) >= 10, 10.0, "reopen after the stall")
        wait_for(lambda: agent.stats.reconnects == 1 and agent.stats.camera == "ok", 5.0, "recovery")
    finally:
        stop.set()
        thread.join(5.0)
        for d in decls:
            d.undeclare()
    lost = [h for h in health if h.camera == "lost"]
    assert lost and "no frame for 0.4 s" in lost[0].message
    assert lost[0].fps == 0.0
    assert cam.lost_mono is not None and cam.opens[1] - cam.lost_mono >= 0.4  # waited the timeout


def test_reference_queryable_refuses_until_calibrated_then_serves_the_pins(
    two_sessions: tuple[zenoh.Session, zenoh.Session], tmp_path: Path,
) -> None:
    hub_s, edge_s = two_sessions
    cam = FlakyCamera(fail_after=10**9)
    cam.open_failures = 0
    gate = threading.Event()
    real_read = cam.read

    def gated_read(timeout: float = 1.0, max_age: float | None = None) -> Frame:
        if not gate.is_set():
            time.sleep(min(timeout, 0.05))
            raise FrameTimeout("held")
        return real_read(timeout, max_age)

    cam.read = gated_read  # type: ignore[method-assign]
    agent, stop, thread = run_agent_in_thread(cam, edge_s, frame_timeout_s=30.0)
    try:
        time.sleep(0.3)
        early = list(hub_s.get(keys.reference(RIG, SENSOR), timeout=3.0))
        gate.set()
        wait_for(lambda: agent.reference is not None, 5.0, "calibration")
        late = list(hub_s.get(keys.reference(RIG, SENSOR), timeout=3.0))
    finally:
        stop.set()
        thread.join(5.0)
    assert len(early) == 1 and early[0].err is not None
    assert b"no reference pins yet" in early[0].err.payload.to_bytes()
    assert late[0].ok is not None
    ref = wire.decode(late[0].ok.payload.to_bytes(), wire.Reference)
    assert ref.pins.shape == (36, 2) and ref.frames == 3
    assert np.linalg.norm(ref.pins[:, None] - grid_pins()[None], axis=2).min(axis=1).max() < 0.5
    # the file format round-trips, and a reference of another sensor is refused
    write_reference_file(tmp_path / "r.json", ref)
    back = read_reference_file(tmp_path / "r.json", rig=RIG, sensor=SENSOR)
    assert np.abs(back.pins - ref.pins).max() < 1e-3 and (back.width, back.height) == (320, 240)
    with pytest.raises(ReferencePinsError, match="taken for gr2/left, not gr2/right"):
        read_reference_file(tmp_path / "r.json", rig=RIG, sensor="right")


def test_agent_with_the_real_opencv_source_recovers_when_the_camera_goes_away(
    two_sessions: tuple[zenoh.Session, zenoh.Session], tmp_path: Path,
) -> None:

    """The OpenCV camera on an MJPG file: its end is the camera vanishing; reopening it is
    the camera coming back. The agent reconnects and publishes only fresh frames."""
    from inhand.edge.config import OpenCVSection
    from inhand.edge.sources.opencv_camera import OpenCVCamera

    avi = tmp_path / "cam.avi"
    writer = cv2.VideoWriter(str(avi), cv2.VideoWriter.fourcc(*"MJPG"), 100.0, (320, 240), isColor=True)
    renderer = FrameRenderer(RENDER, seed=5)
    for _ in range(30):
        writer.write(cv2.cvtColor(renderer.render(grid_pins()).image, cv2.COLOR_GRAY2BGR))
    writer.release()
    hub_s, edge_s = two_sessions
    frames, health, decls = collect(hub_s)
    time.sleep(0.1)
    cam = OpenCVCamera(OpenCVSection(device=str(avi), fps=100.0, width=0, height=0, max_failures=1))
    agent, stop, thread = run_agent_in_thread(cam, edge_s)
    try:
        wait_for(lambda: agent.stats.reconnects >= 1 and agent.stats.camera == "ok", 10.0, "a reconnect")
        n = len(frames)
        wait_for(lambda: len(frames) > n + 5, 5.0, "frames after the reconnect")
    finally:
        stop.set()
        thread.join(5.0)
        for d in decls:
            d.undeclare()
    assert not thread.is_alive() and not cam.is_open
    assert any(h.camera == "lost" and "video ended" in h.message for h in health)
    caps = [f.capture_ns for f in frames]
    assert all(b > a for a, b in zip(caps, caps[1:], strict=False))
    assert [f.seq for f in frames] == list(range(frames[0].seq, frames[0].seq + len(frames)))
    assert all(f.seen.sum() >= 35 for f in frames[-5:])  # tracking resumed from rest
