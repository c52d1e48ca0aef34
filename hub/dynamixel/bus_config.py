"""How to reach one chain of servos: :class:`BusConfig`, the ``[bus]`` section of a gripper config."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

from inhand.common.config import setting

__all__ = ["BusConfig", "SDK_BAUD_RATES"]

#: Baud rates dynamixel-sdk 4.1.0's PortHandler accepts (others make setBaudRate fail).
SDK_BAUD_RATES = (
    9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600,
    1000000, 1152000, 2000000, 2500000, 3000000, 3500000, 4000000,
)


@dataclass(frozen=True)
class BusConfig:
    """How to reach one chain of servos.

    ``timeout_ms``: how long to wait for a status packet beyond its bytes' wire time; the
    SDK's own value is 34 (2 x its 16 ms latency timer + 2). ``retries``: extra attempts after
    a communication failure. ``call_timeout_s``: how long a caller waits for its turn on the
    port. ``raise_on_alert``: raise ``ServoHardwareError`` whenever a servo reports a
    hardware condition. ``connect_wait_s``: how long a gripper's connect keeps pinging a servo
    that does not answer before calling it missing (a servo still booting after power-on, an
    emulator whose thread is starved on a loaded machine).
    """

    port: str
    protocol: Literal[1, 2] = 2
    baudrate: int = setting(1_000_000, lo=9600, hi=4_000_000)
    retries: int = setting(2, lo=0, hi=10)
    timeout_ms: float = setting(34.0, lo=1.0, hi=1000.0)
    call_timeout_s: float = setting(2.0, lo=0.05, hi=60.0)
    raise_on_alert: bool = True
    connect_wait_s: float = setting(1.0, lo=0.0, hi=30.0)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            lo, hi = f.metadata.get("lo"), f.metadata.get("hi")
            value = getattr(self, f.name)
            if (lo is not None and value < lo) or (hi is not None and value > hi):
                raise ValueError(f"{f.name} = {value} is out of range {lo}..{hi}")
        if not self.port:
            raise ValueError("port is empty: give the serial device, e.g. /dev/ttyUSB0 or the twin's /dev/pts/N")
        if self.protocol not in (1, 2):
            raise ValueError(f"protocol is 1 or 2, not {self.protocol!r}")
        if self.baudrate not in SDK_BAUD_RATES:
            raise ValueError(f"baudrate {self.baudrate} is not one dynamixel-sdk can set; use one of {SDK_BAUD_RATES}")
        worst_ms = (self.retries + 1) * self.timeout_ms
        if self.call_timeout_s * 1000 < 2 * worst_ms:
            raise ValueError(
                f"call_timeout_s = {self.call_timeout_s} is too short for {self.retries + 1} attempts of "
                f"{self.timeout_ms} ms; make it at least {2 * worst_ms / 1000:.2f}"
            )
