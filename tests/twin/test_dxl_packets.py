"""Packet encode/parse of the emulator side, checked against dynamixel-sdk's own code."""

from __future__ import annotations

import dynamixel_sdk as dxl
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from inhand.twin import dxl_packets as pk

# Bytes rich in the values that matter for headers and stuffing.
tricky_bytes = st.binary(max_size=40) | st.lists(
    st.sampled_from([0xFF, 0xFD, 0x00, 0x55, 0x12]), max_size=40
).map(bytes)


class CapturePort:
    """The slice of PortHandler the SDK's packet handlers touch; records writes, replays reads."""

    def __init__(self, incoming: bytes = b"") -> None:
        self.is_using = False
        self.written = b""
        self.incoming = bytearray(incoming)
        self.tx_time_per_byte = 0.01

    def clearPort(self) -> None:  # noqa: N802 - the SDK's names
        pass

    def writePort(self, packet: list[int]) -> int:  # noqa: N802
        self.written += bytes(packet)
        return len(packet)

    def readPort(self, length: int) -> bytes:  # noqa: N802
        out = bytes(self.incoming[:length])
        del self.incoming[:length]
        return out

    def setPacketTimeout(self, length: int) -> None:  # noqa: N802
        pass

    def isPacketTimeout(self) -> bool:  # noqa: N802
        return not self.incoming

    def getBaudRate(self) -> int:  # noqa: N802
        return 1_000_000


def test_ping_packet_matches_the_protocol_documents_example():
    assert pk.encode_instruction(2, 1, pk.INST_PING) == bytes.fromhex("FF FF FD 00 01 03 00 01 19 4E")


@given(st.binary(max_size=64))
def test_crc16_equals_the_sdks(data):
    assert pk.crc16(data) == dxl.PacketHandler(2.0).updateCRC(0, list(data), len(data))


def test_crc16_continues_a_running_crc():
    data = bytes(range(50))
    assert pk.crc16(data[20:], pk.crc16(data[:20])) == pk.crc16(data)


@given(tricky_bytes.filter(len))
def test_stuffing_equals_the_sdks_and_round_trips(body):
    length = len(body) + 2
    packet = [0xFF, 0xFF, 0xFD, 0x00, 1, length & 0xFF, length >> 8, *body, 0, 0]
    sdk = dxl.PacketHandler(2.0).addStuffing(packet)
    sdk_len = sdk[5] | sdk[6] << 8
    assert pk.stuff(body) == bytes(sdk[7:7 + sdk_len - 2])
    assert pk.unstuff(pk.stuff(body)) == body
    assert b"\xff\xff\xfd" not in pk.stuff(body).replace(b"\xff\xff\xfd\xfd", b"")


def test_stuffing_of_a_known_pattern():
    assert pk.stuff(b"\x03\xff\xff\xfd\x01") == b"\x03\xff\xff\xfd\xfd\x01"
    assert pk.unstuff(b"\x03\xff\xff\xfd\xfd\x01") == b"\x03\xff\xff\xfd\x01"


@given(
    servo_id=st.integers(0, 252),
    address=st.integers(0, 700),
    data=st.lists(st.sampled_from([0xFF, 0xFD, 0x00, 0x7F]) | st.integers(0, 255), min_size=1, max_size=30),
)
@settings(max_examples=150)
def test_p2_instructions_are_byte_identical_to_the_sdks(servo_id, address, data):
    params = address.to_bytes(2, "little") + bytes(data)
    if b"\xff\xff\xfd" in params:
        return  # needs stuffing, which the SDK does not do (next test)
    port = CapturePort()
    dxl.PacketHandler(2.0).writeTxOnly(port, servo_id, address, len(data), list(data))
    assert port.written == pk.encode_instruction(2, servo_id, pk.INST_WRITE, params)
    (p,) = pk.P2Parser().feed(port.written)
    assert p.ok and (p.id, p.instruction, p.params) == (servo_id, pk.INST_WRITE, params)


def test_sdk_4_1_sends_instructions_unstuffed():
    """dynamixel-sdk 4.1.0's txPacket drops addStuffing's result when stuffing lengthens the
    packet. A servo still decodes ``FF FF FD xx`` right (only ``FF FF FD FD`` is unstuffed) but
    loses a byte of ``FF FF FD FD``; ServoBus refuses such values. If this test fails, the SDK
    was fixed: remove the guard in inhand.hub.dynamixel.bus."""
    port = CapturePort()
    dxl.PacketHandler(2.0).writeTxOnly(port, 1, 116, 4, [0xFF, 0xFF, 0xFD, 0x00])
    assert b"\xff\xff\xfd\xfd" not in port.written  # not stuffed
    (p,) = pk.P2Parser().feed(port.written)
    assert p.ok and p.params == bytes([116, 0, 0xFF, 0xFF, 0xFD, 0x00])  # still decodes right
    port = CapturePort()
    dxl.PacketHandler(2.0).writeTxOnly(port, 1, 116, 4, [0xFF, 0xFF, 0xFD, 0xFD])
    (p,) = pk.P2Parser().feed(port.written)
    assert p.ok and p.params == bytes([116, 0, 0xFF, 0xFF, 0xFD])  # a byte lost, as on a servo


