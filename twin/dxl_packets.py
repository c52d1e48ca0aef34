"""Dynamixel Protocol 1.0 and 2.0 packets for the emulator side of the serial line.

Protocol 2.0: ``FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAMS | CRC_L CRC_H`` with
LEN = bytes after LEN up to and including the CRC; CRC-16 (poly 0x8005, init 0, not
reflected) over every byte before the CRC. Status packets have INST 0x55 followed by an
error byte. Byte stuffing: in INST+PARAMS every ``FF FF FD`` gets an extra ``FD``; LEN counts
the stuffed bytes and the CRC covers the stuffed packet.

Protocol 1.0: ``FF FF | ID | LEN | INST-or-ERROR | PARAMS | CHK`` with LEN = params + 2 and
CHK = ~(ID + LEN + INST + params) & 0xFF. No stuffing.

The host side uses dynamixel-sdk, never this module; tests compare the two.
:class:`P1Parser`/:class:`P2Parser` are streaming parsers: feed them bytes as they arrive,
get whole packets back; a damaged packet comes back with ``ok=False`` and the parser
resynchronises on the next header; :meth:`expire` gives up a stalled partial packet.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

__all__ = [
    "BROADCAST_ID",
    "INST_ACTION",
    "INST_BULK_READ",
    "INST_BULK_WRITE",
    "INST_CLEAR",
    "INST_FACTORY_RESET",
    "INST_FAST_BULK_READ",
    "INST_FAST_SYNC_READ",
    "INST_PING",
    "INST_READ",
    "INST_REBOOT",
    "INST_REG_WRITE",
    "INST_STATUS",
    "INST_SYNC_READ",
    "INST_SYNC_WRITE",
    "INST_WRITE",
    "P1Parser",
    "P2Parser",
    "P2_MAX_LENGTH",
    "Packet",
    "checksum_p1",
    "crc16",
    "encode_fast_status",
    "encode_instruction",
    "encode_status",
    "make_parser",
    "stuff",
    "unstuff",
]

BROADCAST_ID = 0xFE
INST_PING = 0x01
INST_READ = 0x02
INST_WRITE = 0x03
INST_REG_WRITE = 0x04
INST_ACTION = 0x05
INST_FACTORY_RESET = 0x06
INST_REBOOT = 0x08
INST_CLEAR = 0x10
INST_STATUS = 0x55
INST_SYNC_READ = 0x82
INST_SYNC_WRITE = 0x83
INST_FAST_SYNC_READ = 0x8A
INST_BULK_READ = 0x92
INST_BULK_WRITE = 0x93
INST_FAST_BULK_READ = 0x9A

#: Largest LEN a Protocol 2.0 packet may claim here (dynamixel-sdk's buffers are 1 KiB).
P2_MAX_LENGTH = 1024 - 7
_P2_HEADER = b"\xff\xff\xfd"


def _crc_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else crc << 1
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    """CRC-16 of Protocol 2.0 (poly 0x8005, MSB first); ``crc`` continues a running CRC."""
    for b in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def checksum_p1(body: bytes | bytearray) -> int:
    """Protocol 1.0 checksum of ID, LEN, INST/ERROR and params."""
    return ~sum(body) & 0xFF


def stuff(body: bytes) -> bytes:
    """Add the stuffing ``FD`` after every ``FF FF FD`` in INST+PARAMS."""
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and out[-3:-1] == b"\xff\xff" and len(out) >= 3:
            # the pattern is judged on the unstuffed input, i.e. the bytes just copied
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Remove the stuffing: ``FF FF FD FD`` -> ``FF FF FD``."""
    out = bytearray()
    skip_next_fd = False
    for b in body:
        if skip_next_fd:
            skip_next_fd = False
            if b == 0xFD:
                continue
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3:-1] == b"\xff\xff":
            skip_next_fd = True
    return bytes(out)


def encode_instruction(protocol: int, servo_id: int, instruction: int, params: bytes = b"") -> bytes:
    """An instruction packet as the host would send it."""
    if protocol == 1:
        return _encode_p1(servo_id, instruction, params)
    return _encode_p2(servo_id, bytes([instruction]) + params)


def encode_status(
    protocol: int, servo_id: int, error: int, params: bytes = b"", *, corrupt: bool = False
) -> bytes:
    """A status packet as a servo sends it; ``corrupt`` spoils its checksum/CRC on purpose."""
    if protocol == 1:
        return _encode_p1(servo_id, error, params, corrupt=corrupt)
    return _encode_p2(servo_id, bytes([INST_STATUS, error]) + params, corrupt=corrupt)


def encode_fast_status(segments: list[tuple[int, int, bytes]], *, corrupt: bool = False) -> bytes:
    """The single status packet of a Protocol 2.0 FAST_SYNC_READ / FAST_BULK_READ.

    ``segments`` is ``[(servo_id, error, data), ...]`` in answer order. Layout: header with
    ID 0xFE, INST 0x55, then per servo ``ERR ID DATA CRC``; each servo's CRC continues the
    packet's running CRC, and the last servo's CRC is the packet CRC. Not stuffed, because
    dynamixel-sdk does not unstuff fast replies.
    """
    length = 1 + sum(len(data) + 4 for _, _, data in segments)
    frame = bytearray(b"\xff\xff\xfd\x00" + bytes([BROADCAST_ID, length & 0xFF, length >> 8, INST_STATUS]))
    for i, (servo_id, error, data) in enumerate(segments):
        frame += bytes([error, servo_id]) + data
        crc = crc16(frame)
        if corrupt and i == len(segments) - 1:
            crc ^= 0xFFFF
        frame += crc.to_bytes(2, "little")
    return bytes(frame)


