"""What a chain of emulated MX-28 servos does with one instruction packet.

:class:`ServoChain` answers the Dynamixel instructions of both protocols (ping, read, write,
reg write and action, reboot, factory reset, clear, and the group instructions: sync and bulk
read and write) as the MX-28 control table says, refusing what a real servo refuses (a write
out of range, to a read-only register, past a limit, while torque is on for EEPROM). The
timing, the pty and the motion are :class:`inhand.twin.servo_emulator.ServoEmulator`'s.
"""

from __future__ import annotations

import logging
import math

from inhand.hub.dynamixel.control_table import TICKS_PER_REV, ControlTable
from inhand.twin import dxl_packets as pk
from inhand.twin.servo_model import P2_MODES, EmulatedServo

log = logging.getLogger(__name__)

__all__ = ["ServoChain"]

_CLEAR_MULTI_TURN = bytes([0x01, 0x44, 0x58, 0x4C, 0x22])
# Broadcast instructions that list their servos; the others address every servo.
GROUP_INSTRUCTIONS = frozenset({
    pk.INST_SYNC_READ, pk.INST_FAST_SYNC_READ, pk.INST_SYNC_WRITE,
    pk.INST_BULK_READ, pk.INST_FAST_BULK_READ, pk.INST_BULK_WRITE,
})