@given(
    servo_id=st.integers(0, 253),
    address=st.integers(0, 255),
    data=st.lists(st.integers(0, 255), min_size=1, max_size=30),
)
@settings(max_examples=100)
def test_p1_parser_reads_what_the_sdk_sends(servo_id, address, data):
    port = CapturePort()
    dxl.PacketHandler(1.0).writeTxOnly(port, servo_id, address, len(data), list(data))
    assert port.written == pk.encode_instruction(1, servo_id, pk.INST_WRITE, bytes([address, *data]))
    (p,) = pk.P1Parser().feed(port.written)
    assert p.ok and (p.id, p.instruction, p.params) == (servo_id, pk.INST_WRITE, bytes([address, *data]))


@pytest.mark.parametrize("protocol", [1, 2])
def test_the_sdk_reads_our_status_packets(protocol):
    params = bytes([0x00, 0xFF, 0xFF, 0xFD, 0x10])  # needs stuffing on 2.0
    raw = pk.encode_status(protocol, 7, 0x04, params)
    if protocol == 2:
        assert b"\xff\xff\xfd\xfd" in raw
    ph = dxl.PacketHandler(float(protocol))
    port = CapturePort(raw)
    data, comm, err = ph.readRx(port, 7, len(params))
    assert (comm, err, bytes(data)) == (dxl.COMM_SUCCESS, 0x04, params)


@pytest.mark.parametrize("protocol", [1, 2])
def test_the_sdk_rejects_our_corrupted_status_packets(protocol):
    raw = pk.encode_status(protocol, 3, 0, b"\x01\x02", corrupt=True)
    _, comm, _ = dxl.PacketHandler(float(protocol)).readRx(CapturePort(raw), 3, 2)
    assert comm == dxl.COMM_RX_CORRUPT


def test_the_sdk_reads_our_fast_sync_read_reply():
    segments = [(1, 0, bytes([1, 2, 3, 4])), (2, 0x80, bytes([5, 6, 7, 8]))]
    raw = pk.encode_fast_status(segments)
    data, comm, _ = dxl.PacketHandler(2.0).fastSyncReadRx(CapturePort(raw), dxl.BROADCAST_ID, 2 * (4 + 4))
    assert comm == dxl.COMM_SUCCESS
    assert bytes(data[0:6]) == bytes([0, 1, 1, 2, 3, 4])
    assert bytes(data[8:14]) == bytes([0x80, 2, 5, 6, 7, 8])
    # each servo's CRC continues the packet's running CRC
    assert int.from_bytes(bytes(data[6:8]), "little") == pk.crc16(raw[:14])


@pytest.mark.parametrize("protocol", [1, 2])
@given(
    servo_id=st.integers(0, 252),
    error=st.integers(0, 0x7F),
    params=tricky_bytes,
    cuts=st.lists(st.integers(0, 60), max_size=4),
)
@settings(max_examples=100)
def test_status_round_trip_through_the_streaming_parser(protocol, servo_id, error, params, cuts):
    raw = pk.encode_status(protocol, servo_id, error, params) * 2
    parser = pk.make_parser(protocol, "status")
    got = []
    start = 0
    for cut in sorted(c % (len(raw) + 1) for c in cuts) + [len(raw)]:
        got += parser.feed(raw[start:cut])
        start = cut
    assert [(p.id, p.error, p.params, p.ok) for p in got] == [(servo_id, error, params, True)] * 2
    assert parser.pending == 0


@pytest.mark.parametrize("protocol", [1, 2])
@given(garbage=st.binary(max_size=200), chunks=st.integers(1, 7))
@settings(max_examples=150)
def test_random_bytes_never_crash_the_parser_and_a_packet_after_them_is_found(protocol, garbage, chunks):
    parser = pk.make_parser(protocol)
    got = []
    step = max(1, len(garbage) // chunks)
    for i in range(0, len(garbage), step):
        got += parser.feed(garbage[i:i + step])
    for p in got:
        assert isinstance(p, pk.Packet) and p.protocol == protocol
    got += parser.expire()  # the line went quiet: the stalled partial packet is given up
    assert parser.pending == 0
    ping = pk.encode_instruction(protocol, 5, pk.INST_PING)
    after = parser.feed(ping)
    assert [(p.id, p.instruction, p.ok) for p in after] == [(5, pk.INST_PING, True)]


def test_a_damaged_packet_is_reported_and_the_next_one_still_parses():
    good = pk.encode_instruction(2, 1, pk.INST_READ, bytes([132, 0, 4, 0]))
    bad = bytearray(good)
    bad[8] ^= 0x40
    got = pk.P2Parser().feed(bytes(bad) + good)
    assert [p.ok for p in got] == [False, True]
    assert got[1].params == bytes([132, 0, 4, 0])


def test_p2_parser_skips_a_header_with_a_bad_reserved_byte_or_length():
    good = pk.encode_instruction(2, 3, pk.INST_PING)
    junk = b"\xff\xff\xfd\x01\x03\x03\x00\x01" + b"\xff\xff\xfd\x00\x03\xff\xff"
    (p,) = pk.P2Parser().feed(junk + good)
    assert (p.id, p.instruction, p.ok) == (3, pk.INST_PING, True)


def test_p1_packets_longer_than_a_length_byte_are_refused():
    with pytest.raises(ValueError, match="too long"):
        pk.encode_instruction(1, 1, pk.INST_WRITE, bytes(254))
