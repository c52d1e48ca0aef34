"""``inhand-hub monitor`` without ``--rig``: every rig on the network, discovered as it appears.

Real Zenoh on 127.0.0.1: the real programs as separate processes (``inhand-hub monitor`` and
``inhand-edge fake``), and the fake publisher in-process on its own session. Every wait is
bounded; every session is closed; no process is forked after a session is open (the test
process opens none while it starts the programs).
"""

from __future__ import annotations

import argparse
import json
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from inhand.common import keys, wire
from inhand.common.session import loopback_config, open_session
from inhand.edge.fake import run_fake
from inhand.hub import monitor
from inhand.hub.monitor import Monitor
from tests.conftest import stop_process
from tests.gripper_rig import wait_for

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast


REPO = Path(__file__).resolve().parents[2]
ENV = {"PATH": "/usr/bin:/bin", "ZENOH_CONFIG": "", "INHAND_LOG": "INFO"}


def _rows(mon: Monitor) -> dict[tuple[str, str], dict[str, object]]:
    return {(str(r["rig"]), str(r["sensor"])): r for r in mon.snapshot()}


def _program(tool: str, *args: str, **kw: object) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", tool, *args], cwd=REPO, env=ENV, text=True, **kw)



# ----------------------------------------------------------------------------- the real programs
def test_monitor_cli_without_rig_lists_every_rig_of_real_fake_edges(port: int, tmp_path: Path) -> None:
    """A new user's first ``monitor``: no ``--rig``; ``inhand-edge fake`` on its default rig
    (``demo``) and a second one on rig ``gr2`` appear in the table, each row naming its rig,
    up, with a non-zero rate."""
    endpoint = f"tcp/127.0.0.1:{port}"
    err = (tmp_path / "monitor.err").open("w")
    mon = _program("inhand.hub.cli", "monitor", "--listen", endpoint, "--interval", "0.5", "--duration", "90",
                   stdout=subprocess.PIPE, stderr=err)
    lines: queue.Queue[str] = queue.Queue(maxsize=100_000)
    assert mon.stdout is not None
    reader = threading.Thread(target=lambda: [lines.put(ln) for ln in mon.stdout], daemon=True)
    reader.start()
    fakes: list[subprocess.Popen[str]] = []
    latest: dict[tuple[str, str], list[str]] = {}
    try:
        # the monitor's first table: its session is open and listening
        t_end = time.monotonic() + 40
        header = ""
        while not header.startswith("rig") and time.monotonic() < t_end and mon.poll() is None:
            try:
                header = lines.get(timeout=0.5)
            except queue.Empty:
                continue
        assert header.split()[:3] == ["rig", "sensor", "state"], (header, (tmp_path / "monitor.err").read_text())
        for extra in ((), ("--rig", "gr2")):  # the default rig, and a second one at once
            sensor = "right" if extra else "left"
            fakes.append(_program("inhand.edge.cli", "--log-level", "WARNING", "fake", *extra, "--sensor", sensor,
                                  "--pins", "127", "--rate", "40", "--duration", "90", "--connect", endpoint))

        def seen() -> bool:
            return all(k in latest and latest[k][2] == "up" and float(latest[k][3]) > 0
                       for k in (("demo", "left"), ("gr2", "right")))

        t_end = time.monotonic() + 60
        while not seen() and time.monotonic() < t_end and mon.poll() is None:
            try:
                parts = lines.get(timeout=0.5).split()
            except queue.Empty:
                continue
            if len(parts) == 10 and parts[0] != "rig":  # rig sensor state rate p50 p99 drops bad pins recv
                latest[(parts[0], parts[1])] = parts
        assert seen(), (latest, (tmp_path / "monitor.err").read_text())
    finally:
        rcs = [stop_process(f) for f in fakes]
        rc = stop_process(mon)
        err.close()
    log_text = (tmp_path / "monitor.err").read_text()
    assert rc == 0 and rcs == [0, 0], (rc, rcs, log_text)
    assert "Traceback" not in log_text, log_text
    assert "sensor demo/left up" in log_text and "sensor gr2/right up" in log_text, log_text
    for k in (("demo", "left"), ("gr2", "right")):
        row = latest[k]
        assert row[8] == "127" and int(row[9]) > 0 and row[7] == "0", row  # pins, received, no bad


def test_monitor_main_without_rig_prints_each_sensor_with_its_rig_as_json(
        port: int, capsys: pytest.CaptureFixture[str]) -> None:
    """``inhand-hub monitor --json`` in-process, no ``--rig``, against the fake publisher on its
    default rig: the figures name the rig of each sensor."""
    stop = threading.Event()
    with open_session(loopback_config(listen_port=port)) as edge:
        t = threading.Thread(target=run_fake, args=(edge, "demo", "left", 61, 50.0),
                             kwargs={"duration_s": 60.0, "stop": stop}, daemon=True)
        t.start()
        try:
            parser = argparse.ArgumentParser()
            monitor.add_arguments(parser)
            args = parser.parse_args(["--connect", f"tcp/127.0.0.1:{port}", "--duration", "4",
                                      "--interval", "0.5", "--json"])
            assert args.rig is None
            assert monitor.main(args) == 0
        finally:
            stop.set()
            t.join(10)
    assert not t.is_alive()
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["rig"] is None and out["rigs"] == ["demo"]
    rows = {(r["rig"], r["sensor"]): r for r in out["sensors"]}
    assert list(rows) == [("demo", "left")], rows
    r = rows[("demo", "left")]
    assert r["alive"] is True and r["rate_hz"] > 0 and r["received"] > 10 and r["pins"] == 61, r
    assert r["bad"] == 0 and r["drops"] == 0, r


