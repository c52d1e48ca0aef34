"""The live view under full load: what it costs the hub's stream, and a viewer that never reads.

Two ``inhand-edge fake`` processes (rig gr2, left and right, ``--pins`` pins at ``--rate`` Hz:
331 at 120 by default) publish on real Zenoh over 127.0.0.1, and a hub-like subscriber runs in
a process of its own (this module with ``--listener``: it hears every frame of the rig, as
:class:`inhand.hub.fusion.SensorFusion` does, and reports each half second how many it heard and
their one-way latencies). All three start before this process opens its session. Then, in
``--rounds`` alternated pairs of phases, each ``--seconds`` long: the **baseline**, nothing else
listens; **with the view**: this process runs the view (:class:`inhand.hub.view.state.ViewState`,
its pump and HTTP server) with one SSE client that reads and one raw socket client that asks for
the stream and never reads. The hub listener's figures are pooled per kind of phase.

Figures: the hub's frames heard per second and its latency p50/p99 in each kind of phase and
their ratio (what the view's subscription costs the hub's stream); the view's callback time per
frame (decode + checks + keep the newest, in the Zenoh thread) beside the monitor's
(:class:`inhand.hub.monitor.Monitor`, the tool that already runs beside a hub) timed in
interleaved rounds on the same payloads in this process; the pump's time per tick; frames per
second per sensor the reading client got; the stalled client's pending bytes and this
process's resident memory growth over a phase.

    .venv/bin/python -m bench.view [--seconds 5] [--rounds 2] [--pins 331] [--rate 120]

Prints a table; the last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from inhand.common import keys, wire
from inhand.common.config import ZenohSection
from inhand.common.session import StopFlag, free_loopback_port, loopback_config, make_config, open_session
from inhand.edge.fake import FakePins
from inhand.hub.monitor import Monitor
from inhand.hub.view.clients import Viewers
from inhand.hub.view.pump import Pump
from inhand.hub.view.server import ViewServer
from inhand.hub.view.state import ViewState

REPO = Path(__file__).resolve().parents[1]
RIG = "gr2"
SENSORS = ("left", "right")


def rss_kb() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


class HubListener:
    """Counts every frame of the rig and its one-way latency, as the hub's fusion hears them."""

    def __init__(self, session: zenoh.Session) -> None:
        self.lock = threading.Lock()
        self.n = 0
        self.lat_ms: list[float] = []
        self.sub = session.declare_subscriber(keys.all_pins(RIG), self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        msg = wire.decode(sample.payload.to_bytes(), wire.PinFrame)
        with self.lock:
            self.n += 1
            self.lat_ms.append((now - msg.capture_ns) / 1e6)

    def take(self) -> tuple[int, list[float]]:
        with self.lock:
            n, lat = self.n, self.lat_ms
            self.n, self.lat_ms = 0, []
        return n, lat


class _Sample:
    """What a pin callback reads of a Zenoh sample (to time callbacks on the same payloads)."""

    def __init__(self, key: str, data: bytes) -> None:
        self.key_expr = key
        self._data = data
        self.payload = self

    def to_bytes(self) -> bytes:
        return self._data


def callback_costs(session: zenoh.Session, n_pins: int, n: int = 2000) -> dict[str, float]:
    """µs per frame of the view's pin callback and of the monitor's, on the same payloads."""
    gen = FakePins(n_pins)
    payloads = []
    for i in range(64):
        pins, seen = gen.frame(i / 120)
        payloads.append(wire.encode(wire.PinFrame(rig=RIG, sensor="left", seq=i, epoch=0, capture_ns=time.time_ns(),
                                                  width=640, height=480, pins=pins, seen=seen)))
    samples = [_Sample(keys.pins(RIG, "left"), p) for p in payloads]
    view = ViewState(session, "benchcost", poll_s=3600)  # another rig: its subscriptions hear nothing
    view.rig = RIG  # the callback checks frames against this name
    mon = Monitor(session, "benchcost")
    mon.rig = RIG
    fns = {"view": view._on_pins, "monitor": mon._on_pins}
    out = {name: float("inf") for name in fns}
    try:
        for s in samples[:16]:  # warm up
            for fn in fns.values():
                fn(s)  # type: ignore[arg-type]
        # interleaved rounds, best of each: the edges' threads in this process load both alike
        for _ in range(10):
            for name, fn in fns.items():
                t0 = time.perf_counter()
                for i in range(n // 10):
                    fn(samples[i % len(samples)])  # type: ignore[arg-type]
                out[name] = min(out[name], (time.perf_counter() - t0) / (n // 10) * 1e6)
    finally:
        view.close()
        mon.close()
    return out


def _pct(v: list[float], q: float) -> float:
    return float(np.percentile(v, q)) if v else float("nan")


def listener_main(endpoint: str) -> int:
    """``--listener``: the hub-like subscriber; one JSON line per half second until SIGTERM."""
    conf = make_config(ZenohSection(mode="peer", connect=(endpoint,)), env={})
    with StopFlag() as stop, open_session(conf) as session:
        hub = HubListener(session)
        while not stop.wait(0.5):
            n, lat = hub.take()
            print(json.dumps({"t": time.time(), "n": n, "lat": [round(x, 3) for x in lat]}), flush=True)
        hub.sub.undeclare()
    return 0


def pooled(lines: list[dict[str, Any]], spans: list[tuple[float, float]]) -> dict[str, float]:
    """The listener's half-second reports that ended inside one of ``spans``, pooled."""
    inside = [ln for ln in lines if any(t0 + 0.5 <= ln["t"] <= t1 for t0, t1 in spans)]
    lat = [x for ln in inside for x in ln["lat"]]
    return {"hub_fps": sum(ln["n"] for ln in inside) / max(1e-9, 0.5 * len(inside)),
            "lat_p50_ms": _pct(lat, 50), "lat_p99_ms": _pct(lat, 99), "reports": len(inside)}


def sse_counter(port: int, counts: dict[str, int], stop: threading.Event) -> None:
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        s.sendall(b"GET /events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        f = s.makefile("rb")
        while not stop.is_set():
            try:
                line = f.readline()
            except OSError:
                return
            if not line:
                return
            if line.startswith(b"event: frame"):
                counts["frame"] = counts.get("frame", 0) + 1


def view_phase(session: zenoh.Session, seconds: float) -> tuple[tuple[float, float], dict[str, Any]]:
    """One phase with the view attached: a reading SSE client and a raw one that never reads."""
    state = ViewState(session, RIG, poll_s=1.0)
    viewers = Viewers()
    pump = Pump(state, viewers, fps=20).start()
    server = ViewServer(("127.0.0.1", 0), viewers, lambda: {}, rig=RIG, socket_timeout_s=1e6)  # never drop
    http = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True)
    http.start()
    counts: dict[str, int] = {}
    reader_stop = threading.Event()
    reader = threading.Thread(target=sse_counter, args=(server.server_address[1], counts, reader_stop), daemon=True)
    reader.start()
    stalled = socket.create_connection(("127.0.0.1", server.server_address[1]), timeout=5)
    stalled.sendall(b"GET /events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
    try:
        time.sleep(1.0)
        rss0, frames0, busy0, ticks0 = rss_kb(), counts.get("frame", 0), pump.busy_s, pump.ticks
        view0 = sum(state.frame_count(s) for s in SENSORS)
        peak = 0
        t0 = time.time()
        m0 = time.monotonic()
        while time.monotonic() - m0 < seconds:
            peak = max([peak] + [s["pending_bytes"] for s in viewers.stats()])
            time.sleep(0.05)
        t1 = time.time()
        dt = time.monotonic() - m0
        got = {"page_fps_per_sensor": (counts.get("frame", 0) - frames0) / dt / len(SENSORS),
               "view_heard_fps": (sum(state.frame_count(s) for s in SENSORS) - view0) / dt,
               "pump_ms_per_tick": (pump.busy_s - busy0) / max(1, pump.ticks - ticks0) * 1e3,
               "stalled_pending_bytes_peak": peak, "rss_growth_kb": rss_kb() - rss0,
               "viewers": viewers.count()}
    finally:
        reader_stop.set()
        stalled.close()
        server.stop()
        pump.stop()
        state.close()
    return (t0, t1), got


def _spawn(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", *args], cwd=REPO, text=True, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, env={**os.environ, "ZENOH_CONFIG": ""})


def _stop(p: subprocess.Popen[str]) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


def run(seconds: float, n_pins: int, rate: float, rounds: int) -> dict[str, Any]:
    port = free_loopback_port()
    ep = f"tcp/127.0.0.1:{port}"
    duration = str(rounds * (2 * seconds + 3) + 30)
    fake = ("inhand.edge.cli", "--log-level", "WARNING", "fake", "--rig", RIG, "--pins", str(n_pins),
            "--rate", str(rate), "--duration", duration)
    # every process before this one opens a session (no fork after one is open)
    procs = [_spawn(*fake, "--sensor", "left", "--listen", ep),
             _spawn(*fake, "--sensor", "right", "--seed", "1", "--connect", ep),
             _spawn("bench.view", "--listener", ep)]
    lines: list[dict[str, Any]] = []
    listener = procs[2]
    assert listener.stdout is not None
    out = listener.stdout
    threading.Thread(target=lambda: [lines.append(json.loads(ln)) for ln in out], daemon=True).start()
    base_spans: list[tuple[float, float]] = []
    view_spans: list[tuple[float, float]] = []
    gots: list[dict[str, Any]] = []
    try:
        t_end = time.monotonic() + 30
        while not (lines and lines[-1]["n"] > 0.4 * rate) and time.monotonic() < t_end:
            time.sleep(0.2)  # the streams reach the listener
        with open_session(loopback_config(connect_ports=[port])) as view_s:
            costs = callback_costs(view_s, n_pins)
            for _ in range(rounds):  # alternated, so that a neighbour's load hits both alike
                t0 = time.time()
                time.sleep(seconds)
                base_spans.append((t0, time.time()))
                span, got = view_phase(view_s, seconds)
                view_spans.append(span)
                gots.append(got)
        time.sleep(1.0)  # the listener's last report of the last phase
    finally:
        for p in procs:
            _stop(p)
    worst = {k: (min if k in ("page_fps_per_sensor", "view_heard_fps") else max)(g[k] for g in gots)
             for k in gots[0]}
    return {"baseline": pooled(lines, base_spans), "with_view": pooled(lines, view_spans), "callback_us": costs,
            **worst}


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--pins", type=int, default=331)
    p.add_argument("--rate", type=float, default=120.0)
    p.add_argument("--rounds", type=int, default=2, help="baseline / with-view phase pairs")
    p.add_argument("--listener", metavar="ENDPOINT", help=argparse.SUPPRESS)  # the hub-like subscriber process
    a = p.parse_args(argv)
    if a.listener:
        return listener_main(a.listener)
    r = run(a.seconds, a.pins, a.rate, a.rounds)
    b, w, c = r["baseline"], r["with_view"], r["callback_us"]
    print(f"2 sensors x {a.pins} pins x {a.rate:g} Hz; {a.rounds} x {a.seconds:g} s per kind of phase, alternated; "
          "the hub listener, the edges and the view in separate processes")
    print(f"{'':<28} {'baseline':>10} {'with view':>10} {'ratio':>7}")
    for k, label in (("hub_fps", "hub frames/s heard"), ("lat_p50_ms", "hub latency p50 ms"),
                     ("lat_p99_ms", "hub latency p99 ms")):
        print(f"{label:<28} {b[k]:>10.2f} {w[k]:>10.2f} {w[k] / b[k]:>7.2f}")
    print(f"{'callback us/frame':<28} {c['monitor']:>10.1f} {c['view']:>10.1f} {c['view'] / c['monitor']:>7.2f}"
          "   (baseline: the monitor's callback)")
    print(f"view heard {r['view_heard_fps']:.1f} frames/s; page got {r['page_fps_per_sensor']:.1f} "
          f"frames/s per sensor; pump {r['pump_ms_per_tick']:.2f} ms per tick (worst of the rounds)")
    print(f"stalled raw client: peak pending {r['stalled_pending_bytes_peak']} bytes (bound {Viewers().max_bytes}); "
          f"RSS growth over a phase {r['rss_growth_kb']} kB; viewers at the end {r['viewers']}")
    out = {"bench": "view", "pins": a.pins, "rate_hz": a.rate, "seconds": a.seconds, "rounds": a.rounds, **r,
           "hub_fps_ratio": w["hub_fps"] / b["hub_fps"], "hub_p50_ratio": w["lat_p50_ms"] / b["lat_p50_ms"],
           "hub_p99_ratio": w["lat_p99_ms"] / b["lat_p99_ms"], "callback_ratio_to_monitor": c["view"] / c["monitor"]}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
