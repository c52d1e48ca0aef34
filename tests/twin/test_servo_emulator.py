"""The real dynamixel-sdk against the emulated MX-28 bus on a pseudo-terminal, both protocols."""

from __future__ import annotations

import contextlib
import os
import select
import subprocess
import sys
import time
from collections.abc import Iterator
from typing import Any

import dynamixel_sdk as dxl
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from inhand.common.config import ConfigError, load
from inhand.hub.dynamixel.control_table import mx28
from inhand.hub.dynamixel.errors import HW_OVERHEATING, HW_OVERLOAD
from inhand.twin import dxl_packets as pk
from inhand.twin.servo_emulator import EmulatorConfig, FaultConfig, ServoEmulator

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast


BAUD = 1_000_000
# The SDK waits 2 x LATENCY_TIMER + 2 ms for a reply (34 ms). SDK and emulator share this
# process and a CPU that other test runs load, so the tests give it more room.
LATENCY_MS = 40


@pytest.fixture(autouse=True)
def roomy_sdk_timeout(monkeypatch):
    monkeypatch.setattr(dxl.port_handler, "LATENCY_TIMER", LATENCY_MS)


class WaitingPortHandler(dxl.PortHandler):
    """The SDK's PortHandler, waiting in select for the first byte instead of polling.

    The stock readPort polls with a zero timeout; with the emulator in the same process that
    hands the GIL back and forth every few microseconds and can starve the emulator's threads
    for tens of milliseconds (replies then miss the timeout). ServoBus's port handler waits
    the same way. The protocol code under test (PacketHandler, Group*) is the SDK's, unchanged;
    ``test_the_stock_sdk_talks_to_an_emulator_in_another_process`` uses the stock class.
    """

    def readPort(self, length):  # noqa: N802 - the SDK's name
        if self.ser.in_waiting == 0:
            select.select([self.ser.fileno()], [], [], 0.001)
        return self.ser.read(length)


@contextlib.contextmanager
def sdk_on_emulator(
    protocol: int, ids: tuple[int, ...] = (1, 2), baud: int = BAUD, **emulator_settings: object
) -> Iterator[tuple[ServoEmulator, dxl.PortHandler, Any]]:
    """An emulator (Return Delay Time 0 unless told) and the real SDK's port and packet handler on it."""
    emulator_settings.setdefault("return_delay_time", 0)
    emu = ServoEmulator.with_servos(ids, protocol=protocol, **emulator_settings)  # type: ignore[arg-type]
    emu.start()
    port = WaitingPortHandler(emu.port_path)
    try:
        assert port.openPort() and port.setBaudRate(baud)
        yield emu, port, dxl.PacketHandler(float(protocol))
    finally:
        port.closePort()
        emu.close()


def read(ph, port, protocol, servo_id, name):
    """(value as the table decodes it, comm, error) through the SDK's sized reads."""
    reg = mx28(protocol)[name]
    fn = {1: ph.read1ByteTxRx, 2: ph.read2ByteTxRx, 4: ph.read4ByteTxRx}[reg.size]
    raw, comm, err = fn(port, servo_id, reg.address)
    return reg.decode(raw), comm, err


def write(ph, port, protocol, servo_id, name, value):
    """(comm, error) of a sized write through the SDK."""
    reg = mx28(protocol)[name]
    fn = {1: ph.write1ByteTxRx, 2: ph.write2ByteTxRx, 4: ph.write4ByteTxRx}[reg.size]
    return fn(port, servo_id, reg.address, reg.encode(value))


def raw_txrx(ph, port, protocol, servo_id, instruction, params=b""):
    """Send any instruction through the SDK's txRxPacket; returns (comm, error)."""
    if protocol == 2:
        packet = [0xFF, 0xFF, 0xFD, 0x00, servo_id, (len(params) + 3) & 0xFF, (len(params) + 3) >> 8, instruction]
        packet += list(params) + [0, 0]
    else:
        packet = [0xFF, 0xFF, servo_id, len(params) + 2, instruction, *params, 0]
    _, comm, err = ph.txRxPacket(port, packet)
    return comm, err


GOAL_TORQUE = {1: "Torque Limit", 2: "Goal PWM"}  # the OpenHand torque limit per protocol
FULL_TORQUE = {1: 1023, 2: 885}
ERR = {  # refusal -> error byte, per protocol
    "range": {1: 0x08, 2: 4},
    "limit": {1: 0x02, 2: 6},
    "access": {1: 0x08, 2: 7},
    "instruction": {1: 0x40, 2: 2},
    "crc": {1: 0x10, 2: 3},
}
both = pytest.mark.parametrize("protocol", [1, 2])


