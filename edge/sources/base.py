"""The frame source interface every camera backend implements, and its errors.

A :class:`FrameSource` is opened, read one frame at a time, and closed::

    with make_source(cfg.source, rig=..., sensor=...) as cam:
        frame = cam.read(timeout=0.25, max_age=0.1)   # Frame(image, capture_ns, index)

``read`` never returns the same frame twice and, for cameras, only the newest one: a
camera's driver buffers frames, and processing a buffered frame means acting on the past
(see ``notes/tactile-software.md``). Threaded backends hand frames over through
:class:`LatestFrame`, which keeps only the newest and reuses its few buffers, so a steady
stream allocates nothing per frame.

Errors: :class:`SourceError` (the camera cannot be opened or has gone; the message says what
to check), with :class:`FrameTimeout` (no new frame in time), :class:`StaleFrameError` (the
newest frame is older than ``max_age``; it is dropped, never returned) and
:class:`EndOfStream` (a replay reached its end) as the cases a caller may treat apart.
"""

from __future__ import annotations

import abc
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any, ClassVar, Self

import numpy as np

from inhand.common.errors import InhandError

log = logging.getLogger(__name__)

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
    "check_age",
]


class SourceError(InhandError, ConnectionError):
    """A camera (or replay) cannot deliver frames: missing, unplugged, busy, misconfigured.
    The agent closes the source and opens it again with backoff."""


class SourceSetupError(InhandError):
    """The source cannot work on this machine as installed: its library is missing or cannot be
    imported. Opening it again would fail the same way, so the agent stops (exit status 2, which
    the systemd unit does not restart) with the message, which says what to install or change."""


class FrameTimeout(SourceError):
    """No new frame arrived within the timeout of :meth:`FrameSource.read`."""


class StaleFrameError(SourceError):
    """The newest frame is older than the ``max_age`` asked for; it has been dropped."""


class EndOfStream(SourceError):
    """A replayed video or image folder has no more frames (and does not loop)."""


@dataclass(frozen=True, slots=True)
class Frame:
    """One captured frame.

    ``image``: (H, W) grey or (H, W, 3) BGR uint8. Sources reuse the array once the next
    frame has been read (no allocation per frame): copy it to keep it. ``capture_ns``: the edge's wall
    clock (``time.time_ns()``) at capture, as exact as the backend knows it. ``index``: the
    source's count of frames captured since it was opened, from 0; a gap between two reads
    means frames were overwritten by newer ones before being read.
    """

    image: np.ndarray
    capture_ns: int
    index: int

    def age_s(self, now_ns: int | None = None) -> float:
        """Seconds since capture (edge clock)."""
        return ((time.time_ns() if now_ns is None else now_ns) - self.capture_ns) * 1e-9


