"""Frame sources: newest-only hand-off, OpenCV capture on a real MJPG file, replays, picamera2
behind a fake SDK, and the twin's synthetic camera over real Zenoh on loopback."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
import types
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from inhand.common import keys, wire
from inhand.common.session import loopback_config, open_session
from inhand.edge.config import (
    ImagesSection,
    OpenCVSection,
    PicameraSection,
    SourceSection,
    VideoSection,
)
from inhand.edge.detect import PinDetector
from inhand.edge.sources import (
    EndOfStream,
    FrameTimeout,
    LatestFrame,
    SourceError,
    SourceSetupError,
    StaleFrameError,
    make_source,
)
from inhand.edge.sources.files import ImageFolderSource, VideoFileSource, natural_key
from inhand.edge.sources.opencv_camera import OpenCVCamera
from inhand.edge.sources.picamera import PicameraSource
from inhand.twin.camera import SyntheticCamera, SyntheticSection
from inhand.twin.render import RenderParams
from tests.conftest import free_loopback_port

W, H, N_FRAMES, STEP = 64, 48, 30, 8  # frame i is a flat grey image of level STEP * i


def level(image: np.ndarray) -> int:
    """The frame number encoded in a flat test frame."""
    return int(round(float(image.mean()) / STEP))


@pytest.fixture(scope="module")
def avi(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real MJPG/AVI file of N_FRAMES numbered frames, written with cv2.VideoWriter."""
    path = tmp_path_factory.mktemp("video") / "numbered.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 30.0, (W, H), isColor=True)
    assert writer.isOpened()
    for i in range(N_FRAMES):
        writer.write(np.full((H, W, 3), STEP * i, np.uint8))
    writer.release()
    return path


def grab_threads() -> list[str]:
    return [t.name for t in threading.enumerate() if t.name.startswith("grab-")]


# ----------------------------------------------------------------------------- LatestFrame
def test_latest_frame_gives_the_newest_once_and_reuses_three_buffers() -> None:
    slot = LatestFrame()
    for i in range(5):
        buf = slot.buffer((4, 4))
        buf[:] = i
        slot.publish(buf, capture_ns=1000 + i)
    f = slot.take(0.1)
    assert (f.index, f.capture_ns, int(f.image[0, 0])) == (4, 1004, 4)
    assert slot.overwritten == 4
    with pytest.raises(FrameTimeout):
        slot.take(0.01)  # never the same frame twice
    seen = set()
    for i in range(50):  # a steady stream: producer and consumer alternate
        buf = slot.buffer((4, 4))
        seen.add(id(buf))
        slot.publish(buf, 2000 + i)
        if i % 2:
            slot.take(0.1)
    assert len(seen) <= 3


def test_latest_frame_delivers_the_last_good_frame_before_the_error() -> None:
    slot = LatestFrame()
    slot.publish(slot.buffer((2, 2)), 5)
    slot.fail(SourceError("camera unplugged"))
    assert slot.take(0.1).capture_ns == 5
    with pytest.raises(SourceError, match="unplugged"):
        slot.take(0.1)


# ----------------------------------------------------------------------------- OpenCV camera
def camera(avi: Path, fps: float = 200.0) -> OpenCVCamera:
    return OpenCVCamera(OpenCVSection(device=str(avi), fps=fps, width=0, height=0), name="cam")


def test_opencv_camera_delivers_grey_timestamped_frames_from_a_file(avi: Path) -> None:
    before = time.time_ns()
    with camera(avi, fps=100.0) as cam:
        f = cam.read(timeout=2.0)
        assert f.image.shape == (H, W) and f.image.dtype == np.uint8
        assert before <= f.capture_ns <= time.time_ns()
        assert cam.size == (W, H)
        g = cam.read(timeout=2.0)
        assert g.index > f.index and g.capture_ns > f.capture_ns
    assert not cam.is_open and grab_threads() == []


def test_opencv_camera_never_returns_a_buffered_frame(avi: Path) -> None:
    with camera(avi, fps=200.0) as cam:
        first = cam.read(timeout=2.0)
        time.sleep(0.1)  # ~20 frames arrive meanwhile; only the newest may be returned
        f = cam.read(timeout=2.0)
        assert f.index - first.index > 2
        assert level(f.image) == f.index  # the content is that frame's, not an older one's
        assert cam.dropped >= f.index - first.index - 1


def test_opencv_camera_refuses_stale_frames_then_reports_the_loss(avi: Path) -> None:
    cam = camera(avi, fps=300.0)
    cam.open()
    try:
        # the file (the "camera") ends after ~0.1 s: its grab thread stops; the last frame ages
        deadline = time.monotonic() + 10.0
        while grab_threads() and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.15)
        with pytest.raises(StaleFrameError, match="old"):
            cam.read(timeout=1.0, max_age=0.1)
        with pytest.raises(SourceError, match="video ended") as err:
            cam.read(timeout=1.0)
        assert not isinstance(err.value, FrameTimeout | StaleFrameError)
        assert cam.dropped >= 1
        cam.close()
        cam.open()  # the camera "comes back"
        f = cam.read(timeout=2.0)
        assert f.index == 0 and level(f.image) == 0
    finally:
        cam.close()


