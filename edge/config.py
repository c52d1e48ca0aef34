"""The edge agent's TOML configuration, loaded into frozen, validated dataclasses.

Schema (every key optional unless marked; units in the names: ``_s`` seconds, ``_hz``)::

    rig = "gr2"                    # required: the rig this sensor belongs to
    sensor = "left"                # required: this sensor's name (a key chunk)
    reference_file = ""            # rest pins written by `inhand-edge calibrate`;
                                   # "" = calibrate from the first frames at start
    health_period_s = 5.0          # also put SensorHealth on the health key this often (0: off)
    frame_timeout_s = 2.0          # no frame for this long = the camera is lost
    max_frame_age_s = 0.25         # a newer-than-this frame or none: older ones are dropped

    [source]    kind = "opencv" | "picamera" | "video" | "images" | "synthetic" | "overhead"
    [source.opencv]     device (index, /dev/videoN or a video file), backend "any"|"v4l2",
                        fourcc ("MJPG"), width, height, fps, exposure, white_balance_k,
                        gray, realtime, max_failures
    [source.picamera]   camera_num, width, height, fps, exposure_us, analogue_gain,
                        colour_gains = [red, blue]
    [source.video]      path, fps (0: the file's), loop, gray
    [source.images]     folder, pattern, fps, loop, gray
    [source.synthetic]  the twin's camera: fps, seed, [source.synthetic.render]
                        (inhand.twin.camera.SyntheticSection; the render table must match
                        the twin's [sensors.<name>.render])
    [source.overhead]   the twin's overhead truth camera (a marker on the object's end face;
                        inhand.twin.overhead.OverheadSection): for ``inhand-edge truth``
    [detect]    inhand.edge.detect.DetectParams
    [track]     inhand.edge.track.TrackParams
    [calibrate] at_start = true, frames = 30
    [publish]   max_rate_hz (0: the camera's rate), preview_hz (<= 2; 0: off), jpeg_quality
    [reconnect] backoff_min_s, backoff_max_s
    [zenoh]     inhand.common.config.ZenohSection

Relative paths (reference file, video, image folder, zenoh config file) are relative to the
config file's folder, so a config and its reference can be moved together.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from inhand.common.config import ZenohSection, from_dict, load, setting
from inhand.common.keys import check_name
from inhand.edge.detect import DetectParams
from inhand.edge.track import TrackParams

__all__ = [
    "CalibrateSection",
    "EdgeConfig",
    "ImagesSection",
    "OpenCVSection",
    "PicameraSection",
    "PublishSection",
    "ReconnectSection",
    "SourceSection",
    "VideoSection",
    "load_edge_config",
]

SOURCE_KINDS = ("opencv", "picamera", "video", "images", "synthetic", "overhead")
#: The module of the twin's camera, the ``synthetic`` source.
SYNTHETIC_CAMERA = "inhand.twin.camera"
OVERHEAD_CAMERA = "inhand.twin.overhead"  # the twin's truth camera: a marker on the object's end


@dataclass(frozen=True)
class OpenCVSection:
    """A ``cv2.VideoCapture`` camera. ``device``: an index (0), a path (/dev/video0) or a
    video file (replayed at ``fps`` when ``realtime``). ``width``/``height``/``fps`` 0: the
    driver's default. ``exposure`` (driver units; V4L2: 100 µs) and ``white_balance_k``
    (kelvin) lock those controls; unset, the camera's automatics run (warned). ``gray``:
    convert to grey in the grab thread (the detector needs grey). ``max_failures``: failed
    grabs in a row that mean the camera has gone."""

    device: int | str = 0
    backend: Literal["any", "v4l2"] = "v4l2"
    fourcc: str = ""
    width: int = setting(640, lo=0, hi=16384)
    height: int = setting(480, lo=0, hi=16384)
    fps: float = setting(30.0, lo=0.0, hi=1000.0)
    exposure: float | None = None
    white_balance_k: float | None = setting(None, lo=1000.0, hi=15000.0)
    gray: bool = True
    realtime: bool = True
    max_failures: int = setting(5, lo=1, hi=10000)

    def __post_init__(self) -> None:
        if self.fourcc and (len(self.fourcc) != 4 or not self.fourcc.isascii()):
            raise ValueError(f"source.opencv.fourcc must be 4 ASCII characters such as 'MJPG', got {self.fourcc!r}")
        if isinstance(self.device, str) and not self.device:
            raise ValueError("source.opencv.device must be an index, a /dev/video path or a file")


@dataclass(frozen=True)
class PicameraSection:
    """A Raspberry Pi camera through picamera2 (YUV420; the Y plane is the grey frame).
    ``exposure_us``/``analogue_gain`` lock exposure; ``colour_gains`` ``[red, blue]`` lock
    white balance; unset, the automatics run (warned)."""

    camera_num: int = setting(0, lo=0, hi=16)
    width: int = setting(640, lo=16, hi=8192)
    height: int = setting(480, lo=16, hi=8192)
    fps: float = setting(30.0, lo=0.1, hi=1000.0)
    exposure_us: int | None = setting(None, lo=1, hi=10_000_000)
    analogue_gain: float | None = setting(None, lo=1.0, hi=64.0)
    colour_gains: tuple[float, float] | None = setting(None, lo=0.0, hi=32.0)
    buffer_count: int = setting(3, lo=2, hi=16)


@dataclass(frozen=True)
class VideoSection:
    """A video file replayed at ``fps`` (0: the file's own rate; frames are never skipped)."""

    path: str = ""
    fps: float = setting(0.0, lo=0.0, hi=10000.0)
    loop: bool = False
    gray: bool = True


@dataclass(frozen=True)
class ImagesSection:
    """A folder of images (``pattern``, in natural order: frame_2 before frame_10) replayed
    at ``fps`` (0: as fast as they are read)."""

    folder: str = ""
    pattern: str = "*.png"
    fps: float = setting(30.0, lo=0.0, hi=10000.0)
    loop: bool = False
    gray: bool = True


@dataclass(frozen=True)
class SourceSection:
    """Where frames come from: ``kind`` picks one of the sub-sections (the others are unused)."""

    kind: Literal["opencv", "picamera", "video", "images", "synthetic", "overhead"] = "opencv"
    opencv: OpenCVSection = field(default_factory=OpenCVSection)
    picamera: PicameraSection = field(default_factory=PicameraSection)
    video: VideoSection = field(default_factory=VideoSection)
    images: ImagesSection = field(default_factory=ImagesSection)
    # The twin's camera reads this table (inhand.twin.camera.SyntheticSection). It is kept as
    # read so that a sensor's own config never imports the twin; load_edge_config checks it.
    synthetic: dict[str, Any] = field(default_factory=dict)
    # The twin's overhead camera (inhand.twin.overhead.OverheadSection), likewise.
    overhead: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind == "video" and not self.video.path:
            raise ValueError("kind = 'video' needs source.video.path (a video file)")
        if self.kind == "images" and not self.images.folder:
            raise ValueError("kind = 'images' needs source.images.folder (a folder of images)")

    @property
    def needs_session(self) -> bool:
        """True when the source itself talks Zenoh (the twin's cameras)."""
        return self.kind in ("synthetic", "overhead")


@dataclass(frozen=True)
class PublishSection:
    """``max_rate_hz``: publish at most this often (0: every frame; frames over the cap are
    skipped before detection); ``preview_hz``: JPEG previews with the pins drawn (<= 2 Hz,
    0: off)."""

    max_rate_hz: float = setting(0.0, lo=0.0, hi=10000.0)
    preview_hz: float = setting(1.0, lo=0.0, hi=2.0)
    jpeg_quality: int = setting(70, lo=10, hi=100)


@dataclass(frozen=True)
class ReconnectSection:
    """Exponential backoff between attempts to reopen a lost camera, seconds."""

    backoff_min_s: float = setting(0.5, lo=0.01, hi=600.0)
    backoff_max_s: float = setting(10.0, lo=0.01, hi=3600.0)

    def __post_init__(self) -> None:
        if self.backoff_min_s > self.backoff_max_s:
            raise ValueError(
                f"backoff_min_s ({self.backoff_min_s}) is above backoff_max_s ({self.backoff_max_s})"
            )


@dataclass(frozen=True)
class CalibrateSection:
    """Without a ``reference_file``, ``at_start`` takes the reference (rest) pins as the
    per-pin median of the first ``frames`` frames (the sensor must not be touched then)."""

    at_start: bool = True
    frames: int = setting(30, lo=1, hi=100000)


@dataclass(frozen=True)
class EdgeConfig:
    """One edge agent: one sensor of one rig (see the module docstring for the schema)."""

    rig: str
    sensor: str
    reference_file: str = ""
    health_period_s: float = setting(5.0, lo=0.0, hi=3600.0)
    frame_timeout_s: float = setting(2.0, lo=0.05, hi=600.0)
    max_frame_age_s: float = setting(0.25, lo=0.001, hi=60.0)
    source: SourceSection = field(default_factory=SourceSection)
    detect: DetectParams = field(default_factory=DetectParams)
    track: TrackParams = field(default_factory=TrackParams)
    calibrate: CalibrateSection = field(default_factory=CalibrateSection)
    publish: PublishSection = field(default_factory=PublishSection)
    reconnect: ReconnectSection = field(default_factory=ReconnectSection)
    zenoh: ZenohSection = field(default_factory=ZenohSection)

    def __post_init__(self) -> None:
        check_name(self.rig, "rig")
        check_name(self.sensor, "sensor")


def _resolve(base: Path, value: str) -> str:
    if not value or os.path.isabs(value):
        return value
    return str((base / value).resolve())


def resolve_source_paths(src: SourceSection, base: str | Path) -> SourceSection:
    """``src`` with its relative file paths (a video, an image folder, a device file) made
    relative to folder ``base``."""
    base = Path(base)
    device = src.opencv.device
    if isinstance(device, str) and not device.startswith("/dev/") and os.path.exists(base / device):
        device = _resolve(base, device)
    return dataclasses.replace(
        src,
        opencv=dataclasses.replace(src.opencv, device=device),
        video=dataclasses.replace(src.video, path=_resolve(base, src.video.path)),
        images=dataclasses.replace(src.images, folder=_resolve(base, src.images.folder)),
    )


def resolve_paths(cfg: EdgeConfig, base: str | Path) -> EdgeConfig:
    """``cfg`` with its relative file paths made relative to folder ``base``."""
    base = Path(base)
    return dataclasses.replace(
        cfg,
        reference_file=_resolve(base, cfg.reference_file),
        source=resolve_source_paths(cfg.source, base),
        zenoh=dataclasses.replace(cfg.zenoh, config_file=_resolve(base, cfg.zenoh.config_file)),
    )


def load_edge_config(path: str | Path) -> EdgeConfig:
    """Read an edge TOML file; raises :class:`inhand.common.errors.ConfigError` naming file and key."""
    cfg = load(EdgeConfig, path)
    if cfg.source.kind == "synthetic" or cfg.source.synthetic:
        # Only a twin's edge config names the synthetic camera, a plug-in that checks its own
        # table (named by string: the twin is not a dependency of a sensor's Pi).
        section = importlib.import_module(SYNTHETIC_CAMERA).SyntheticSection
        from_dict(section, cfg.source.synthetic, source=str(path), prefix="source.synthetic.")
    check_plugin_tables(cfg.source, path)
    return resolve_paths(cfg, Path(path).resolve().parent)


def check_plugin_tables(source: SourceSection, path: str | Path) -> None:
    """Check the twin cameras' tables of a config that names them (imported only then)."""
    if source.kind == "overhead" or source.overhead:
        section = importlib.import_module(OVERHEAD_CAMERA).OverheadSection
        from_dict(section, source.overhead, source=str(path), prefix="source.overhead.")
