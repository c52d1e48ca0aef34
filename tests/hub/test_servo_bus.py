"""ServoBus (real dynamixel-sdk) against the emulated bus; control tables and error decoding."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator

import pytest
from hypothesis import given
from hypothesis import strategies as st

from inhand.common.config import ConfigError, load
from inhand.common.errors import InhandError
from inhand.hub.dynamixel.bus import BusConfig, HardwareStatus, ServoBus
from inhand.hub.dynamixel.control_table import UnknownRegisterError, baud_register, mx28, p1_baud
from inhand.hub.dynamixel.errors import (
    HW_OVERLOAD,
    ServoCorruptError,
    ServoError,
    ServoHardwareError,
    ServoPortError,
    ServoStatusError,
    ServoTimeoutError,
    decode_hardware_status,
    decode_p1_error,
    decode_p2_error,
    hardware_bits_from_p1,
    p1_bits_from_hardware,
)
from inhand.twin.servo_emulator import FaultConfig, ServoEmulator

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast

both = pytest.mark.parametrize("protocol", [1, 2])
TIMEOUT_MS = 100.0


@contextlib.contextmanager
def bus_on_emulator(
    protocol: int = 2,
    ids: tuple[int, ...] = (1, 2),
    *,
    retries: int = 2,
    raise_on_alert: bool = True,
    **emulator_settings: object,
) -> Iterator[tuple[ServoEmulator, ServoBus]]:

    """A ServoBus at 1 Mbaud on an emulator of ``ids`` (Return Delay Time 0 unless told).

    The reply timeout is TIMEOUT_MS rather than the SDK's 34 ms: bus and emulator share this
    process and a CPU that other test runs load.
    """
    emulator_settings.setdefault("return_delay_time", 0)
    with ServoEmulator.with_servos(ids, protocol=protocol, **emulator_settings) as emu:  # type: ignore[arg-type]
        cfg = BusConfig(
            port=emu.port_path, protocol=protocol, retries=retries,  # type: ignore[arg-type]
            timeout_ms=TIMEOUT_MS, raise_on_alert=raise_on_alert,
        )
        with ServoBus(cfg) as bus:
            yield emu, bus


def obstacle(at: float, stiffness: float, side: int = +1):
    def load(_servo_id: int, position: float) -> float:
        penetration = (position - at) * side
        return side * stiffness * penetration if penetration > 0 else 0.0

    return load


TORQUE = {1: ("Torque Limit", 1023), 2: ("Goal PWM", 885)}


def settled(read, expected, within_s: float = 2.0):
    """``read()`` once it equals ``expected`` (the emulator counts packets on its own thread)."""
    deadline = time.monotonic() + within_s
    while (value := read()) != expected and time.monotonic() < deadline:
        time.sleep(0.005)
    return value


# ---------------------------------------------------------------------------- the interface
@both
def test_ping_and_scan(protocol):
    with bus_on_emulator(protocol) as (_, bus):
        assert bus.ping(1) == {1: 29, 2: 30}[protocol]
        assert bus.scan(range(0, 5)) == [1, 2]


@both
def test_read_and_write_by_register_name(protocol):
    with bus_on_emulator(protocol) as (emu, bus):
        bus.write(1, "LED", 1)
        assert bus.read(1, "LED") == 1 and emu.read_register(1, "LED") == 1
        bus.write(2, "goal_position", 1234)  # case and underscores do not matter
        assert emu.read_register(2, "Goal Position") == 1234
        with pytest.raises(UnknownRegisterError, match="similar: .*Goal Position"):
            bus.read(1, "Goal Positon")
        with pytest.raises(ValueError, match="read-only"):
            bus.write(1, "Present Position", 0)
        with pytest.raises(ValueError, match="cannot hold"):
            bus.write(1, "LED", 256)


@both
@pytest.mark.parametrize("side", [+1, -1])
def test_present_load_comes_back_signed(protocol, side):
    name, full = TORQUE[protocol]
    with bus_on_emulator(protocol, clock="manual") as (emu, bus):
        emu.external_load = obstacle(2048 + side * 100, 0.005, side)
        bus.write(1, name, round(0.3 * full))
        bus.torque([1], True)
        bus.write(1, "Goal Position", 2048 + side * 600)
        emu.advance(1.0)
        load = bus.read(1, "Present Load")
        assert abs(load - side * 300) <= 2  # 1.0: bit 10 decoded as the sign
        assert abs(bus.read(1, "Present Position") - (2048 + side * 160)) <= 1


def test_signed_registers_round_trip_on_protocol_2():
    with bus_on_emulator(2) as (_, bus):
        bus.write(1, "Goal PWM", -300)
        assert bus.read(1, "Goal PWM") == -300
        bus.write(1, "Operating Mode", 4)
        bus.write(1, "Goal Position", -131073)  # FF FF FD FF: the reply needs byte stuffing
        assert bus.read(1, "Goal Position") == -131073
        assert bus.sync_read([1], "Goal Position") == {1: {"Goal Position": -131073}}


def test_values_the_sdk_would_send_unstuffed_are_refused():
    with bus_on_emulator(2) as (emu, bus):
        bus.write(1, "Operating Mode", 4)
        bad = mx28(2)["Goal Position"].decode(0xFDFDFFFF)  # FF FF FD FD on the wire
        with pytest.raises(ValueError, match="FF FF FD FD"):
            bus.write(1, "Goal Position", bad)
        with pytest.raises(ValueError, match="FF FF FD FD"):
            bus.sync_write("Goal Position", {1: bad})
        assert emu.read_register(1, "Goal Position") == 2048


@both
def test_sync_write_then_sync_read_of_two_servos(protocol):
    with bus_on_emulator(protocol, clock="manual") as (emu, bus):
        bus.torque([1, 2], True)
        bus.sync_write("Goal Position", {1: 2300, 2: 1800})
        # no status packets to wait for: the next instruction is what orders the check after it
        assert bus.sync_read([1, 2], "Goal Position") == {1: {"Goal Position": 2300}, 2: {"Goal Position": 1800}}
        emu.advance(1.0)
        got = bus.sync_read([1, 2], "Present Position", "Present Load")
        assert got == {
            1: {"Present Position": 2300, "Present Load": 0},
            2: {"Present Position": 1800, "Present Load": 0},
        }
        # registers apart in the table are read as one block all the same
        both_ends = bus.sync_read([2, 1], "Moving", "Torque Enable", "Goal Position")
        assert both_ends[2] == {"Moving": 0, "Torque Enable": 1, "Goal Position": 1800}


@both
def test_eeprom_write_with_torque_on_is_refused_without_retrying(protocol):
    with bus_on_emulator(protocol) as (emu, bus):
        bus.torque([1], True)
        before = emu.packets_for(1)
        with pytest.raises(ServoStatusError) as info:
            bus.write(1, "Return Delay Time", 5)
        err = info.value
        assert (err.servo_id, err.attempts) == (1, 1)
        assert err.causes == ({1: ("range",), 2: ("access",)}[protocol])
        assert "servo 1" in str(err) and "Return Delay Time" in str(err) and err.reason in str(err)
        assert settled(lambda: emu.packets_for(1), before + 1) == before + 1
        assert not isinstance(err, ServoHardwareError)


@both
def test_goal_beyond_the_limits_is_refused(protocol):
    with bus_on_emulator(protocol) as (_, bus):
        bus.write(1, "Max Position Limit" if protocol == 2 else "CCW Angle Limit", 3000)
        with pytest.raises(ServoStatusError) as info:
            bus.write(1, "Goal Position", 3500)
        assert info.value.causes == ({1: ("angle limit",), 2: ("data limit",)}[protocol])


# ---------------------------------------------------------------------------- faults
FAULTS = {
    "silent": (lambda emu: emu.set_silent(1), ServoTimeoutError, "There is no status packet"),
    "corrupt": (lambda emu: emu.set_corrupt(1), ServoCorruptError, "Incorrect status packet"),
    # later than all attempts together, so no stale reply can pass for a fresh one
    "late": (lambda emu: emu.set_late(1, 0.6), ServoTimeoutError, "There is no status packet"),
}


@both
@pytest.mark.parametrize("fault", sorted(FAULTS))
@pytest.mark.parametrize("retries", [0, 2])
def test_each_comm_fault_ends_in_its_error_after_the_configured_retries(protocol, fault, retries):
    inject, error, reason = FAULTS[fault]
    with bus_on_emulator(protocol, retries=retries) as (emu, bus):
        inject(emu)
        before = emu.packets_for(1)
        with pytest.raises(error) as info:
            bus.read(1, "Present Position")
        err = info.value
        assert (err.servo_id, err.attempts) == (1, retries + 1)
        assert reason in err.reason and "Present Position" in str(err) and "servo 1" in str(err)
        assert settled(lambda: emu.packets_for(1) - before, retries + 1) == retries + 1
        assert bus.stats["retries"] == retries
        assert isinstance(err, ServoError) and isinstance(err, ConnectionError)


@both
def test_sync_read_names_the_servo_that_did_not_answer(protocol):
    with bus_on_emulator(protocol, faults=FaultConfig(silent=(2,))) as (emu, bus):
        with pytest.raises(ServoTimeoutError) as info:
            bus.sync_read([1, 2], "Present Position")
        assert info.value.servo_id == 2 and info.value.attempts == 3
        assert settled(lambda: emu.packets_for(2), 3) == 3
        emu.clear_faults()
        assert set(bus.sync_read([1, 2], "Present Position")) == {1, 2}


@both
def test_a_hardware_error_raises_with_its_cause_and_is_decoded(protocol):
    with bus_on_emulator(protocol) as (emu, bus):
        bus.torque([1], True)
        emu.inject_hardware_error(1, HW_OVERLOAD)
        with pytest.raises(ServoHardwareError) as info:
            bus.read(1, "Present Position")
        err = info.value
        assert err.servo_id == 1 and "overload" in err.causes and err.attempts == 1
        assert "overload" in str(err) and "Present Position" in str(err)
        status = bus.hardware_error(1)
        assert status == HardwareStatus(1, HW_OVERLOAD, ("overload",)) and not status.ok
        assert "free the mechanism" in str(status)
        assert bus.hardware_error(2).ok
        assert bus.scan([1, 2, 3]) == [1, 2]  # answering with an alert is being there
        with pytest.raises(ServoHardwareError, match="carried out"):
            bus.write(1, "LED", 1)
        assert emu.read_register(1, "LED") == 1
        # both firmwares shut the torque down on overload (2.0: Torque Enable, 1.0: Torque Limit)
        assert emu.read_register(1, "Torque Enable" if protocol == 2 else "Torque Limit") == 0


def test_alerts_can_be_left_to_the_caller():
    with bus_on_emulator(2, raise_on_alert=False, faults=FaultConfig(hardware_error=(1,))) as (_, bus):
        assert bus.read(1, "Present Position") == 2048
        assert bus.sync_read([1, 2], "Present Position")[1]["Present Position"] == 2048
        assert bus.hardware_error(1).causes == ("overload",)


def test_reboot_clears_a_latched_hardware_error():
    with bus_on_emulator(2, reboot_s=0.1) as (emu, bus):
        emu.inject_hardware_error(1, HW_OVERLOAD)
        emu.clear_faults(1)  # the condition is gone, the register stays latched
        assert not bus.hardware_error(1).ok
        bus.reboot(1)
        assert bus.hardware_error(1).ok
        assert bus.read(1, "Present Position") == 2048


def test_reboot_is_not_available_on_protocol_1():
    with bus_on_emulator(1) as (_, bus), pytest.raises(ServoError, match="no REBOOT") as info:
        bus.reboot(1)
    assert "not support" in info.value.reason


def test_torque_off_reaches_every_servo_even_if_one_fails():
    with bus_on_emulator(2, retries=0) as (emu, bus):
        bus.torque([1, 2], True)
        emu.set_silent(1)
        with pytest.raises(ServoTimeoutError) as info:
            bus.torque([1, 2], False)
        assert info.value.servo_id == 1
        assert emu.read_register(2, "Torque Enable") == 0


def test_concurrent_callers_are_served_by_the_owner_thread():
    errors: list[BaseException] = []
    with bus_on_emulator(2, initial_positions=(1000, 3000)) as (_, bus):

        def worker(servo_id: int, expected: int) -> None:
            try:
                for _ in range(25):
                    assert bus.read(servo_id, "Present Position") == expected
                    assert bus.sync_read([1, 2], "Present Position")[servo_id]["Present Position"] == expected
            except BaseException as exc:
                errors.append(exc)

        threads = [threading.Thread(target=worker, args=(sid, pos)) for sid, pos in [(1, 1000), (2, 3000)] * 2]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=30)
        assert not errors
        assert bus.stats["transactions"] >= 200


# ---------------------------------------------------------------------------- config, lifecycle
def test_bus_config_is_validated():
    with pytest.raises(ValueError, match="port is empty"):
        BusConfig(port="")
    with pytest.raises(ValueError, match="57142"):
        BusConfig(port="/dev/ttyUSB0", baudrate=57142)
    with pytest.raises(ValueError, match="retries"):
        BusConfig(port="/dev/ttyUSB0", retries=11)
    with pytest.raises(ValueError, match="call_timeout_s"):
        BusConfig(port="/dev/ttyUSB0", retries=5, timeout_ms=100, call_timeout_s=0.5)


def test_bus_config_loads_from_toml_and_names_file_and_key(tmp_path):
    path = tmp_path / "servos.toml"
    path.write_text('port = "/dev/ttyUSB0"\nprotocol = 1\nbaudrate = 57600\nretries = 3\n')
    assert load(BusConfig, path) == BusConfig(port="/dev/ttyUSB0", protocol=1, baudrate=57600, retries=3)
    path.write_text('port = "/dev/ttyUSB0"\nprotocol = 3\n')
    with pytest.raises(ConfigError, match=rf"{path.name}.*'protocol'"):
        load(BusConfig, path)


def test_opening_a_missing_port_says_what_to_check():
    with pytest.raises(ServoPortError, match="dialout"):
        ServoBus(BusConfig(port="/dev/no-such-servo-port"))


def test_a_closed_bus_refuses_calls():
    with bus_on_emulator(2) as (_, bus):
        pass
    bus.close()  # idempotent
    with pytest.raises(ServoPortError, match="closed"):
        bus.ping(1)
    assert issubclass(ServoPortError, InhandError)


# ---------------------------------------------------------------------------- tables and decoding
def test_control_tables_hold_the_addresses_the_notes_list():
    p2, p1 = mx28(2), mx28(1)
    assert (p2.model_number, p1.model_number) == (30, 29)
    expect2 = {
        "Operating Mode": 11, "PWM Limit": 36, "Max Position Limit": 48, "Min Position Limit": 52,
        "Torque Enable": 64, "Hardware Error Status": 70, "Goal PWM": 100, "Goal Velocity": 104,
        "Profile Acceleration": 108, "Profile Velocity": 112, "Goal Position": 116, "Moving": 122,
        "Present PWM": 124, "Present Load": 126, "Present Velocity": 128, "Present Position": 132,
    }
    expect1 = {
        "CW Angle Limit": 6, "CCW Angle Limit": 8, "Max Torque": 14, "Torque Enable": 24,
        "Goal Position": 30, "Moving Speed": 32, "Torque Limit": 34, "Present Position": 36,
        "Present Speed": 38, "Present Load": 40, "Moving": 46,
    }
    assert {n: p2[n].address for n in expect2} == expect2
    assert {n: p1[n].address for n in expect1} == expect1
    assert p2["Goal Position"].area == "RAM" and p2["Operating Mode"].area == "EEPROM"
    assert p1["Baud Rate"].initial == 34 and p1_baud(34) == 57143  # "57600"
    assert baud_register(1, 57600) == 34 and baud_register(2, 1_000_000) == 3
    assert p2.span(["Present Load", "Present Position"]) == (126, 10)


@pytest.mark.parametrize("protocol", [1, 2])
def test_every_register_round_trips_its_range(protocol):
    for reg in mx28(protocol):
        for value in (v for v in (reg.lo, reg.hi, reg.initial) if v is not None):
            assert reg.from_bytes(reg.to_bytes(value)) == value, reg.name


@given(raw=st.integers(0, 0x7FF))
def test_sign_magnitude_decoding_matches_bit_10(raw):
    naive = -(raw & 0x3FF) if raw >= 1024 else raw
    load = mx28(1)["Present Load"]
    assert load.decode(raw) == naive
    assert load.encode(naive) == raw or naive == 0


@given(value=st.integers(-(2**31), 2**31 - 1))
def test_twos_complement_matches_a_naive_conversion(value):
    reg = mx28(2)["Present Position"]
    raw = reg.encode(value)
    assert raw == (value if value >= 0 else value + 2**32)
    assert reg.decode(raw) == value


def test_error_bytes_decode_into_causes():
    assert decode_p1_error(0x21) == ("input voltage", "overload")
    assert decode_p1_error(0x5E) == ("angle limit", "overheating", "range", "checksum", "instruction")
    assert decode_p2_error(0x86) == ("data limit", "hardware alert")
    assert decode_p2_error(0x07) == ("access",) and decode_p2_error(0) == ()
    assert decode_hardware_status(0x3D) == ("input voltage", "overheating", "encoder", "electrical shock", "overload")
    assert hardware_bits_from_p1(0x25) == 0x25 and p1_bits_from_hardware(0x18) == 0


def _stale_in_front(port, stale: bytes) -> None:
    """The test plays a late servo on the wire: ``stale`` arrives before the real reply."""
    real_read = port.readPort
    pending = bytearray(stale)

    def stale_first(length: int) -> bytes:
        if pending:  # at most ``length`` bytes, as a serial port's read gives
            out = bytes(pending[:length])
            del pending[:length]
            return out
        return real_read(length)

    port.readPort = stale_first


def test_a_stale_short_reply_is_skipped_not_taken_for_the_answer():
    """dynamixel-sdk's 2.0 ping reads the model number at fixed offsets of whatever status
    comes back: a stale empty status of the same ID (a late answer to an earlier write) would
    give its CRC as the model. The bus skips it and waits for the real reply."""
    from inhand.twin import dxl_packets as pk

    with bus_on_emulator(2, retries=1) as (_, bus):
        assert bus._port is not None
        _stale_in_front(bus._port, pk.encode_status(2, 1, 0))
        assert bus.ping(1) == 30
        assert bus.stats["stale"] == 1 and bus.stats["retries"] == 0


@pytest.mark.parametrize("protocol", [1, 2])
def test_a_late_longer_reply_is_not_read_as_another_registers_value(protocol):
    """A reply that came after its instruction timed out (here: a 14-byte block, as the
    driver's status read asks for) must not be read as the answer to a 4-byte Goal Position
    read: the SDK's readRx would return its first four bytes."""
    from inhand.twin import dxl_packets as pk

    with bus_on_emulator(protocol) as (emu, bus):
        assert bus._port is not None
        goal = emu.read_register(1, "Goal Position")
        _stale_in_front(bus._port, pk.encode_status(protocol, 1, 0, bytes([1, 3, 0x15, 0] + [0] * 10)))
        assert bus.read(1, "Goal Position") == goal
        assert bus.stats["stale"] == 1 and bus.stats["failures"] == 0


def test_a_late_reply_in_front_of_a_sync_read_is_skipped():
    from inhand.twin import dxl_packets as pk

    with bus_on_emulator(2) as (emu, bus):
        assert bus._port is not None
        want = {i: emu.read_register(i, "Present Position") for i in (1, 2)}
        _stale_in_front(bus._port, pk.encode_status(2, 2, 0, bytes(4)) + pk.encode_status(2, 1, 0))
        got = bus.sync_read([1, 2], "Present Position", "Moving")
        assert {i: got[i]["Present Position"] for i in (1, 2)} == want
        assert bus.stats["stale"] == 2 and bus.stats["retries"] == 0
