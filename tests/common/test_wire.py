"""The wire schema: round trips, and strict, bounded decoding that raises only WireError."""

from __future__ import annotations

import contextlib

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from inhand.common import wire
from inhand.common.errors import WireError


def _pinframe(n: int = 127, **kw) -> wire.PinFrame:
    rng = np.random.default_rng(n)
    base = dict(
        rig="gr2", sensor="left", seq=7, epoch=3, capture_ns=1_700_000_000_000_000_000,
        width=640, height=480, pins=rng.uniform(0, 480, (n, 2)).astype(np.float32),
        seen=rng.random(n) > 0.1, detected=max(n - 2, 0), proc_us=850, publish_ns=1_700_000_000_000_100_000,
    )
    base.update(kw)
    return wire.PinFrame(**base)


def examples() -> list[wire.Message]:
    return [
        _pinframe(),
        _pinframe(0),
        wire.Reference(rig="m2", sensor="thumb", time_ns=5, width=640, height=480,
                       pins=np.arange(52, dtype=np.float32).reshape(26, 2), frames=30),
        wire.SensorHealth(rig="gr2", sensor="right", time_ns=9, camera="ok", fps=59.8,
                          proc_ms_mean=1.2, proc_ms_p99=2.5, pins_seen=126, pins_total=127,
                          frames=1000, drops=2, reconnects=1, uptime_s=16.7, message="fine"),
        wire.Epoch(rig="gr2", epoch=41, time_ns=11, move=-1.0, note="settled"),
        wire.HubState(rig="gr2", time_ns=12, state="manipulating", epoch=41, job="manipulate",
                      units="deg", posterior=np.full(40, 1 / 40, np.float32), estimate=3.5,
                      target=None, sensors={"left": "ok", "right": "lost"}, progress=0.5),
        wire.HubState(rig="m2", time_ns=1, state="idle", epoch=0),
        wire.JobRequest(rig="m2", kind="collect", client="cli", out="train-a", sets=2, frames=5,
                        resume=True, time_ns=3),
        wire.JobRequest(rig="gr2", kind="validate", train=("a", "b"), test=("c",), method="paper",
                        iterations=1000),
        wire.JobRequest(rig="m2", kind="status"),
        wire.JobStatus(rig="m2", time_ns=5, state="running", job_id="collect-1", kind="collect",
                       progress=0.25, done=10, total=40, out="train-a", files=("train-a/set_01.npz",),
                       message="class 10/40", queued=1, requests=7, refused=2),
        wire.JobStatus(rig="m2", time_ns=6, state="refused", message="out '../x' is not a name"),
        wire.WorldState(rig="m2", seq=3, time_ns=4, hand="m2", object_mm=25.0, pose=12.5,
                        units="mm", grip_force=3.2, placement_mm=0.0, in_contact=True,
                        servo_positions=np.array([1000, 2000], np.float32)),
        wire.SensorContact(rig="gr2", sensor="left", world_seq=3, time_ns=4, width=640, height=480,
                           pins=np.ones((331, 2), np.float32), pose=-12.0),
        wire.TruthPose(rig="gr2", camera="overhead", seq=8, time_ns=9, pose=-3.25, units="deg", marker_id=7,
                       centre_x_px=320.5, centre_y_px=240.25, angle_deg=-3.25, side_px=99.5),
        wire.ServoStates(rig="gr2", time_ns=10, hand="gr2", roles=("left", "right"),
                         position=np.array([1800, 2300], np.float32), norm=np.array([0.4, 0.6], np.float32),
                         load=np.array([-0.12, 0.3], np.float32), ok=np.array([1, 0], np.uint8),
                         errors=("", "no status packet"), grasped=True, class_position=19.0,
                         measured_class=18.7, fresh=False),
        wire.ServoStates(rig="m2", time_ns=1, hand="m2", roles=(), position=np.zeros(0), norm=np.zeros(0),
                         load=np.zeros(0), ok=np.zeros(0, np.uint8)),
    ]


@pytest.mark.parametrize("msg", examples(), ids=lambda m: m.KIND)
def test_round_trip_every_message_type(msg: wire.Message) -> None:
    data = wire.encode(msg)
    back = wire.decode(data, type(msg))
    assert back == msg
    assert type(back) is type(msg)
    assert wire.decode(data) == msg  # without an expected type too


def test_every_kind_has_an_example() -> None:
    assert {m.KIND for m in examples()} == set(wire._KINDS)


def test_pins_travel_as_raw_float32_bytes() -> None:
    msg = _pinframe(331)
    body = msgpack.unpackb(wire.encode(msg))
    assert body["pins"]["shape"] == [331, 2]
    assert isinstance(body["pins"]["data"], bytes) and len(body["pins"]["data"]) == 331 * 2 * 4
    assert np.array_equal(np.frombuffer(body["pins"]["data"], "<f4").reshape(331, 2), msg.pins)
    assert len(wire.encode(msg)) < 3200  # ~2.7 KB: raw bytes, not lists of floats


def _mutate(field: str, value) -> bytes:
    body = msgpack.unpackb(wire.encode(_pinframe()))
    if value is KeyError:
        del body[field]
    else:
        body[field] = value
    return msgpack.packb(body, use_bin_type=True)


