"""A camera through OpenCV's ``VideoCapture``: a USB webcam (V4L2), a device path, or a file.

A grab thread owns the ``VideoCapture`` (one owner per resource: it opens nothing, but it
alone grabs, retrieves and finally releases it) and keeps only the newest frame with its
capture time, so the agent never processes a frame that sat in the driver's queue. The
driver's own queue is cut to one buffer where the backend allows (``CAP_PROP_BUFFERSIZE``).

Exposure and white balance are locked from the config when given, because auto-exposure
drifts with contact and would move the pins' brightness (and so their thresholded shape).
Values the driver refused are logged with what it reports instead.

Given a video *file* instead of a device, the same class replays it at ``fps`` like a camera
(``realtime``): that is how it is tested on machines without a camera. The end of the file
is then the camera "disappearing".
"""

from __future__ import annotations

import logging
import os
import stat
import time

import cv2
import numpy as np

from inhand.edge.config import OpenCVSection
from inhand.edge.sources.base import LatestFrame, SourceError, ThreadedSource

log = logging.getLogger(__name__)

__all__ = ["OpenCVCamera"]

# V4L2's CAP_PROP_AUTO_EXPOSURE values (OpenCV passes them through): manual, aperture priority.
_V4L2_EXPOSURE_MANUAL = 1.0
_V4L2_EXPOSURE_AUTO = 3.0


def _is_file(device: int | str) -> bool:
    if isinstance(device, int):
        return False
    try:
        return stat.S_ISREG(os.stat(device).st_mode)
    except OSError:
        return False


