"""The active loop's latency and rate on the twin: last frame in -> servo command out.

One M2 (or GR2) rig on the digital twin (:class:`inhand.twin.rig.TwinRig`: the twin and the edge
agents as separate processes, real Zenoh on 127.0.0.1, the real gripper driver on
dynamixel-sdk over the emulated bus). This process is the hub: it collects one training set
of K frames per class, trains the papers' method, then runs the real loop
(:func:`inhand.hub.manipulation.loop.manipulate` on :class:`inhand.hub.manipulation.online.RigEnvironment`)
along a zig-zag that commands a move at every decision. Instrumented:

- *frame in*: when the last frame a decision uses (the K-th of its epoch, of the last sensor)
  arrived in this process (a second subscriber on the pins keys of the same session);
- *decision*: when ``manipulate`` has the command (its ``on_move`` callback);
- *command written*: when the SYNC_WRITE of Goal Position returned (a ServoBus subclass).

Baselines measured in the same run: the camera-rate limit ``K / fps + settle`` and what it
gives when the hub only senses (epoch -> K frames, no move), a move alone (step +-2,
settled, no sensing), and the two back to back (the rate a loop that senses only after the
move settled can reach). Clock: this machine's monotonic clock; the twin's camera runs in real
time at its configured fps. The moves include the servo's travel and settle on the emulated
bus. Ends with one JSON line.

    .venv/bin/python -m bench.loop [--hand m2] [--frames 5] [--moves 40]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import tempfile
import threading
import time
import tomllib
from collections import defaultdict
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from inhand.common import keys, wire
from inhand.common.session import open_session
from inhand.hub.collect import collect_set, observe
from inhand.hub.config import HubConfig, load_hub_config, load_rig_gripper
from inhand.hub.dynamixel.bus import ServoBus
from inhand.hub.hands.gr2 import Gr2Gripper
from inhand.hub.hands.m2 import M2Gripper
from inhand.hub.manipulation.loop import FilterConfig, manipulate
from inhand.hub.manipulation.online import RigEnvironment
from inhand.hub.perception.improved import make_method
from inhand.hub.rig import Rig, attach_sensors
from inhand.twin.rig import TwinRig

ROOT = Path(__file__).resolve().parents[1]

RIGS = {
    "m2": ("deploy/rigs/m2/twin.toml", ("deploy/rigs/m2/edge-thumb.toml",), "deploy/rigs/m2/hub.toml"),
    "gr2": ("deploy/rigs/gr2/twin.toml", ("deploy/rigs/gr2/edge-left.toml", "deploy/rigs/gr2/edge-right.toml"),
            "deploy/rigs/gr2/hub.toml"),
}


class TimedBus(ServoBus):
    """The real bus; remembers when each Goal Position SYNC_WRITE returned (monotonic ns)."""

    goal_writes: list[int] = []

    def sync_write(self, name: str, values: Mapping[int, int]) -> None:
        super().sync_write(name, values)
        if name == "Goal Position":
            TimedBus.goal_writes.append(time.monotonic_ns())


class FrameClock:
    """Arrival times (monotonic ns) of every frame, per sensor and epoch, in arrival order."""

    def __init__(self, session: zenoh.Session, rig: str, sensors: tuple[str, ...]) -> None:
        self._lock = threading.Lock()
        self.arrivals: dict[tuple[str, int], list[int]] = defaultdict(list)
        self.count = 0
        self._subs = [session.declare_subscriber(keys.pins(rig, s), self._cb) for s in sensors]

    def _cb(self, sample: zenoh.Sample) -> None:
        t = time.monotonic_ns()
        try:
            f = wire.decode(sample.payload.to_bytes(), wire.PinFrame)
        except wire.WireError:
            return
        with self._lock:
            self.arrivals[(f.sensor, f.epoch)].append(t)
            self.count += 1

    def last_used(self, sensors: tuple[str, ...], epoch: int, k: int) -> int | None:
        """When the K-th frame of ``epoch`` of the slowest sensor arrived (the gather's last)."""
        with self._lock:
            got = [self.arrivals.get((s, epoch), []) for s in sensors]
        if any(len(g) < k for g in got):
            return None
        return max(g[k - 1] for g in got)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


class TimedEnv(RigEnvironment):
    """RigEnvironment that notes when each observation returned and which epoch it used; no
    ground truth read (the hub on hardware has none; it would add a 20 ms wait)."""

    def __init__(self, ctx: Rig, frames: int) -> None:
        super().__init__(ctx, frames)
        self.observed: list[tuple[int, int]] = []  # (epoch, monotonic ns)

    def observe(self) -> np.ndarray:
        pins, _seen, _cap, epoch = observe(self.ctx, self.frames)
        self.observed.append((epoch, time.monotonic_ns()))
        return (pins - self.ctx.reference[None]).reshape(self.frames, -1)

    def true_location(self) -> float | None:
        return None


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(xs, q)) if xs else float("nan")


