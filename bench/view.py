"""The live view under full load: what it costs the hub's stream, and a viewer that never reads.

Two fake edges (rig gr2, left and right, ``--pins`` pins at ``--rate`` Hz: 331 at 120 by default)
publish on real Zenoh over 127.0.0.1 from one session. A hub-like subscriber (its own session,
counting every frame and its latency, as :class:`inhand.hub.fusion.SensorFusion` hears them)
runs throughout. Phase 1, the **baseline**: nothing else listens. Phase 2: the view
(:class:`inhand.hub.view.state.ViewState`, its pump and HTTP server, on a third session) is
added, with one SSE client that reads and one raw socket client that asks for the stream and
never reads. Same process, same machine; ``--rounds`` pairs of phases, alternated, each
``--seconds`` long; latencies pooled per kind of phase.

Figures: the hub's frames heard per second and its latency p50/p99 in each phase (their ratio:
what the view's subscription costs the hub's stream); the view's callback time per frame
(decode + checks + keep the newest, in the Zenoh thread) beside the monitor's own callback
(:class:`inhand.hub.monitor.Monitor`, the tool that already runs beside a hub) timed on the same
payloads in interleaved rounds; the pump's time per tick; frames per second per sensor the reading client got; the
stalled client's pending bytes and the process's resident memory over the phase.

    .venv/bin/python -m bench.view [--seconds 5] [--pins 331] [--rate 120]

Prints a table; the last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import zenoh

from inhand.common import keys, wire
from inhand.common.session import free_loopback_port, loopback_config, open_session
from inhand.edge.fake import FakePins, run_fake
from inhand.hub.monitor import Monitor
from inhand.hub.view.clients import Viewers
from inhand.hub.view.pump import Pump
from inhand.hub.view.server import ViewServer
from inhand.hub.view.state import ViewState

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


def phase(hub: HubListener, seconds: float) -> tuple[int, float, list[float]]:
    """(frames the hub heard, seconds, their latencies ms) over one phase."""
    hub.take()
    t0 = time.monotonic()
    time.sleep(seconds)
    n, lat = hub.take()
    return n, time.monotonic() - t0, lat


def pooled(phases: list[tuple[int, float, list[float]]]) -> dict[str, float]:
    lat = [x for _, _, v in phases for x in v]
    return {"hub_fps": sum(n for n, _, _ in phases) / sum(dt for _, dt, _ in phases),
            "lat_p50_ms": _pct(lat, 50), "lat_p99_ms": _pct(lat, 99)}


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


def view_phase(hub: HubListener, session: zenoh.Session, seconds: float
               ) -> tuple[tuple[int, float, list[float]], dict[str, Any]]:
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
        peak = [0]
        sampler_stop = threading.Event()

        def sample() -> None:
            while not sampler_stop.wait(0.05):
                peak[0] = max([peak[0]] + [s["pending_bytes"] for s in viewers.stats()])

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        ph = phase(hub, seconds)
        dt = ph[1]
        sampler_stop.set()
        sampler.join(2)
        got = {"page_fps_per_sensor": (counts.get("frame", 0) - frames0) / dt / len(SENSORS),
               "view_heard_fps": (sum(state.frame_count(s) for s in SENSORS) - view0) / dt,
               "pump_ms_per_tick": (pump.busy_s - busy0) / max(1, pump.ticks - ticks0) * 1e3,
               "stalled_pending_bytes_peak": peak[0], "rss_growth_kb": rss_kb() - rss0,
               "viewers": viewers.count()}
    finally:
        reader_stop.set()
        stalled.close()
        server.stop()
        pump.stop()
        state.close()
    return ph, got


def run(seconds: float, n_pins: int, rate: float, rounds: int) -> dict[str, Any]:
    port = free_loopback_port()
    stop = threading.Event()
    with open_session(loopback_config(listen_port=port)) as edge, \
            open_session(loopback_config(connect_ports=[port])) as hub_s, \
            open_session(loopback_config(connect_ports=[port])) as view_s:
        fakes = [threading.Thread(target=run_fake, args=(edge, RIG, s, n_pins, rate),
                                  kwargs={"duration_s": rounds * (2 * seconds + 4) + 60, "stop": stop, "seed": i},
                                  daemon=True)
                 for i, s in enumerate(SENSORS)]
        for t in fakes:
            t.start()
        hub = HubListener(hub_s)
        base: list[tuple[int, float, list[float]]] = []
        with_view: list[tuple[int, float, list[float]]] = []
        gots: list[dict[str, Any]] = []
        try:
            time.sleep(1.0)  # the streams are up
            costs = callback_costs(view_s, n_pins)
            for _ in range(rounds):  # alternated, so that a neighbour's load hits both alike
                base.append(phase(hub, seconds))
                ph, got = view_phase(hub, view_s, seconds)
                with_view.append(ph)
                gots.append(got)
        finally:
            stop.set()
            for t in fakes:
                t.join(10)
            hub.sub.undeclare()
    worst = {k: (max if k != "page_fps_per_sensor" and k != "view_heard_fps" else min)(g[k] for g in gots)
             for k in gots[0]}
    return {"baseline": pooled(base), "with_view": pooled(with_view), "callback_us": costs, **worst}


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--pins", type=int, default=331)
    p.add_argument("--rate", type=float, default=120.0)
    p.add_argument("--rounds", type=int, default=2, help="baseline / with-view phase pairs")
    a = p.parse_args(argv)
    r = run(a.seconds, a.pins, a.rate, a.rounds)
    b, w, c = r["baseline"], r["with_view"], r["callback_us"]
    print(f"2 sensors x {a.pins} pins x {a.rate:g} Hz, {a.rounds} x {a.seconds:g} s per phase, alternated; "
          "the view in this process (worst case: it shares the hub listener's interpreter)")
    print(f"{'':<28} {'baseline':>10} {'with view':>10} {'ratio':>7}")
    for k, label in (("hub_fps", "hub frames/s heard"), ("lat_p50_ms", "hub latency p50 ms"),
                     ("lat_p99_ms", "hub latency p99 ms")):
        print(f"{label:<28} {b[k]:>10.2f} {w[k]:>10.2f} {w[k] / b[k]:>7.2f}")
    print(f"{'callback us/frame':<28} {c['monitor']:>10.1f} {c['view']:>10.1f} {c['view'] / c['monitor']:>7.2f}"
          "   (baseline: the monitor's callback)")
    print(f"view heard {r['view_heard_fps']:.1f} frames/s; page got {r['page_fps_per_sensor']:.1f} "
          f"frames/s per sensor; pump {r['pump_ms_per_tick']:.2f} ms per tick")
    print("(worst of the rounds)")
    print(f"stalled raw client: peak pending {r['stalled_pending_bytes_peak']} bytes (bound {Viewers().max_bytes}); "
          f"RSS growth over the phase {r['rss_growth_kb']} kB; viewers at the end {r['viewers']}")
    out = {"bench": "view", "pins": a.pins, "rate_hz": a.rate, "seconds": a.seconds, "rounds": a.rounds, **r,
           "hub_fps_ratio": w["hub_fps"] / b["hub_fps"], "hub_p99_ratio": w["lat_p99_ms"] / b["lat_p99_ms"],
           "callback_ratio_to_monitor": c["view"] / c["monitor"]}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
