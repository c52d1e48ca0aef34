"""An emulated Dynamixel MX-28 bus on a pseudo-terminal that the real dynamixel-sdk talks to.

    with ServoEmulator.with_servos([1, 2], protocol=2) as emu:
        port = emu.port_path            # e.g. /dev/pts/7: give it to dynamixel-sdk / ServoBus
        emu.external_load = my_physics  # optional: (servo_id, position) -> load fraction
        emu.on_tick = my_world          # optional: ({servo_id: position}) -> None, every tick

What it speaks (both MX-28 firmwares, tables from :mod:`inhand.hub.dynamixel.control_table`):

- Protocol 2.0: PING (also broadcast), READ, WRITE, REG_WRITE, ACTION, FACTORY_RESET, REBOOT,
  CLEAR, SYNC_READ, SYNC_WRITE, FAST_SYNC_READ, BULK_READ, BULK_WRITE, FAST_BULK_READ;
  CRC-16, byte stuffing both ways, the error byte (result code + 0x80 hardware alert).
- Protocol 1.0: PING, READ, WRITE, REG_WRITE, ACTION, FACTORY_RESET, REBOOT, SYNC_WRITE,
  BULK_READ (0x92); checksum; the error bit field.
- Status Return Level, Return Delay Time, and the serial wire time of every byte at the
  servos' baud rate (``wire_timing``); a servo only hears the host at its own baud rate
  (``check_baud``: the baud the SDK set on the pty is read back with termios).
- Refusals in the error byte: EEPROM writes with torque on (2.0: access; 1.0: range bit),
  read-only or undefined addresses (access / range), partial multi-byte writes (data
  length / range), values out of the table's range (data range / range), Goal Position
  beyond the position limits (data limit / angle limit), Goal PWM beyond PWM Limit and Goal
  Velocity beyond Velocity Limit (data limit), ACTION without REG_WRITE (instruction).

Motion, in fixed steps of ``tick_s`` of simulated time (real time by default; ``speed``
scales it; ``clock="manual"`` leaves time to :meth:`ServoEmulator.advance`): Present
Position moves toward Goal Position at the Profile Velocity (2.0; 0 = Velocity Limit) or
Moving Speed (1.0; 0 = no-load speed), capped by the no-load speed times the Goal PWM
fraction (2.0). Velocity mode (2.0), PWM mode (2.0) and wheel mode (1.0) are modelled too.
The torque a servo can exert is Torque Limit/1023 (1.0) or |Goal PWM|/885 (2.0), as the
OpenHand software uses them. ``external_load(servo_id, position) -> fraction`` is the
world: the signed fraction of full torque the servo must exert (positive toward increasing
position) to hold that position. A finger pressing on an object stops where that load
reaches its torque limit and reports it in Present Load (2.0: 0.1 % signed; 1.0: 0.1 %
with bit 10 for the clockwise/negative direction); if the load exceeds the limit the servo
is back-driven; with torque off the world pushes the joint until it is unloaded.

Faults, by :class:`FaultConfig` or by API (:meth:`set_silent`, :meth:`set_corrupt`,
:meth:`set_late`, :meth:`inject_hardware_error`, :meth:`clear_faults`): an ID that stops
answering, status packets with a wrong checksum/CRC, replies later than the SDK's timeout,
hardware errors (2.0: alert bit 0x80 + Hardware Error Status, latched until REBOOT; 1.0:
the overload/overheat/voltage bits while the condition lasts). A hardware error listed in
Shutdown turns the torque off (2.0: Torque Enable 0, cannot be re-enabled until REBOOT;
1.0: Torque Limit becomes 0, as the e-Manual says). With ``overload_after_s`` > 0 a servo
pinned at its torque limit that long raises an overload by itself (off by default).

Emulator choices where a real servo differs or the manual is silent: the 1.0 firmware's
manual documents only Lock (47) as protecting the EEPROM; the emulator also refuses EEPROM
writes with torque on there, like 2.0, so drivers stay safe on both; ACTION on 2.0 gets no
status packet (dynamixel-sdk 4.1.0 never reads one, a stray reply would be taken for the
next); FACTORY_RESET keeps ID and baud rate whatever the option; a sync/bulk read refused
by a servo returns the error with zero-filled data; the Moving flag means "moved faster than
the threshold during the last tick" on both firmwares; acceleration profiles, Drive Mode,
multi-turn offsets, the bus watchdog and indirect addresses are not modelled; temperature
and voltage stay where :meth:`write_register` puts them (35 degC, 12.0 V); a servo never
exerts quite full torque, so a world that clamps its load at 1.0 still stops it.

Lock order: ``external_load`` and ``on_tick`` are called with the emulator's lock held; they
must not wait for a lock whose holder may be waiting for the emulator.

Same process as the host? dynamixel-sdk's stock ``PortHandler.readPort`` polls with a zero
timeout, which can starve the emulator's threads of the GIL for tens of milliseconds (a
reply then misses the timeout now and then). ``ServoBus`` waits in ``select`` instead and is
fine in-process; for the stock SDK run the emulator in its own process:
``python -m inhand.twin.servo_emulator --protocol 2 --ids 1 2`` prints the pty path.
"""

