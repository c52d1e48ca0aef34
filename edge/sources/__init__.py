"""Frame sources: cameras, replays and the twin's synthetic camera behind one interface.

``make_source(cfg.source, rig=..., sensor=..., session=...)`` builds the source a config asks
for (it does not open it). The table below is explicit: no registration by import side
effect, and a backend's module (and its SDK) is imported only when it is chosen.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

import zenoh

from inhand.edge.config import OVERHEAD_CAMERA, SYNTHETIC_CAMERA, SourceSection
from inhand.edge.sources.base import (
    EndOfStream,
    Frame,
    FrameSource,
    FrameTimeout,
    LatestFrame,
    SourceError,
    SourceSetupError,
    StaleFrameError,
    ThreadedSource,
)

__all__ = [
    "EndOfStream",
    "Frame",
    "FrameSource",
    "FrameTimeout",
    "LatestFrame",
    "SourceError",
    "SourceSetupError",
    "StaleFrameError",
    "ThreadedSource",
    "make_source",
]


def _cls(module: str, name: str) -> Callable[..., FrameSource]:
    return getattr(importlib.import_module(module), name)  # type: ignore[no-any-return]


def make_source(
    cfg: SourceSection, *, rig: str, sensor: str, session: zenoh.Session | None = None
) -> FrameSource:
    """The (unopened) source of ``cfg.kind``; ``session`` is needed by the twin's cameras
    (``synthetic``, ``overhead``) only."""
    name = f"{cfg.kind}-{sensor}"
    if cfg.kind == "opencv":
        return _cls("inhand.edge.sources.opencv_camera", "OpenCVCamera")(cfg.opencv, name)
    if cfg.kind == "picamera":
        return _cls("inhand.edge.sources.picamera", "PicameraSource")(cfg.picamera, name)
    if cfg.kind == "video":
        return _cls("inhand.edge.sources.files", "VideoFileSource")(cfg.video, name)
    if cfg.kind == "images":
        return _cls("inhand.edge.sources.files", "ImageFolderSource")(cfg.images, name)
    if cfg.kind == "synthetic":
        if session is None:
            raise SourceError("the synthetic source needs the agent's zenoh session")
        return _cls(SYNTHETIC_CAMERA, "SyntheticCamera")(cfg.synthetic, session, rig, sensor, name)
    if cfg.kind == "overhead":
        if session is None:
            raise SourceError("the overhead camera needs the agent's zenoh session")
        return _cls(OVERHEAD_CAMERA, "OverheadCamera")(cfg.overhead, session, rig, name)
    raise SourceError(f"unknown source kind {cfg.kind!r}")