@pytest.mark.parametrize(("device", "hint"), [
    ("/dev/video97", "v4l2-ctl"),
    (97, "video' group"),
    ("/nonexistent/clip.avi", "cannot be opened"),
])
def test_opencv_camera_missing_device_says_what_to_check(device: int | str, hint: str) -> None:
    cam = OpenCVCamera(OpenCVSection(device=device))
    with pytest.raises(SourceError, match=hint):
        cam.open()
    assert not cam.is_open


# ----------------------------------------------------------------------------- replays
def test_video_file_source_replays_every_frame_in_order_then_ends(avi: Path) -> None:
    with VideoFileSource(VideoSection(path=str(avi), fps=500.0)) as src:
        levels = [level(src.read(timeout=1.0).image) for _ in range(N_FRAMES)]
        with pytest.raises(EndOfStream):
            src.read(timeout=1.0)
    assert levels == list(range(N_FRAMES))


def test_video_file_source_loops(avi: Path) -> None:
    with VideoFileSource(VideoSection(path=str(avi), fps=0.0, loop=True)) as src:
        assert src.fps == pytest.approx(30.0)  # fps 0: the file's own rate
        src.fps = 1000.0
        levels = [level(src.read(timeout=1.0).image) for _ in range(N_FRAMES + 3)]
        a, b = src.read(timeout=1.0), src.read(timeout=1.0)
    assert levels == list(range(N_FRAMES)) + [0, 1, 2]
    assert (a.index, b.index) == (N_FRAMES + 3, N_FRAMES + 4)
    assert a.image is b.image  # the next read reuses the array: no allocation per frame


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    for i in (1, 2, 10, 11, 3):  # natural order: 1, 2, 3, 10, 11
        cv2.imwrite(str(tmp_path / f"frame_{i}_0.png"), np.full((H, W), STEP * i, np.uint8))
    (tmp_path / "notes.txt").write_text("not an image")
    return tmp_path


def test_image_folder_source_replays_in_natural_order_at_the_rate(folder: Path) -> None:
    fps = 50.0
    with ImageFolderSource(ImagesSection(folder=str(folder), fps=fps)) as src:
        frames = [src.read(timeout=1.0) for _ in range(5)]
        with pytest.raises(EndOfStream):
            src.read(timeout=1.0)
    assert [level(f.image) for f in frames] == [1, 2, 3, 10, 11]
    span = (frames[-1].capture_ns - frames[0].capture_ns) / 1e9
    assert span >= 3.5 / fps  # 4 periods: the replay never runs ahead of its rate


def test_image_folder_source_loops_and_reports_bad_folders(folder: Path,
                                                           tmp_path_factory: pytest.TempPathFactory) -> None:
    with ImageFolderSource(ImagesSection(folder=str(folder), fps=0.0, loop=True)) as src:
        assert [level(src.read().image) for _ in range(7)] == [1, 2, 3, 10, 11, 1, 2]
    with pytest.raises(SourceError, match="not found"):
        ImageFolderSource(ImagesSection(folder=str(folder / "missing"))).open()
    with pytest.raises(SourceError, match="no files match"):
        ImageFolderSource(ImagesSection(folder=str(folder), pattern="*.jpg")).open()
    assert natural_key("frame_2_0.png") < natural_key("frame_10_0.png")


def test_image_folder_source_reads_the_real_tactip_frames(real_data: Path) -> None:
    src = ImageFolderSource(ImagesSection(folder=str(real_data / "frames_bw"), fps=0.0))
    with src:
        f = src.read()
    assert len(src.files) == 1000
    assert f.image.shape == (256, 256) and f.image.dtype == np.uint8
    assert src.files[0].name == "frame_1_0.png"


# ----------------------------------------------------------------------------- picamera2
def test_picamera_source_without_picamera2_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "picamera2", None)  # import picamera2 -> ImportError
    with pytest.raises(SourceSetupError, match="apt install python3-picamera2"):
        PicameraSource(PicameraSection()).open()


