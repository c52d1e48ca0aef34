"""Transport benchmark: two edge processes -> one hub process over tcp on 127.0.0.1.

Each edge publishes 331-pin PinFrames at 120 Hz for a bounded time (the real fake edge,
``inhand-edge fake``); the hub (this process) receives them over Zenoh and records one-way
latency (edge capture clock to hub receipt; same machine, same clock), loss and decode time.
As the floor, the same frames are then sent by two processes over plain TCP sockets
(length-prefixed) to a server here, measured the same way, in the same run.

    .venv/bin/python -m bench.transport [--seconds 10] [--rate 120] [--pins 331]

The last line is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from inhand.common import keys, wire
from inhand.common.session import free_loopback_port, loopback_config, open_session
from inhand.edge.fake import FakePins

REPO = Path(__file__).resolve().parents[1]


class Recorder:
    """Latency, decode time and per-sensor sequence accounting (thread-safe)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.lat_ms: list[float] = []
        self.dec_us: list[float] = []
        self.seqs: dict[str, list[int]] = {}
        self.bad = 0

    def add(self, payload: bytes, recv_ns: int) -> None:
        t0 = time.perf_counter_ns()
        try:
            msg = wire.decode(payload, wire.PinFrame)
        except wire.WireError:
            with self.lock:
                self.bad += 1
            return
        dec = (time.perf_counter_ns() - t0) / 1e3
        with self.lock:
            self.lat_ms.append((recv_ns - msg.capture_ns) / 1e6)
            self.dec_us.append(dec)
            self.seqs.setdefault(msg.sensor, []).append(msg.seq)

    def figures(self, sent: dict[str, int]) -> dict[str, float]:
        lat = np.array(self.lat_ms)
        dec = np.array(self.dec_us)
        received = sum(len(v) for v in self.seqs.values())
        expected = sum(sent.values())
        return {
            "received": received,
            "sent": expected,
            "loss_pct": 100.0 * (1 - received / expected) if expected else float("nan"),
            "latency_p50_ms": float(np.percentile(lat, 50)) if lat.size else float("nan"),
            "latency_p99_ms": float(np.percentile(lat, 99)) if lat.size else float("nan"),
            "decode_p50_us": float(np.percentile(dec, 50)) if dec.size else float("nan"),
            "decode_p99_us": float(np.percentile(dec, 99)) if dec.size else float("nan"),
            "bad": self.bad,
        }


def run_zenoh(seconds: float, rate: float, pins: int) -> dict[str, float]:
    port = free_loopback_port()
    rec = Recorder()
    env = {**os.environ, "ZENOH_CONFIG": "", "INHAND_LOG": "WARNING"}
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "inhand.edge.cli", "fake", "--rig", "bench", "--sensor", name,
             "--pins", str(pins), "--rate", str(rate), "--duration", str(seconds), "--seed", str(i),
             "--connect", f"tcp/127.0.0.1:{port}"],
            cwd=REPO, env=env, stderr=subprocess.PIPE, text=True,
        )
        for i, name in enumerate(("left", "right"))
    ]
    with open_session(loopback_config(listen_port=port)) as s:
        s.declare_subscriber(keys.all_pins("bench"),
                             lambda smp: rec.add(smp.payload.to_bytes(), time.time_ns()))
        for p in procs:
            p.wait(timeout=seconds + 60)
        time.sleep(0.3)  # let the last frames arrive
    # The fake logs nothing at WARNING; the number sent is the last sequence number + 1 for a
    # clean run, but frames sent before the subscription existed are not "lost": count from
    # the first sequence number received.
    sent = {k: max(v) - min(v) + 1 for k, v in rec.seqs.items()}
    return rec.figures(sent)


def tcp_sender(port: int, name: str, seconds: float, rate: float, pins: int, seed: int) -> None:
    gen = FakePins(pins, seed=seed)
    sock = socket.create_connection(("127.0.0.1", port))
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    period, t0 = 1.0 / rate, time.monotonic()
    nxt, seq = t0, 0
    while time.monotonic() - t0 < seconds:
        now = time.monotonic()
        if now < nxt:
            time.sleep(nxt - now)
            continue
        nxt += period
        p, seen = gen.frame(now - t0)
        msg = wire.PinFrame(rig="bench", sensor=name, seq=seq, epoch=0, capture_ns=time.time_ns(),
                            width=640, height=480, pins=p, seen=seen)
        data = wire.encode(msg)
        sock.sendall(struct.pack("<I", len(data)) + data)
        seq += 1
    sock.close()


def _recv_exact(conn: socket.socket, n: int) -> bytes | None:
    buf = bytearray()
    while len(buf) < n:
        chunk = conn.recv(n - len(buf))
        if not chunk:
            return None
        buf += chunk
    return bytes(buf)


def run_tcp(seconds: float, rate: float, pins: int) -> dict[str, float]:
    rec = Recorder()
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    port = srv.getsockname()[1]

    def serve(conn: socket.socket) -> None:
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        while True:
            head = _recv_exact(conn, 4)
            if head is None:
                break
            body = _recv_exact(conn, struct.unpack("<I", head)[0])
            if body is None:
                break
            rec.add(body, time.time_ns())
        conn.close()

    procs = [
        subprocess.Popen([sys.executable, __file__, "--tcp-sender", str(port), name, str(seconds),
                          str(rate), str(pins), str(i)], cwd=REPO)
        for i, name in enumerate(("left", "right"))
    ]
    threads = []
    srv.settimeout(30)
    for _ in procs:
        conn, _addr = srv.accept()
        t = threading.Thread(target=serve, args=(conn,), daemon=True)
        t.start()
        threads.append(t)
    for p in procs:
        p.wait(timeout=seconds + 60)
    for t in threads:
        t.join(timeout=10)
    srv.close()
    sent = {k: max(v) + 1 for k, v in rec.seqs.items()}
    return rec.figures(sent)


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--tcp-sender":
        port, name, seconds, rate, pins, seed = sys.argv[2:8]
        tcp_sender(int(port), name, float(seconds), float(rate), int(pins), int(seed))
        return
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=120.0)
    ap.add_argument("--pins", type=int, default=331)
    a = ap.parse_args()
    print(f"transport: 2 edges x {a.pins} pins x {a.rate:.0f} Hz for {a.seconds:.0f} s, tcp 127.0.0.1")
    z = run_zenoh(a.seconds, a.rate, a.pins)
    t = run_tcp(a.seconds, a.rate, a.pins)
    for name, f in (("zenoh", z), ("plain tcp (floor)", t)):
        print(f"{name:>18}: recv {f['received']:.0f}/{f['sent']:.0f}  loss {f['loss_pct']:.2f} %  "
              f"latency p50 {f['latency_p50_ms']:.3f} ms p99 {f['latency_p99_ms']:.3f} ms  "
              f"decode p50 {f['decode_p50_us']:.1f} us p99 {f['decode_p99_us']:.1f} us")
    ratio = z["latency_p50_ms"] / t["latency_p50_ms"] if t["latency_p50_ms"] > 0 else float("nan")
    print(f"zenoh / tcp p50 latency ratio: {ratio:.2f}")
    print(json.dumps({"bench": "transport", "pins": a.pins, "rate_hz": a.rate, "seconds": a.seconds,
                      "zenoh": z, "tcp": t, "latency_p50_ratio_zenoh_over_tcp": ratio}))


if __name__ == "__main__":
    main()
