"""The serial port under :class:`inhand.hub.dynamixel.bus.ServoBus`: the SDK's port handler with
the reply timeout from the config and no busy wait, and the lock that makes one caller at a
time its user (the SDK is not thread-safe)."""

from __future__ import annotations

import logging
import os
import select
import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

import dynamixel_sdk as dxl
import serial  # pyserial, dynamixel-sdk's transport

from inhand.hub.dynamixel.errors import ServoPortError

log = logging.getLogger(__name__)

__all__ = ["PortOwner", "TimedPortHandler"]

T = TypeVar("T")

#: How long (s) readPort looks for bytes again before it waits in select.
_SPIN_S = 0.0002


class TimedPortHandler(dxl.PortHandler):
    """dynamixel-sdk's PortHandler with the reply timeout from the config, and no busy wait.

    The SDK's receive loop polls ``readPort`` with a zero timeout, spinning a core (and, with
    an emulator in the same process, the GIL) until the reply arrives; waiting up to 1 ms in
    ``select`` for the next bytes wakes as soon as they come and spins no more.
    """

    def __init__(self, port_name: str, timeout_ms: float) -> None:
        super().__init__(port_name)
        self._timeout_ms = timeout_ms

    def setPacketTimeout(self, packet_length: int) -> None:  # noqa: N802 - the SDK's names
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + self._timeout_ms

    def readPort(self, length: int) -> bytes:  # noqa: N802
        # Straight from the descriptor (pyserial opens it non-blocking): pyserial's own read
        # adds a select and an ioctl per call, and the SDK calls this in its receive loop.
        fd = getattr(self.ser, "fd", None)  # pyserial's POSIX descriptor; None when closed
        if fd is None:  # not POSIX, or closed: read as the SDK does
            return bytes(self.ser.read(length))
        # A reply is due within a fraction of a millisecond of the last bytes: look again for a
        # moment (waking from select costs about as long), then wait in select.
        spin_until = time.perf_counter() + _SPIN_S
        while True:
            try:
                return os.read(fd, length)
            except BlockingIOError:
                if time.perf_counter() > spin_until:
                    break
            except OSError as exc:
                raise serial.SerialException(f"reading {self.port_name}: {exc}") from None
        try:
            select.select([fd], [], [], 0.001)
            return os.read(fd, length)
        except BlockingIOError:
            return b""
        except OSError as exc:
            raise serial.SerialException(f"reading {self.port_name}: {exc}") from None


class PortOwner:
    """The port's single user at a time: a caller runs its SDK calls holding this lock.

    The SDK is not thread-safe (``PortHandler.is_using``), so one caller at a time; running
    the call in the caller's own thread, rather than handing it to a port thread and waiting,
    saves two thread switches per transaction, a third of a sync cycle's host time. A call
    waits at most ``timeout`` to start; a call in progress is bounded by its packet timeouts.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self._lock = threading.RLock()  # re-entrant: a call may make nested calls

    def call(self, fn: Callable[..., T], args: tuple[Any, ...], timeout: float, what: str) -> T:
        if not self._lock.acquire(timeout=timeout):
            raise ServoPortError(f"servo bus busy: {what} could not start within {timeout} s "
                                 "(another caller holds the port)", register=what)
        try:
            return fn(*args)
        finally:
            self._lock.release()

    def stop(self, timeout: float) -> None:
        """Wait up to ``timeout`` for a call in progress to end."""
        if self._lock.acquire(timeout=timeout):
            self._lock.release()
        else:
            log.warning("%s: a call was still in progress at close", self.name)