def _encode_p1(servo_id: int, first: int, params: bytes, *, corrupt: bool = False) -> bytes:
    length = len(params) + 2
    if length > 0xFF:
        raise ValueError(f"Protocol 1.0 packet too long: {len(params)} parameter bytes (max 253)")
    body = bytes([servo_id, length, first]) + params
    chk = checksum_p1(body)
    if corrupt:
        chk ^= 0xFF
    return b"\xff\xff" + body + bytes([chk])


def _encode_p2(servo_id: int, body: bytes, *, corrupt: bool = False) -> bytes:
    body = stuff(body)
    length = len(body) + 2
    if length > P2_MAX_LENGTH:
        raise ValueError(f"Protocol 2.0 packet too long: LEN {length} (max {P2_MAX_LENGTH})")
    frame = b"\xff\xff\xfd\x00" + bytes([servo_id, length & 0xFF, length >> 8]) + body
    crc = crc16(frame)
    if corrupt:
        crc ^= 0xFFFF
    return frame + crc.to_bytes(2, "little")


@dataclass(frozen=True)
class Packet:
    """One parsed packet.

    ``instruction`` is the instruction code, or ``INST_STATUS`` for a status packet, whose
    ``error`` is then the error byte. ``ok`` is False for a packet whose checksum/CRC failed
    (its other fields are what the damaged bytes said). ``raw`` is the packet as received.
    """

    protocol: int
    id: int
    instruction: int
    params: bytes
    error: int = 0
    ok: bool = True
    raw: bytes = b""


class P2Parser:
    """Streaming Protocol 2.0 parser (instruction and status packets alike)."""

    protocol = 2

    def __init__(self) -> None:
        self._buf = bytearray()

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a packet."""
        return len(self._buf)

    def reset(self) -> None:
        self._buf.clear()

    def feed(self, data: bytes) -> list[Packet]:
        self._buf += data
        return self._parse()

    def expire(self) -> list[Packet]:
        """Give up on a stalled partial packet: drop bytes until nothing more can be parsed."""
        out: list[Packet] = []
        while self._buf:
            del self._buf[0]
            out += self._parse()
        return out

    def _parse(self) -> list[Packet]:
        out: list[Packet] = []
        buf = self._buf
        while True:
            i = buf.find(_P2_HEADER)
            if i < 0:
                # keep a possible header start (FF or FF FF) for the next feed
                keep = 2 if buf.endswith(b"\xff\xff") else 1 if buf.endswith(b"\xff") else 0
                del buf[: len(buf) - keep]
                return out
            del buf[:i]
            if len(buf) < 7:
                return out
            length = buf[5] | buf[6] << 8
            if buf[3] != 0x00 or length < 3 or length > P2_MAX_LENGTH:
                del buf[0]
                continue
            total = 7 + length
            if len(buf) < total:
                return out
            frame = bytes(buf[:total])
            ok = crc16(frame[:-2]) == frame[-2] | frame[-1] << 8
            if not ok:
                # keep scanning inside: a valid packet may start within a damaged one
                del buf[0]
                out.append(Packet(2, frame[4], frame[7], b"", ok=False, raw=frame))
                continue
            del buf[:total]
            body = unstuff(frame[7:-2])
            inst = body[0]
            if inst == INST_STATUS:
                error = body[1] if len(body) > 1 else 0
                out.append(Packet(2, frame[4], inst, body[2:], error=error, raw=frame))
            else:
                out.append(Packet(2, frame[4], inst, body[1:], raw=frame))


class P1Parser:
    """Streaming Protocol 1.0 parser; ``kind`` says whether byte 4 is an instruction or error."""

    protocol = 1

    def __init__(self, kind: Literal["instruction", "status"] = "instruction") -> None:
        self.kind = kind
        self._buf = bytearray()

    @property
    def pending(self) -> int:
        return len(self._buf)

    def reset(self) -> None:
        self._buf.clear()

    def feed(self, data: bytes) -> list[Packet]:
        self._buf += data
        return self._parse()

    def expire(self) -> list[Packet]:
        out: list[Packet] = []
        while self._buf:
            del self._buf[0]
            out += self._parse()
        return out

    def _parse(self) -> list[Packet]:
        out: list[Packet] = []
        buf = self._buf
        while True:
            i = buf.find(b"\xff\xff")
            if i < 0:
                keep = 1 if buf.endswith(b"\xff") else 0
                del buf[: len(buf) - keep]
                return out
            del buf[:i]
            if len(buf) < 4:
                return out
            if buf[2] == 0xFF or buf[3] < 2:
                del buf[0]
                continue
            total = buf[3] + 4
            if len(buf) < total:
                return out
            frame = bytes(buf[:total])
            ok = checksum_p1(frame[2:-1]) == frame[-1]
            first = frame[4]
            params = frame[5:-1]
            if not ok:
                del buf[0]
                out.append(Packet(1, frame[2], first, b"", ok=False, raw=frame))
                continue
            del buf[:total]
            if self.kind == "status":
                out.append(Packet(1, frame[2], INST_STATUS, params, error=first, raw=frame))
            else:
                out.append(Packet(1, frame[2], first, params, raw=frame))


def make_parser(protocol: int, kind: Literal["instruction", "status"] = "instruction") -> P1Parser | P2Parser:
    """A streaming parser for ``protocol`` (1 or 2)."""
    if protocol == 1:
        return P1Parser(kind)
    if protocol == 2:
        return P2Parser()
    raise ValueError(f"Dynamixel protocol is 1 or 2, not {protocol!r}")