from __future__ import annotations

import argparse
import contextlib
import heapq
import logging
import math
import os
import select
import signal
import sys
import termios
import threading
import time
import tty
from collections.abc import Callable, Iterable, Sequence
from dataclasses import replace
from typing import Literal

from inhand.common.logs import OncePerKind
from inhand.hub.dynamixel.control_table import (
    baud_from_register,
    baud_register,
    mx28,
)
from inhand.hub.dynamixel.errors import (
    HW_OVERLOAD,
)
from inhand.twin import dxl_packets as pk
from inhand.twin.servo_bus_config import EmulatorConfig, FaultConfig
from inhand.twin.servo_chain import ServoChain
from inhand.twin.servo_model import EmulatedServo, move

log = logging.getLogger(__name__)

__all__ = ["EmulatorConfig", "FaultConfig", "ServoEmulator", "LoadFn", "TickFn", "main"]

#: ``(servo_id, position_ticks) -> signed load fraction`` the servo must exert to hold there.
LoadFn = Callable[[int, float], float]
#: Called after every tick with ``{servo_id: Present Position}``.
TickFn = Callable[[dict[int, int]], None]

# Silence after which a partial packet is given up (a servo's packet receive timeout).
_STALE_PARTIAL_S = 0.01
# Motion ticks run per hold of the lock by the ticker, and before answering an instruction.
_CHUNK_TICKS = 5
_REPLY_TICKS = 5


def _host_baud_table() -> dict[int, int]:
    out = {}
    for name in dir(termios):
        if name.startswith("B") and name[1:].isdigit():
            out[getattr(termios, name)] = int(name[1:])
    return out


_TERMIOS_BAUD = _host_baud_table()