def settled(read, expected, within_s: float = 2.0):
    """``read()`` once it equals ``expected`` (the emulator counts packets on its own thread)."""
    deadline = time.monotonic() + within_s
    while (value := read()) != expected and time.monotonic() < deadline:
        time.sleep(0.005)
    return value


# ---------------------------------------------------------------------------- instructions
@both
def test_ping_answers_with_the_model_number_and_an_absent_id_times_out(protocol):
    with sdk_on_emulator(protocol) as (_, port, ph):
        assert ph.ping(port, 1) == ({1: 29, 2: 30}[protocol], dxl.COMM_SUCCESS, 0)
        assert ph.ping(port, 2)[1] == dxl.COMM_SUCCESS
        model, comm, _ = ph.ping(port, 7)
        assert comm == dxl.COMM_RX_TIMEOUT and model == 0


def test_broadcast_ping_finds_every_servo():
    with sdk_on_emulator(2, ids=(3, 9)) as (_, port, ph):
        found, comm = ph.broadcastPing(port)
        assert comm == dxl.COMM_SUCCESS
        assert sorted(found) == [3, 9] and found[3][0] == 30


@both
def test_the_stock_sdk_talks_to_an_emulator_in_another_process(protocol):
    """As the twin runs it: ``python -m inhand.twin.servo_emulator`` in its own process."""
    repo = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    proc = subprocess.Popen(
        [sys.executable, "-m", "inhand.twin.servo_emulator", "--protocol", str(protocol), "--ids", "1", "2"],
        cwd=repo, stdout=subprocess.PIPE, text=True,
    )
    try:
        assert proc.stdout is not None
        path = proc.stdout.readline().strip()
        port = dxl.PortHandler(path)  # stock, unchanged
        ph = dxl.PacketHandler(float(protocol))
        assert port.openPort() and port.setBaudRate(BAUD)
        try:
            assert [ph.ping(port, i)[1] for i in (1, 2, 3)] == [dxl.COMM_SUCCESS] * 2 + [dxl.COMM_RX_TIMEOUT]
            goal = mx28(protocol)["Goal Position"]
            sw = dxl.GroupSyncWrite(port, ph, goal.address, goal.size)
            sw.addParam(1, list(goal.to_bytes(1500)))
            sw.addParam(2, list(goal.to_bytes(2500)))
            assert sw.txPacket() == dxl.COMM_SUCCESS
            assert [read(ph, port, protocol, i, "Goal Position")[:2] for i in (1, 2)] == [
                (1500, dxl.COMM_SUCCESS), (2500, dxl.COMM_SUCCESS)]
        finally:
            port.closePort()
    finally:
        proc.terminate()
        assert proc.wait(timeout=5) == 0


@both
def test_read_and_write_registers_of_every_width(protocol):
    wide = {1: ("Moving Speed", 300), 2: ("Goal Position", 3000)}[protocol]
    with sdk_on_emulator(protocol) as (_, port, ph):
        assert read(ph, port, protocol, 1, "Present Position")[0] == 2048
        for name, value in [("LED", 1), (GOAL_TORQUE[protocol], 400), wide]:
            assert write(ph, port, protocol, 1, name, value) == (dxl.COMM_SUCCESS, 0)
            assert read(ph, port, protocol, 1, name) == (value, dxl.COMM_SUCCESS, 0)
        assert read(ph, port, protocol, 2, "LED")[0] == 0


@both
def test_reg_write_takes_effect_at_action(protocol):
    with sdk_on_emulator(protocol) as (_, port, ph):
        led = mx28(protocol)["LED"].address
        assert ph.regWriteTxRx(port, 1, led, 1, [1]) == (dxl.COMM_SUCCESS, 0)
        registered = "Registered Instruction" if protocol == 2 else "Registered"
        assert read(ph, port, protocol, 1, "LED")[0] == 0
        assert read(ph, port, protocol, 1, registered)[0] == 1
        assert ph.action(port, 1) == dxl.COMM_SUCCESS
        time.sleep(0.01)  # 2.0 ACTION has no status packet to wait for
        assert read(ph, port, protocol, 1, "LED")[0] == 1
        assert read(ph, port, protocol, 1, registered)[0] == 0
        if protocol == 1:  # ACTION with nothing registered: instruction error
            assert raw_txrx(ph, port, 1, 1, pk.INST_ACTION) == (dxl.COMM_SUCCESS, ERR["instruction"][1])