class FrameSource(abc.ABC):
    """A camera or replay of frames; see the module docstring.

    ``dropped`` counts frames the source captured but replaced by a newer one before anyone
    read them (a consumer slower than the camera), plus stale frames refused by ``read``.
    """

    kind: ClassVar[str] = "source"

    def __init__(self) -> None:
        self.dropped = 0

    @abc.abstractmethod
    def open(self) -> None:
        """Start delivering frames; raises :class:`SourceError` saying what to check."""

    @abc.abstractmethod
    def read(self, timeout: float = 1.0, max_age: float | None = None) -> Frame:
        """The next frame not yet returned, waiting at most ``timeout`` s for it.

        ``max_age`` (s): refuse a frame captured longer ago than this
        (:class:`StaleFrameError`). Raises :class:`FrameTimeout`, :class:`EndOfStream` or
        :class:`SourceError` (the camera has gone: close and open again to recover).
        """

    @abc.abstractmethod
    def close(self) -> None:
        """Stop and release the device; safe to call twice or after a failed open."""

    @property
    @abc.abstractmethod
    def is_open(self) -> bool:
        """True between a successful :meth:`open` and :meth:`close` (also after a failure)."""

    def describe(self) -> str:
        """A short human description for logs, e.g. ``opencv /dev/video0 640x480 MJPG``."""
        return self.kind

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class LatestFrame:
    """Newest-only hand-off of frames from one producer thread to one consumer.

    The producer fills the array from :meth:`buffer` and calls :meth:`publish`; a frame not
    yet taken is replaced (and counted in ``overwritten``). The consumer's :meth:`take`
    returns each frame once. Three buffers circulate (being filled, ready, held by the
    consumer), so after the first frames nothing is allocated.

    ``fail(error)`` hands the producer's fatal error to the consumer: it is raised by
    :meth:`take` once the last good frame has been taken.
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._spare: list[np.ndarray] = []
        self._ready: Frame | None = None
        self._held: np.ndarray | None = None
        self._error: SourceError | None = None
        self._count = 0
        self.overwritten = 0

    @property
    def count(self) -> int:
        """Frames published so far."""
        return self._count

    def buffer(self, shape: tuple[int, ...], dtype: np.dtype | type = np.uint8) -> np.ndarray:
        """An array the producer may fill (reused when its shape and dtype match)."""
        with self._cond:
            while self._spare:
                buf = self._spare.pop()
                if buf.shape == shape and buf.dtype == dtype:
                    return buf
        return np.empty(shape, dtype)

    def publish(self, image: np.ndarray, capture_ns: int) -> None:
        """Make ``image`` the newest frame (the producer must not touch it afterwards)."""
        with self._cond:
            old = self._ready
            if old is not None:
                self.overwritten += 1
                self._spare.append(old.image)
            self._ready = Frame(image, capture_ns, self._count)
            self._count += 1
            self._cond.notify()

    def fail(self, error: SourceError) -> None:
        with self._cond:
            self._error = error
            self._cond.notify()

    def take(self, timeout: float) -> Frame:
        """The newest frame not taken yet; raises the producer's error or :class:`FrameTimeout`."""
        deadline = time.monotonic() + max(timeout, 0.0)
        with self._cond:
            while self._ready is None:
                if self._error is not None:
                    raise self._error
                left = deadline - time.monotonic()
                if left <= 0:
                    raise FrameTimeout(f"no new frame within {timeout:.3g} s")
                self._cond.wait(left)
            frame, self._ready = self._ready, None
            if self._held is not None:
                self._spare.append(self._held)
            self._held = frame.image
            return frame

    def discard(self, frame: Frame) -> None:
        """Give a taken frame's buffer back at once (it was refused, e.g. as stale)."""
        with self._cond:
            if self._held is frame.image:
                self._held = None
                self._spare.append(frame.image)


def check_age(frame: Frame, max_age: float | None, what: str) -> None:
    """Raise :class:`StaleFrameError` if ``frame`` is older than ``max_age`` seconds."""
    if max_age is None:
        return
    age = frame.age_s()
    if age > max_age:
        raise StaleFrameError(
            f"{what}: newest frame #{frame.index} is {age * 1e3:.0f} ms old (max_age "
            f"{max_age * 1e3:.0f} ms); dropped. The camera stalled or the reader fell behind."
        )


class ThreadedSource(FrameSource):
    """A camera whose device one grab thread owns: it captures into a :class:`LatestFrame`
    and releases the device when it ends; :meth:`read` takes the newest frame.

    Subclasses open the device in :meth:`open` and call :meth:`_start` with the thread's
    function ``target(slot, *args)``, which must return when ``self._stop`` is set.
    """

    def __init__(self, name: str) -> None:
        super().__init__()
        self.name = name
        self._slot: LatestFrame | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._stale = 0
        self._base_dropped = 0  # frames dropped while earlier opens were in use

    @property
    def is_open(self) -> bool:
        return self._thread is not None

    def _start(self, target: Callable[..., None], *args: Any) -> None:
        self._slot = LatestFrame()
        self._stop.clear()
        self._thread = threading.Thread(target=target, args=(self._slot, *args),
                                        name=f"grab-{self.name}", daemon=True)
        self._thread.start()

    def read(self, timeout: float = 1.0, max_age: float | None = None) -> Frame:
        slot = self._slot
        if slot is None:
            raise SourceError(f"{self.name}: read() before open()")
        try:
            frame = slot.take(timeout)
            try:
                check_age(frame, max_age, self.name)
            except StaleFrameError:
                self._stale += 1
                slot.discard(frame)
                raise
        finally:
            self.dropped = self._base_dropped + slot.overwritten + self._stale
        return frame

    def close(self) -> None:
        t = self._thread
        if t is None:
            return
        self._stop.set()
        t.join(timeout=2.0)
        if t.is_alive():
            # The thread releases the device itself once the driver returns; releasing it
            # here, under a running capture, is the teardown race that crashes drivers.
            log.warning("%s: capture thread still blocked after 2 s; it releases the camera "
                        "when the driver returns", self.name)
        if self._slot is not None:
            self._base_dropped += self._slot.overwritten + self._stale
            self.dropped = self._base_dropped
        self._stale = 0
        self._thread = None
        self._slot = None
        log.info("%s: closed", self.name)