class OpenCVCamera(ThreadedSource):
    """``cv2.VideoCapture`` behind :class:`FrameSource`; settings from :class:`OpenCVSection`."""

    kind = "opencv"

    def __init__(self, cfg: OpenCVSection, name: str = "camera") -> None:
        super().__init__(name)
        self.cfg = cfg
        self._is_file = False
        self.size: tuple[int, int] | None = None  # (width, height) the driver delivers

    def describe(self) -> str:
        c = self.cfg
        return (f"opencv {c.device} ({c.backend}) {c.width or '?'}x{c.height or '?'}"
                f"{' ' + c.fourcc if c.fourcc else ''} @ {c.fps:g} fps")

    def open(self) -> None:
        if self._thread is not None:
            return
        c = self.cfg
        self._is_file = _is_file(c.device)
        api = cv2.CAP_V4L2 if c.backend == "v4l2" and not self._is_file else cv2.CAP_ANY
        cap = cv2.VideoCapture(c.device, api)
        if not cap.isOpened():
            cap.release()
            raise SourceError(self._missing_message())
        try:
            self._configure(cap)
            ok = cap.grab()
            if not ok:
                raise SourceError(
                    f"camera {c.device!r} opened but delivers no frames: is another program "
                    "using it (fuser -v /dev/video*), or is the format/size unsupported "
                    "(v4l2-ctl --list-formats-ext)?"
                )
        except BaseException:
            cap.release()
            raise
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self.size = (w, h)
        log.info("%s: opened (%s backend, delivering %dx%d)", self.name, cap.getBackendName(), w, h)
        self._start(self._grab_loop, cap, time.time_ns())

    def _missing_message(self) -> str:
        d = self.cfg.device
        if isinstance(d, int) or (isinstance(d, str) and d.startswith("/dev/")):
            return (
                f"camera {d!r} cannot be opened: check the cable and `v4l2-ctl --list-devices`, "
                "that this user is in the 'video' group, and that no other program holds it"
            )
        return f"video {d!r} cannot be opened: check that the file exists and OpenCV can decode it"

    def _configure(self, cap: cv2.VideoCapture) -> None:
        c = self.cfg
        if c.fourcc:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*c.fourcc))
        if c.width:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, c.width)
        if c.height:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, c.height)
        if c.fps and not self._is_file:
            cap.set(cv2.CAP_PROP_FPS, c.fps)
        if self._is_file:
            return  # a replay has no driver queue, exposure or white balance
        if not cap.set(cv2.CAP_PROP_BUFFERSIZE, 1):
            log.info("%s: the backend ignores CAP_PROP_BUFFERSIZE; the grab thread still "
                     "keeps only the newest frame", self.name)
        if c.exposure is not None:
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, _V4L2_EXPOSURE_MANUAL)
            self._set_checked(cap, cv2.CAP_PROP_EXPOSURE, c.exposure, "exposure")
        else:
            log.warning("%s: exposure not set in [source.opencv]; auto-exposure drifts with "
                        "contact, so lock it (exposure = ...) for real runs", self.name)
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, _V4L2_EXPOSURE_AUTO)
        if c.white_balance_k is not None:
            cap.set(cv2.CAP_PROP_AUTO_WB, 0)
            self._set_checked(cap, cv2.CAP_PROP_WB_TEMPERATURE, c.white_balance_k, "white balance")

    def _set_checked(self, cap: cv2.VideoCapture, prop: int, value: float, what: str) -> None:
        ok = cap.set(prop, value)
        got = cap.get(prop)
        if not ok or abs(got - value) > 1e-6 * max(1.0, abs(value)):
            log.warning("%s: asked for %s %g, the driver reports %g", self.name, what, value, got)

    def _capture_ns(self, cap: cv2.VideoCapture, now_ns: int, mono_ns: int) -> int:
        """The capture time on the wall clock: the V4L2 buffer's timestamp where it is sane.

        V4L2 stamps a buffer with CLOCK_MONOTONIC when its first byte arrived, which is
        earlier (by up to a frame) than grab() returning; that matters for epoch stamping.
        """
        if self._is_file:
            return now_ns
        msec = cap.get(cv2.CAP_PROP_POS_MSEC)
        lag_ns = mono_ns - int(msec * 1e6)
        if 0 <= lag_ns < 1_000_000_000:
            return now_ns - lag_ns
        return now_ns

    def _grab_loop(self, slot: LatestFrame, cap: cv2.VideoCapture, opened_ns: int) -> None:
        """Grab, decode and publish frames until stopped or the camera fails (owns ``cap``)."""
        c = self.cfg
        gray = c.gray
        decoded: np.ndarray | None = None
        failures = 0
        period = 1.0 / (c.fps or cap.get(cv2.CAP_PROP_FPS) or 30.0)
        next_t = time.monotonic()
        first = True  # open() grabbed one frame already
        try:
            while not self._stop.is_set():
                if self._is_file and c.realtime:
                    # Deliver a file at the camera's rate, as a camera would.
                    delay = next_t - time.monotonic()
                    if delay > 0 and self._stop.wait(delay):
                        break
                    next_t = max(next_t + period, time.monotonic() - period)
                ok = True if first else cap.grab()
                first = False
                now_ns, mono_ns = time.time_ns(), time.monotonic_ns()
                if ok:
                    ok, decoded = cap.retrieve(decoded)
                if not ok or decoded is None:
                    failures += 1
                    if failures >= c.max_failures:
                        what = "video ended" if self._is_file else "camera stopped delivering frames"
                        slot.fail(SourceError(
                            f"{self.name}: {what} ({failures} failed grabs in a row): "
                            "check the cable and power; the agent reopens it with backoff"
                        ))
                        return
                    continue
                failures = 0
                capture_ns = self._capture_ns(cap, now_ns, mono_ns)
                if gray and decoded.ndim == 3:
                    out = slot.buffer(decoded.shape[:2])
                    cv2.cvtColor(decoded, cv2.COLOR_BGR2GRAY, dst=out)
                else:
                    out = slot.buffer(decoded.shape, decoded.dtype)
                    np.copyto(out, decoded)
                slot.publish(out, capture_ns)
        except Exception as exc:  # a driver error must reach the reader, not vanish in a thread
            log.debug("%s: grab thread failed", self.name, exc_info=True)
            slot.fail(SourceError(f"{self.name}: camera error: {exc}"))
        finally:
            cap.release()
            log.debug("%s: capture released (opened %.1f s)", self.name, (time.time_ns() - opened_ns) / 1e9)