@pytest.mark.parametrize(
    ("payload", "needle"),
    [
        (b"", "msgpack"),
        (b"\xc1", "msgpack"),
        (msgpack.packb([1, 2, 3]), "must be a map"),
        (msgpack.packb({"k": "nope", "v": 1}), "unknown message kind"),
        (_mutate("v", 2), "newer than this software"),
        (_mutate("v", 0), "bad version"),
        (_mutate("seq", KeyError), "missing field 'seq'"),
        (_mutate("extra", 1), "unexpected fields"),
        (_mutate("seq", "7"), "expected an integer"),
        (_mutate("seq", -1), "outside"),
        (_mutate("rig", 5), "expected a string"),
        (_mutate("pins", {"shape": [127, 2], "data": b"\0" * 10}), "needs 1016 bytes"),
        (_mutate("pins", {"shape": [127, 3], "data": b"\0" * 127 * 12}), "columns"),
        (_mutate("pins", {"shape": [5000, 2], "data": b"\0" * 40000}), "exceed the limit of 4096"),
        (_mutate("pins", [1.0, 2.0]), "array map"),
        (_mutate("seen", {"shape": [126], "data": b"\1" * 126}), "seen mask has 126"),
        (_mutate("pins", {"shape": [1, 2], "data": np.array([[np.nan, 1]], "<f4").tobytes()}), "non-finite"),
        (b"\0" * (wire.MAX_PAYLOAD + 1), "exceeds the limit"),
    ],
)
def test_bad_payloads_raise_wire_error_saying_what(payload: bytes, needle: str) -> None:
    with pytest.raises(WireError, match=None) as info:
        wire.decode(payload)
    assert needle in str(info.value)


def _job(**kw) -> bytes:
    body = msgpack.unpackb(wire.encode(wire.JobRequest(rig="m2", kind="collect")))
    body.update(kw)
    return msgpack.packb(body, use_bin_type=True)


@pytest.mark.parametrize(
    ("payload", "needle"),
    [
        (_job(kind="explode"), "is not one of collect, validate"),
        (_job(sets=101), "outside 0..100"),
        (_job(frames=-1), "outside 0..200"),
        (_job(out="x" * 65), "exceeds 64"),
        (_job(train="abc"), "expected a list of strings"),
        (_job(train=["a"] * 17), "17 entries exceed 16"),
        (_job(train=["a", 3]), "train[1]"),
        (_job(resume=1), "expected true/false"),
        (msgpack.packb({**msgpack.unpackb(wire.encode(wire.JobStatus(rig="m2", time_ns=1, state="done"))),
                        "progress": 1.5}), "progress 1.5 is outside 0..1"),
    ],
)
def test_bad_job_messages_say_what(payload: bytes, needle: str) -> None:
    with pytest.raises(WireError) as info:
        wire.decode(payload)
    assert needle in str(info.value)


def test_wrong_expected_kind() -> None:
    with pytest.raises(WireError, match="expected a 'epoch' message, got 'pins'"):
        wire.decode(wire.encode(_pinframe()), wire.Epoch)


def test_non_bytes_payload() -> None:
    with pytest.raises(WireError, match="payload must be bytes"):
        wire.decode("a string")  # type: ignore[arg-type]


def test_local_construction_validates_too() -> None:
    with pytest.raises(WireError, match="non-finite"):
        _pinframe(pins=np.full((127, 2), np.inf, np.float32))
    with pytest.raises(WireError, match=r"\(N, 2\)"):
        _pinframe(pins=np.zeros((127, 3), np.float32), seen=np.ones(127, bool))
    with pytest.raises(WireError, match="not one of"):
        wire.SensorHealth(rig="a", sensor="b", time_ns=0, camera="melted", fps=0, proc_ms_mean=0,
                          proc_ms_p99=0, pins_seen=0, pins_total=0, frames=0, drops=0)


VALID = [wire.encode(m) for m in examples()]


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=4096))
def test_random_bytes_only_raise_wire_error(data: bytes) -> None:
    with contextlib.suppress(WireError):
        wire.decode(data)


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.sampled_from(range(len(VALID))),
    st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), min_size=1, max_size=8),
    st.integers(0, 10_000),
)
def test_mutated_valid_messages_only_raise_wire_error(i: int, flips, cut: int) -> None:
    data = bytearray(VALID[i])
    for pos, val in flips:
        data[pos % len(data)] = val
    data = data[: max(1, len(data) - cut % len(data))]
    try:
        msg = wire.decode(bytes(data))
    except WireError:
        return
    # Whatever decodes must be a fully valid message that re-encodes.
    assert wire.decode(wire.encode(msg)) == msg


@settings(max_examples=200, deadline=None)
@given(st.recursive(
    (st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats() | st.text(max_size=20)
     | st.binary(max_size=40)),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=20,
))
def test_random_msgpack_structures_only_raise_wire_error(obj) -> None:
    for kind in wire._KINDS:
        body = {"k": kind, "v": 1, "rig": obj, "pins": obj, "seq": obj}
        with contextlib.suppress(WireError):
            wire.decode(msgpack.packb(body, use_bin_type=True))


def test_a_capture_stamp_round_trips_and_a_foreign_attachment_is_no_stamp() -> None:
    t = 1_766_400_000_123_456_789
    assert wire.stamp_of(wire.capture_stamp(t)) == t
    assert wire.stamp_of(None) is None
    assert wire.stamp_of(b"1234567") is None and wire.stamp_of(b"123456789") is None  # wrong length
    assert wire.stamp_of(wire.capture_stamp(5)) is None  # 1970: not a capture time of ours
    assert wire.stamp_of(wire.capture_stamp(-1)) is None
