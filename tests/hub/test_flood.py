"""Bad input: every key the hub and the agents subscribe to, flooded over real Zenoh.

The flood itself is bench/flood.py (also a benchmark printing the same figures): per key
(each sensor's pins: inhand.hub.fusion and inhand.hub.monitor; the hub's epoch: inhand.edge.agent; the twin's
contact: inhand.twin.camera; the twin's world: inhand.hub.truth) 300 messages of each of nine
kinds of bad input, while valid traffic and gathers go on from other sessions, then a
liveliness flood and frames of unknown sensors. It runs once per module (~10 s); the tests
below read its figures and log records.

The defects this flood found first (docs/security.md) are fixed; the tests that caught them
stay as plain tests.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from bench import flood
from inhand.common import keys, wire
from inhand.common.errors import WireError
from inhand.common.session import loopback_config, open_session
from inhand.hub.truth import WorldTruth
from tests.conftest import free_loopback_port

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast


PER_KIND = 300
#: Bound on the distinct problem kinds (log lines) one subscriber may produce, whatever the
#: flood: the nine kinds of input, times the few fields a decoder can name, is well below.
MAX_KINDS = 40


@pytest.fixture(scope="module")
def run() -> Iterator[flood.FloodResult]:
    result = flood.run(PER_KIND, seed=20240611, port=free_loopback_port())
    f = result.figures
    print()
    print(f"{'key':<34} {'subscriber':<8} {'bad sent':>8} {'refused':>8} {'expected':>8} "
          f"{'valid sent':>10} {'delivered':>9}")
    for r in f["keys"]:
        print(f"{r['key']:<34} {r['subscriber']:<8} {r['bad_sent']:>8} {r['refused']:>8} "
              f"{r['refused_expected']:>8} {r['valid_sent']:>10} {r['valid_delivered']!s:>9}")
    print(f"{f['bad_sent']} bad messages in {f['flood_s']} s; gathers meanwhile {f['gathers_ok']} ok, "
          f"{f['gathers_failed']} failed; log lines per module: {f['log_lines']}")
    yield result


def row(result: flood.FloodResult, subscriber: str, key: str | None = None) -> dict[str, Any]:
    rows = [r for r in result.figures["keys"] if r["subscriber"] == subscriber and key in (None, r["key"])]
    assert rows, f"no figures for {subscriber} {key}"
    return rows[0]


def lines(result: flood.FloodResult, logger: str, level: int = logging.INFO) -> list[str]:
    return [r.getMessage() for r in result.records if r.name == logger and r.levelno >= level]


# ----------------------------------------------------------------------------- the decoder itself
@pytest.mark.parametrize("spec", flood.key_specs(flood.grid_pins()), ids=lambda s: s.key)
def test_the_decoder_refuses_each_kind_with_a_wire_error_and_nothing_else(spec: flood.KeySpec) -> None:
    """Every kind, 300 messages: wire.decode returns or raises WireError, never another
    exception; the kinds that can never be well-formed are always refused."""
    gen = flood.BadMessages(spec.template, np.random.default_rng(7), neighbours=spec.neighbours,
                            others=[m for m in flood.one_of_each_kind(spec.rig, flood.grid_pins())
                                    if not isinstance(m, spec.cls)])
    accepted: Counter[str] = Counter()
    for kind in flood.KINDS:
        for _ in range(300):
            try:
                msg = wire.decode(gen.make(kind), spec.cls)
            except WireError:
                continue
            assert isinstance(msg, spec.cls)
            accepted[kind] += 1
    for kind in ("random_bytes", "truncated", "wrong_kind", "non_finite", "future_version", "oversized"):
        assert accepted[kind] == 0, f"{kind}: {accepted[kind]} of 300 bad messages decoded"
    # Well-formed claims of another name pass the decoder: the subscriber checks names.
    assert accepted["wrong_name"] == 300


def test_oversized_payloads_include_some_over_the_payload_limit() -> None:
    gen = flood.BadMessages(flood.key_specs(flood.grid_pins())[0].template, np.random.default_rng(1), others=[])
    sizes = [len(gen.make("oversized")) for _ in range(400)]
    assert 1 <= sum(s > wire.MAX_PAYLOAD for s in sizes) <= flood.OVER_LIMIT_MAX


# ----------------------------------------------------------------------------- the flood
def test_flood_nothing_crashes(run: flood.FloodResult) -> None:
    f = run.figures
    assert f["bad_sent"] == 5 * len(flood.KINDS) * PER_KIND
    callback_errors = [r.getMessage() for r in run.records if r.name.startswith("zenoh")]
    assert callback_errors == [], callback_errors  # an exception escaping a callback lands there
    assert f["agent_alive"] and f["agent_camera"] == "ok" and f["agent_reconnects"] == 0
    assert f["gathers_failed"] == 0 and f["gathers_ok"] > 0


def test_flood_every_bad_message_is_counted(run: flood.FloodResult) -> None:
    # first whether everything arrived (BLOCK publishers: nothing may be lost), so a straggler
    # or a loss is told apart from a miscount
    assert run.figures["pins_unheard"] == 0, "pin messages sent but not heard by the hub"
    for sensor in flood.SENSORS:
        key = keys.pins(flood.RIG, sensor)
        for who in ("fusion", "monitor"):
            r = row(run, who, key)
            assert r["refused"] == r["refused_expected"] > 0.8 * r["bad_sent"], (who, r)
    r = row(run, "agent")
    assert r["refused"] == r["refused_expected"], r
    # The truth refuses what its decoder refuses and world states of another rig.
    r = row(run, "truth")
    assert r["refused"] == r["refused_expected"] >= r["refused_by_decoder"], r
    # The camera keeps only the newest contact (a RingChannel of one, by design): it can
    # only count the bad ones it happened to look at; it saw some, never more than sent.
    r = row(run, "camera")
    assert 0 < r["refused"] <= r["refused_expected"], r


def test_flood_valid_traffic_keeps_flowing(run: flood.FloodResult) -> None:
    f = run.figures
    for sensor in flood.SENSORS:
        for who in ("fusion", "monitor"):
            r = row(run, who, keys.pins(flood.RIG, sensor))
            assert r["valid_sent"] > 100 and r["valid_delivered"] == r["valid_sent"], (who, r)
    # the agent rendered, detected and published throughout, and took the hub's last epoch
    assert f["agent_frames_during_flood"] > 10
    assert f["agent_epoch"] == f["last_valid_epoch"] is not None
    assert f["truth_seq"] == f["last_valid_world_seq"] is not None
    # tokens of unknown sensors and of the configured ones' names changed nothing
    assert f["fusion_alive"] == {s: True for s in flood.SENSORS}


def test_flood_the_agent_camera_and_truth_log_once_per_kind(run: flood.FloodResult) -> None:
    agent = lines(run, "inhand.edge.agent", logging.WARNING)
    assert len(agent) == 2 and all("only counted" in m for m in agent), agent  # bad epoch, other rig
    camera = lines(run, "inhand.twin.camera", logging.WARNING)
    # bad contact, other name (the camera looks only at the newest: it may miss one kind)
    assert 1 <= len(camera) <= 2 and all("only counted" in m for m in camera), camera
    truth = lines(run, "inhand.hub.truth", logging.WARNING)
    assert 1 <= len(truth) <= MAX_KINDS and all("only counted" in m for m in truth), truth
    # no lifecycle noise either: the agent's camera never changed state
    assert lines(run, "inhand.edge.agent") == agent


def test_flood_fusion_ignores_liveliness_of_unknown_and_impostor_tokens(run: flood.FloodResult) -> None:
    """Unknown sensors' tokens are ignored; a second token of a configured sensor's name
    while it is up is merged by Zenoh (no DELETE when the impostor withdraws it)."""
    assert [m for m in lines(run, "inhand.hub.fusion") if "sensor " in m and ("is up" in m or "GONE" in m)] == []
    assert run.figures["tokens_flooded"] >= 40


# ----------------------------------------------------------------------------- reported defects
def test_flood_fusion_logs_bad_frames_once_per_kind(run: flood.FloodResult) -> None:
    n = len(lines(run, "inhand.hub.fusion", logging.WARNING))
    kinds = run.figures["fusion_problem_kinds"]
    assert n <= MAX_KINDS and kinds <= MAX_KINDS, (
        f"hub/fusion.py SensorFusion._make_cb: {n} warning lines and {kinds} problem kinds for "
        f"{2 * len(flood.KINDS) * PER_KIND} bad frames. The OncePerKind key is "
        "str(exc).split(':')[0][:40], which holds values the sender chose (the claimed "
        "rig/sensor in 'frame claims ...', the unknown kind string, the payload size, the "
        "msgpack type): one line per distinct value, and OncePerKind.counts grows without "
        "bound. Key it by a fixed category (e.g. WireError subclass or a short fixed tag).")


def test_flood_monitor_logs_once_per_kind_and_bounds_its_streams(run: flood.FloodResult) -> None:
    warn = len(lines(run, "inhand.hub.monitor", logging.WARNING))
    info = [m for m in lines(run, "inhand.hub.monitor") if m.startswith("sensor ")]
    streams = run.figures["monitor_streams"]
    assert warn <= MAX_KINDS and len(info) <= MAX_KINDS and streams <= 64, (
        f"hub/monitor.py Monitor: {warn} warning lines for bad frames (same text-derived "
        f"OncePerKind key as hub/fusion.py), {len(info)} INFO 'sensor X up/gone' lines for "
        f"{run.figures['tokens_flooded']} flooded tokens (one per token event, of any name), "
        f"and {streams} StreamStats kept: one per sensor name ever seen on a pins key or a "
        "token, without bound. Bound the table (e.g. 64 streams, the rest counted as "
        "'unknown') and log unknown names once.")


def test_flood_truth_refuses_world_states_of_another_rig(run: flood.FloodResult) -> None:
    r = row(run, "truth")
    assert r["refused"] == r["refused_expected"], (
        f"hub/truth.py WorldTruth._on_world accepted {r['refused_expected'] - r['refused']} "
        f"well-formed WorldStates naming another rig on {r['key']} (it checks nothing but the "
        "decoder); refuse and count msg.rig != self.rig like the other subscribers.")


def _world(rig: str, seq: int) -> wire.WorldState:
    return flood.world_state(rig, seq)


def test_truth_is_not_frozen_by_one_world_state_with_a_huge_seq() -> None:
    port = free_loopback_port()
    with open_session(loopback_config(port)) as hub_s, open_session(loopback_config(connect_ports=[port])) as twin:
        time.sleep(0.2)
        truth = WorldTruth(hub_s, "r")
        try:
            pub = twin.declare_publisher(keys.sim_world("r"))
            time.sleep(0.3)  # the subscription known on the twin's side before its first put
            pub.put(wire.encode(_world("r", (1 << 63) - 1)))  # well-formed: a mutation can make it
            for seq in range(1, 51):
                pub.put(wire.encode(_world("r", seq)))
            flood.wait_for(lambda: truth.latest() is not None, 3.0, "a world state")
            time.sleep(0.3)
            latest = truth.latest()
            pub.undeclare()
        finally:
            truth.close()
    assert latest is not None and latest.seq == 50, (
        f"hub/truth.py WorldTruth._on_world keeps only states with seq >= the newest kept (or "
        f"0): after one WorldState with seq {(1 << 63) - 1} it ignored the next 50 valid states "
        f"(latest seq {latest.seq if latest else None}) until the twin restarts at seq 0. "
        "Refuse a jump beyond a bound, or follow the newest by arrival.")


def test_synthetic_camera_survives_contacts_of_another_image_size() -> None:
    with flood.system(free_loopback_port()) as s:
        flood.wait_for(lambda: len(s.agent_frames) >= 5, 15.0, "the agent's first frames")
        pub = s.attacker.declare_publisher(keys.sim_contact(flood.EDGE_RIG, flood.CAM))
        stop = threading.Event()

        def wrong_sizes() -> None:
            while not stop.wait(0.005):
                pub.put(wire.encode(flood.contact(flood.EDGE_RIG, flood.CAM, 1, s.pins, width=640, height=480)))

        t = threading.Thread(target=wrong_sizes, daemon=True)
        t.start()
        time.sleep(1.5)
        stop.set()
        t.join(2.0)
        pub.undeclare()
        reconnects, state = s.agent.stats.reconnects, s.agent.stats.camera
        lost = s.agent.stats.message
    assert reconnects == 0 and state == "ok", (
        "twin/camera.py SyntheticCamera._newest raises SourceError on any "
        "well-formed SensorContact whose width/height differ from its render size, so a "
        f"stream of them from anyone makes the agent drop and reopen the camera with backoff "
        f"(reconnects {reconnects}, camera {state!r}: {lost!r}). Count and drop such a "
        "message like a bad one (or raise only when every contact disagrees).")
