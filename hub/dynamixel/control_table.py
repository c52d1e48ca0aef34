"""The MX-28 control tables of both firmwares, as data, behind one lookup API.

Two firmwares run on the same MX-28 hardware and have different tables:

- Protocol 1.0 firmware, model number 29 (``mx28(1)``): Goal Position 30, Moving Speed 32,
  Torque Limit 34, Present Position 36, Present Speed 38, Present Load 40, ...
- Protocol 2.0 firmware, model number 30 (``mx28(2)``): Torque Enable 64, Goal PWM 100,
  Profile Velocity 112, Goal Position 116, Present Load 126, Present Position 132, ...

Both the servo bus (``inhand.hub.dynamixel.bus``) and the emulator (``inhand.twin.servo_emulator``) take
addresses, sizes, access, area, initial values and ranges from here, so the two cannot drift
apart. Values are integers in the register's own units (ticks, 0.229 rpm, 0.1 %, ...);
``Register.decode``/``encode`` convert between the unsigned wire value and the signed value:
two's complement for the Protocol 2.0 signed registers, bit 10 as the direction for the
Protocol 1.0 speed and load registers (set = clockwise = negative here).

Sources: the ROBOTIS e-Manual pages for the MX-28 (1.0) and MX-28 (2.0); the indirect
address/data blocks of the 2.0 table (168...661) are left out.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Literal

__all__ = [
    "ControlTable",
    "Register",
    "UnknownRegisterError",
    "baud_from_register",
    "baud_register",
    "mx28",
    "NO_LOAD_SPEED_RPM",
    "TICKS_PER_REV",
]

Encoding = Literal["unsigned", "signed", "sign-magnitude"]

#: Encoder ticks per revolution of the MX-28 (12-bit AS5045).
TICKS_PER_REV = 4096
#: No-load speed of the MX-28 at 12 V, rpm (e-Manual specifications).
NO_LOAD_SPEED_RPM = 55.0


class UnknownRegisterError(KeyError):
    """A register name that the control table does not have (a programming error)."""

    def __str__(self) -> str:  # KeyError would print the repr of the message
        return str(self.args[0]) if self.args else "unknown register"


@dataclass(frozen=True)
class Register:
    """One entry of a control table.

    ``lo``/``hi`` is the static range of the decoded value (None: read-only, not checked);
    limits that depend on other registers (position limits, PWM limit, ...) are the
    servo's business, not this table's. ``initial`` None means the firmware sets it at
    power-on from other values (e.g. Goal Position from Present Position).
    """

    name: str
    address: int
    size: int
    access: Literal["R", "RW"]
    area: Literal["EEPROM", "RAM"]
    initial: int | None
    lo: int | None
    hi: int | None
    encoding: Encoding = "unsigned"
    unit: str = ""

    @property
    def writable(self) -> bool:
        return self.access == "RW"

    @property
    def end(self) -> int:
        """The first address after this register."""
        return self.address + self.size

    def decode(self, raw: int) -> int:
        """Wire value (unsigned, ``size`` bytes) -> value."""
        bits = 8 * self.size
        raw &= (1 << bits) - 1
        if self.encoding == "signed" and raw >= 1 << (bits - 1):
            return raw - (1 << bits)
        if self.encoding == "sign-magnitude":
            magnitude = raw & 0x3FF
            return -magnitude if raw & 0x400 else magnitude
        return raw

    def encode(self, value: int) -> int:
        """Value -> wire value; ``ValueError`` if the value cannot be put in the register."""
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{self.name!r} takes an integer, got {value!r}")
        bits = 8 * self.size
        if self.encoding == "signed":
            lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
        elif self.encoding == "sign-magnitude":
            lo, hi = -1023, 1023
        else:
            lo, hi = 0, (1 << bits) - 1
        if not lo <= value <= hi:
            raise ValueError(
                f"{self.name!r} ({self.size} byte{'s' if self.size > 1 else ''}, {self.encoding}) "
                f"cannot hold {value}; representable {lo}..{hi}"
            )
        if self.encoding == "sign-magnitude":
            return (-value) | 0x400 if value < 0 else value
        return value & ((1 << bits) - 1)

    def to_bytes(self, value: int) -> bytes:
        return self.encode(value).to_bytes(self.size, "little")

    def from_bytes(self, data: bytes | Sequence[int]) -> int:
        if len(data) != self.size:
            raise ValueError(f"{self.name!r} is {self.size} bytes, got {len(data)}")
        return self.decode(int.from_bytes(bytes(data), "little"))

    def in_range(self, value: int) -> bool:
        return (self.lo is None or value >= self.lo) and (self.hi is None or value <= self.hi)


def _key(name: str) -> str:
    return " ".join(name.replace("_", " ").lower().split())


class ControlTable:
    """The registers of one model and firmware; look them up by name or address.

    Names are the e-Manual's ("Goal Position"); lookups ignore case and accept ``_`` for
    spaces (``table["goal_position"]``).
    """

    def __init__(self, model: str, model_number: int, protocol: int, registers: Iterable[Register]):
        self.model = model
        self.model_number = model_number
        self.protocol = protocol
        self.registers: tuple[Register, ...] = tuple(sorted(registers, key=lambda r: r.address))
        self._by_name = {_key(r.name): r for r in self.registers}
        self._by_address: dict[int, Register] = {}
        for r in self.registers:
            for a in range(r.address, r.end):
                if a in self._by_address:
                    raise ValueError(f"{model} P{protocol}: {r.name!r} overlaps {self._by_address[a].name!r}")
                self._by_address[a] = r
        if len(self._by_name) != len(self.registers):
            raise ValueError(f"{model} P{protocol}: duplicate register names")

    def __repr__(self) -> str:
        return f"ControlTable({self.model!r}, model {self.model_number}, protocol {self.protocol}.0)"

    def __getitem__(self, name: str) -> Register:
        try:
            return self._by_name[_key(name)]
        except KeyError:
            words = set(_key(name).split())
            near = [r.name for r in self.registers if words & set(_key(r.name).split())]
            hint = f"; similar: {', '.join(near[:6])}" if near else ""
            raise UnknownRegisterError(
                f"{self.model} (Protocol {self.protocol}.0) has no register {name!r}{hint}"
            ) from None

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and _key(name) in self._by_name

    def __iter__(self) -> Iterator[Register]:
        return iter(self.registers)

    @property
    def size(self) -> int:
        """Bytes from address 0 to the end of the last register."""
        return self.registers[-1].end

    def at(self, address: int) -> Register | None:
        """The register that holds byte ``address``, or None for a reserved address."""
        return self._by_address.get(address)

    def overlapping(self, address: int, length: int) -> list[Register]:
        """Registers with at least one byte in ``address .. address+length-1``, in order."""
        out: list[Register] = []
        for a in range(address, address + length):
            r = self._by_address.get(a)
            if r is not None and (not out or out[-1] is not r):
                out.append(r)
        return out

    def span(self, names: Iterable[str]) -> tuple[int, int]:
        """``(start, length)`` of the smallest block holding all the named registers."""
        regs = [self[n] for n in names]
        if not regs:
            raise ValueError("span of no registers")
        start = min(r.address for r in regs)
        return start, max(r.end for r in regs) - start

    def initial_memory(self) -> bytearray:
        """The table's bytes at power-on (registers with no fixed initial value read 0)."""
        mem = bytearray(self.size)
        for r in self.registers:
            if r.initial is not None:
                mem[r.address:r.end] = r.to_bytes(r.initial)
        return mem