@both
def test_reboot_restores_ram_and_the_servo_is_briefly_silent(protocol):
    with sdk_on_emulator(protocol, reboot_s=0.15) as (emu, port, ph):
        write(ph, port, protocol, 1, "Torque Enable", 1)
        write(ph, port, protocol, 1, "LED", 1)
        if protocol == 2:
            assert ph.reboot(port, 1) == (dxl.COMM_SUCCESS, 0)
        else:  # the SDK has no 1.0 reboot; the instruction itself goes through txRxPacket
            assert raw_txrx(ph, port, 1, 1, pk.INST_REBOOT) == (dxl.COMM_SUCCESS, 0)
        assert ph.ping(port, 1)[1] == dxl.COMM_RX_TIMEOUT
        time.sleep(0.15)
        assert read(ph, port, protocol, 1, "Torque Enable")[:2] == (0, dxl.COMM_SUCCESS)
        assert read(ph, port, protocol, 1, "LED")[0] == 0
        assert emu.read_register(1, "Goal Position") == emu.read_register(1, "Present Position")


@both
def test_factory_reset_restores_eeprom_but_keeps_id_and_baud(protocol):
    with sdk_on_emulator(protocol, ids=(4,)) as (_, port, ph):
        assert write(ph, port, protocol, 4, "Return Delay Time", 100) == (dxl.COMM_SUCCESS, 0)
        result = ph.factoryReset(port, 4, 0x02) if protocol == 2 else ph.factoryReset(port, 4)
        assert result == (dxl.COMM_SUCCESS, 0)
        assert read(ph, port, protocol, 4, "Return Delay Time")[:2] == (250, dxl.COMM_SUCCESS)


def test_clear_resets_the_multi_turn_count():
    with sdk_on_emulator(2) as (emu, port, ph):
        write(ph, port, 2, 1, "Operating Mode", 4)
        emu.write_register(1, "Present Position", 5000)
        assert ph.clearMultiTurn(port, 1) == (dxl.COMM_SUCCESS, 0)
        assert read(ph, port, 2, 1, "Present Position")[0] == 5000 - 4096


def test_sync_write_then_sync_read_of_two_servos_protocol_2():
    with sdk_on_emulator(2) as (_, port, ph):
        goal = mx28(2)["Goal Position"]
        sw = dxl.GroupSyncWrite(port, ph, goal.address, 4)
        sw.addParam(1, list(goal.to_bytes(1111)))
        sw.addParam(2, list(goal.to_bytes(3333)))
        assert sw.txPacket() == dxl.COMM_SUCCESS
        sr = dxl.GroupSyncRead(port, ph, goal.address, 4)
        sr.addParam(1)
        sr.addParam(2)
        assert sr.txRxPacket() == dxl.COMM_SUCCESS
        assert (sr.getData(1, goal.address, 4), sr.getData(2, goal.address, 4)) == (1111, 3333)


def test_sync_write_then_bulk_read_of_two_servos_protocol_1():
    """SYNC_WRITE works on 1.0; reading goes through the documented bulk-read work-around."""
    with sdk_on_emulator(1) as (_, port, ph):
        goal = mx28(1)["Goal Position"]
        sw = dxl.GroupSyncWrite(port, ph, goal.address, 2)
        sw.addParam(1, list(goal.to_bytes(1111)))
        sw.addParam(2, list(goal.to_bytes(3333)))
        assert sw.txPacket() == dxl.COMM_SUCCESS
        assert dxl.GroupSyncRead(port, ph, goal.address, 2).addParam(1) is False  # 4.1.0: no 1.0 sync read
        br = dxl.GroupBulkRead(port, ph)
        br.addParam(1, goal.address, 2)
        br.addParam(2, goal.address, 2)
        with pytest.raises(TypeError):
            br.txRxPacket()  # 4.1.0 passes the 2.0 signature to the 1.0 handler
        br.makeParam()
        assert ph.bulkReadTx(port, br.param, 2 * 3) == dxl.COMM_SUCCESS
        assert br.rxPacket() == dxl.COMM_SUCCESS
        assert (br.getData(1, goal.address, 2), br.getData(2, goal.address, 2)) == (1111, 3333)


