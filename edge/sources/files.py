"""Replays of recorded frames: a video file or a folder of images, at a fixed rate.

Unlike a camera, a replay never skips a frame: ``read`` waits until the next frame is due
(at most ``fps`` frames per second; ``fps`` 0 = as fast as they can be read) and returns it,
stamped with the time it became due. At the end it raises :class:`EndOfStream`, or starts
again when ``loop`` is set. Used for offline runs, tests and benchmarks on recorded data.
"""

from __future__ import annotations

import logging
import re
import time
from pathlib import Path

import cv2
import numpy as np

from inhand.edge.config import ImagesSection, VideoSection
from inhand.edge.sources.base import (
    EndOfStream,
    Frame,
    FrameSource,
    FrameTimeout,
    SourceError,
    check_age,
)

log = logging.getLogger(__name__)

__all__ = ["ImageFolderSource", "VideoFileSource", "natural_key"]


def natural_key(name: str) -> list[object]:
    """Sort key that orders embedded numbers by value: ``frame_2`` before ``frame_10``."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


class _Paced(FrameSource):
    """Shared pacing of replays: frame ``k`` is due ``k / fps`` s after the first."""

    def __init__(self, fps: float, loop: bool, name: str) -> None:
        super().__init__()
        self.fps = fps
        self.loop = loop
        self.name = name
        self._next_t = 0.0
        self._index = 0
        self._open = False

    @property
    def is_open(self) -> bool:
        return self._open

    def _wait_due(self, timeout: float) -> None:
        if not self.fps:
            return
        now = time.monotonic()
        delay = self._next_t - now
        if delay > timeout:
            time.sleep(max(timeout, 0.0))
            raise FrameTimeout(f"{self.name}: next frame due in {delay:.3f} s")
        if delay > 0:
            time.sleep(delay)
            now = self._next_t
        # A reader that fell behind gets the next frame at once, without a burst after.
        self._next_t = max(self._next_t + 1.0 / self.fps, now)

    def _deliver(self, image: np.ndarray, capture_ns: int, max_age: float | None) -> Frame:
        frame = Frame(image, capture_ns, self._index)
        self._index += 1
        check_age(frame, max_age, self.name)  # fresh by construction; kept for the contract
        return frame

    def _start_pacing(self) -> None:
        self._next_t = time.monotonic()
        self._index = 0


class VideoFileSource(_Paced):
    """A video file (anything OpenCV's FFmpeg backend decodes) behind :class:`FrameSource`."""

    kind = "video"

    def __init__(self, cfg: VideoSection, name: str = "video") -> None:
        super().__init__(cfg.fps, cfg.loop, name)
        self.cfg = cfg
        self._cap: cv2.VideoCapture | None = None
        self._decoded: np.ndarray | None = None
        self._gray: np.ndarray | None = None

    def describe(self) -> str:
        return f"video {self.cfg.path} @ {self.fps:g} fps{' (loop)' if self.loop else ''}"

    def open(self) -> None:
        if self._open:
            return
        cap = self._capture()
        if not self.cfg.fps:
            file_fps = cap.get(cv2.CAP_PROP_FPS)
            self.fps = file_fps if 0 < file_fps < 10000 else 30.0
        self._cap = cap
        self._open = True
        self._start_pacing()
        log.info("%s: replaying %s at %.1f fps", self.name, self.cfg.path, self.fps)

    def _capture(self) -> cv2.VideoCapture:
        path = self.cfg.path
        if not Path(path).is_file():
            raise SourceError(f"{self.name}: video file {path!r} not found (source.video.path)")
        cap = cv2.VideoCapture(path, cv2.CAP_ANY)
        if not cap.isOpened():
            cap.release()
            raise SourceError(f"{self.name}: OpenCV cannot decode {path!r}: is it a video file?")
        return cap

    def read(self, timeout: float = 1.0, max_age: float | None = None) -> Frame:
        cap = self._cap
        if cap is None:
            raise SourceError(f"{self.name}: read() before open()")
        self._wait_due(timeout)
        capture_ns = time.time_ns()  # when the frame was due, before decoding it
        ok, self._decoded = cap.read(self._decoded)
        if not ok and self.loop:
            cap.release()
            cap = self._cap = self._capture()
            ok, self._decoded = cap.read(self._decoded)
        if not ok or self._decoded is None:
            raise EndOfStream(f"{self.name}: end of {self.cfg.path} after {self._index} frames")
        image = self._decoded
        if self.cfg.gray and image.ndim == 3:
            self._gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY, dst=self._gray)
            image = self._gray
        return self._deliver(image, capture_ns, max_age)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
        self._cap = None
        self._open = False


class ImageFolderSource(_Paced):
    """The images in a folder matching a glob pattern, in natural order."""

    kind = "images"

    def __init__(self, cfg: ImagesSection, name: str = "images") -> None:
        super().__init__(cfg.fps, cfg.loop, name)
        self.cfg = cfg
        self.files: list[Path] = []
        self._pos = 0

    def describe(self) -> str:
        return (f"images {self.cfg.folder}/{self.cfg.pattern} @ {self.fps:g} fps"
                f"{' (loop)' if self.loop else ''}")

    def open(self) -> None:
        if self._open:
            return
        folder = Path(self.cfg.folder)
        if not folder.is_dir():
            raise SourceError(f"{self.name}: image folder {str(folder)!r} not found (source.images.folder)")
        files = sorted((p for p in folder.glob(self.cfg.pattern) if p.is_file()),
                       key=lambda p: natural_key(p.name))
        if not files:
            raise SourceError(
                f"{self.name}: no files match {self.cfg.pattern!r} in {str(folder)!r} "
                "(source.images.pattern)"
            )
        self.files = files
        self._pos = 0
        self._open = True
        self._start_pacing()
        log.info("%s: replaying %d images from %s at %g fps", self.name, len(files), folder, self.fps)

    def read(self, timeout: float = 1.0, max_age: float | None = None) -> Frame:
        if not self._open:
            raise SourceError(f"{self.name}: read() before open()")
        if self._pos >= len(self.files):
            if not self.loop:
                raise EndOfStream(f"{self.name}: all {len(self.files)} images replayed")
            self._pos = 0
        self._wait_due(timeout)
        capture_ns = time.time_ns()  # when the frame was due, before reading it
        path = self.files[self._pos]
        self._pos += 1
        flags = cv2.IMREAD_GRAYSCALE if self.cfg.gray else cv2.IMREAD_COLOR
        image = cv2.imread(str(path), flags)
        if image is None:
            raise SourceError(f"{self.name}: cannot read image {str(path)!r} (corrupt or not an image)")
        return self._deliver(image, capture_ns, max_age)

    def close(self) -> None:
        self._open = False