# name, address, size, access, area, initial, lo, hi, encoding, unit
_Row = tuple[str, int, int, str, str, "int | None", "int | None", "int | None", str, str]

_MX28_P1: tuple[_Row, ...] = (
    ("Model Number", 0, 2, "R", "EEPROM", 29, None, None, "unsigned", ""),
    ("Firmware Version", 2, 1, "R", "EEPROM", 36, None, None, "unsigned", ""),
    ("ID", 3, 1, "RW", "EEPROM", 1, 0, 253, "unsigned", ""),
    ("Baud Rate", 4, 1, "RW", "EEPROM", 34, 0, 254, "unsigned", "2 Mbps/(value+1); 250..252: 2.25/2.5/3 Mbps"),
    ("Return Delay Time", 5, 1, "RW", "EEPROM", 250, 0, 254, "unsigned", "2 us"),
    ("CW Angle Limit", 6, 2, "RW", "EEPROM", 0, 0, 4095, "unsigned", "tick"),
    ("CCW Angle Limit", 8, 2, "RW", "EEPROM", 4095, 0, 4095, "unsigned", "tick"),
    ("Temperature Limit", 11, 1, "RW", "EEPROM", 80, 0, 100, "unsigned", "degC"),
    ("Min Voltage Limit", 12, 1, "RW", "EEPROM", 60, 50, 160, "unsigned", "0.1 V"),
    ("Max Voltage Limit", 13, 1, "RW", "EEPROM", 160, 50, 160, "unsigned", "0.1 V"),
    ("Max Torque", 14, 2, "RW", "EEPROM", 1023, 0, 1023, "unsigned", "0.1 %"),
    ("Status Return Level", 16, 1, "RW", "EEPROM", 2, 0, 2, "unsigned", ""),
    ("Alarm LED", 17, 1, "RW", "EEPROM", 36, 0, 127, "unsigned", "error bits"),
    ("Shutdown", 18, 1, "RW", "EEPROM", 36, 0, 127, "unsigned", "error bits"),
    ("Multi Turn Offset", 20, 2, "RW", "EEPROM", 0, -24576, 24576, "signed", "tick"),
    ("Resolution Divider", 22, 1, "RW", "EEPROM", 1, 1, 4, "unsigned", ""),
    ("Torque Enable", 24, 1, "RW", "RAM", 0, 0, 1, "unsigned", ""),
    ("LED", 25, 1, "RW", "RAM", 0, 0, 1, "unsigned", ""),
    ("D Gain", 26, 1, "RW", "RAM", 0, 0, 254, "unsigned", ""),
    ("I Gain", 27, 1, "RW", "RAM", 0, 0, 254, "unsigned", ""),
    ("P Gain", 28, 1, "RW", "RAM", 32, 0, 254, "unsigned", ""),
    ("Goal Position", 30, 2, "RW", "RAM", None, 0, 4095, "unsigned", "tick"),
    ("Moving Speed", 32, 2, "RW", "RAM", 0, -1023, 1023, "sign-magnitude", "0.114 rpm; 0 = no speed control"),
    ("Torque Limit", 34, 2, "RW", "RAM", 1023, 0, 1023, "unsigned", "0.1 %"),
    ("Present Position", 36, 2, "R", "RAM", None, None, None, "unsigned", "tick"),
    ("Present Speed", 38, 2, "R", "RAM", 0, None, None, "sign-magnitude", "0.114 rpm"),
    ("Present Load", 40, 2, "R", "RAM", 0, None, None, "sign-magnitude", "0.1 %"),
    ("Present Voltage", 42, 1, "R", "RAM", 120, None, None, "unsigned", "0.1 V"),
    ("Present Temperature", 43, 1, "R", "RAM", 35, None, None, "unsigned", "degC"),
    ("Registered", 44, 1, "R", "RAM", 0, None, None, "unsigned", ""),
    ("Moving", 46, 1, "R", "RAM", 0, None, None, "unsigned", ""),
    ("Lock", 47, 1, "RW", "RAM", 0, 0, 1, "unsigned", ""),
    ("Punch", 48, 2, "RW", "RAM", 0, 0, 1023, "unsigned", ""),
    ("Goal Acceleration", 73, 1, "RW", "RAM", 0, 0, 254, "unsigned", "8.583 deg/s^2"),
)