# ----------------------------------------------------------------------------- the Monitor class
def test_monitor_of_every_rig_finds_rigs_as_they_appear_and_counts_bad_messages_per_rig(port: int) -> None:
    stops: list[threading.Event] = []
    threads: list[threading.Thread] = []

    def fake(session, rig: str, sensor: str) -> None:
        ev = threading.Event()
        th = threading.Thread(target=run_fake, args=(session, rig, sensor, 31, 50.0),
                              kwargs={"duration_s": 60.0, "stop": ev}, daemon=True)
        stops.append(ev)
        threads.append(th)
        th.start()

    with open_session(loopback_config(listen_port=port)) as hub, \
            open_session(loopback_config(connect_ports=[port])) as edge:
        every = Monitor(hub)
        only_a = Monitor(hub, "a")
        mons = [every, only_a]
        try:
            assert every.snapshot() == [] and every.rigs == []
            fake(edge, "a", "left")
            assert wait_for(lambda: int(_rows(every).get(("a", "left"), {}).get("received", 0)) >= 20, 20)
            assert ("b", "right") not in _rows(every)
            fake(edge, "b", "right")  # a rig that appears later
            assert wait_for(lambda: int(_rows(every).get(("b", "right"), {}).get("received", 0)) >= 20, 20)
            # a monitor started after both are up lists them from the liveliness history
            late = Monitor(hub)
            mons.append(late)
            assert wait_for(lambda: {k: r["alive"] for k, r in _rows(late).items()}
                         == {("a", "left"): True, ("b", "right"): True}, 10)
            # bad input on rig b's key, and on a key whose rig is not a valid name
            pub = edge.declare_publisher(keys.pins("b", "right"))
            pub.put(b"garbage")
            pub.put(wire.encode(wire.PinFrame(rig="a", sensor="right", seq=1, epoch=0, capture_ns=0,
                                              width=10, height=10, pins=np.zeros((1, 2)),
                                              seen=np.ones(1, bool))))  # claims rig a on b's key
            edge.put(f"inhand/{'r' * 80}/sensor/x/pins", b"junk")
            assert wait_for(lambda: _rows(every).get(("b", "right"), {}).get("bad") == 2
                         and _rows(every).get((Monitor.OTHER, Monitor.OTHER), {}).get("bad") == 1, 10)
            rows = _rows(every)  # while both fakes still publish: rates are current
            a_rows = _rows(only_a)
            a_streams = only_a.streams
            streams = every.streams
            rigs = every.rigs
            pub.undeclare()
        finally:
            for ev in stops:
                ev.set()
            for th in threads:
                th.join(10)
            for m in mons:
                m.close()
    assert not any(th.is_alive() for th in threads)
    assert rigs == ["a", "b"]
    assert set(streams) == {"a/left", "b/right", "(other)/(other)"}
    for k in (("a", "left"), ("b", "right")):
        r = rows[k]
        assert r["alive"] is True and float(r["rate_hz"]) > 0 and r["pins"] == 31 and r["drops"] == 0, r
    assert rows[("a", "left")]["bad"] == 0
    assert every.problems.total == 3
    # with a rig, only that rig, keyed by sensor as before
    assert list(a_rows) == [("a", "left")] and list(a_streams) == ["left"]
    assert a_rows[("a", "left")]["bad"] == 0 and only_a.problems.total == 0


def test_monitor_format_table_names_the_rig_only_when_watching_every_rig() -> None:
    row = {"rig": "demo", "sensor": "left", "alive": True, "received": 10, "rate_hz": 30.0,
           "latency_p50_ms": 0.5, "latency_p99_ms": 1.0, "decode_p50_us": 5.0, "drops": 0, "bad": 0,
           "restarts": 0, "pins": 127}
    every = monitor.format_table([row], show_rig=True).splitlines()
    assert every[0].split()[:2] == ["rig", "sensor"] and every[1].split()[:3] == ["demo", "left", "up"]
    one = monitor.format_table([row]).splitlines()
    assert one[0].split()[0] == "sensor" and one[1].split()[:2] == ["left", "up"]
    assert "no rig heard" in monitor.format_table([], show_rig=True)


def test_monitor_help_says_rig_is_optional() -> None:
    parser = argparse.ArgumentParser()
    monitor.add_arguments(parser)
    assert parser.parse_args([]).rig is None
    assert parser.parse_args(["--rig", "gr2"]).rig == "gr2"
    assert "every rig" in parser.format_help()


def test_monitor_reads_rig_and_sensor_off_keys_by_position() -> None:
    assert keys.every_rig_pins() == "inhand/*/sensor/*/pins"
    assert keys.every_rig_sensor_tokens() == "inhand/*/sensor/*"
    assert keys.rig_sensor_of(keys.pins("gr2", "left")) == ("gr2", "left")
    assert keys.rig_sensor_of(keys.sensor_token("m2", "thumb")) == ("m2", "thumb")
    assert keys.rig_sensor_of("inhand/sensor/sensor/left/pins") == ("sensor", "left")  # a rig named "sensor"
    assert keys.rig_sensor_of("inhand/gr2/hub/epoch") is None
    assert keys.rig_sensor_of("other/gr2/sensor/left") is None
    assert keys.is_name("gr2") and not keys.is_name("r" * 65) and not keys.is_name("a b")