def test_bulk_write_and_bulk_read_different_registers():
    with sdk_on_emulator(2) as (_, port, ph):
        t = mx28(2)
        bw = dxl.GroupBulkWrite(port, ph)
        bw.addParam(1, t["LED"].address, 1, [1])
        bw.addParam(2, t["Goal PWM"].address, 2, list(t["Goal PWM"].to_bytes(-300)))
        assert bw.txPacket() == dxl.COMM_SUCCESS
        br = dxl.GroupBulkRead(port, ph)
        br.addParam(1, t["LED"].address, 1)
        br.addParam(2, t["Goal PWM"].address, 2)
        assert br.txRxPacket() == dxl.COMM_SUCCESS
        assert br.getData(1, t["LED"].address, 1) == 1
        assert t["Goal PWM"].decode(br.getData(2, t["Goal PWM"].address, 2)) == -300


def test_fast_sync_read_and_fast_bulk_read():
    with sdk_on_emulator(2, initial_positions=(1000, 3000)) as (_, port, ph):
        pos = mx28(2)["Present Position"].address
        sr = dxl.GroupSyncRead(port, ph, pos, 4)
        sr.addParam(1)
        sr.addParam(2)
        assert sr.fastSyncRead() == dxl.COMM_SUCCESS
        assert (sr.getData(1, pos, 4), sr.getData(2, pos, 4)) == (1000, 3000)
        br = dxl.GroupBulkRead(port, ph)
        br.addParam(1, pos, 4)
        br.addParam(2, mx28(2)["Model Number"].address, 2)
        assert br.fastBulkRead() == dxl.COMM_SUCCESS
        assert (br.getData(1, pos, 4), br.getData(2, 0, 2)) == (1000, 30)


def test_byte_stuffing_in_both_directions():
    """Goal Position -131073 is FF FF FD FF on the wire: the status packet must be stuffed."""
    value = -131073
    goal = mx28(2)["Goal Position"]
    assert goal.to_bytes(value) == b"\xff\xff\xfd\xff"
    with sdk_on_emulator(2) as (emu, port, ph):
        assert write(ph, port, 2, 1, "Operating Mode", 4) == (dxl.COMM_SUCCESS, 0)  # extended
        assert write(ph, port, 2, 1, "Goal Position", value) == (dxl.COMM_SUCCESS, 0)
        assert emu.read_register(1, "Goal Position") == value
        assert read(ph, port, 2, 1, "Goal Position") == (value, dxl.COMM_SUCCESS, 0)
        # a properly stuffed instruction (as the protocol wants, unlike SDK 4.1.0 sends)
        params = goal.address.to_bytes(2, "little") + goal.to_bytes(value)
        instruction = pk.encode_instruction(2, 2, pk.INST_WRITE, params)
        assert b"\xff\xff\xfd\xfd" in instruction
        write(ph, port, 2, 2, "Operating Mode", 4)
        port.clearPort()
        port.writePort(list(instruction))
        port.setPacketTimeout(11)
        rx, comm = ph.rxPacket(port, False)
        assert (comm, rx[8]) == (dxl.COMM_SUCCESS, 0)
        assert emu.read_register(2, "Goal Position") == value


# ---------------------------------------------------------------------------- refusals
@both
def test_eeprom_writes_are_refused_with_torque_on(protocol):
    with sdk_on_emulator(protocol) as (emu, port, ph):
        assert write(ph, port, protocol, 1, "Torque Enable", 1) == (dxl.COMM_SUCCESS, 0)
        assert write(ph, port, protocol, 1, "Return Delay Time", 10) == (dxl.COMM_SUCCESS, ERR["access"][protocol])
        assert emu.read_register(1, "Return Delay Time") == 0
        write(ph, port, protocol, 1, "Torque Enable", 0)
        assert write(ph, port, protocol, 1, "Return Delay Time", 10) == (dxl.COMM_SUCCESS, 0)


