"""Watch every sensor of every rig on the network, or of one rig: rate, one-way latency, drops
and bad messages (like ``ros2 topic hz``).

Without ``--rig`` the monitor discovers rigs and sensors from the network itself: it subscribes
to the pin streams of every rig (``inhand/*/sensor/*/pins``) and to every sensor's liveliness
token (``inhand/*/sensor/*``, with history, so agents already up are listed at once); a rig or
sensor that appears later shows up in the next table, each row naming its rig. With
``--rig NAME`` it watches only that rig's sensors.

Latency is the edge's capture time (its wall clock) to receipt here, so it is only meaningful
when both run on one machine or their clocks are synchronised (chrony/PTP); the column says
so. Drops are gaps in the sequence numbers. Bad messages are payloads that fail strict decoding
or claim another rig or sensor than their key names; each kind is logged once and then counted.

Examples::

    inhand-edge fake --sensor left --connect tcp/127.0.0.1:7447 &   # rig "demo" by default
    inhand-hub monitor --listen tcp/127.0.0.1:7447                  # every rig it hears
    inhand-hub monitor --rig gr2 --listen tcp/127.0.0.1:7447 --duration 10
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import zenoh

from inhand.common import keys, wire
from inhand.common.errors import WireError
from inhand.common.logs import OncePerKind
from inhand.common.session import (
    StopFlag,
    ZenohOptions,
    add_zenoh_arguments,
    make_config,
    open_session,
)

log = logging.getLogger(__name__)


@dataclass
class StreamStats:
    """Running statistics of one sensor's PinFrame stream (mutated under the monitor's lock)."""

    sensor: str
    rig: str = ""
    received: int = 0
    drops: int = 0
    bad: int = 0
    restarts: int = 0
    token_changes: int = 0
    last_seq: int | None = None
    pins: int = 0
    alive: bool | None = None  # None: no liveliness information yet
    arrivals: deque[float] = field(default_factory=lambda: deque(maxlen=4096))  # monotonic s
    latencies_ms: deque[float] = field(default_factory=lambda: deque(maxlen=4096))
    decode_us: deque[float] = field(default_factory=lambda: deque(maxlen=4096))

    def add(self, msg: wire.PinFrame, recv_ns: int, mono: float, decode_us: float) -> None:
        if self.last_seq is not None:
            gap = msg.seq - self.last_seq - 1
            if gap > 0:
                self.drops += gap
            elif msg.seq <= self.last_seq:
                self.restarts += 1  # the agent restarted (sequence went back)
        self.last_seq = msg.seq
        self.received += 1
        self.pins = msg.pins.shape[0]
        self.arrivals.append(mono)
        self.latencies_ms.append((recv_ns - msg.capture_ns) / 1e6)
        self.decode_us.append(decode_us)

    def snapshot(self, window_s: float, now: float) -> dict[str, object]:
        recent = [t for t in self.arrivals if now - t <= window_s]
        lat = np.array(self.latencies_ms) if self.latencies_ms else np.zeros(0)
        dec = np.array(self.decode_us) if self.decode_us else np.zeros(0)
        return {
            "rig": self.rig,
            "sensor": self.sensor,
            "alive": self.alive,
            "received": self.received,
            "rate_hz": (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) > 2 else 0.0,
            "latency_p50_ms": float(np.percentile(lat, 50)) if lat.size else None,
            "latency_p99_ms": float(np.percentile(lat, 99)) if lat.size else None,
            "decode_p50_us": float(np.percentile(dec, 50)) if dec.size else None,
            "drops": self.drops,
            "bad": self.bad,
            "restarts": self.restarts,
            "pins": self.pins,
        }


class Monitor:
    """Subscribes to the pin streams and sensor liveliness tokens of ``rig`` on ``session``,
    or, with ``rig=None``, of every rig: rigs and sensors are then discovered from the keys
    they publish on and the tokens they declare (history included), as they appear.

    The callbacks only decode and count (cheap, never block); :meth:`snapshot` is read from
    another thread. The table is bounded (:attr:`MAX_STREAMS` rows, over all rigs): names
    beyond that, and rig names that are not valid names, are counted in one ``(other)`` row.
    """

    MAX_STREAMS = 64  # a rig has a handful of sensors; names beyond this are strangers
    OTHER = "(other)"

    def __init__(self, session: zenoh.Session, rig: str | None = None) -> None:
        self.rig = None if rig is None else keys.check_name(rig, "rig")
        self._lock = threading.Lock()
        self._streams: dict[tuple[str, str], StreamStats] = {}  # by (rig, sensor)
        self.problems = OncePerKind(log)
        if self.rig is None:
            pins_key, tokens_key = keys.every_rig_pins(), keys.every_rig_sensor_tokens()
        else:
            pins_key, tokens_key = keys.all_pins(self.rig), keys.all_sensor_tokens(self.rig)
        self._subs = [
            session.declare_subscriber(pins_key, self._on_pins),
            session.liveliness().declare_subscriber(tokens_key, self._on_token, history=True),
        ]

    @property
    def streams(self) -> dict[str, StreamStats]:
        """The streams by name: the sensor's when watching one rig, ``rig/sensor`` when
        watching every rig (a copy of the table; the statistics are the live ones)."""
        with self._lock:
            return {self._label(*k): st for k, st in self._streams.items()}

    @property
    def rigs(self) -> list[str]:
        """The rigs seen so far (sensors heard or tokens seen), sorted."""
        with self._lock:
            return sorted({r for r, s in self._streams if (r, s) != (self.OTHER, self.OTHER)})

    def _label(self, rig: str, sensor: str) -> str:
        return sensor if self.rig is not None else f"{rig}/{sensor}"

    def _names(self, key: str) -> tuple[str, str]:
        """(rig, sensor) as the key names them (untrusted chunks)."""
        return keys.rig_sensor_of(key) or (self.rig or "?", "?")

    def _stream(self, rig: str, sensor: str) -> StreamStats:
        k = (rig, sensor)
        st = self._streams.get(k)
        if st is None:
            stranger = self.rig is None and not keys.is_name(rig)  # e.g. a 1,000-character chunk
            if stranger or len(self._streams) >= self.MAX_STREAMS - 1:  # the last row is "(other)"
                k = (self.rig or self.OTHER, self.OTHER)
                st = self._streams.get(k)
                if st is not None:
                    return st
            st = self._streams[k] = StreamStats(k[1], rig=k[0])
        return st

    def _on_pins(self, sample: zenoh.Sample) -> None:
        recv_ns = time.time_ns()
        mono = time.monotonic()
        rig, sensor = self._names(str(sample.key_expr))
        t0 = time.perf_counter()
        try:
            if self.rig is None and not keys.is_name(rig):  # no edge can publish there
                raise WireError("frame on a key whose rig is not a valid name")
            msg = wire.decode(sample.payload.to_bytes(), wire.PinFrame)
            if msg.sensor != sensor or msg.rig != rig:
                raise WireError(f"frame of another rig or sensor: it names {msg.rig}/{msg.sensor}")
        except WireError as exc:
            with self._lock:
                self._stream(rig, sensor).bad += 1
            self.problems(wire.problem_kind(exc), "bad message on %s: %s", str(sample.key_expr), exc)
            return
        dec_us = (time.perf_counter() - t0) * 1e6
        with self._lock:
            self._stream(rig, sensor).add(msg, recv_ns, mono, dec_us)

    def _on_token(self, sample: zenoh.Sample) -> None:
        names = keys.rig_sensor_of(str(sample.key_expr))
        if names is None:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            st = self._stream(*names)
            st.alive = alive
            st.token_changes += 1
            churn = st.sensor == self.OTHER or st.token_changes > 20 or len(self._streams) > 16
            label = self._label(st.rig, st.sensor)
        if churn:  # strangers and flapping tokens: counted in the table, logged once
            self.problems("token churn", "sensor tokens are churning (%s %s)", label, "up" if alive else "gone")
        else:
            log.info("sensor %s %s", label, "up" if alive else "gone")

    def snapshot(self, window_s: float = 2.0) -> list[dict[str, object]]:
        """One row per stream, sorted by rig and sensor; each row names both."""
        now = time.monotonic()
        with self._lock:
            return [self._streams[k].snapshot(window_s, now) for k in sorted(self._streams)]

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._subs.clear()


def format_table(rows: list[dict[str, object]], show_rig: bool = False) -> str:
    """The table printed every interval; ``show_rig`` adds a first column with each row's rig."""
    rig_col = f"{'rig':<12} " if show_rig else ""
    head = (f"{rig_col}{'sensor':<12} {'state':<6} {'rate Hz':>8} {'lat p50':>8} {'lat p99':>8} {'drops':>6} "
            f"{'bad':>5} {'pins':>5} {'recv':>8}")
    lines = [head]

    def ms(v: object) -> str:
        return "-" if v is None else f"{float(v):.2f}"  # type: ignore[arg-type]

    for r in rows:
        state = {True: "up", False: "gone", None: "?"}[r["alive"]]  # type: ignore[index]
        rig = f"{r.get('rig', '')!s:<12} " if show_rig else ""
        lines.append(
            f"{rig}{r['sensor']!s:<12} {state:<6} {float(r['rate_hz']):>8.1f} {ms(r['latency_p50_ms']):>8} "  # type: ignore[arg-type]
            f"{ms(r['latency_p99_ms']):>8} {r['drops']!s:>6} {r['bad']!s:>5} {r['pins']!s:>5} {r['received']!s:>8}"
        )
    if len(lines) == 1:
        lines.append("(no sensors yet)" if not show_rig else
                     "(no sensors yet: no rig heard; check --connect/--listen and that the edges run)")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--rig", default=None,
        help="watch only this rig's sensors (default: every rig seen on the network, "
        "found from the keys its edges publish on and their liveliness tokens)",
    )
    parser.add_argument("--interval", type=float, default=1.0, help="seconds between tables")
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    parser.add_argument("--json", action="store_true", help="print the final figures as one JSON object")
    add_zenoh_arguments(parser)


def main(args: argparse.Namespace) -> int:
    conf = make_config(options=ZenohOptions.from_args(args))
    t_end = None if args.duration is None else time.monotonic() + args.duration
    with StopFlag() as stop, open_session(conf) as session:
        mon = Monitor(session, args.rig)
        if args.rig is None:
            log.info("watching every rig on the network (%s)", keys.every_rig_pins())
        try:
            while not stop.is_set():
                wait = args.interval
                if t_end is not None:
                    wait = min(wait, t_end - time.monotonic())
                    if wait <= 0:
                        break
                stop.wait(wait)
                if not args.json:
                    print(format_table(mon.snapshot(max(2.0, args.interval)), show_rig=args.rig is None),
                          "\n", flush=True)
        finally:
            rows = mon.snapshot(max(2.0, args.interval))
            rigs = mon.rigs
            mon.close()
    if args.json:
        json.dump({"rig": args.rig, "rigs": rigs, "sensors": rows}, sys.stdout)
        print()
    return 0
