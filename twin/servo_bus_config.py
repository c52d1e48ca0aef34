"""How an emulated servo bus is set up: its servos, timing and the faults it starts with
(:class:`EmulatorConfig`, a twin config's ``[servo_bus]`` section)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from inhand.common.config import setting
from inhand.hub.dynamixel.control_table import baud_register
from inhand.hub.dynamixel.errors import HW_OVERLOAD

__all__ = ["EmulatorConfig", "FaultConfig"]


@dataclass(frozen=True)
class FaultConfig:
    """Faults present from the start (the same ones can be switched at run time by API)."""

    silent: tuple[int, ...] = ()  # IDs that never answer
    corrupt: tuple[int, ...] = ()  # IDs whose status packets have a wrong checksum/CRC
    late: tuple[int, ...] = ()  # IDs that answer late_reply_ms after the instruction
    late_reply_ms: float = setting(100.0, lo=0.0, hi=10000.0)
    hardware_error: tuple[int, ...] = ()  # IDs with a hardware error condition
    hardware_error_bits: int = setting(HW_OVERLOAD, lo=1, hi=0x3D)  # Hardware Error Status bits


@dataclass(frozen=True)
class EmulatorConfig:
    """One emulated bus of MX-28 servos; a ``[servo_bus]``-style TOML section loads into it."""

    protocol: Literal[1, 2] = 2
    ids: tuple[int, ...] = (1, 2)
    baudrate: int = setting(1_000_000, lo=9600, hi=4_500_000)
    initial_positions: tuple[int, ...] = ()  # Present Position at power-on per ID (default 2048)
    return_delay_time: int = setting(250, lo=0, hi=254)  # register value, 2 us units
    tick_s: float = setting(0.001, lo=0.0001, hi=0.1)  # simulated seconds per motion step
    clock: Literal["realtime", "manual"] = "realtime"
    speed: float = setting(1.0, lo=0.01, hi=1000.0)  # simulated seconds per wall second
    # simulated time the motion may owe the wall clock before the excess is dropped (slower servos)
    max_lag_s: float = setting(0.1, lo=0.005, hi=5.0)
    wire_timing: bool = True  # delay replies by the bytes' time on the wire + return delay
    check_baud: bool = True  # a servo hears the host only at its own baud rate
    reboot_s: float = setting(0.1, lo=0.0, hi=5.0)  # silence after REBOOT
    overload_after_s: float = setting(0.0, lo=0.0, hi=60.0)  # pinned at the limit -> overload; 0 = never
    faults: FaultConfig = field(default_factory=FaultConfig)

    def __post_init__(self) -> None:
        top = 253 if self.protocol == 1 else 252
        if not self.ids:
            raise ValueError("ids: at least one servo ID is needed")
        if len(set(self.ids)) != len(self.ids):
            raise ValueError(f"ids: duplicate servo IDs in {self.ids}")
        if any(not 0 <= i <= top for i in self.ids):
            raise ValueError(f"ids: Protocol {self.protocol}.0 servo IDs are 0..{top}, got {self.ids}")
        if self.initial_positions and len(self.initial_positions) != len(self.ids):
            raise ValueError(
                f"initial_positions: {len(self.initial_positions)} values for {len(self.ids)} ids"
            )
        if any(not 0 <= p <= 4095 for p in self.initial_positions):
            raise ValueError(f"initial_positions: ticks are 0..4095, got {self.initial_positions}")
        baud_register(self.protocol, self.baudrate)  # raises ValueError naming the rates
        f = self.faults
        for key in ("silent", "corrupt", "late", "hardware_error"):
            unknown = sorted(set(getattr(f, key)) - set(self.ids))
            if unknown:
                raise ValueError(f"faults.{key}: IDs {unknown} are not among ids {self.ids}")
