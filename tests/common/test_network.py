"""Real Zenoh sessions in separate processes on loopback: fake edges, the monitor, liveliness."""

from __future__ import annotations

import queue
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from inhand.common import keys, wire
from inhand.common.session import loopback_config, open_session
from inhand.hub.monitor import Monitor

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast


REPO = Path(__file__).resolve().parents[2]


def _fake(port: int, sensor: str, duration: float, rate: float = 100.0, pins: int = 127, rig: str = "t"):
    return subprocess.Popen(
        [sys.executable, "-m", "inhand.edge.cli", "--log-level", "WARNING", "fake", "--rig", rig,
         "--sensor", sensor, "--pins", str(pins), "--rate", str(rate), "--duration", str(duration),
         "--connect", f"tcp/127.0.0.1:{port}"],
        cwd=REPO, env={"PATH": "/usr/bin:/bin", "ZENOH_CONFIG": ""},
    )


def _wait(pred, timeout: float) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


def test_fake_edge_to_subscriber_and_liveliness(port: int) -> None:
    frames: queue.Queue[wire.PinFrame] = queue.Queue()
    tokens: queue.Queue[tuple[str, bool]] = queue.Queue()
    with open_session(loopback_config(listen_port=port)) as s:
        s.declare_subscriber(keys.pins("t", "left"),
                             lambda smp: frames.put(wire.decode(smp.payload.to_bytes(), wire.PinFrame)))
        s.liveliness().declare_subscriber(
            keys.all_sensor_tokens("t"),
            lambda smp: tokens.put((str(smp.key_expr), smp.kind == zenoh.SampleKind.PUT)),
            history=True,
        )
        p = _fake(port, "left", duration=2.0)
        try:
            assert tokens.get(timeout=15) == ("inhand/t/sensor/left", True)
            got = [frames.get(timeout=10) for _ in range(20)]
            assert p.wait(timeout=15) == 0
        finally:
            p.kill()
        assert tokens.get(timeout=5) == ("inhand/t/sensor/left", False)
    seqs = [f.seq for f in got]
    assert seqs == sorted(seqs)
    assert all(f.pins.shape == (127, 2) and f.sensor == "left" for f in got)
    assert all(np.isfinite(f.pins).all() for f in got)
    # the pins move: a contact sweeps across the rest layout
    assert np.abs(got[-1].pins - got[0].pins).max() > 0.5


def test_monitor_counts_rate_drops_and_bad_messages(port: int) -> None:
    with open_session(loopback_config(listen_port=port)) as s:
        mon = Monitor(s, "t")
        p = _fake(port, "right", duration=3.0, rate=50.0)
        try:
            assert _wait(lambda: any(r["received"] >= 60 for r in mon.snapshot()), 20)
            # an intruder on the same key: garbage, a future version, and a name mismatch
            with open_session(loopback_config(connect_ports=[port])) as s2:
                pub = s2.declare_publisher(keys.pins("t", "right"))
                time.sleep(0.5)
                pub.put(b"garbage")
                good = wire.PinFrame(rig="t", sensor="left", seq=1, epoch=0, capture_ns=0, width=10,
                                     height=10, pins=np.zeros((1, 2)), seen=np.ones(1, bool))
                pub.put(wire.encode(good))  # claims "left" on the "right" key
                assert _wait(lambda: mon.snapshot()[0]["bad"] >= 2, 5)
            p.wait(timeout=15)
        finally:
            p.kill()
        rows = {r["sensor"]: r for r in mon.snapshot(window_s=2.0)}
        mon.close()
    r = rows["right"]
    assert r["bad"] == 2
    assert r["received"] >= 100
    assert r["drops"] == 0
    assert r["pins"] == 127
    assert 0 < float(r["latency_p50_ms"]) < 100  # same machine, same clock
    assert mon.problems.total == 2


def test_monitor_counts_sequence_gaps(port: int) -> None:
    with open_session(loopback_config(listen_port=port)) as s:
        mon = Monitor(s, "t")
        with open_session(loopback_config(connect_ports=[port])) as s2:
            pub = s2.declare_publisher(keys.pins("t", "x"))
            time.sleep(0.5)
            for seq in (0, 1, 2, 5, 6, 10):
                pub.put(wire.encode(wire.PinFrame(
                    rig="t", sensor="x", seq=seq, epoch=0, capture_ns=time.time_ns(), width=10,
                    height=10, pins=np.zeros((3, 2)), seen=np.ones(3, bool))))
            assert _wait(lambda: bool(mon.snapshot()) and mon.snapshot()[0]["received"] == 6, 5)
        row = mon.snapshot()[0]
        mon.close()
    assert row["drops"] == 2 + 3
