"""Publish plausible moving PinFrames without a camera: the "fake edge publisher".

It behaves like an edge agent on the network (liveliness token, epoch stamping, the same keys
and QoS, its reference pins and health on the agent's queryables) but its pins come from a
hexagonal rest layout deformed by a contact that sweeps back and forth, plus detection noise.
Use it to bring up a hub, to test the network, and in tests.

Example::

    inhand-edge fake --rig gr2 --sensor left --pins 331 --rate 120 --duration 10 \\
        --connect tcp/127.0.0.1:7447
"""

from __future__ import annotations

import argparse
import logging
import math
import queue
import threading
import time
from collections.abc import Callable

import numpy as np
import zenoh

from inhand.common import keys, wire
from inhand.common.errors import UsageError, WireError
from inhand.common.session import (
    StopFlag,
    ZenohOptions,
    add_zenoh_arguments,
    make_config,
    open_session,
)

log = logging.getLogger(__name__)


def hex_layout(n: int, pitch_px: float, centre: tuple[float, float]) -> np.ndarray:
    """The first ``n`` points of a hexagonal grid in rings around ``centre``.

    Returns (n, 2) float32 px. 127 and 331 pins fill 6 and 10 complete rings, like TacTips.
    """
    pts = [(0.0, 0.0)]
    ring = 1
    while len(pts) < n:
        # Walk the six edges of ring ``ring`` in axial coordinates.
        q, r = -ring, ring
        for dq, dr in ((1, 0), (1, -1), (0, -1), (-1, 0), (-1, 1), (0, 1)):
            for _ in range(ring):
                pts.append((q, r))
                q, r = q + dq, r + dr
        ring += 1
    axial = np.array(pts[:n], dtype=np.float64)
    x = pitch_px * (axial[:, 0] + axial[:, 1] / 2.0)
    y = pitch_px * (math.sqrt(3) / 2.0) * axial[:, 1]
    return np.stack([x + centre[0], y + centre[1]], axis=1).astype(np.float32)