@pytest.mark.system  # runs the agent: not in make test-fast
def test_a_picamera2_that_fails_to_import_names_the_numpy_mismatch(tmp_path: Path) -> None:
    """What Pi OS's picamera2 does beside a numpy 2 from PyPI (raspberrypi/picamera2 #1088):
    the agent stops at once with one line and exit status 2, which its unit does not restart."""
    fake = tmp_path / "picamera2"
    fake.mkdir()
    (fake / "__init__.py").write_text('raise ValueError("numpy.dtype size changed, may indicate binary '
                                      'incompatibility. Expected 96 from C header, got 88 from PyObject")\n')
    cfg = tmp_path / "edge.toml"
    cfg.write_text('rig = "gr2"\nsensor = "left"\n[source]\nkind = "picamera"\n')
    r = subprocess.run([sys.executable, "-m", "inhand.edge.cli", "run", "--config", str(cfg)], cwd=tmp_path,
                       capture_output=True, text=True, timeout=60,
                       env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(tmp_path), "ZENOH_CONFIG": ""})
    assert r.returncode == 2, r.stderr
    err = [line for line in r.stderr.splitlines() if "error:" in line]
    assert len(err) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "numpy.dtype size changed" in err[0] and "provision-pi.sh --picamera" in err[0]


class FakeRequest:
    def __init__(self, cam: FakePicamera2) -> None:
        self.cam = cam
        h, w = cam.size[1], cam.size[0]
        self.yuv = np.zeros((h * 3 // 2, w + 16), np.uint8)  # padded stride, chroma below
        self.yuv[:h, :w] = cam.frames % 256
        self.yuv[h:] = 128

    def make_array(self, name: str) -> np.ndarray:
        assert name == "main"
        return self.yuv

    def get_metadata(self) -> dict[str, Any]:
        return {"SensorTimestamp": time.clock_gettime_ns(time.CLOCK_BOOTTIME) - 5_000_000}

    def release(self) -> None:
        self.cam.released += 1


class FakePicamera2:
    """Implements inhand.edge.sources.picamera.Picamera2Like, as libcamera would on a Pi."""

    instances: list[FakePicamera2] = []

    def __init__(self, camera_num: int = 0) -> None:
        self.camera_num = camera_num
        self.size = (0, 0)
        self.controls: dict[str, Any] = {}
        self.frames = 0
        self.released = 0
        self.calls: list[str] = []
        self.fail_after: int | None = None
        FakePicamera2.instances.append(self)

    def create_video_configuration(self, main: dict[str, Any], controls: dict[str, Any],
                                   buffer_count: int) -> dict[str, Any]:
        return {"main": main, "controls": controls, "buffer_count": buffer_count}

    def configure(self, config: dict[str, Any]) -> None:
        assert config["main"]["format"] == "YUV420"
        self.size = config["main"]["size"]
        self.controls.update(config["controls"])

    def set_controls(self, controls: dict[str, Any]) -> None:
        self.controls.update(controls)

    def start(self) -> None:
        self.calls.append("start")

    def capture_request(self) -> FakeRequest:
        time.sleep(0.005)
        self.frames += 1
        if self.fail_after is not None and self.frames > self.fail_after:
            raise RuntimeError("Camera frontend has timed out!")
        return FakeRequest(self)

    def stop(self) -> None:
        self.calls.append("stop")

    def close(self) -> None:
        self.calls.append("close")


@pytest.fixture
def fake_picamera2(monkeypatch: pytest.MonkeyPatch) -> type[FakePicamera2]:
    FakePicamera2.instances = []
    monkeypatch.setitem(sys.modules, "picamera2", types.SimpleNamespace(Picamera2=FakePicamera2))
    return FakePicamera2


def test_picamera_source_locks_exposure_and_serves_the_y_plane(fake_picamera2: type[FakePicamera2]) -> None:
    cfg = PicameraSection(width=64, height=48, fps=50.0, exposure_us=8000, analogue_gain=2.0,
                          colour_gains=(1.5, 1.8))
    before = time.time_ns()
    with PicameraSource(cfg) as src:
        f = src.read(timeout=2.0)
        g = src.read(timeout=2.0)
    cam = fake_picamera2.instances[0]
    assert f.image.shape == (48, 64) and int(f.image[0, 0]) >= 1 and g.index > f.index
    assert cam.controls["AeEnable"] is False and cam.controls["ExposureTime"] == 8000
    assert cam.controls["AwbEnable"] is False and cam.controls["ColourGains"] == (1.5, 1.8)
    assert cam.controls["FrameDurationLimits"] == (20000, 20000)
    # capture time from SensorTimestamp: 5 ms before the request came back
    assert before - 10_000_000 <= f.capture_ns <= time.time_ns() - 4_000_000
    assert cam.calls[-2:] == ["stop", "close"] and cam.released >= 2


def test_picamera_source_reports_a_failing_camera(fake_picamera2: type[FakePicamera2]) -> None:
    src = PicameraSource(PicameraSection(width=32, height=32))
    src.open()
    try:
        fake_picamera2.instances[0].fail_after = 2
        with pytest.raises(SourceError, match="timed out"):
            for _ in range(20):
                src.read(timeout=1.0)
    finally:
        src.close()
    assert fake_picamera2.instances[0].calls[-2:] == ["stop", "close"]


# ----------------------------------------------------------------------------- synthetic
@pytest.fixture
def sessions() -> Any:
    port = free_loopback_port()
    with open_session(loopback_config(port)) as world, open_session(loopback_config(connect_ports=[port])) as edge:
        time.sleep(0.2)  # let the two peers connect
        yield world, edge


def grid_pins(n_side: int = 6, pitch: float = 40.0, w: int = 320, h: int = 240) -> np.ndarray:
    xs = (np.arange(n_side) - (n_side - 1) / 2) * pitch + (w - 1) / 2
    ys = (np.arange(n_side) - (n_side - 1) / 2) * pitch * 0.7 + (h - 1) / 2
    return np.array([(x, y) for y in ys for x in xs], np.float32)


def contact(pins: np.ndarray, w: int = 320, h: int = 240, sensor: str = "left") -> bytes:
    return wire.encode(wire.SensorContact(rig="gr2", sensor=sensor, world_seq=1, time_ns=time.time_ns(),
                                          width=w, height=h, pins=pins, pose=0.0))


@pytest.mark.system
def test_synthetic_camera_renders_the_newest_contact(sessions: Any) -> None:
    world, edge = sessions
    key = keys.sim_contact("gr2", "left")
    render = RenderParams(width=320, height=240, pin_radius=3.0, surround=False, glints=0)
    cam = SyntheticCamera(SyntheticSection(fps=100.0, seed=3, render=render), edge, "gr2", "left")
    pins = grid_pins()
    with cam:
        with pytest.raises(FrameTimeout, match="twin world"):
            cam.read(timeout=0.1)  # nothing published yet
        time.sleep(0.1)
        world.put(key, contact(pins - 5.0))
        world.put(key, contact(pins))  # only the newest is kept
        time.sleep(0.2)
        f = cam.read(timeout=1.0)
        assert cam.last_truth is not None and np.abs(cam.last_truth - pins).max() < 0.6
        world.put(key, b"\x93garbage")
        time.sleep(0.2)
        g = cam.read(timeout=1.0)  # a bad message is counted; the scene stays the last one
        assert cam.bad_messages == 1 and np.abs(cam.last_truth - pins).max() < 0.6
        world.put(key, contact(pins + 5.0))
        time.sleep(0.2)
        cam.read(timeout=1.0)
        assert np.abs(cam.last_truth - (pins + 5.0)).max() < 0.6
    assert f.image.shape == (240, 320) and g.index == f.index + 1
    det = PinDetector().detect(g.image)
    assert len(det) == len(pins)
    truth = pins.astype(np.float64)
    d = np.linalg.norm(det.centres[:, None, :] - truth[None, :, :], axis=2).min(axis=1)
    assert np.median(d) < 0.5  # the real detector finds the rendered pins where they were drawn


@pytest.mark.system
def test_synthetic_camera_drops_a_contact_of_another_size(sessions: Any, caplog: Any) -> None:
    """A twin of another image size (or someone else's message) is refused and counted,
    never rendered, and never costs the camera: the stream goes on with the next good one."""
    world, edge = sessions
    cam = SyntheticCamera(SyntheticSection(render=RenderParams(width=320, height=240)), edge, "gr2", "left")
    with cam:
        time.sleep(0.1)
        world.put(keys.sim_contact("gr2", "left"), contact(grid_pins(), w=640, h=480))
        time.sleep(0.2)
        with pytest.raises(FrameTimeout, match="no SensorContact"):
            cam.read(timeout=0.5)
        assert cam.bad_messages == 1
        assert any("renders 320x240" in r.getMessage() for r in caplog.records)
        world.put(keys.sim_contact("gr2", "left"), contact(grid_pins(), w=320, h=240))
        time.sleep(0.2)
        assert cam.read(timeout=1.0).image.shape[:2] == (240, 320)
        assert cam.is_open


@pytest.mark.system
def test_make_source_builds_the_configured_kind(avi: Path, sessions: Any) -> None:
    _, edge = sessions
    base: dict[str, Any] = dict(rig="gr2", sensor="left")
    assert isinstance(make_source(SourceSection(kind="opencv"), **base), OpenCVCamera)
    assert isinstance(make_source(SourceSection(kind="picamera"), **base), PicameraSource)
    assert isinstance(make_source(SourceSection(kind="video", video=VideoSection(path=str(avi))), **base),
                      VideoFileSource)
    assert isinstance(make_source(SourceSection(kind="images", images=ImagesSection(folder=".")), **base),
                      ImageFolderSource)
    assert isinstance(make_source(SourceSection(kind="synthetic"), session=edge, **base), SyntheticCamera)
    with pytest.raises(SourceError, match="session"):
        make_source(SourceSection(kind="synthetic"), **base)