_MX28_P2: tuple[_Row, ...] = (
    ("Model Number", 0, 2, "R", "EEPROM", 30, None, None, "unsigned", ""),
    ("Model Information", 2, 4, "R", "EEPROM", 0, None, None, "unsigned", ""),
    ("Firmware Version", 6, 1, "R", "EEPROM", 45, None, None, "unsigned", ""),
    ("ID", 7, 1, "RW", "EEPROM", 1, 0, 252, "unsigned", ""),
    ("Baud Rate", 8, 1, "RW", "EEPROM", 1, 0, 7, "unsigned",
     "0 9600, 1 57600, 2 115200, 3 1M, 4 2M, 5 3M, 6 4M, 7 4.5M"),
    ("Return Delay Time", 9, 1, "RW", "EEPROM", 250, 0, 254, "unsigned", "2 us"),
    ("Drive Mode", 10, 1, "RW", "EEPROM", 0, 0, 5, "unsigned", "bits"),
    ("Operating Mode", 11, 1, "RW", "EEPROM", 3, 1, 16, "unsigned", "1 velocity, 3 position, 4 extended, 16 PWM"),
    ("Secondary ID", 12, 1, "RW", "EEPROM", 255, 0, 255, "unsigned", ""),
    ("Protocol Type", 13, 1, "RW", "EEPROM", 2, 1, 2, "unsigned", ""),
    ("Homing Offset", 20, 4, "RW", "EEPROM", 0, -1044479, 1044479, "signed", "tick"),
    ("Moving Threshold", 24, 4, "RW", "EEPROM", 10, 0, 1023, "unsigned", "0.229 rpm"),
    ("Temperature Limit", 31, 1, "RW", "EEPROM", 80, 0, 100, "unsigned", "degC"),
    ("Max Voltage Limit", 32, 2, "RW", "EEPROM", 160, 95, 160, "unsigned", "0.1 V"),
    ("Min Voltage Limit", 34, 2, "RW", "EEPROM", 95, 95, 160, "unsigned", "0.1 V"),
    ("PWM Limit", 36, 2, "RW", "EEPROM", 885, 0, 885, "unsigned", "0.113 %"),
    ("Acceleration Limit", 40, 4, "RW", "EEPROM", 32767, 0, 32767, "unsigned", "214.577 rev/min^2"),
    ("Velocity Limit", 44, 4, "RW", "EEPROM", 230, 0, 1023, "unsigned", "0.229 rpm"),
    ("Max Position Limit", 48, 4, "RW", "EEPROM", 4095, 0, 4095, "unsigned", "tick"),
    ("Min Position Limit", 52, 4, "RW", "EEPROM", 0, 0, 4095, "unsigned", "tick"),
    ("Shutdown", 63, 1, "RW", "EEPROM", 52, 0, 255, "unsigned", "hardware error bits"),
    ("Torque Enable", 64, 1, "RW", "RAM", 0, 0, 1, "unsigned", ""),
    ("LED", 65, 1, "RW", "RAM", 0, 0, 1, "unsigned", ""),
    ("Status Return Level", 68, 1, "RW", "RAM", 2, 0, 2, "unsigned", ""),
    ("Registered Instruction", 69, 1, "R", "RAM", 0, None, None, "unsigned", ""),
    ("Hardware Error Status", 70, 1, "R", "RAM", 0, None, None, "unsigned", "bits"),
    ("Velocity I Gain", 76, 2, "RW", "RAM", 1920, 0, 16383, "unsigned", ""),
    ("Velocity P Gain", 78, 2, "RW", "RAM", 100, 0, 16383, "unsigned", ""),
    ("Position D Gain", 80, 2, "RW", "RAM", 0, 0, 16383, "unsigned", ""),
    ("Position I Gain", 82, 2, "RW", "RAM", 0, 0, 16383, "unsigned", ""),
    ("Position P Gain", 84, 2, "RW", "RAM", 850, 0, 16383, "unsigned", ""),
    ("Feedforward 2nd Gain", 88, 2, "RW", "RAM", 0, 0, 16383, "unsigned", ""),
    ("Feedforward 1st Gain", 90, 2, "RW", "RAM", 0, 0, 16383, "unsigned", ""),
    ("Bus Watchdog", 98, 1, "RW", "RAM", 0, 0, 127, "signed", "20 ms"),
    ("Goal PWM", 100, 2, "RW", "RAM", 885, -885, 885, "signed", "0.113 %"),
    ("Goal Velocity", 104, 4, "RW", "RAM", 0, -1023, 1023, "signed", "0.229 rpm"),
    ("Profile Acceleration", 108, 4, "RW", "RAM", 0, 0, 32767, "unsigned", "214.577 rev/min^2"),
    ("Profile Velocity", 112, 4, "RW", "RAM", 0, 0, 32767, "unsigned", "0.229 rpm; 0 = velocity limit"),
    ("Goal Position", 116, 4, "RW", "RAM", None, -1048575, 1048575, "signed", "tick"),
    ("Realtime Tick", 120, 2, "R", "RAM", 0, None, None, "unsigned", "ms"),
    ("Moving", 122, 1, "R", "RAM", 0, None, None, "unsigned", ""),
    ("Moving Status", 123, 1, "R", "RAM", 0, None, None, "unsigned", "bits"),
    ("Present PWM", 124, 2, "R", "RAM", 0, None, None, "signed", "0.113 %"),
    ("Present Load", 126, 2, "R", "RAM", 0, None, None, "signed", "0.1 %"),
    ("Present Velocity", 128, 4, "R", "RAM", 0, None, None, "signed", "0.229 rpm"),
    ("Present Position", 132, 4, "R", "RAM", None, None, None, "signed", "tick"),
    ("Velocity Trajectory", 136, 4, "R", "RAM", 0, None, None, "signed", "0.229 rpm"),
    ("Position Trajectory", 140, 4, "R", "RAM", None, None, None, "signed", "tick"),
    ("Present Input Voltage", 144, 2, "R", "RAM", 120, None, None, "unsigned", "0.1 V"),
    ("Present Temperature", 146, 1, "R", "RAM", 35, None, None, "unsigned", "degC"),
)