def camera_fps(edge_toml: str) -> float:
    data = tomllib.loads((ROOT / edge_toml).read_text())
    return float(data["source"]["synthetic"]["fps"])


def run(hand: str, frames: int, moves: int, baseline_n: int) -> dict[str, Any]:
    twin, edges, hub_toml = RIGS[hand]
    cfg: HubConfig = load_hub_config(ROOT / hub_toml)
    cfg = dataclasses.replace(cfg, collect=dataclasses.replace(cfg.collect, frames_per_class=frames))
    fps = min(camera_fps(e) for e in edges)
    settle = cfg.collect.settle_s
    out: dict[str, Any] = {"bench": "loop", "hand": hand, "frames_per_decision": frames, "camera_fps": fps,
                           "settle_s": settle, "clock": "hub monotonic; twin camera in real time"}
    with tempfile.TemporaryDirectory(prefix="inhand-bench-loop-") as tmp, \
            TwinRig(ROOT / twin, [ROOT / e for e in edges], Path(tmp) / "logs") as rig:
        gcfg = rig.gripper_config(load_rig_gripper(cfg))
        conf = rig.zenoh_config()
        cls = M2Gripper if hand == "m2" else Gr2Gripper
        with open_session(conf) as session, cls(gcfg, bus_factory=TimedBus) as gripper:
            clock = FrameClock(session, cfg.rig.name, cfg.sensors)
            ctx = attach_sensors(cfg, session, gripper)
            try:
                gripper.grasp()
                t = time.monotonic()
                train = collect_set(ctx)
                out["collect_s"] = round(time.monotonic() - t, 2)
                fs = train.feature_set()
                method = make_method("paper").fit(fs.X, fs.classes, fs.n_classes, class_values=fs.class_values,
                                                  groups=fs.groups, moves=fs.moves)
                n = fs.n_classes
                c0 = n // 2 - 1
                gripper.move_to_class(c0)

                # baseline 1: sensing only (epoch -> K frames of every sensor), no move
                t = time.monotonic()
                for _ in range(baseline_n):
                    observe(ctx, frames)
                    gripper.feed()
                sense_s = (time.monotonic() - t) / baseline_n
                # baseline 2: a settled move of 2 classes alone, no sensing
                t = time.monotonic()
                for i in range(baseline_n):
                    gripper.step(2 if i % 2 == 0 else -2)
                move_s = (time.monotonic() - t) / baseline_n
                gripper.move_to_class(c0)

                # the loop: a zig-zag of 2 classes, so every decision commands a move
                values = fs.class_values
                targets = np.where(np.arange(moves) % 2 == 0, values[c0 + 2], values[c0])
                env = TimedEnv(ctx, frames)
                decisions: list[int] = []
                TimedBus.goal_writes.clear()
                t = time.monotonic()
                run_ = manipulate(env, method, targets, values, FilterConfig(max_step=cfg.manipulate.max_step),
                                  units=fs.units,
                                  on_move=lambda *_a: decisions.append(time.monotonic_ns()))
                loop_s = time.monotonic() - t
                writes = list(TimedBus.goal_writes)
            finally:
                ctx.fusion.close()
                if ctx.truth is not None:
                    ctx.truth.close()
                clock.close()
    lat, f2o, o2d, d2w = [], [], [], []
    idle = 0
    for i, ((epoch, t_obs), t_dec) in enumerate(zip(env.observed, decisions, strict=True)):
        t_frame = clock.last_used(cfg.sensors, epoch, frames)
        nxt = env.observed[i + 1][1] if i + 1 < len(env.observed) else float("inf")
        w = next((x for x in writes if t_dec <= x < nxt), None)
        if t_frame is None:
            continue
        f2o.append((t_obs - t_frame) / 1e6)
        o2d.append((t_dec - t_obs) / 1e6)
        if w is None or run_.commands[i] == 0:
            idle += 1
            continue
        d2w.append((w - t_dec) / 1e6)
        lat.append((w - t_frame) / 1e6)
    limit = 1.0 / (frames / fps + settle)
    out.update({
        "moves": int(run_.targets.size),
        "moves_commanded": len(lat),
        "moves_without_command": idle,
        "latency_ms": {"p50": round(pct(lat, 50), 2), "p95": round(pct(lat, 95), 2),
                       "max": round(max(lat), 2) if lat else None,
                       "mean": round(statistics.fmean(lat), 2) if lat else None},
        "breakdown_ms_p50": {"last_frame_to_gather_done": round(pct(f2o, 50), 2),
                             "gather_to_decision": round(pct(o2d, 50), 2),
                             "decision_to_goal_written": round(pct(d2w, 50), 2)},
        "moves_per_s": round(run_.targets.size / loop_s, 2),
        "camera_limit_moves_per_s": round(limit, 2),
        "baseline_sense_only_per_s": round(1.0 / sense_s, 2),
        "baseline_move_only_s": round(move_s, 3),
        "sense_then_move_limit_per_s": round(1.0 / (sense_s + move_s), 2),
        "frames_received": clock.count,
    })
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hand", choices=tuple(RIGS), default="m2")
    ap.add_argument("--frames", type=int, default=5, help="K frames per class and per decision")
    ap.add_argument("--moves", type=int, default=40, help="decisions in the timed loop")
    ap.add_argument("--baseline", type=int, default=10, help="repetitions of each baseline")
    a = ap.parse_args()
    r = run(a.hand, a.frames, a.moves, a.baseline)
    lat, b = r["latency_ms"], r["breakdown_ms_p50"]
    print(f"loop on the {r['hand'].upper()} twin, K={r['frames_per_decision']} frames at {r['camera_fps']:g} fps, "
          f"settle {r['settle_s']:g} s ({r['clock']})")
    print(f"  last frame in -> Goal Position written: p50 {lat['p50']} ms, p95 {lat['p95']} ms, max {lat['max']} ms "
          f"({r['moves_commanded']} commanded moves, {r['moves_without_command']} without a command)")
    print(f"    of which: last frame -> gather done {b['last_frame_to_gather_done']} ms, gather -> decision "
          f"{b['gather_to_decision']} ms, decision -> goal written {b['decision_to_goal_written']} ms (p50)")
    print(f"  sustained: {r['moves_per_s']} moves/s; camera-rate limit K/fps + settle: "
          f"{r['camera_limit_moves_per_s']} /s; sensing alone: {r['baseline_sense_only_per_s']} /s; "
          f"a 2-class move alone: {1000 * r['baseline_move_only_s']:.0f} ms; sensing then moving, "
          f"back to back: {r['sense_then_move_limit_per_s']} /s")
    print(json.dumps(r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
