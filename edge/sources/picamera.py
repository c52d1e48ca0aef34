"""A Raspberry Pi camera (CSI) through picamera2, imported only when this source is opened.

picamera2 is not on PyPI for the Pi's libcamera build: it comes with Raspberry Pi OS
(``sudo apt install python3-picamera2``) and a virtual environment sees it only when made
with ``--system-site-packages`` (``deploy/provision-pi.sh`` does that). Without it, opening
this source raises a :class:`SourceError` that says so.

The stream is YUV420 and its Y plane is the grey frame, so no colour conversion runs per
frame. Exposure, gain and white balance are locked from the config when given. A grab thread
owns the camera and keeps only the newest frame (:class:`LatestFrame`); each frame's capture
time comes from libcamera's ``SensorTimestamp`` (start of exposure, CLOCK_BOOTTIME).
"""

from __future__ import annotations

import importlib
import logging
import time
from typing import Any, Protocol

import numpy as np

from inhand.edge.config import PicameraSection
from inhand.edge.sources.base import LatestFrame, SourceError, SourceSetupError, ThreadedSource

log = logging.getLogger(__name__)

__all__ = ["PicameraSource", "Picamera2Like", "RequestLike"]


class RequestLike(Protocol):
    """The part of ``picamera2.CompletedRequest`` this source uses."""

    def make_array(self, name: str) -> np.ndarray: ...
    def get_metadata(self) -> dict[str, Any]: ...
    def release(self) -> None: ...


class Picamera2Like(Protocol):
    """The part of ``picamera2.Picamera2`` this source uses (a fake implements it in tests)."""

    def create_video_configuration(self, main: dict[str, Any], controls: dict[str, Any],
                                   buffer_count: int) -> Any: ...
    def configure(self, config: Any) -> None: ...
    def set_controls(self, controls: dict[str, Any]) -> None: ...
    def start(self) -> None: ...
    def capture_request(self) -> RequestLike: ...
    def stop(self) -> None: ...
    def close(self) -> None: ...


_ABSENT = (
    "picamera2 is not installed: on Raspberry Pi OS run `sudo apt install python3-picamera2` "
    "and make the virtual environment with --system-site-packages (deploy/provision-pi.sh does), "
    "or use [source] kind = 'opencv' for a USB camera"
)
# raspberrypi/picamera2 #1088, #1211: apt's picamera2 imports simplejpeg, built for the
# system's numpy 1.x; a numpy 2 from PyPI in the venv makes that import fail.
_MISMATCH = (
    "usually a numpy from PyPI in the virtual environment beside Raspberry Pi OS's picamera2 and "
    "simplejpeg, which are built for the system's numpy: reprovision with `deploy/provision-pi.sh "
    "--picamera` (it uses the system's numpy, scipy and OpenCV), or `pip uninstall numpy` in the venv"
)


def _boottime_ns() -> int:
    return time.clock_gettime_ns(getattr(time, "CLOCK_BOOTTIME", time.CLOCK_MONOTONIC))


class PicameraSource(ThreadedSource):
    """picamera2 behind :class:`FrameSource`; settings from :class:`PicameraSection`."""

    kind = "picamera"

    def __init__(self, cfg: PicameraSection, name: str = "picamera") -> None:
        super().__init__(name)
        self.cfg = cfg

    def describe(self) -> str:
        c = self.cfg
        return f"picamera {c.camera_num} {c.width}x{c.height} @ {c.fps:g} fps"

    def controls(self) -> dict[str, Any]:
        """The libcamera controls this config asks for."""
        c = self.cfg
        period_us = int(round(1e6 / c.fps))
        ctl: dict[str, Any] = {"FrameDurationLimits": (period_us, period_us)}
        if c.exposure_us is not None or c.analogue_gain is not None:
            ctl["AeEnable"] = False
            if c.exposure_us is not None:
                ctl["ExposureTime"] = int(c.exposure_us)
            if c.analogue_gain is not None:
                ctl["AnalogueGain"] = float(c.analogue_gain)
        if c.colour_gains is not None:
            ctl["AwbEnable"] = False
            ctl["ColourGains"] = (float(c.colour_gains[0]), float(c.colour_gains[1]))
        return ctl

    def open(self) -> None:
        if self._thread is not None:
            return
        try:
            module = importlib.import_module("picamera2")
        except ImportError:
            raise SourceSetupError(f"{self.name}: {_ABSENT}") from None
        except Exception as exc:  # what a broken system package raises on import is its own
            raise SourceSetupError(f"{self.name}: picamera2 is installed but does not import "
                                   f"({type(exc).__name__}: {exc}); {_MISMATCH}") from None
        c = self.cfg
        try:
            cam: Picamera2Like = module.Picamera2(c.camera_num)
        except Exception as exc:  # libcamera raises IndexError/RuntimeError for a missing camera
            raise SourceError(
                f"{self.name}: camera {c.camera_num} cannot be opened ({exc}): check the ribbon "
                "cable and `rpicam-hello --list-cameras`, and that no other program holds it"
            ) from None
        try:
            ctl = self.controls()
            if "AeEnable" not in ctl:
                log.warning("%s: exposure not locked in [source.picamera]; auto-exposure drifts "
                            "with contact, so set exposure_us for real runs", self.name)
            conf = cam.create_video_configuration(
                main={"size": (c.width, c.height), "format": "YUV420"}, controls=ctl,
                buffer_count=c.buffer_count,
            )
            cam.configure(conf)
            cam.start()
        except Exception as exc:
            cam.close()
            raise SourceError(f"{self.name}: cannot start camera {c.camera_num}: {exc}") from None
        log.info("%s: started %dx%d at %g fps", self.name, c.width, c.height, c.fps)
        self._start(self._grab_loop, cam)

    def _grab_loop(self, slot: LatestFrame, cam: Picamera2Like) -> None:
        """Capture until stopped or failed; owns ``cam`` and closes it."""
        h, w = self.cfg.height, self.cfg.width
        try:
            while not self._stop.is_set():
                request = cam.capture_request()
                try:
                    now_ns, boot_ns = time.time_ns(), _boottime_ns()
                    yuv = request.make_array("main")
                    meta = request.get_metadata()
                    out = slot.buffer((h, w))
                    np.copyto(out, yuv[:h, :w])  # Y plane; the request's buffer goes back now
                finally:
                    request.release()
                sensor_ns = meta.get("SensorTimestamp")
                capture_ns = now_ns
                if isinstance(sensor_ns, int) and 0 <= boot_ns - sensor_ns < 1_000_000_000:
                    capture_ns = now_ns - (boot_ns - sensor_ns)
                slot.publish(out, capture_ns)
        except Exception as exc:
            log.debug("%s: capture failed", self.name, exc_info=True)
            slot.fail(SourceError(f"{self.name}: camera error: {exc}; the agent reopens it with backoff"))
        finally:
            for step in (cam.stop, cam.close):
                try:
                    step()
                except Exception as exc:
                    log.debug("%s: %s failed: %s", self.name, step.__name__, exc)