def _build(model: str, number: int, protocol: int, rows: tuple[_Row, ...]) -> ControlTable:
    regs = []
    for name, address, size, access, area, initial, lo, hi, encoding, unit in rows:
        regs.append(Register(name, address, size, access, area, initial, lo, hi, encoding, unit))  # type: ignore[arg-type]
    return ControlTable(model, number, protocol, regs)


@functools.cache
def mx28(protocol: int) -> ControlTable:
    """The MX-28 table for firmware speaking ``protocol`` (1 or 2)."""
    if protocol == 1:
        return _build("MX-28", 29, 1, _MX28_P1)
    if protocol == 2:
        return _build("MX-28", 30, 2, _MX28_P2)
    raise ValueError(f"MX-28 firmware speaks Protocol 1.0 or 2.0, not {protocol!r}")


#: Protocol 2.0 Baud Rate register value -> bits per second.
P2_BAUD_RATES: dict[int, int] = {
    0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000, 6: 4_000_000, 7: 4_500_000,
}


def p1_baud(value: int) -> int:
    """Protocol 1.0 Baud Rate register value -> bits per second (e-Manual formula)."""
    special = {250: 2_250_000, 251: 2_500_000, 252: 3_000_000}
    return special.get(value, round(2_000_000 / (value + 1)))


def baud_from_register(protocol: int, value: int) -> int:
    """Baud Rate register value -> bits per second for the firmware speaking ``protocol``."""
    if protocol == 2:
        return P2_BAUD_RATES.get(value, 0)
    return p1_baud(value)


def baud_register(protocol: int, baudrate: int) -> int:
    """The Baud Rate register value for ``baudrate``; ``ValueError`` if the MX-28 cannot do it.

    Protocol 1.0 rates are 2 Mbps/(n+1), so 57600 is really 57142 (0.8 % off, within the
    3 % a UART tolerates), as the e-Manual's table says.
    """
    if protocol == 2:
        for value, bps in P2_BAUD_RATES.items():
            if bps == baudrate:
                return value
        raise ValueError(f"MX-28 (2.0) baud rates are {sorted(P2_BAUD_RATES.values())}, not {baudrate}")
    best = min(range(255), key=lambda v: abs(p1_baud(v) - baudrate))
    if abs(p1_baud(best) - baudrate) > 0.03 * baudrate:
        raise ValueError(f"MX-28 (1.0) cannot run at {baudrate} bps (nearest {p1_baud(best)})")
    return best