@both
def test_range_limit_access_instruction_and_checksum_errors_in_the_error_byte(protocol):
    with sdk_on_emulator(protocol) as (emu, port, ph):
        ok = dxl.COMM_SUCCESS
        assert write(ph, port, protocol, 1, "Torque Enable", 2) == (ok, ERR["range"][protocol])
        if protocol == 2:
            assert write(ph, port, 2, 1, "Goal Position", 5000) == (ok, ERR["limit"][2])
            write(ph, port, 2, 1, "Max Position Limit", 3000)
            assert write(ph, port, 2, 1, "Goal Position", 3001) == (ok, ERR["limit"][2])
            assert write(ph, port, 2, 1, "Goal PWM", 300) == (ok, 0)
            write(ph, port, 2, 1, "PWM Limit", 200)
            assert write(ph, port, 2, 1, "Goal PWM", 300) == (ok, ERR["limit"][2])
            goal = mx28(2)["Goal Position"].address
            assert ph.write2ByteTxRx(port, 1, goal, 100) == (ok, 5)  # half a 4-byte register
        else:
            write(ph, port, 1, 1, "CCW Angle Limit", 3000)
            assert write(ph, port, 1, 1, "Goal Position", 3500) == (ok, ERR["limit"][1])
        assert emu.read_register(1, "Goal Position") == 2048
        assert write(ph, port, protocol, 1, "Present Position", 0)[1] == ERR["access"][protocol]
        assert raw_txrx(ph, port, protocol, 1, 0x33) == (ok, ERR["instruction"][protocol])
        bad = bytearray(pk.encode_instruction(protocol, 1, pk.INST_PING))
        bad[-1] ^= 0x5A
        port.clearPort()
        port.writePort(list(bad))
        port.setPacketTimeout(11)
        rx, comm = ph.rxPacket(port, False) if protocol == 2 else ph.rxPacket(port)
        assert comm == ok and rx[8 if protocol == 2 else 4] == ERR["crc"][protocol]


@both
def test_status_return_level_silences_replies(protocol):
    with sdk_on_emulator(protocol) as (emu, port, ph):
        write(ph, port, protocol, 1, "Status Return Level", 1)
        assert write(ph, port, protocol, 1, "LED", 1)[0] == dxl.COMM_RX_TIMEOUT
        assert settled(lambda: emu.read_register(1, "LED"), 1) == 1  # carried out, not answered
        assert read(ph, port, protocol, 1, "LED")[:2] == (1, dxl.COMM_SUCCESS)
        emu.write_register(1, "Status Return Level", 0)
        assert read(ph, port, protocol, 1, "LED")[1] == dxl.COMM_RX_TIMEOUT
        # PING is always answered (the SDK's 1.0 ping also READs, so send the bare instruction)
        assert raw_txrx(ph, port, protocol, 1, pk.INST_PING)[0] == dxl.COMM_SUCCESS


@both
def test_a_servo_can_change_its_id(protocol):
    with sdk_on_emulator(protocol, ids=(1,)) as (emu, port, ph):
        assert write(ph, port, protocol, 1, "ID", 5) == (dxl.COMM_SUCCESS, 0)  # answered as ID 1
        assert ph.ping(port, 5)[1] == dxl.COMM_SUCCESS
        assert ph.ping(port, 1)[1] == dxl.COMM_RX_TIMEOUT
        assert emu.servo_ids == [5]


@both
def test_a_servo_hears_only_its_own_baud_rate(protocol):
    with sdk_on_emulator(protocol, baud=57600) as (emu, port, ph):
        assert ph.ping(port, 1)[1] == dxl.COMM_RX_TIMEOUT
        assert emu.stats["not_heard"] > 0
        assert port.setBaudRate(BAUD)
        assert ph.ping(port, 1)[1] == dxl.COMM_SUCCESS


@both
def test_garbage_on_the_line_does_not_stop_the_bus(protocol):
    with sdk_on_emulator(protocol) as (emu, port, ph):
        port.writePort(list(os.urandom(300)) + [0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x50, 0x00])
        time.sleep(0.02)  # silence: the stalled partial packet (LEN 0x50) is given up
        assert ph.ping(port, 1)[1] == dxl.COMM_SUCCESS
        assert emu.stats["packets"] >= 1


# ---------------------------------------------------------------------------- motion
def obstacle(at: float, stiffness: float, side: int = +1):
    """A spring met at ``at`` ticks when moving in direction ``side``; load fraction per tick."""

    def load(_servo_id: int, position: float) -> float:
        penetration = (position - at) * side
        return side * stiffness * penetration if penetration > 0 else 0.0

    return load


def speed_register(protocol):
    return "Profile Velocity" if protocol == 2 else "Moving Speed"


