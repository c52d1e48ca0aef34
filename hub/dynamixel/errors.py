"""Servo errors, and the Dynamixel error bits decoded into causes a person can act on.

Protocol 1.0 status packets carry an error *bit field* (voltage 1, angle limit 2,
overheating 4, range 8, checksum 16, overload 32, instruction 64). Protocol 2.0 status
packets carry a result *code* in bits 0..6 (1 result fail ... 7 access) and bit 7, the
hardware alert, which says "read Hardware Error Status (70)"; that register's bits are input
voltage 0x01, overheating 0x04, motor encoder 0x08, electrical shock 0x10, overload 0x20.

Causes are short keywords (``"overload"``, ``"data limit"``, ...) so that code can test for
them; :func:`describe` gives the sentence for a person.

Every :class:`ServoError` names the servo ID, the register, the SDK's own reason
(``getTxRxResult`` / ``getRxPacketError`` text) and how many attempts were made.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from inhand.common.errors import InhandError

__all__ = [
    "HardwareStatus",
    "explain",
    "HW_ELECTRICAL_SHOCK",
    "HW_ENCODER",
    "HW_INPUT_VOLTAGE",
    "HW_OVERHEATING",
    "HW_OVERLOAD",
    "P1_ANGLE",
    "P1_CHECKSUM",
    "P1_HARDWARE_BITS",
    "P1_INSTRUCTION",
    "P1_OVERHEAT",
    "P1_OVERLOAD",
    "P1_RANGE",
    "P1_VOLTAGE",
    "P2_ACCESS",
    "P2_ALERT",
    "P2_CRC",
    "P2_DATA_LENGTH",
    "P2_DATA_LIMIT",
    "P2_DATA_RANGE",
    "P2_INSTRUCTION",
    "P2_RESULT_FAIL",
    "ServoCorruptError",
    "ServoError",
    "ServoHardwareError",
    "ServoPortError",
    "ServoStatusError",
    "ServoTimeoutError",
    "decode_hardware_status",
    "decode_p1_error",
    "decode_p2_error",
    "describe",
    "hardware_bits_from_p1",
    "p1_bits_from_hardware",
]

# Protocol 1.0 error bits.
P1_VOLTAGE = 0x01
P1_ANGLE = 0x02
P1_OVERHEAT = 0x04
P1_RANGE = 0x08
P1_CHECKSUM = 0x10
P1_OVERLOAD = 0x20
P1_INSTRUCTION = 0x40
#: The Protocol 1.0 bits that report the servo's condition, not the instruction's fate.
P1_HARDWARE_BITS = P1_VOLTAGE | P1_OVERHEAT | P1_OVERLOAD

# Protocol 2.0 result codes (error byte bits 0..6) and the alert bit.
P2_RESULT_FAIL = 1
P2_INSTRUCTION = 2
P2_CRC = 3
P2_DATA_RANGE = 4
P2_DATA_LENGTH = 5
P2_DATA_LIMIT = 6
P2_ACCESS = 7
P2_ALERT = 0x80

# Protocol 2.0 Hardware Error Status (70) bits (MX-28 2.0 / X series).
HW_INPUT_VOLTAGE = 0x01
HW_OVERHEATING = 0x04
HW_ENCODER = 0x08
HW_ELECTRICAL_SHOCK = 0x10
HW_OVERLOAD = 0x20

_P1_CAUSES = (
    (P1_VOLTAGE, "input voltage"),
    (P1_ANGLE, "angle limit"),
    (P1_OVERHEAT, "overheating"),
    (P1_RANGE, "range"),
    (P1_CHECKSUM, "checksum"),
    (P1_OVERLOAD, "overload"),
    (P1_INSTRUCTION, "instruction"),
)
_P2_RESULTS = {
    P2_RESULT_FAIL: "result fail",
    P2_INSTRUCTION: "instruction",
    P2_CRC: "crc",
    P2_DATA_RANGE: "data range",
    P2_DATA_LENGTH: "data length",
    P2_DATA_LIMIT: "data limit",
    P2_ACCESS: "access",
}
_HW_CAUSES = (
    (HW_INPUT_VOLTAGE, "input voltage"),
    (HW_OVERHEATING, "overheating"),
    (HW_ENCODER, "encoder"),
    (HW_ELECTRICAL_SHOCK, "electrical shock"),
    (HW_OVERLOAD, "overload"),
)
_DESCRIPTIONS = {
    "input voltage": "input voltage outside the configured limits: check the supply",
    "angle limit": "goal position outside the CW/CCW angle limits",
    "overheating": "internal temperature above the limit: let the servo cool, reduce the load",
    "range": "value out of range for the register (or the register cannot be written now)",
    "checksum": "the servo received an instruction with a bad checksum (line noise?)",
    "overload": "persistent load above the servo's output: free the mechanism, lower the torque",
    "instruction": "undefined instruction, or ACTION without a registered REG_WRITE",
    "result fail": "the servo failed to process the instruction",
    "crc": "the servo received an instruction with a bad CRC (line noise?)",
    "data range": "value outside the register's range",
    "data length": "data length does not match the register's size",
    "data limit": "value beyond a limit register (position, PWM or velocity limit)",
    "access": "read-only or undefined address, or an EEPROM write with torque on",
    "encoder": "motor encoder malfunction",
    "electrical shock": "electrical shock on the circuit, or not enough power for the motor",
    "hardware alert": "the servo reports a hardware error (see Hardware Error Status)",
    "unknown": "an error code the SDK does not know",
}


def describe(cause: str) -> str:
    """The sentence behind a cause keyword."""
    return _DESCRIPTIONS.get(cause, cause)


def decode_p1_error(error: int) -> tuple[str, ...]:
    """Protocol 1.0 error byte -> cause keywords, in bit order."""
    return tuple(name for bit, name in _P1_CAUSES if error & bit)


def decode_p2_error(error: int) -> tuple[str, ...]:
    """Protocol 2.0 error byte -> cause keywords: the result code, then ``"hardware alert"``."""
    causes = []
    code = error & 0x7F
    if code:
        causes.append(_P2_RESULTS.get(code, "unknown"))
    if error & P2_ALERT:
        causes.append("hardware alert")
    return tuple(causes)


def decode_hardware_status(bits: int) -> tuple[str, ...]:
    """Protocol 2.0 Hardware Error Status (70) -> cause keywords, in bit order."""
    return tuple(name for bit, name in _HW_CAUSES if bits & bit)


def hardware_bits_from_p1(error: int) -> int:
    """The Protocol 1.0 condition bits expressed as Hardware Error Status bits."""
    out = 0
    if error & P1_VOLTAGE:
        out |= HW_INPUT_VOLTAGE
    if error & P1_OVERHEAT:
        out |= HW_OVERHEATING
    if error & P1_OVERLOAD:
        out |= HW_OVERLOAD
    return out


def p1_bits_from_hardware(bits: int) -> int:
    """Hardware Error Status bits -> the Protocol 1.0 error bits that can report them.

    Protocol 1.0 has no bit for encoder or electrical-shock errors; they are dropped.
    """
    out = 0
    if bits & HW_INPUT_VOLTAGE:
        out |= P1_VOLTAGE
    if bits & HW_OVERHEATING:
        out |= P1_OVERHEAT
    if bits & HW_OVERLOAD:
        out |= P1_OVERLOAD
    return out


class ServoError(InhandError, ConnectionError):
    """A servo call failed; says which servo, which register, and the SDK's reason.

    Attributes: ``servo_id`` (None for bus-wide problems), ``register`` (name or instruction,
    e.g. ``"Goal Position"`` or ``"ping"``), ``reason`` (the SDK's text), ``comm`` (the SDK's
    COMM_* result, None if the servo answered), ``error`` (the status error byte),
    ``causes`` (keywords, see :func:`describe`), ``attempts`` (tries made).
    """

    def __init__(
        self,
        message: str,
        *,
        servo_id: int | None = None,
        register: str | None = None,
        reason: str = "",
        comm: int | None = None,
        error: int = 0,
        causes: tuple[str, ...] = (),
        attempts: int = 0,
    ) -> None:
        super().__init__(message)
        self.servo_id = servo_id
        self.register = register
        self.reason = reason
        self.comm = comm
        self.error = error
        self.causes = causes
        self.attempts = attempts

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "servo error"


class ServoPortError(ServoError):
    """The serial port cannot be opened or used, or the bus is closed or stuck."""


class ServoTimeoutError(ServoError):
    """No status packet came back: servo absent, unpowered, other ID/baud/protocol, or late."""


class ServoCorruptError(ServoError):
    """A status packet came back damaged (bad checksum/CRC, truncated): line noise, wiring."""


class ServoStatusError(ServoError):
    """The servo answered and refused the instruction (range, limit, access, ...)."""


class ServoHardwareError(ServoStatusError):
    """The servo reports a hardware condition (overload, overheating, voltage, ...): stop."""


@dataclass(frozen=True)
class HardwareStatus:
    """A servo's hardware condition: ``bits`` in Hardware Error Status form, ``causes`` keywords."""

    servo_id: int
    bits: int
    causes: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return self.bits == 0

    def __str__(self) -> str:
        if self.ok:
            return f"servo {self.servo_id}: no hardware error"
        return f"servo {self.servo_id}: {explain(self.causes)}"


def explain(causes: Iterable[str]) -> str:
    """Causes (keywords) with what each means, as one line."""
    return "; ".join(f"{c}: {describe(c)}" for c in causes)
