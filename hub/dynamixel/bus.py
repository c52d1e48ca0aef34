"""``ServoBus``: Dynamixel MX-28 servos on the official dynamixel-sdk, by register name.

    cfg = BusConfig(port="/dev/ttyUSB0", protocol=2, baudrate=1_000_000)
    with ServoBus(cfg) as bus:
        bus.ping(1)                                    # -> model number (30 for MX-28 2.0)
        bus.torque([1, 2], True)
        bus.write(1, "Goal PWM", 177)                  # 20 % torque limit (2.0)
        bus.sync_write("Goal Position", {1: 2100, 2: 1900})
        bus.sync_read([1, 2], "Present Position", "Present Load")
        # -> {1: {"Present Position": 2100, "Present Load": -52}, 2: {...}}

The interface a gripper driver builds on (all methods are thread-safe):

- ``ping(id) -> int`` model number; ``scan(ids) -> list[int]`` the IDs that answer.
- ``read(id, name) -> int`` / ``write(id, name, value)``: one register, by its control-table
  name (:mod:`inhand.hub.dynamixel.control_table`), values signed where the register is (two's
  complement on 2.0; bit 10 = clockwise = negative for 1.0 Present Load/Speed, Moving Speed).
  Every write waits for the servo's status packet.
- ``sync_read(ids, *names) -> {id: {name: value}}``: one instruction for all servos and all
  named registers (read as one contiguous block): SYNC_READ on 2.0; on 1.0, where
  dynamixel-sdk 4.1.0 has no sync read and ``GroupBulkRead.txRxPacket`` raises TypeError,
  the documented work-around: ``GroupBulkRead.makeParam`` + ``bulkReadTx``, then each
  servo's status packet in turn (rather than ``GroupBulkRead.rxPacket``, so that each servo's
  error byte is kept).
- ``sync_write(name, {id: value})``: SYNC_WRITE (both protocols); no status packets, so a
  refused value goes unnoticed: read back what matters.
- Protocol 2.0 writes whose bytes hold ``FF FF FD FD`` raise ``ValueError``: dynamixel-sdk
  4.1.0 sends instructions without byte stuffing, and a servo would drop a byte of them
  (no Goal Position 0..4095 or small signed value is affected).
- ``torque(ids, on)``: Torque Enable, one acknowledged write per servo; tries every servo
  even if one fails, then raises the first error.
- ``hardware_error(id) -> HardwareStatus``: the decoded hardware condition (2.0: Hardware
  Error Status; 1.0: the voltage/overheat/overload bits of the status error byte).
- ``reboot(id)`` (2.0 only; clears a latched hardware error and waits for the servo).
- ``close()``; the bus is a context manager.

Failures raise :class:`~inhand.hub.dynamixel.errors.ServoError` subclasses naming servo, register
and the SDK's reason: ``ServoTimeoutError`` (no reply), ``ServoCorruptError`` (damaged
reply), ``ServoStatusError`` (servo refused: range, limit, access, EEPROM with torque on),
``ServoHardwareError`` (overload, overheating, voltage, ...: stop motion), ``ServoPortError``
(port cannot be opened, bus closed or stuck). Communication failures (no reply, damaged
reply, the servo saw a bad checksum/CRC) are retried ``retries`` times; refusals are not
(they would only repeat). With ``raise_on_alert`` (default) any status packet that reports a
hardware condition raises ``ServoHardwareError`` even though the instruction was carried out.

One caller at a time uses the port (the SDK is not thread-safe: ``PortHandler.is_using``);
callers from other threads wait at most ``call_timeout_s`` for their turn. The port handler waits in
``select`` instead of the SDK's busy poll. Every reply is matched to its instruction by
servo ID and data length: a status packet that came after its instruction had timed out (the
SDK would take it for the next one's, and a read would return another register's bytes) is
skipped and counted (``stats["stale"]``), and the wait for the right one goes on.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, TypeVar

import dynamixel_sdk as dxl
import serial  # pyserial, dynamixel-sdk's transport

from inhand.hub.dynamixel.bus_config import SDK_BAUD_RATES, BusConfig
from inhand.hub.dynamixel.control_table import ControlTable, Register, mx28
from inhand.hub.dynamixel.errors import (
    P1_CHECKSUM,
    P1_HARDWARE_BITS,
    P2_ALERT,
    P2_CRC,
    HardwareStatus,
    ServoCorruptError,
    ServoError,
    ServoHardwareError,
    ServoPortError,
    ServoStatusError,
    ServoTimeoutError,
    decode_hardware_status,
    decode_p1_error,
    decode_p2_error,
    explain,
    hardware_bits_from_p1,
)
from inhand.hub.dynamixel.port import PortOwner, TimedPortHandler

log = logging.getLogger(__name__)

__all__ = ["BusConfig", "HardwareStatus", "ServoBus", "SDK_BAUD_RATES"]

T = TypeVar("T")

#: Bytes of a status packet without data, by protocol (the SDK's packet timeout counts them).
_STATUS_BYTES = {1: 6, 2: 11}
#: Stale status packets skipped while waiting for one reply before giving up on it.
_MAX_STALE = 16
#: Sync-read groups kept for reuse (a driver reads a handful of register blocks).
_MAX_GROUPS = 16

#: A sync-read block: start address, length, (name, offset, size, decode) per field, and what.
_Block = tuple[int, int, tuple[tuple[str, int, int, Callable[[int], int]], ...], str]

_COMM_ERRORS: dict[int, type[ServoError]] = {
    dxl.COMM_RX_TIMEOUT: ServoTimeoutError,
    dxl.COMM_RX_FAIL: ServoTimeoutError,
    dxl.COMM_RX_CORRUPT: ServoCorruptError,
    dxl.COMM_TX_FAIL: ServoPortError,
    dxl.COMM_PORT_BUSY: ServoPortError,
}


class ServoBus:
    """MX-28 servos on one serial port through dynamixel-sdk (see the module docstring)."""

    def __init__(self, config: BusConfig) -> None:
        self.config = config
        self.table: ControlTable = mx28(config.protocol)
        self._closed = False
        self._port: TimedPortHandler | None = None
        self._ph: Any = None
        self._stats = {"transactions": 0, "retries": 0, "failures": 0, "stale": 0}
        self._groups: dict[tuple[tuple[int, ...], int, int], Any] = {}
        self._blocks: dict[tuple[str, ...], _Block] = {}
        self._writes: dict[str, tuple[Register, bytes, str]] = {}
        self._owner = PortOwner(f"servo-bus {config.port}")
        try:
            self._call(self._open, what="open")
        except BaseException:
            self._owner.stop(timeout=1.0)
            self._closed = True
            raise

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> ServoBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the port and stop the owner thread (idempotent)."""
        if self._closed:
            return
        try:
            self._call(self._close_port, what="close")
        finally:
            self._closed = True
            self._owner.stop(timeout=self.config.call_timeout_s)
            log.info("servo bus on %s closed", self.config.port)

    @property
    def protocol(self) -> int:
        return self.config.protocol

    @property
    def stats(self) -> dict[str, int]:
        """Counters: transactions, retries, failures, stale (late replies skipped)."""
        return dict(self._stats)

    # ------------------------------------------------------------------ the interface
    def ping(self, servo_id: int) -> int:
        """The servo's model number (29: MX-28 1.0 firmware, 30: 2.0); raises if it does not answer."""
        return self._call(self._ping, servo_id, self.config.retries, what="ping")

    def scan(self, ids: Iterable[int]) -> list[int]:
        """The IDs among ``ids`` that answer a ping (one attempt each: absence is expected).

        A servo that answers with a hardware alert is present: it is listed, not raised.
        """
        found = []
        for servo_id in ids:
            try:
                self._call(self._ping, servo_id, 0, what="ping")
            except (ServoTimeoutError, ServoCorruptError):
                continue
            except ServoStatusError:
                pass
            found.append(servo_id)
        return found

    def read(self, servo_id: int, name: str) -> int:
        """One register's value (signed where the register is)."""
        reg = self.table[name]
        data = self._call(self._read_block, servo_id, reg.address, reg.size, reg.name, what=f"read {reg.name}")
        return reg.from_bytes(data)

    def write(self, servo_id: int, name: str, value: int) -> None:
        """Write one register and wait for the servo's status; ``ValueError`` if it cannot hold ``value``."""
        reg = self._writable(name)
        data = reg.to_bytes(value)
        self._refuse_unstuffed(reg.address.to_bytes(2, "little") + data, f"write {reg.name} = {value}")
        self._call(self._write_block, servo_id, reg, data, what=f"write {reg.name}")

    def sync_read(self, ids: Sequence[int], *names: str) -> dict[int, dict[str, int]]:
        """``{id: {name: value}}`` for all ``ids`` in one instruction (see the module docstring)."""
        if not names:
            raise ValueError("sync_read needs at least one register name")
        ids = list(ids)
        if not ids or len(set(ids)) != len(ids):
            raise ValueError(f"sync_read needs distinct servo IDs, got {ids}")
        block = self._blocks.get(names)
        if block is None:  # the loop reads the same few blocks: look their registers up once
            regs = tuple(self.table[n] for n in names)
            start, length = self.table.span(names)
            fields: tuple[tuple[str, int, int, Callable[[int], int]], ...] = tuple(
                (r.name, r.address - start, r.end - start, r.decode) for r in regs)
            block = (start, length, fields, f"sync read {', '.join(r.name for r in regs)}")
            if len(self._blocks) >= _MAX_GROUPS:
                self._blocks.clear()
            self._blocks[names] = block
        start, length, fields, what = block
        blocks = self._call(self._group_read, ids, start, length, what=what)
        return {
            sid: {name: decode(int.from_bytes(data[lo:hi], "little")) for name, lo, hi, decode in fields}
            for sid, data in blocks.items()
        }

    def sync_write(self, name: str, values: Mapping[int, int]) -> None:
        """Write ``name`` on every servo of ``values`` in one SYNC_WRITE (no status packets)."""
        w = self._writes.get(name)
        if w is None:
            reg = self._writable(name)
            w = self._writes[name] = (reg, reg.address.to_bytes(2, "little") + reg.size.to_bytes(2, "little"),
                                      f"sync write {reg.name}")
        reg, head, what = w
        if not values:
            return
        flat: list[int] = []
        for sid, v in values.items():
            flat.append(sid)
            flat += reg.to_bytes(v)
        if self.protocol == 2:
            self._refuse_unstuffed(head + bytes(flat), what)
        self._call(self._sync_write, reg, flat, what=what)

    def torque(self, ids: Iterable[int], on: bool) -> None:
        """Torque Enable on every servo of ``ids``; all are tried, the first error is raised."""
        first: ServoError | None = None
        for servo_id in ids:
            try:
                self.write(servo_id, "Torque Enable", int(on))
            except ServoError as exc:
                log.error("torque %s on servo %d failed: %s", "on" if on else "off", servo_id, exc)
                first = first or exc
        if first is not None:
            raise first

    def hardware_error(self, servo_id: int) -> HardwareStatus:
        """The servo's hardware condition, decoded; never raises for the condition itself."""
        return self._call(self._hardware_error, servo_id, what="hardware error status")

    def reboot(self, servo_id: int, wait_s: float = 2.0) -> None:
        """REBOOT (Protocol 2.0), then wait up to ``wait_s`` for the servo to answer again.

        Clears a latched hardware error; torque comes back off and RAM at its defaults. If
        the condition persists the servo latches it again and this raises ServoHardwareError.
        """
        if self.protocol != 2:
            raise ServoError(
                f"servo {servo_id}: dynamixel-sdk has no REBOOT for Protocol 1.0; clear an alarm "
                "shutdown by writing a non-zero Torque Limit, otherwise power-cycle the servo",
                servo_id=servo_id, register="reboot", reason=self._ph.getTxRxResult(dxl.COMM_NOT_AVAILABLE),
                comm=dxl.COMM_NOT_AVAILABLE,
            )
        self._call(self._reboot, servo_id, what="reboot")
        deadline = time.monotonic() + wait_s
        while True:
            try:
                self._call(self._ping, servo_id, 0, what="ping")
                return
            except (ServoTimeoutError, ServoCorruptError):
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.02)

    # ------------------------------------------------------------------ owner-thread side
    def _call(self, fn: Callable[..., T], *args: Any, what: str) -> T:
        if self._closed:
            raise ServoPortError(f"servo bus on {self.config.port} is closed ({what})", register=what)
        return self._owner.call(fn, args, self.config.call_timeout_s, what)

    def _refuse_unstuffed(self, params: bytes, what: str) -> None:
        # dynamixel-sdk 4.1.0 sends Protocol 2.0 instructions unstuffed (txPacket discards the
        # longer packet addStuffing returns): a servo would then drop one byte of FF FF FD FD.
        if self.protocol == 2 and b"\xff\xff\xfd\xfd" in params:
            raise ValueError(
                f"{what}: the instruction bytes contain FF FF FD FD, which dynamixel-sdk 4.1.0 sends "
                "without byte stuffing, so the servo would misread it; choose another value"
            )

    def _writable(self, name: str) -> Register:
        reg = self.table[name]
        if not reg.writable:
            raise ValueError(f"{reg.name!r} is read-only on the {self.table.model} (Protocol {self.protocol}.0)")
        return reg

    def _open(self) -> None:
        cfg = self.config
        port = TimedPortHandler(cfg.port, cfg.timeout_ms)
        try:
            opened = port.openPort() and port.setBaudRate(cfg.baudrate)
        except (serial.SerialException, OSError) as exc:
            raise ServoPortError(
                f"cannot open servo port {cfg.port}: {exc}; is the adapter plugged in and are you "
                "in the 'dialout' group? (for the twin, pass the /dev/pts/N it printed)",
            ) from None
        if not opened:
            raise ServoPortError(f"cannot set {cfg.baudrate} bps on {cfg.port}")
        self._port = port
        self._ph = dxl.PacketHandler(float(cfg.protocol))
        log.info("servo bus on %s: Protocol %d.0, %d bps", cfg.port, cfg.protocol, cfg.baudrate)

    def _close_port(self) -> None:
        if self._port is not None and self._port.is_open:
            self._port.closePort()

    def _retry(
        self, once: Callable[[], tuple[T, int, int]], servo_id: int | None, what: str, retries: int | None = None
    ) -> tuple[T, int, int]:
        """Run ``once`` -> (value, comm, error) until it communicates; returns (value, error, attempts)."""
        attempts = (self.config.retries if retries is None else retries) + 1
        comm = err = 0
        for attempt in range(1, attempts + 1):
            self._stats["transactions"] += 1
            try:
                value, comm, err = once()
            except IndexError:
                # the SDK indexed into a status packet shorter than it expects (a stale reply
                # to an earlier instruction, or a damaged one): count it as a corrupt reply
                comm, err = dxl.COMM_RX_CORRUPT, 0
            else:
                if comm == dxl.COMM_SUCCESS and not self._garbled_instruction(err):
                    return value, err, attempt
            if attempt < attempts:
                self._stats["retries"] += 1
                log.debug("servo %s %s: attempt %d failed (%s)", servo_id, what, attempt, self._reason(comm, err))
        self._stats["failures"] += 1
        raise self._comm_error(servo_id, what, comm, err, attempts)

    def _garbled_instruction(self, err: int) -> bool:
        """The servo says our instruction arrived damaged: worth another try."""
        if self.protocol == 1:
            return bool(err & P1_CHECKSUM)
        return err & 0x7F == P2_CRC

    def _reason(self, comm: int, err: int) -> str:
        if comm != dxl.COMM_SUCCESS:
            return str(self._ph.getTxRxResult(comm))
        return str(self._ph.getRxPacketError(err))

    def _comm_error(self, servo_id: int | None, what: str, comm: int, err: int, attempts: int) -> ServoError:
        cfg = self.config
        reason = self._reason(comm, err)
        who = f"servo {servo_id}" if servo_id is not None else "servo bus"
        tries = f"{attempts} attempt{'s' if attempts > 1 else ''}"
        if comm == dxl.COMM_SUCCESS:  # the servo kept seeing damaged instructions
            return ServoCorruptError(
                f"{who}: {what} failed after {tries}: the servo received damaged packets ({reason}); "
                "check cabling, ground and baud rate",
                servo_id=servo_id, register=what, reason=reason, comm=comm, error=err,
                causes=self._causes(err), attempts=attempts,
            )
        cls = _COMM_ERRORS.get(comm, ServoError)
        if cls is ServoTimeoutError:
            hint = (
                f"check power and wiring, and that servo ID {servo_id} exists at {cfg.baudrate} bps "
                f"speaking Protocol {cfg.protocol}.0 on {cfg.port}"
            )
        elif cls is ServoCorruptError:
            hint = "check cabling, ground and baud rate; another servo with the same ID?"
        else:
            hint = f"is {cfg.port} still there?"
        return cls(
            f"{who}: {what} failed after {tries} ({reason}); {hint}",
            servo_id=servo_id, register=what, reason=reason, comm=comm, error=err, attempts=attempts,
        )

    def _causes(self, err: int) -> tuple[str, ...]:
        return decode_p1_error(err) if self.protocol == 1 else decode_p2_error(err)

    def _check_status(self, servo_id: int, what: str, err: int, attempts: int, applied: bool) -> None:
        """Raise for a refusal or (if configured) a hardware condition in the status error byte."""
        if self.protocol == 1:
            refused = err & ~P1_HARDWARE_BITS & ~P1_CHECKSUM
            hardware = hardware_bits_from_p1(err)
        else:
            refused = err & 0x7F
            hardware = -1 if err & P2_ALERT else 0  # -1: look it up
        if hardware and self.config.raise_on_alert:
            if hardware == -1:
                hardware = self._hardware_error(servo_id).bits
            causes = self._causes(err & (~P1_HARDWARE_BITS if self.protocol == 1 else 0x7F))
            causes += decode_hardware_status(hardware)
            done = "; the instruction was carried out" if applied and not refused else ""
            reason = self._reason(dxl.COMM_SUCCESS, err)
            raise ServoHardwareError(
                f"servo {servo_id} reports a hardware error at {what}: "
                f"{explain(causes)} ({reason}){done}",
                servo_id=servo_id, register=what, reason=reason, error=err, causes=causes, attempts=attempts,
            )
        if refused:
            causes = self._causes(refused)
            reason = self._reason(dxl.COMM_SUCCESS, refused)
            raise ServoStatusError(
                f"servo {servo_id} refused {what}: {explain(causes)} ({reason})",
                servo_id=servo_id, register=what, reason=reason, error=err, causes=causes, attempts=attempts,
            )

    def _refused(self, err: int) -> bool:
        """The status says the servo refused the instruction (so it carries no data)."""
        if self.protocol == 1:
            return bool(err & ~P1_HARDWARE_BITS & ~P1_CHECKSUM)
        return bool(err & 0x7F) and err & 0x7F != P2_CRC

    def _status_of(self, servo_id: int, length: int) -> tuple[bytes, int, int]:
        """The status packet of ``servo_id`` answering the instruction just sent, which carries
        ``length`` bytes of data: ``(data, comm, error)``.

        A status packet names its servo but not the instruction it answers, so a reply that
        came after its instruction had timed out (a busy host, a slow adapter) would be taken
        for the next instruction's: a read would then return another register's bytes (the
        SDK's ``readRx`` keeps the first ``length`` bytes of whatever packet came). Packets of
        another servo, or with another data length than asked (except a refusal, which carries
        none), are skipped as stale, counted, and the wait goes on until the packet timeout.
        """
        ph, port = self._ph, self._port
        p2 = self.protocol == 2
        id_at, len_at, err_at, data_at = (4, 5, 8, 9) if p2 else (2, 3, 4, 5)
        overhead = 4 if p2 else 2  # LENGTH counts instruction/error and checksum besides the data
        for _ in range(_MAX_STALE):
            rx, comm = ph.rxPacket(port, False) if p2 else ph.rxPacket(port)
            if comm != dxl.COMM_SUCCESS:
                return b"", comm, 0
            n = (rx[len_at] | rx[len_at + 1] << 8) if p2 else rx[len_at]
            err = rx[err_at]
            if rx[id_at] == servo_id and (n - overhead == length or (self._refused(err) and n == overhead)):
                return bytes(rx[data_at:data_at + n - overhead]), comm, err
            self._stats["stale"] += 1
            log.debug("servo %d: skipped a stale status packet (ID %d, %d data bytes, %d expected)",
                      servo_id, rx[id_at], n - overhead, length)
        return b"", dxl.COMM_RX_CORRUPT, 0

    def _ping(self, servo_id: int, retries: int) -> int:
        def once() -> tuple[int, int, int]:
            if self.protocol == 1:  # the SDK's 1.0 ping: PING, then READ of the model number
                model, comm, err = self._ph.ping(self._port, servo_id)
                return int(model), comm, err
            # The SDK's 2.0 ping takes the model number from fixed offsets of whatever status
            # came back; a stale empty status would give its CRC as the model. Check the length.
            packet = [0xFF, 0xFF, 0xFD, 0x00, servo_id, 3, 0, dxl.INST_PING, 0, 0]
            comm = self._ph.txPacket(self._port, packet)
            if comm != dxl.COMM_SUCCESS:
                return 0, comm, 0
            assert self._port is not None
            self._port.setPacketTimeout(_STATUS_BYTES[2] + 3)
            data, comm, err = self._status_of(servo_id, 3)
            if comm != dxl.COMM_SUCCESS or self._refused(err):
                return 0, comm, err
            return data[0] | data[1] << 8, comm, err

        model, err, attempts = self._retry(once, servo_id, "ping", retries)
        self._check_status(servo_id, "ping", err, attempts, applied=False)
        return model

    def _read_block(self, servo_id: int, address: int, length: int, what: str) -> bytes:
        def once() -> tuple[bytes, int, int]:
            comm = self._ph.readTx(self._port, servo_id, address, length)
            if comm != dxl.COMM_SUCCESS:
                return b"", comm, 0
            return self._status_of(servo_id, length)

        data, err, attempts = self._retry(once, servo_id, f"read {what}")
        self._check_status(servo_id, f"read {what}", err, attempts, applied=False)
        if len(data) != length:
            raise ServoCorruptError(
                f"servo {servo_id}: read {what} returned {len(data)} bytes, expected {length}",
                servo_id=servo_id, register=what, attempts=attempts,
            )
        return data

    def _write_block(self, servo_id: int, reg: Register, data: bytes) -> None:
        def once() -> tuple[None, int, int]:
            comm = self._ph.writeTxOnly(self._port, servo_id, reg.address, len(data), list(data))
            if comm != dxl.COMM_SUCCESS:
                return None, comm, 0
            assert self._port is not None
            self._port.setPacketTimeout(_STATUS_BYTES[self.protocol])
            _, comm, err = self._status_of(servo_id, 0)
            return None, comm, err

        _, err, attempts = self._retry(once, servo_id, f"write {reg.name}")
        self._check_status(servo_id, f"write {reg.name}", err, attempts, applied=True)

    def _group_read(self, ids: list[int], start: int, length: int) -> dict[int, bytes]:
        what = f"sync read at {start}+{length}"
        if self.protocol == 2:
            # the SDK's own SYNC_READ, without a GroupSyncRead around it (which rebuilds its
            # parameters and dictionaries at every call)
            def send() -> int:
                return int(self._ph.syncReadTx(self._port, start, length, ids, len(ids), False))
        else:
            key = (tuple(ids), start, length)
            group = self._groups.get(key)
            if group is None:  # built once per set of servos and registers
                group = dxl.GroupBulkRead(self._port, self._ph)
                for sid in ids:
                    group.addParam(sid, start, length)
                group.makeParam()
                if len(self._groups) >= _MAX_GROUPS:
                    self._groups.clear()
                self._groups[key] = group

            def send() -> int:
                return int(self._ph.bulkReadTx(self._port, group.param, len(ids) * 3))

        failed: list[int] = []

        def once() -> tuple[dict[int, tuple[bytes, int]], int, int]:
            failed.clear()
            comm = send()
            if comm != dxl.COMM_SUCCESS:
                return {}, comm, 0
            out = {}
            for sid in ids:
                data, comm, err = self._status_of(sid, length)
                if comm != dxl.COMM_SUCCESS:
                    failed.append(sid)
                    return {}, comm, 0
                out[sid] = (data, err)
            return out, comm, 0

        try:
            replies, _, attempts = self._retry(once, None, what)
        except ServoError as exc:
            if failed:
                raise self._comm_error(failed[0], what, exc.comm or 0, 0, exc.attempts) from None
            raise
        blocks = {}
        for sid, (data, err) in replies.items():
            self._check_status(sid, what, err, attempts, applied=False)
            if len(data) != length:
                raise ServoCorruptError(
                    f"servo {sid}: {what} returned {len(data)} bytes, expected {length}",
                    servo_id=sid, register=what, attempts=attempts,
                )
            blocks[sid] = data
        return blocks

    def _sync_write(self, reg: Register, flat: list[int]) -> None:
        """``flat``: [id, data bytes..., id, data bytes...] as SYNC_WRITE carries it."""
        # the SDK's own SYNC_WRITE, without a GroupSyncWrite to build and fill at every call
        def once() -> tuple[None, int, int]:
            return None, int(self._ph.syncWriteTxOnly(self._port, reg.address, reg.size, flat, len(flat))), 0

        self._retry(once, None, f"sync write {reg.name}")

    def _reboot(self, servo_id: int) -> None:
        def once() -> tuple[None, int, int]:
            comm, err = self._ph.reboot(self._port, servo_id)
            return None, comm, err

        # the reply's alert bit predates the reboot that clears it: do not raise for it
        _, err, attempts = self._retry(once, servo_id, "reboot")
        if err & 0x7F:
            self._check_status(servo_id, "reboot", err & 0x7F, attempts, applied=False)
        log.info("servo %d rebooted", servo_id)

    def _hardware_error(self, servo_id: int) -> HardwareStatus:
        if self.protocol == 2:
            reg = self.table["Hardware Error Status"]

            def once() -> tuple[bytes, int, int]:
                comm = self._ph.readTx(self._port, servo_id, reg.address, 1)
                if comm != dxl.COMM_SUCCESS:
                    return b"", comm, 0
                return self._status_of(servo_id, 1)

            data, _, _ = self._retry(once, servo_id, "read Hardware Error Status")
            bits = data[0] if data else 0
        else:

            def once_p1() -> tuple[None, int, int]:
                comm = self._ph.readTx(self._port, servo_id, self.table["ID"].address, 1)
                if comm != dxl.COMM_SUCCESS:
                    return None, comm, 0
                _, comm, err = self._status_of(servo_id, 1)
                return None, comm, err

            _, err, _ = self._retry(once_p1, servo_id, "hardware error status")
            bits = hardware_bits_from_p1(err)
        return HardwareStatus(servo_id, bits, decode_hardware_status(bits))