@both
def test_motion_reaches_the_goal_at_the_profile_velocity(protocol):
    ticks_per_s = 100 * (0.229 if protocol == 2 else 0.114) * 4096 / 60
    with sdk_on_emulator(protocol, clock="manual") as (emu, port, ph):
        write(ph, port, protocol, 1, speed_register(protocol), 100)
        write(ph, port, protocol, 1, "Torque Enable", 1)
        write(ph, port, protocol, 1, "Goal Position", 2048 + 1000)
        emu.advance(0.3)
        moved = read(ph, port, protocol, 1, "Present Position")[0] - 2048
        assert abs(moved - 0.3 * ticks_per_s) <= 2
        assert read(ph, port, protocol, 1, "Moving")[0] == 1
        speed = read(ph, port, protocol, 1, "Present Velocity" if protocol == 2 else "Present Speed")[0]
        assert abs(speed - 100) <= 1
        assert read(ph, port, protocol, 2, "Present Position")[0] == 2048  # torque off: stays
        emu.advance(3.0)
        assert read(ph, port, protocol, 1, "Present Position")[0] == 3048
        assert read(ph, port, protocol, 1, "Moving")[0] == 0


def test_motion_runs_in_real_time_by_itself():
    with sdk_on_emulator(2, speed=10.0) as (emu, port, ph):
        assert write(ph, port, 2, 1, "Torque Enable", 1) == (dxl.COMM_SUCCESS, 0)
        assert write(ph, port, 2, 1, "Goal Position", 3000) == (dxl.COMM_SUCCESS, 0)
        deadline = time.monotonic() + 5.0
        while (position := read(ph, port, 2, 1, "Present Position"))[0] != 3000:
            assert position[1] == dxl.COMM_SUCCESS
            assert time.monotonic() < deadline, "the servo never reached its goal"
            time.sleep(0.01)
        assert emu.time > 0.2 and emu.stats["lag_skips"] == 0