class FakePins:
    """Rest pins deformed by a bulge whose centre sweeps along x; seeded noise.

    ``frame(t)`` -> (pins (N, 2) float32 px, seen (N,) bool).
    """

    def __init__(self, n: int, width: int = 640, height: int = 480, seed: int = 0,
                 period_s: float = 4.0, noise_px: float = 0.15) -> None:
        pitch = 0.8 * min(width, height) / (2.0 * math.sqrt(max(n, 1) / 3.0) + 1.0)
        self.rest = hex_layout(n, pitch, (width / 2.0, height / 2.0))
        self.pitch = pitch
        self.width, self.height = width, height
        self.period_s = period_s
        self.noise_px = noise_px
        self._rng = np.random.default_rng(seed)

    def frame(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        cx = self.width / 2.0 + 0.25 * self.width * math.sin(2 * math.pi * t / self.period_s)
        c = np.array([cx, self.height / 2.0], dtype=np.float32)
        d = self.rest - c
        r = np.linalg.norm(d, axis=1, keepdims=True) + 1e-6
        w = 2.5 * self.pitch
        bulge = 0.4 * self.pitch * np.exp(-((r / w) ** 2)) * d / r
        pins = self.rest + bulge + self._rng.normal(0.0, self.noise_px, self.rest.shape)
        seen = self._rng.random(len(pins)) > 0.002  # the odd missed detection
        return pins.astype(np.float32), seen


def run_fake(
    session: zenoh.Session,
    rig: str,
    sensor: str,
    n_pins: int,
    rate_hz: float,
    *,
    duration_s: float | None = None,
    stop: threading.Event | StopFlag | None = None,
    width: int = 640,
    height: int = 480,
    seed: int = 0,
) -> int:
    """Publish fake PinFrames until ``duration_s`` passes or ``stop`` is set; returns frames sent."""
    gen = FakePins(n_pins, width, height, seed=seed)
    epoch = [0]

    def on_epoch(sample: zenoh.Sample) -> None:
        try:
            epoch[0] = wire.decode(sample.payload.to_bytes(), wire.Epoch).epoch
        except WireError as exc:
            log.warning("ignoring bad epoch message: %s", exc)

    # queries are answered from the publishing loop between frames (never in Zenoh's callback);
    # a flood of them beyond the queue is dropped
    queries: queue.Queue[tuple[str, zenoh.Query]] = queue.Queue(maxsize=32)

    def on_query(what: str) -> Callable[[zenoh.Query], None]:
        def put(query: zenoh.Query) -> None:
            try:
                queries.put_nowait((what, query))
            except queue.Full:
                query.drop()
        return put

    reference = wire.Reference(rig=rig, sensor=sensor, time_ns=time.time_ns(), width=width, height=height,
                               pins=gen.rest, frames=1)
    token = session.liveliness().declare_token(keys.sensor_token(rig, sensor))
    sub = session.declare_subscriber(keys.hub_epoch(rig), on_epoch)
    served = [session.declare_queryable(keys.reference(rig, sensor), on_query("reference")),
              session.declare_queryable(keys.health(rig, sensor), on_query("health"))]
    pub = session.declare_publisher(
        keys.pins(rig, sensor),
        congestion_control=zenoh.CongestionControl.DROP,
        priority=zenoh.Priority.DATA_HIGH,
        express=True,
    )
    period = 1.0 / rate_hz
    t0 = time.monotonic()
    next_t = t0
    seq = 0
    log.info("fake sensor %s/%s: %d pins at %.1f Hz", rig, sensor, n_pins, rate_hz)
    def answer() -> None:
        while True:
            try:
                what, query = queries.get_nowait()
            except queue.Empty:
                return
            try:
                if what == "reference":
                    query.reply(keys.reference(rig, sensor), wire.encode(reference))
                else:
                    up = time.monotonic() - t0
                    query.reply(keys.health(rig, sensor), wire.encode(wire.SensorHealth(
                        rig=rig, sensor=sensor, time_ns=time.time_ns(), camera="ok",
                        fps=seq / up if up > 0 else 0.0, proc_ms_mean=0.0, proc_ms_p99=0.0,
                        pins_seen=n_pins, pins_total=n_pins, frames=seq, drops=0, uptime_s=up,
                        message="fake edge publisher")))
            except Exception as exc:  # the asker left: nothing to do
                log.debug("fake sensor: could not answer a %s query: %s", what, exc)
            finally:
                query.drop()

    try:
        while not (stop is not None and stop.is_set()):
            answer()
            now = time.monotonic()
            if duration_s is not None and now - t0 >= duration_s:
                break
            if now < next_t:
                time.sleep(min(next_t - now, 0.05))
                continue
            next_t += period
            if next_t < now - 10 * period:  # fell far behind (suspended): do not burst
                next_t = now + period
            pins, seen = gen.frame(now - t0)
            capture_ns = time.time_ns()
            msg = wire.PinFrame(
                rig=rig, sensor=sensor, seq=seq, epoch=epoch[0], capture_ns=capture_ns,
                width=width, height=height, pins=pins, seen=seen,
                detected=int(seen.sum()), proc_us=0, publish_ns=time.time_ns(),
            )
            pub.put(wire.encode(msg))
            seq += 1
    finally:
        for q in served:
            q.undeclare()
        answer()
        pub.undeclare()
        sub.undeclare()
        token.undeclare()
    log.info("fake sensor %s/%s: sent %d frames", rig, sensor, seq)
    return seq


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rig", default="demo", help="rig name (default: demo)")
    parser.add_argument("--sensor", required=True, help="sensor name, e.g. left, right, thumb")
    parser.add_argument("--pins", type=int, default=127, help="pin count (default 127; max 4096)")
    parser.add_argument("--rate", type=float, default=30.0, help="frames per second (default 30)")
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    parser.add_argument("--size", default="640x480", help="image size WxH (default 640x480)")
    parser.add_argument("--seed", type=int, default=0)
    add_zenoh_arguments(parser)


def main(args: argparse.Namespace) -> int:
    keys.check_name(args.rig, "rig")
    keys.check_name(args.sensor, "sensor")
    if not 1 <= args.pins <= wire.MAX_PINS:
        raise UsageError(f"--pins must be 1..{wire.MAX_PINS}, got {args.pins}")
    if not 0.1 <= args.rate <= 2000:
        raise UsageError(f"--rate must be 0.1..2000 Hz, got {args.rate}")
    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise UsageError(f"--size must look like 640x480, got {args.size!r}") from None
    conf = make_config(options=ZenohOptions.from_args(args))
    with StopFlag() as stop, open_session(conf) as session:
        run_fake(session, args.rig, args.sensor, args.pins, args.rate,
                 duration_s=args.duration, stop=stop, width=w, height=h, seed=args.seed)
    return 0