class ServoEmulator:
    """A bus of emulated MX-28 servos on a pseudo-terminal (see the module docstring).

    Lifecycle: construct, then ``start()`` (or ``with``) opens the pty and starts three
    bounded threads (reader, writer, motion ticker); ``close()`` stops and joins them and
    closes the pty. All public methods are thread-safe; ``external_load`` and ``on_tick``
    run on the emulator's threads with its (re-entrant) lock held, so they may call the
    emulator's methods but must be quick: the bus does not answer while they run.
    """

    chain_type: type[ServoChain] = ServoChain

    def __init__(
        self,
        config: EmulatorConfig | None = None,
        *,
        external_load: LoadFn | None = None,
        on_tick: TickFn | None = None,
    ) -> None:
        self.config = cfg = config or EmulatorConfig()
        self.table = mx28(cfg.protocol)
        self.external_load = external_load
        self.on_tick = on_tick
        self._lock = threading.RLock()
        baud_value = baud_register(cfg.protocol, cfg.baudrate)
        positions = cfg.initial_positions or (2048,) * len(cfg.ids)
        self._servos: dict[int, EmulatedServo] = {}
        for sid, pos in zip(cfg.ids, positions, strict=True):
            self._servos[sid] = EmulatedServo(self.table, sid, baud_value, cfg.return_delay_time, pos)
        f = cfg.faults
        for sid in f.silent:
            self._servo(sid).silent = True
        for sid in f.corrupt:
            self._servo(sid).corrupt = True
        for sid in f.late:
            self._servo(sid).late_s = f.late_reply_ms / 1000.0
        for sid in f.hardware_error:
            self._servo(sid).raise_condition(f.hardware_error_bits)
        self._stats = {
            "packets": 0, "bad_packets": 0, "replies": 0, "not_heard": 0,
            "dropped_tx": 0, "lag_skips": 0, "callback_errors": 0,
        }
        self._parser = pk.make_parser(cfg.protocol)
        # what the servos do with an instruction; a subclass may give another chain_type
        self.chain = self.chain_type(self.table, self._servos, self._stats, cfg.reboot_s)
        self._ticks = 0
        self._clock0 = time.monotonic()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._outbox: list[tuple[float, int, bytes]] = []
        self._outbox_cv = threading.Condition()
        self._reply_waiting = threading.Event()  # the reader wants the lock: motion waits
        self._seq = 0
        self._master = self._slave = -1
        self._path: str | None = None
        self._complain = OncePerKind(log)

    @classmethod
    def with_servos(
        cls,
        ids: Iterable[int] = (1, 2),
        protocol: Literal[1, 2] = 2,
        baudrate: int = 1_000_000,
        **settings: object,
    ) -> ServoEmulator:
        """An emulator for ``ids`` at ``baudrate``; ``settings`` are other :class:`EmulatorConfig` fields."""
        cfg = replace(EmulatorConfig(), protocol=protocol, ids=tuple(ids), baudrate=baudrate, **settings)  # type: ignore[arg-type]
        return cls(cfg)

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> ServoEmulator:
        """Open the pseudo-terminal and start the threads; returns self."""
        if self._path is not None:
            return self
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no CR/LF translation before the client configures it
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self._path = os.ttyname(slave)
        self._stop.clear()
        with self._lock:
            self._clock0 = time.monotonic() - self._ticks * self.config.tick_s / self.config.speed
        targets = [self._read_loop, self._write_loop]
        if self.config.clock == "realtime":
            targets.append(self._tick_loop)
        for target in targets:
            t = threading.Thread(target=target, name=f"servo-emu-{target.__name__.strip('_')}", daemon=True)
            t.start()
            self._threads.append(t)
        log.info(
            "emulated MX-28 bus on %s: Protocol %d.0, IDs %s, %d bps",
            self._path, self.config.protocol, list(self._servos), self.config.baudrate,
        )
        return self

    def close(self) -> None:
        """Stop the threads and close the pty (idempotent)."""
        self._stop.set()
        with self._outbox_cv:
            self._outbox_cv.notify_all()
        for t in self._threads:
            t.join(timeout=2.0)
            if t.is_alive():
                log.warning("emulator thread %s did not stop within 2 s", t.name)
        self._threads.clear()
        with self._outbox_cv:
            self._outbox.clear()  # replies nobody will read; a restart must not send them
        with self._lock:
            self._parser.reset()
        for fd in (self._master, self._slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = -1
        if self._path is not None:
            log.info("emulated bus on %s closed", self._path)
        self._path = None

    def __enter__(self) -> ServoEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def port_path(self) -> str:
        """The pty path to open with dynamixel-sdk (e.g. ``/dev/pts/7``)."""
        if self._path is None:
            raise RuntimeError("the emulator is not started: use start() or a with block")
        return self._path

    # ------------------------------------------------------------------ state
    @property
    def servo_ids(self) -> list[int]:
        with self._lock:
            return sorted(self._servos)

    @property
    def time(self) -> float:
        """Simulated time since start, s."""
        with self._lock:
            return self._ticks * self.config.tick_s

    @property
    def stats(self) -> dict[str, int]:
        """Counters: packets, bad_packets, replies, not_heard (baud mismatch), ..."""
        with self._lock:
            return dict(self._stats)

    def packets_for(self, servo_id: int) -> int:
        """Instruction packets that addressed ``servo_id`` (unicast, broadcast or listed)."""
        with self._lock:
            return self._servo(servo_id).packets

    def read_register(self, servo_id: int, name: str) -> int:
        """A register's value as the servo holds it (signed where the table says so)."""
        with self._lock:
            return self._servo(servo_id).get(self.table[name].name)

    def write_register(self, servo_id: int, name: str, value: int) -> None:
        """Set a register directly, bypassing access rules (for tests and the world)."""
        name = self.table[name].name
        with self._lock:
            s = self._servo(servo_id)
            s.set(name, value)
            if name == "Present Position":
                s.pos = float(value - s.offset())

    def positions(self) -> dict[int, int]:
        """``{servo_id: Present Position}``, ticks."""
        with self._lock:
            return {sid: s.present_position() for sid, s in self._servos.items()}

    def advance(self, seconds: float) -> None:
        """Run the motion for ``seconds`` of simulated time (manual clock only)."""
        if self.config.clock != "manual":
            raise RuntimeError("advance() is for clock='manual'; a realtime emulator advances itself")
        with self._lock:
            for _ in range(round(seconds / self.config.tick_s)):
                self._tick()
            self._publish()

    # ------------------------------------------------------------------ faults
    def set_silent(self, servo_id: int, on: bool = True) -> None:
        """The servo stops answering (a dead or unplugged servo) or resumes."""
        with self._lock:
            self._servo(servo_id).silent = on

    def set_corrupt(self, servo_id: int, on: bool = True) -> None:
        """The servo's status packets carry a wrong checksum/CRC."""
        with self._lock:
            self._servo(servo_id).corrupt = on

    def set_late(self, servo_id: int, seconds: float | None) -> None:
        """Replies come ``seconds`` late (None: on time). Past ~34 ms the SDK has given up."""
        with self._lock:
            self._servo(servo_id).late_s = seconds

    def inject_hardware_error(self, servo_id: int, bits: int = HW_OVERLOAD) -> None:
        """A hardware condition (Hardware Error Status bits: overload 0x20, overheating 0x04, ...)."""
        with self._lock:
            self._servo(servo_id).raise_condition(bits)

    def clear_faults(self, servo_id: int | None = None) -> None:
        """Remove the injected faults (a 2.0 Hardware Error Status stays latched until REBOOT)."""
        with self._lock:
            for s in [self._servo(servo_id)] if servo_id is not None else self._servos.values():
                s.silent = s.corrupt = False
                s.late_s = None
                s.condition = 0

    def _servo(self, servo_id: int) -> EmulatedServo:
        try:
            return self._servos[servo_id]
        except KeyError:
            raise KeyError(f"no emulated servo with ID {servo_id} (IDs: {sorted(self._servos)})") from None

    # ------------------------------------------------------------------ bytes in, bytes out
    def feed(self, data: bytes) -> list[bytes]:
        """Process bytes as if they came down the wire; return the status packets, in order.

        No pty, no timing: for tests and fuzzing. Silent servos stay silent, corrupt ones
        corrupt; late replies are returned at once.
        """
        with self._lock:
            out = []
            for packet in self._parser.feed(data):
                out += [raw for _, raw in self._answer(packet, None, time.monotonic())]
            return out

    def _read_loop(self) -> None:
        idle_timeout = 0.05
        last_rx = 0.0
        while not self._stop.is_set():
            wait = _STALE_PARTIAL_S if self._parser.pending else idle_timeout
            try:
                ready, _, _ = select.select([self._master], [], [], wait)
            except (OSError, ValueError):
                return
            now = time.monotonic()
            if not ready:
                if self._parser.pending:
                    # a partial packet went stale: resynchronise as a servo's UART would
                    with self._lock:
                        self._dispatch(self._parser.expire(), now)
                continue
            try:
                data = os.read(self._master, 4096)
            except BlockingIOError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                time.sleep(0.01)
                continue
            self._reply_waiting.set()  # the ticker stands aside until this thread has the lock
            with self._lock:
                self._reply_waiting.clear()
                if self._parser.pending and now - last_rx > _STALE_PARTIAL_S:
                    # bytes after a silence start a new packet: drop the stalled partial first
                    self._dispatch(self._parser.expire(), now)
                self._dispatch(self._parser.feed(data), now)
            last_rx = now

    def _dispatch(self, packets: list[pk.Packet], now: float) -> None:
        if not packets:
            return
        host_baud = self._host_baud() if self.config.check_baud else None
        for packet in packets:
            # a few ticks so that a read sees the motion up to now on an idle machine; the rest
            # is the ticker's, which must not hold up the reply
            self._catch_up(_REPLY_TICKS)
            self._schedule(packet, self._answer(packet, host_baud, now), now)

    def _answer(self, packet: pk.Packet, host_baud: int | None, now: float) -> list[tuple[EmulatedServo, bytes]]:
        try:
            return self.chain.handle(packet, self._heard(host_baud, now), now)
        except ValueError as exc:  # e.g. a reply longer than a packet can be: no answer
            self._stats["bad_packets"] += 1
            self._complain("unanswerable", "emulator: cannot answer instruction 0x%02X: %s", packet.instruction, exc)
            return []

    def _host_baud(self) -> int | None:
        try:
            return _TERMIOS_BAUD.get(termios.tcgetattr(self._slave)[4])
        except (termios.error, OSError):
            return None

    def _heard(self, host_baud: int | None, now: float) -> dict[int, EmulatedServo]:
        """The servos that receive a packet now: awake, and at the host's baud rate."""
        self._stats["packets"] += 1
        heard = {}
        for sid, s in self._servos.items():
            if s.silent or s.booting_until > now:
                continue
            if not self._hears(s, host_baud):
                self._stats["not_heard"] += 1
                continue
            heard[sid] = s
        return heard

    def _hears(self, s: EmulatedServo, host_baud: int | None) -> bool:
        if host_baud is None:
            return True
        servo_baud = baud_from_register(self.config.protocol, s.get("Baud Rate"))
        return abs(servo_baud - host_baud) <= 0.03 * host_baud

    def _schedule(self, packet: pk.Packet, replies: list[tuple[EmulatedServo, bytes]], now: float) -> None:
        if not replies:
            return
        cfg = self.config
        t = now
        for i, (s, raw) in enumerate(replies):
            if cfg.wire_timing:
                byte_s = 10.0 / baud_from_register(self.table.protocol, s.get("Baud Rate"))
                if i == 0:  # the instruction's own bytes, then this reply's
                    t += len(packet.raw) * byte_s
                t += s.get("Return Delay Time") * 2e-6 + len(raw) * byte_s
            if s.late_s:
                t += s.late_s
            with self._outbox_cv:
                self._seq += 1
                heapq.heappush(self._outbox, (t, self._seq, raw))
                self._outbox_cv.notify()

    def _write_loop(self) -> None:
        while not self._stop.is_set():
            with self._outbox_cv:
                if not self._outbox:
                    self._outbox_cv.wait(timeout=0.1)
                    continue
                due, _, raw = self._outbox[0]
                delay = due - time.monotonic()
                if delay > 0:
                    self._outbox_cv.wait(timeout=min(delay, 0.1))
                    continue
                heapq.heappop(self._outbox)
            try:
                os.write(self._master, raw)
            except BlockingIOError:
                with self._outbox_cv:  # not the main lock: the next reply must not wait for motion
                    self._stats["dropped_tx"] += 1
                self._complain("tx-full", "emulator: pty output full (is the host reading?), reply dropped")
            except OSError:
                if self._stop.is_set():
                    return
            else:
                with self._outbox_cv:
                    self._stats["replies"] += 1

    # ------------------------------------------------------------------ motion
    def _tick_loop(self) -> None:
        # The motion is this thread's work; it runs the ticks owed in chunks and lets go of the
        # lock between them, so that a reply never waits for more than one chunk of motion.
        # Releasing the lock alone is not enough: this thread still holds the GIL and would
        # take the lock straight back (a lock convoy that, on a loaded machine, kept replies
        # waiting for a second), so it sleeps while the reader asks for the lock.
        period = 0.005
        while not self._stop.wait(period):
            while not self._stop.is_set():
                for _ in range(20):  # bounded: a stuck flag costs at most 10 ms of motion
                    if not self._reply_waiting.is_set():
                        break
                    time.sleep(0.0005)
                with self._lock:
                    ran = self._catch_up(_CHUNK_TICKS)
                if ran < _CHUNK_TICKS:
                    break

    def _catch_up(self, at_most: int) -> int:
        """Run up to ``at_most`` of the motion ticks owed to real time; returns how many ran.

        Owed more than ``max_lag_s`` (a machine too busy to keep the motion in real time),
        the emulator drops the excess: its simulated clock falls behind the wall clock and its
        servos move that much slower, rather than the backlog growing without end.
        """
        cfg = self.config
        if cfg.clock != "realtime":
            return 0
        owed = int((time.monotonic() - self._clock0) * cfg.speed / cfg.tick_s) - self._ticks
        max_owed = max(1, int(cfg.max_lag_s * cfg.speed / cfg.tick_s))
        if owed > max_owed:
            self._stats["lag_skips"] += 1
            self._complain("lag", "emulator fell %d ticks behind real time; dropping all but %d (the "
                           "machine is too busy to run the servos' motion in real time)", owed, max_owed)
            self._clock0 += (owed - max_owed) * cfg.tick_s / cfg.speed
            owed = max_owed
        n = max(0, min(owed, at_most))
        for _ in range(n):
            self._tick()
        if n > 0:
            self._publish()
        return n

    def _publish(self) -> None:
        """The Present registers from the mechanical state, once per batch of ticks."""
        for s in self._servos.values():
            s.publish()
            if self.table.protocol == 2:
                s.set("Realtime Tick", int(self._ticks * self.config.tick_s * 1000) % 32768)

    def _tick(self) -> None:
        dt = self.config.tick_s
        self._ticks += 1
        for s in self._servos.values():
            self._move(s, dt)
        if self.on_tick is not None:
            try:
                self.on_tick({sid: s.present_position() for sid, s in self._servos.items()})
            except Exception as exc:  # the world's bug must not stop the bus
                self._stats["callback_errors"] += 1
                self._complain("on_tick", "emulator: on_tick callback raised %r", exc)

    def _world_load(self, sid: int, offset: int, pos: float) -> float:
        if self.external_load is None:
            return 0.0
        try:
            value = float(self.external_load(sid, pos + offset))
        except Exception as exc:
            self._stats["callback_errors"] += 1
            self._complain("external_load", "emulator: external_load callback raised %r", exc)
            return 0.0
        return value if math.isfinite(value) else 0.0

    def _move(self, s: EmulatedServo, dt: float) -> None:
        sid, offset = s.id, s.offset()  # fixed within a tick; read once, not per evaluation
        load = None if self.external_load is None else (lambda pos: self._world_load(sid, offset, pos))
        move(s, dt, load)
        after = self.config.overload_after_s
        if after > 0 and s.pinned_s >= after and not s.condition & HW_OVERLOAD:
            s.raise_condition(HW_OVERLOAD)
            self._complain(f"overload-{s.id}", "emulated servo %d overloaded (pinned %.2f s)", s.id, s.pinned_s)


# ---------------------------------------------------------------------- command line
def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m inhand.twin.servo_emulator",
        description="Run an emulated MX-28 bus on a pseudo-terminal; prints its path, runs until "
        "SIGINT/SIGTERM.",
    )
    p.add_argument("--protocol", type=int, choices=(1, 2), default=2)
    p.add_argument("--ids", type=int, nargs="+", default=[1, 2])
    p.add_argument("--baud", type=int, default=1_000_000)
    p.add_argument("--return-delay-time", type=int, default=250, help="register value, 2 us units")
    p.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Serve an emulated bus until interrupted; the first stdout line is the pty path."""
    args = _parse_args(argv)
    logging.basicConfig(level=os.environ.get("INHAND_LOG", "WARNING"), stream=sys.stderr)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    cfg = EmulatorConfig(
        protocol=args.protocol, ids=tuple(args.ids), baudrate=args.baud,
        return_delay_time=args.return_delay_time, speed=args.speed,
    )
    with ServoEmulator(cfg) as emu:
        print(emu.port_path, flush=True)
        while not stop.wait(0.2):
            pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