class ServoChain:
    """The servos ``servos`` (by ID) of one bus with control table ``table``; ``stats`` is the
    emulator's counters (``packets``, ``bad_packets``, ...), updated in place; a rebooted
    servo is deaf for ``reboot_s``."""

    def __init__(self, table: ControlTable, servos: dict[int, EmulatedServo], stats: dict[str, int],
                 reboot_s: float) -> None:
        self.table = table
        self._servos = servos
        self._stats = stats
        self.reboot_s = reboot_s

    def handle(self, packet: pk.Packet, heard: dict[int, EmulatedServo],
               now: float) -> list[tuple[EmulatedServo, bytes]]:
        """One instruction packet -> ``[(servo, status packet), ...]`` in answer order; ``heard``:
        the servos that received it (awake, at the host's baud rate)."""
        if not packet.ok:
            self._stats["bad_packets"] += 1
            target = heard.get(packet.id)
            return [self._status(target, "crc", b"")] if target is not None else []
        inst, params = packet.instruction, packet.params
        if packet.id == pk.BROADCAST_ID:
            if inst not in GROUP_INSTRUCTIONS:
                for s in self._servos.values():
                    s.packets += 1
            return self._broadcast(inst, params, heard, now)
        if packet.id in self._servos:
            self._servos[packet.id].packets += 1
        target = heard.get(packet.id)
        if target is None:
            return []
        status = self._unicast(target, inst, params, now)
        if status is None:
            return []
        srl = target.get("Status Return Level")
        if inst != pk.INST_PING and (srl == 0 or (srl == 1 and inst != pk.INST_READ)):
            return []
        return [status]

    def _status(self, s: EmulatedServo, refusal: str | None, params: bytes) -> tuple[EmulatedServo, bytes]:
        raw = pk.encode_status(self.table.protocol, s.id, s.error_byte(refusal), params, corrupt=s.corrupt)
        return s, raw

    def _unicast(self, s: EmulatedServo, inst: int, params: bytes, now: float) -> tuple[EmulatedServo, bytes] | None:
        p2 = self.table.protocol == 2
        if inst == pk.INST_PING:
            if p2:
                number = self.table.model_number
                return self._status(s, None, bytes([number & 0xFF, number >> 8, s.get("Firmware Version")]))
            return self._status(s, None, b"")
        if inst == pk.INST_READ:
            addr, length = self._addr_len(params, exact=True)
            if addr is None:
                return self._status(s, "length", b"")
            refusal, data = self._read(s, addr, length)
            return self._status(s, refusal, data)
        if inst in (pk.INST_WRITE, pk.INST_REG_WRITE):
            split = 2 if p2 else 1
            if len(params) <= split:
                return self._status(s, "length", b"")
            addr = int.from_bytes(params[:split], "little")
            data = params[split:]
            refusal = self._check_write(s, addr, data)
            if refusal is None and inst == pk.INST_REG_WRITE:
                s.registered = (addr, data)
                s.set("Registered Instruction" if p2 else "Registered", 1)
            # built before the write: after an ID change the servo still answers as the old ID
            reply = self._status(s, refusal, b"")
            if refusal is None and inst == pk.INST_WRITE:
                self._apply_write(s, addr, data)
            return reply
        if inst == pk.INST_ACTION:
            refusal = self._action(s)
            return None if p2 else self._status(s, refusal, b"")
        if inst == pk.INST_REBOOT:
            reply = self._status(s, None, b"")
            self._reboot(s, now)
            return reply
        if inst == pk.INST_FACTORY_RESET:
            if s.torque_on():
                return self._status(s, "access", b"")
            reply = self._status(s, None, b"")
            self._factory_reset(s)
            return reply
        if p2 and inst == pk.INST_CLEAR:
            if params != _CLEAR_MULTI_TURN or abs(s.vel) > 0:
                return self._status(s, "fail", b"")
            s.pos = math.fmod(s.pos, TICKS_PER_REV)
            s.publish()
            return self._status(s, None, b"")
        return self._status(s, "instruction", b"")

    def _broadcast(
        self, inst: int, params: bytes, heard: dict[int, EmulatedServo], now: float
    ) -> list[tuple[EmulatedServo, bytes]]:
        p2 = self.table.protocol == 2
        out: list[tuple[EmulatedServo, bytes]] = []
        if inst == pk.INST_PING and p2:
            for sid in sorted(heard):
                reply = self._unicast(heard[sid], inst, params, now)
                if reply is not None:
                    out.append(reply)
            return out
        if inst in (pk.INST_WRITE, pk.INST_REG_WRITE, pk.INST_ACTION, pk.INST_REBOOT, pk.INST_FACTORY_RESET):
            for s in list(heard.values()):
                self._unicast(s, inst, params, now)  # no status for broadcast
            return out
        if inst == pk.INST_SYNC_WRITE:
            self._sync_write(params, heard)
        elif inst in (pk.INST_SYNC_READ, pk.INST_FAST_SYNC_READ) and p2:
            addr, length = self._addr_len(params[:4], exact=True)
            if addr is not None:
                listed = [(sid, addr, length) for sid in params[4:]]
                out = self._group_read(listed, heard, fast=inst == pk.INST_FAST_SYNC_READ)
        elif inst == pk.INST_BULK_READ or (inst == pk.INST_FAST_BULK_READ and p2):  # fast: 2.0 only
            requests = self._bulk_requests(params)
            if requests is not None:
                out = self._group_read(requests, heard, fast=inst == pk.INST_FAST_BULK_READ)
        elif inst == pk.INST_BULK_WRITE and p2:
            self._bulk_write(params, heard)
        return out

    def _addr_len(self, params: bytes, exact: bool) -> tuple[int | None, int]:
        if self.table.protocol == 2:
            if len(params) != 4 if exact else len(params) < 4:
                return None, 0
            return params[0] | params[1] << 8, params[2] | params[3] << 8
        if len(params) != 2:
            return None, 0
        return params[0], params[1]

    def _bulk_requests(self, params: bytes) -> list[tuple[int, int, int]] | None:
        if self.table.protocol == 2:
            if len(params) % 5:
                return None
            return [
                (params[i], params[i + 1] | params[i + 2] << 8, params[i + 3] | params[i + 4] << 8)
                for i in range(0, len(params), 5)
            ]
        body = params[1:]  # the leading 0x00 of Protocol 1.0 BULK_READ
        if not params or len(body) % 3:
            return None
        return [(body[i + 1], body[i + 2], body[i]) for i in range(0, len(body), 3)]

    def _group_read(
        self, requests: list[tuple[int, int, int]], heard: dict[int, EmulatedServo], *, fast: bool
    ) -> list[tuple[EmulatedServo, bytes]]:
        out: list[tuple[EmulatedServo, bytes]] = []
        segments: list[tuple[int, int, bytes]] = []
        last: EmulatedServo | None = None
        for sid, addr, length in requests:
            if sid in self._servos:
                self._servos[sid].packets += 1
            s = heard.get(sid)
            if s is None:
                if fast:
                    break  # the chain stops at a missing servo: the host gets a short packet
                continue
            refusal, data = self._read(s, addr, length)
            if refusal is not None and length <= self.table.size:
                data = bytes(length)  # keeps GroupSyncRead.getData from indexing past the end
            if fast:
                segments.append((s.id, s.error_byte(refusal), data))
                last = s
            else:
                out.append(self._status(s, refusal, data))
        if fast and last is not None:
            raw = pk.encode_fast_status(segments, corrupt=last.corrupt)
            if len(segments) < len(requests):
                full = 1 + sum(n + 4 for _, _, n in requests)
                raw = raw[:5] + bytes([full & 0xFF, full >> 8]) + raw[7:-2]
            out.append((last, raw))
        return out

    def _sync_write(self, params: bytes, heard: dict[int, EmulatedServo]) -> None:
        split = 2 if self.table.protocol == 2 else 1
        if len(params) < 2 * split:
            return
        addr = int.from_bytes(params[:split], "little")
        length = int.from_bytes(params[split:2 * split], "little")
        body = params[2 * split:]
        if length == 0 or len(body) % (length + 1):
            return
        for i in range(0, len(body), length + 1):
            if body[i] in self._servos:
                self._servos[body[i]].packets += 1
            s = heard.get(body[i])
            if s is not None:
                data = body[i + 1:i + 1 + length]
                if self._check_write(s, addr, data) is None:
                    self._apply_write(s, addr, data)

    def _bulk_write(self, params: bytes, heard: dict[int, EmulatedServo]) -> None:
        i = 0
        while i + 5 <= len(params):
            sid = params[i]
            addr = params[i + 1] | params[i + 2] << 8
            length = params[i + 3] | params[i + 4] << 8
            data = params[i + 5:i + 5 + length]
            i += 5 + length
            if sid in self._servos:
                self._servos[sid].packets += 1
            s = heard.get(sid)
            if s is not None and len(data) == length and self._check_write(s, addr, data) is None:
                self._apply_write(s, addr, data)

    # ------------------------------------------------------------------ registers
    def _read(self, s: EmulatedServo, addr: int, length: int) -> tuple[str | None, bytes]:
        if length == 0 or addr + length > self.table.size:
            return "access", b""
        return None, bytes(s.mem[addr:addr + length])

    def _check_write(self, s: EmulatedServo, addr: int, data: bytes) -> str | None:
        """Why the servo refuses this write, or None (all-or-nothing, like the firmware)."""
        p2 = self.table.protocol == 2
        regs = self.table.overlapping(addr, len(data))
        if not data or addr + len(data) > self.table.size or not regs:
            return "access"
        for r in regs:
            if r.address < addr or r.end > addr + len(data):
                return "length"
            if not r.writable:
                return "access"
            if r.area == "EEPROM" and (s.torque_on() or (not p2 and s.get("Lock"))):
                return "access"
            value = r.from_bytes(data[r.address - addr:r.end - addr])
            if not r.in_range(value):
                return "range"
            refusal = self._limit_refusal(s, r.name, value)
            if refusal is not None:
                return refusal
        return None

    def _limit_refusal(self, s: EmulatedServo, name: str, value: int) -> str | None:
        """Refusals that depend on other registers (limits, modes, shutdown, ID clashes)."""
        if name == "ID" and value != s.id and value in self._servos:
            return "fail"
        if self.table.protocol == 2:
            if name == "Goal Position" and s.get("Operating Mode") == 3:
                inside = s.get("Min Position Limit") <= value <= s.get("Max Position Limit")
                return None if inside else "limit"
            limits = {"Goal PWM": "PWM Limit", "Goal Velocity": "Velocity Limit"}
            if name in limits:
                return "limit" if abs(value) > s.get(limits[name]) else None
            if name == "Operating Mode":
                return None if value in P2_MODES else "range"
            if name == "Torque Enable" and value == 1 and s.shutdown:
                return "fail"  # only REBOOT re-enables the torque after a 2.0 shutdown
            return None
        if name == "Goal Position" and not s.wheel_mode():
            inside = s.get("CW Angle Limit") <= value <= s.get("CCW Angle Limit")
            return None if inside else "limit"
        if name == "Moving Speed" and value < 0 and not s.wheel_mode():
            return "range"
        return None

    def _apply_write(self, s: EmulatedServo, addr: int, data: bytes) -> None:
        old_id = s.id
        s.mem[addr:addr + len(data)] = data
        touched = {r.name for r in self.table.overlapping(addr, len(data))}
        if "ID" in touched and s.id != old_id:
            del self._servos[old_id]
            self._servos[s.id] = s
            log.info("emulated servo %d is now ID %d", old_id, s.id)
        if "Torque Limit" in touched and self.table.protocol == 1 and s.get("Torque Limit") > 0:
            s.shutdown = False  # the e-Manual's way back from a 1.0 alarm shutdown
        if "Homing Offset" in touched or "Goal Position" in touched:
            s.publish()

    def _action(self, s: EmulatedServo) -> str | None:
        if s.registered is None:
            return "instruction"
        addr, data = s.registered
        s.registered = None
        s.set("Registered Instruction" if self.table.protocol == 2 else "Registered", 0)
        refusal = self._check_write(s, addr, data)
        if refusal is None:
            self._apply_write(s, addr, data)
        return refusal

    def _reboot(self, s: EmulatedServo, now: float) -> None:
        s.power_on()
        s.booting_until = now + self.reboot_s
        log.info("emulated servo %d rebooted", s.id)

    def _factory_reset(self, s: EmulatedServo) -> None:
        keep = {name: s.get(name) for name in ("ID", "Baud Rate")}
        s.mem[:] = self.table.initial_memory()
        for name, value in keep.items():
            s.set(name, value)
        s.power_on()