@both
@pytest.mark.parametrize("side", [+1, -1])
def test_torque_limited_stop_with_the_load_reported(protocol, side):
    with sdk_on_emulator(protocol, clock="manual") as (emu, port, ph):
        emu.external_load = obstacle(2048 + side * 200, 0.004, side)
        limit = round(0.4 * FULL_TORQUE[protocol])
        write(ph, port, protocol, 1, GOAL_TORQUE[protocol], limit)
        write(ph, port, protocol, 1, "Torque Enable", 1)
        write(ph, port, protocol, 1, "Goal Position", 2048 + side * 800)  # beyond the object
        emu.advance(2.0)
        stop = 2048 + side * (200 + round(limit / FULL_TORQUE[protocol] / 0.004))
        assert abs(read(ph, port, protocol, 1, "Present Position")[0] - stop) <= 1
        load, comm, _ = read(ph, port, protocol, 1, "Present Load")
        assert comm == dxl.COMM_SUCCESS and abs(load - side * 400) <= 2
        if protocol == 1:  # bit 10 carries the direction
            raw = ph.read2ByteTxRx(port, 1, mx28(1)["Present Load"].address)[0]
            assert bool(raw & 0x400) == (side < 0)
        # a lower limit: the object pushes the finger back; torque off: all the way
        write(ph, port, protocol, 1, GOAL_TORQUE[protocol], limit // 2)
        emu.advance(0.5)
        back = 2048 + side * (200 + round(limit / 2 / FULL_TORQUE[protocol] / 0.004))
        assert abs(read(ph, port, protocol, 1, "Present Position")[0] - back) <= 2
        write(ph, port, protocol, 1, "Torque Enable", 0)
        emu.advance(0.5)
        assert abs(read(ph, port, protocol, 1, "Present Position")[0] - (2048 + side * 200)) <= 1


def test_on_tick_sees_every_tick_of_simulated_time():
    seen: list[dict[int, int]] = []
    with sdk_on_emulator(2, clock="manual", tick_s=0.002) as (emu, port, ph):
        emu.on_tick = seen.append
        write(ph, port, 2, 2, "Torque Enable", 1)
        write(ph, port, 2, 2, "Goal Position", 2100)
        emu.advance(0.1)
    assert len(seen) == 50 and set(seen[0]) == {1, 2}
    assert seen[0][2] > 2048 and seen[-1][1] == 2048


def test_overload_when_pinned_at_the_limit_for_too_long():
    with sdk_on_emulator(2, clock="manual", overload_after_s=0.2) as (emu, port, ph):
        emu.external_load = obstacle(2100, 0.01)
        write(ph, port, 2, 1, "Torque Enable", 1)
        write(ph, port, 2, 1, "Goal PWM", 177)
        write(ph, port, 2, 1, "Goal Position", 3000)
        emu.advance(0.5)
        assert read(ph, port, 2, 1, "Hardware Error Status")[0] == HW_OVERLOAD
        assert read(ph, port, 2, 1, "Torque Enable")[:3] == (0, dxl.COMM_SUCCESS, 0x80)


# ---------------------------------------------------------------------------- faults
@both
def test_a_silent_servo_times_out_and_can_come_back(protocol):
    with sdk_on_emulator(protocol) as (emu, port, ph):
        emu.set_silent(2)
        assert ph.ping(port, 2)[1] == dxl.COMM_RX_TIMEOUT
        assert write(ph, port, protocol, 2, "LED", 1)[0] == dxl.COMM_RX_TIMEOUT
        assert emu.read_register(2, "LED") == 0  # a dead servo does nothing either
        assert ph.ping(port, 1)[1] == dxl.COMM_SUCCESS
        emu.clear_faults(2)
        assert ph.ping(port, 2)[1] == dxl.COMM_SUCCESS


@both
def test_corrupted_replies_are_rejected_by_the_sdk(protocol):
    faults = FaultConfig(corrupt=(1,))
    with sdk_on_emulator(protocol, faults=faults) as (emu, port, ph):
        assert read(ph, port, protocol, 1, "Present Position")[1] == dxl.COMM_RX_CORRUPT
        assert read(ph, port, protocol, 2, "Present Position")[1] == dxl.COMM_SUCCESS
        emu.set_corrupt(1, False)
        assert read(ph, port, protocol, 1, "Present Position")[1] == dxl.COMM_SUCCESS


@both
def test_late_replies_miss_the_sdk_timeout(protocol):
    with sdk_on_emulator(protocol) as (emu, port, ph):
        emu.set_late(1, 0.3)
        started = time.monotonic()
        assert read(ph, port, protocol, 1, "Present Position")[1] == dxl.COMM_RX_TIMEOUT
        assert time.monotonic() - started < 0.3
        emu.set_late(1, None)
        time.sleep(0.35)  # the late reply lands and is flushed by the next instruction
        assert read(ph, port, protocol, 1, "Present Position")[1] == dxl.COMM_SUCCESS


def test_hardware_error_protocol_2_alert_bit_status_register_and_shutdown():
    with sdk_on_emulator(2) as (emu, port, ph):
        write(ph, port, 2, 1, "Torque Enable", 1)
        emu.inject_hardware_error(1, HW_OVERLOAD)
        assert ph.ping(port, 1)[1:] == (dxl.COMM_SUCCESS, 0x80)
        assert read(ph, port, 2, 1, "Hardware Error Status")[0] == HW_OVERLOAD
        assert read(ph, port, 2, 1, "Torque Enable")[0] == 0  # overload is in Shutdown (52)
        assert write(ph, port, 2, 1, "Torque Enable", 1) == (dxl.COMM_SUCCESS, 0x81)
        assert "Hardware error" in ph.getRxPacketError(0x81)
        emu.clear_faults(1)
        assert read(ph, port, 2, 1, "Hardware Error Status")[0] == HW_OVERLOAD  # latched
        ph.reboot(port, 1)
        time.sleep(0.12)
        assert read(ph, port, 2, 1, "Hardware Error Status") == (0, dxl.COMM_SUCCESS, 0)
        # a condition outside Shutdown raises the alert but leaves the torque on
        write(ph, port, 2, 1, "Torque Enable", 1)
        emu.write_register(1, "Shutdown", HW_OVERLOAD)
        emu.inject_hardware_error(1, HW_OVERHEATING)
        assert read(ph, port, 2, 1, "Torque Enable") == (1, dxl.COMM_SUCCESS, 0x80)


def test_hardware_error_protocol_1_error_bits_and_torque_limit_shutdown():
    faults = FaultConfig(hardware_error=(2,), hardware_error_bits=HW_OVERLOAD)
    with sdk_on_emulator(1, faults=faults) as (emu, port, ph):
        assert ph.ping(port, 2)[1:] == (dxl.COMM_SUCCESS, 0x20)
        assert ph.getRxPacketError(0x20) == "[RxPacketError] Overload error!"
        assert read(ph, port, 1, 2, "Torque Limit")[0] == 0  # the 1.0 alarm shutdown
        assert ph.ping(port, 1)[1:] == (dxl.COMM_SUCCESS, 0)
        emu.clear_faults()
        assert write(ph, port, 1, 2, "Torque Limit", 500) == (dxl.COMM_SUCCESS, 0)
        emu.inject_hardware_error(1, HW_OVERHEATING)
        assert ph.ping(port, 1)[2] == 0x04


@both
def test_faults_from_config(protocol):
    faults = FaultConfig(silent=(1,), late=(2,), late_reply_ms=300.0)
    with sdk_on_emulator(protocol, faults=faults) as (emu, port, ph):
        assert ph.ping(port, 1)[1] == dxl.COMM_RX_TIMEOUT
        assert ph.ping(port, 2)[1] == dxl.COMM_RX_TIMEOUT
        assert settled(lambda: (emu.packets_for(1), emu.packets_for(2)), (1, 1)) == (1, 1)


# ---------------------------------------------------------------------------- robustness, config
instructions = st.sampled_from(
    [pk.INST_PING, pk.INST_READ, pk.INST_WRITE, pk.INST_REG_WRITE, pk.INST_ACTION, pk.INST_REBOOT,
     pk.INST_FACTORY_RESET, pk.INST_CLEAR, pk.INST_SYNC_READ, pk.INST_SYNC_WRITE, pk.INST_FAST_SYNC_READ,
     pk.INST_BULK_READ, pk.INST_BULK_WRITE, pk.INST_FAST_BULK_READ]
) | st.integers(0, 255)


@both
@given(
    packets=st.lists(
        st.tuples(st.sampled_from([1, 2, 3, pk.BROADCAST_ID]), instructions, st.binary(max_size=24)),
        max_size=12,
    ),
    garbage=st.binary(max_size=64),
)
@settings(max_examples=120, deadline=None)
def test_any_packet_or_garbage_is_handled_without_crashing(protocol, packets, garbage):
    emu = ServoEmulator.with_servos((1, 2), protocol=protocol, clock="manual")  # never started: no pty
    replies = emu.feed(garbage)
    for servo_id, inst, params in packets:
        replies += emu.feed(pk.encode_instruction(protocol, servo_id, inst, params))
    parser = pk.make_parser(protocol, "status")
    for raw in replies:
        parsed = parser.feed(raw) if raw[4] != pk.BROADCAST_ID or protocol == 1 else [None]
        assert len(parsed) == 1 and (parsed[0] is None or parsed[0].ok)
    emu.advance(0.01)
    assert set(emu.positions()) <= {1, 2, *range(253)}


def test_protocol_1_has_no_fast_reads_so_they_get_no_reply():
    """Fast Sync/Bulk Read are Protocol 2.0 instructions: a 1.0 chain ignores them (found by the
    property test above: a 1.0 broadcast FAST_BULK_READ was answered in 2.0's fast format)."""
    emu = ServoEmulator.with_servos((1, 2), protocol=1, clock="manual")
    for inst, params in ((pk.INST_FAST_BULK_READ, b"\x00\x00\x01\x00"), (pk.INST_FAST_SYNC_READ, b"\x24\x02\x01\x02")):
        assert emu.feed(pk.encode_instruction(1, pk.BROADCAST_ID, inst, params)) == []


def test_emulator_config_is_validated():
    with pytest.raises(ValueError, match="duplicate"):
        EmulatorConfig(ids=(1, 1))
    with pytest.raises(ValueError, match="baud"):
        EmulatorConfig(protocol=2, baudrate=250_000)
    with pytest.raises(ValueError, match="faults.silent"):
        EmulatorConfig(ids=(1,), faults=FaultConfig(silent=(3,)))
    with pytest.raises(RuntimeError, match="not started"):
        _ = ServoEmulator().port_path


def test_emulator_config_loads_from_toml(tmp_path):
    path = tmp_path / "bus.toml"
    path.write_text('protocol = 1\nids = [3, 4]\nbaudrate = 57600\n[faults]\nsilent = [4]\n')
    cfg = load(EmulatorConfig, path)
    assert (cfg.protocol, cfg.ids, cfg.baudrate, cfg.faults.silent) == (1, (3, 4), 57600, (4,))
    path.write_text("tick_s = 5.0\n")
    with pytest.raises(ConfigError, match="tick_s"):
        load(EmulatorConfig, path)


def test_a_world_that_clamps_its_load_at_full_torque_still_stops_the_servo():
    def wall(_servo_id: int, position: float) -> float:
        return min(1.0, max(0.0, (position - 2200) * 0.05))

    with sdk_on_emulator(2, clock="manual") as (emu, port, ph):
        emu.external_load = wall
        write(ph, port, 2, 1, "Torque Enable", 1)  # Goal PWM 885: full torque
        write(ph, port, 2, 1, "Goal Position", 4000)
        emu.advance(1.0)
        assert abs(read(ph, port, 2, 1, "Present Position")[0] - 2220) <= 1
        assert read(ph, port, 2, 1, "Present Load")[0] == 1000
