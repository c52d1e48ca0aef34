"""Soak: the whole twin manipulating online for a bounded time; memory, descriptors, moves.

One rig on the digital twin (:class:`inhand.twin.rig.TwinRig`: the twin, which is also the Zenoh
router, and one ``inhand-edge run`` per sensor, each its own process). This process is the
hub, as :func:`inhand.experiments.end_to_end.run_hand` does it: it grasps through the real gripper driver on
the emulated bus, collects one small training set over Zenoh (``--frames`` per class), fits
the papers' method and then runs the real online loop
(:func:`inhand.hub.manipulation.loop.manipulate` on :class:`inhand.hub.manipulation.online.RigEnvironment`)
along the configured trajectory, over and over, until ``--warmup`` + ``--seconds`` of
manipulation have passed.

Measured, for the hub (this process) and for every twin and edge process: resident memory
(``VmRSS``) and threads from ``/proc/PID/status``, open file descriptors (``/proc/PID/fd``),
sampled every ``--sample-s`` seconds. *Start* is the first sample after the warm-up, *end*
the last one, taken after the last move. Growth per minute is the least-squares slope over
the soak's samples. Every move is accounted for: decisions made, frames gathered for them
(one epoch each), moves commanded to the gripper, and moves scored against the twin's true
pose must all be equal. Clock: this machine's monotonic clock; the twin runs in real time.

    .venv/bin/python -m bench.soak [--seconds 120] [--warmup 20] [--hand m2] [--frames 3]

Prints the figures and a verdict; the last line is one JSON object. The baseline of the
memory verdict is measured in the same run: the samples' own scatter around their trend.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import sys
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from inhand.common import wire
from inhand.common.progress import Progress
from inhand.common.session import open_session
from inhand.hub.collect import run_collect
from inhand.hub.config import HubConfig, load_hub_config, load_rig_gripper
from inhand.hub.dataset import load_feature_sets
from inhand.hub.manipulation.loop import FilterConfig, manipulate
from inhand.hub.manipulation.online import RigEnvironment, make_targets
from inhand.hub.perception.improved import make_method
from inhand.hub.rig import Rig, attach_sensors
from inhand.twin.config import load_twin_config
from inhand.twin.rig import TwinRig

ROOT = Path(__file__).resolve().parents[1]

log = logging.getLogger("bench.soak")

RIGS = {
    "m2": ("deploy/rigs/m2/twin.toml", ("deploy/rigs/m2/edge-thumb.toml",), "deploy/rigs/m2/hub.toml"),
    "gr2": ("deploy/rigs/gr2/twin.toml", ("deploy/rigs/gr2/edge-left.toml", "deploy/rigs/gr2/edge-right.toml"),
            "deploy/rigs/gr2/hub.toml"),
}

# The memory verdict. A process "grows" if its fitted RSS growth over the soak, less what is
# growing by design (below), exceeds max(RSS_FLOOR_MIB, 3 x the scatter of its samples
# around the fitted line):
# - the scatter is this run's own noise (allocation bursts caught by a sample: numpy
#   temporaries, a gathered batch of frames, Zenoh's batch buffers), measured per process;
#   3 sigma keeps a false alarm rare on a run of ~25 samples. Measured here: 0.01-0.03 MiB.
# - the floor is allocator granularity, which no leak detector can see below: CPython 3.11's
#   small-object allocator takes memory in 1 MiB arenas and returns an arena only when it is
#   wholly empty, so a process at a steady state can step by one arena that stays.
# At the floor, a 2-minute soak flags a leak of >= 0.5 MiB/min (240 MiB over an 8 h lab day,
# a quarter of the RAM of the Raspberry Pi that runs an edge agent); longer --seconds lower it.
# By design, the twin keeps its ground truth in memory: one WorldState per change of the
# world, in a deque bounded by [world] history (twin/world.py). That growth is the number
# of records the world added during the soak (the hub sees their seq) times the cost of one
# record, measured in this process (tracemalloc on the same objects): it is subtracted, and
# the plateau it reaches is printed.
RSS_FLOOR_MIB = 1.0
# Descriptors are discrete and each one is a resource (socket, pty, file): the smallest count
# over the last three samples must not exceed the smallest over the first three (a query's
# reply or a log rotation may hold one briefly; a leak holds it for good).
FD_WINDOW = 3


# ----------------------------------------------------------------------------- /proc
def proc_sample(pid: int) -> dict[str, float]:
    """RSS (MiB), threads and open descriptors of ``pid`` from /proc (Linux)."""
    rss_kb = threads = 0
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                rss_kb = int(line.split()[1])
            elif line.startswith("Threads:"):
                threads = int(line.split()[1])
    return {"rss_mib": rss_kb / 1024.0, "threads": threads, "fds": len(os.listdir(f"/proc/{pid}/fd"))}


class Sampler:
    """Samples every process every ``period_s`` from its own thread (reads /proc only)."""

    def __init__(self, pids: dict[str, int], period_s: float,
                 world_seq: Callable[[], int | None] = lambda: None) -> None:
        self.pids = pids
        self.world_seq = world_seq
        self.period_s = period_s
        self.t0 = time.monotonic()
        self.samples: list[tuple[float, dict[str, dict[str, float]]]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="soak-sampler", daemon=True)

    def start(self) -> Sampler:
        self.take()
        self._thread.start()
        return self

    def take(self) -> None:
        row: dict[str, dict[str, float]] = {"world": {"seq": float(self.world_seq() or 0)}}
        for name, pid in self.pids.items():
            try:
                row[name] = proc_sample(pid)
            except OSError as exc:
                raise RuntimeError(f"soak: cannot read /proc of {name} (pid {pid}): {exc}: did it die?") from exc
        with self._lock:
            self.samples.append((time.monotonic() - self.t0, row))

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                self.take()
            except RuntimeError as exc:
                log.error("%s", exc)
                return

    def stop(self) -> list[tuple[float, dict[str, dict[str, float]]]]:
        self._stop.set()
        self._thread.join(5.0)
        self.take()  # the end sample, after the last move
        with self._lock:
            return list(self.samples)


def record_cost(n: int = 20000) -> float:
    """Bytes one ground-truth record (a WorldState as the twin builds it, in a deque) costs."""
    import tracemalloc

    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    history: deque[wire.WorldState] = deque(maxlen=n)
    for i in range(n):
        history.append(wire.WorldState(
            rig="m2", seq=i, time_ns=time.time_ns(), hand="m2", object_mm=25.0, pose=0.1 * i, units="mm",
            grip_force=1.0 + 1e-6 * i, placement_mm=0.0, in_contact=True,
            servo_positions=np.array([1000.0 + i, 2000.0 - i], np.float32)))
    used = tracemalloc.get_traced_memory()[0] - base
    tracemalloc.stop()
    del history
    return used / n


def verdict(samples: list[tuple[float, dict[str, dict[str, float]]]], since: float,
            by_design: dict[str, float]) -> dict[str, Any]:
    """Start/end figures, growth per minute and the verdict per process, from the samples
    taken at ``since`` s or later (after the warm-up). ``by_design``: MiB per world record
    that a process is expected to grow by (the twin's ground-truth history)."""
    soak = [(t, row) for t, row in samples if t >= since]
    out: dict[str, Any] = {}
    if len(soak) < 2 * FD_WINDOW:
        raise RuntimeError(f"soak: only {len(soak)} samples after the warm-up; raise --seconds or lower --sample-s")
    t = np.array([s[0] for s in soak])
    minutes = (t[-1] - t[0]) / 60.0
    records = soak[-1][1]["world"]["seq"] - soak[0][1]["world"]["seq"]
    for name in soak[0][1]:
        if name == "world":
            continue
        rss = np.array([row[name]["rss_mib"] for _, row in soak])
        fds = [int(row[name]["fds"]) for _, row in soak]
        thr = [int(row[name]["threads"]) for _, row in soak]
        slope, icpt = np.polyfit(t / 60.0, rss, 1)  # MiB per minute
        scatter = float(np.std(rss - (slope * t / 60.0 + icpt), ddof=2)) if rss.size > 2 else 0.0
        threshold = max(RSS_FLOOR_MIB, 3.0 * scatter)
        fitted = float(slope * minutes)
        expected = records * by_design.get(name, 0.0)
        fd_start, fd_end = min(fds[:FD_WINDOW]), min(fds[-FD_WINDOW:])
        th_start, th_end = min(thr[:FD_WINDOW]), min(thr[-FD_WINDOW:])
        out[name] = {
            "rss_start_mib": round(float(rss[0]), 2), "rss_end_mib": round(float(rss[-1]), 2),
            "rss_growth_mib_per_min": round(float(slope), 3), "rss_fitted_growth_mib": round(fitted, 2),
            "rss_scatter_mib": round(scatter, 3), "rss_threshold_mib": round(threshold, 2),
            "rss_by_design_mib": round(expected, 2), "rss_unexplained_mib": round(fitted - expected, 2),
            "fds_start": fd_start, "fds_end": fd_end, "fds_max": max(fds),
            "threads_start": th_start, "threads_end": th_end,
            "rss_ok": fitted - expected <= threshold, "fds_ok": fd_end <= fd_start, "threads_ok": th_end <= th_start,
        }
    return {"minutes": round(minutes, 2), "samples": len(soak), "world_records": int(records), "processes": out}


# ----------------------------------------------------------------------------- the loop
class CountingEnv(RigEnvironment):
    """The real rig environment, counting what each move did: an observation (one epoch, K
    frames of every sensor), a command to the gripper, a score against the twin's truth."""

    def __init__(self, ctx: Rig, frames: int) -> None:
        super().__init__(ctx, frames)
        self.observed = 0
        self.commanded = 0
        self.nonzero = 0

    def observe(self) -> np.ndarray:
        x = super().observe()
        if x.shape[0] != self.frames:
            raise RuntimeError(f"soak: a gather returned {x.shape[0]} frames, not {self.frames}")
        self.observed += 1
        return x

    def move(self, steps: int) -> None:
        super().move(steps)
        self.commanded += 1
        self.nonzero += steps != 0


def configure(hand: str, frames: int) -> HubConfig:
    cfg = load_hub_config(ROOT / RIGS[hand][2])
    return dataclasses.replace(cfg, collect=dataclasses.replace(cfg.collect, frames_per_class=frames),
                               manipulate=dataclasses.replace(cfg.manipulate, frames=frames))


def run(hand: str, frames: int, seconds: float, warmup: float, sample_s: float) -> dict[str, Any]:
    twin, edges, _hub = RIGS[hand]
    cfg = configure(hand, frames)
    from inhand.hub.gripper import make_gripper

    out: dict[str, Any] = {"bench": "soak", "hand": hand, "frames_per_class": frames, "seconds": seconds,
                           "warmup_s": warmup, "sample_s": sample_s,
                           "clock": "hub monotonic; twin camera in real time"}
    counts = {"trajectories": 0, "decisions": 0, "observed": 0, "commanded": 0, "moved": 0, "scored": 0}
    with tempfile.TemporaryDirectory(prefix="inhand-bench-soak-") as tmp, \
            TwinRig(ROOT / twin, [ROOT / e for e in edges], Path(tmp) / "logs") as rig:
        pids = {"hub": os.getpid(), **{name: p.pid for name, p, _ in rig.procs}}
        gcfg = rig.gripper_config(load_rig_gripper(cfg))
        with open_session(rig.zenoh_config()) as session, make_gripper(gcfg) as gripper:
            ctx = attach_sensors(cfg, session, gripper)
            try:
                gripper.grasp()
                t = time.monotonic()
                files = run_collect(ctx, Path(tmp) / "train", 1, progress=Progress(1, "collect", enabled=False))
                out["collect_s"] = round(time.monotonic() - t, 1)
                train, _ = load_feature_sets(files)
                method = make_method("paper").fit(train.X, train.classes, train.n_classes,
                                                  class_values=train.class_values, groups=train.groups,
                                                  moves=train.moves)
                targets = make_targets(cfg)
                filt = FilterConfig(max_step=cfg.manipulate.max_step)  # the papers' filter
                start_cls = 0 if hand == "m2" else train.n_classes // 2  # as inhand.experiments.end_to_end
                epoch0 = ctx.fusion.epoch
                truth = ctx.truth
                sampler = Sampler(pids, sample_s, world_seq=lambda: (
                    None if truth is None or truth.latest() is None else truth.latest().seq)).start()  # type: ignore[union-attr]
                t_end = sampler.t0 + warmup + seconds
                errors: list[float] = []
                try:
                    while time.monotonic() < t_end:
                        gripper.move_to_class(start_cls)
                        env = CountingEnv(ctx, frames)
                        r = manipulate(env, method, targets, train.class_values, filt, units=train.units,
                                       should_stop=lambda: time.monotonic() >= t_end)
                        counts["trajectories"] += 1
                        counts["decisions"] += int(r.targets.size)
                        counts["observed"] += env.observed
                        counts["commanded"] += env.commanded
                        counts["moved"] += env.nonzero
                        ok = np.isfinite(r.true) & np.isfinite(r.targets)
                        counts["scored"] += int(ok.sum())
                        errors += [float(e) for e in r.errors[ok]]
                finally:
                    samples = sampler.stop()
                counts["epochs"] = ctx.fusion.epoch - epoch0
            finally:
                ctx.fusion.close()
                if ctx.truth is not None:
                    ctx.truth.close()
        rig.check()
    out["moves"] = counts
    out["moves_per_s"] = round(counts["decisions"] / (samples[-1][0] - samples[0][0]), 2)
    out["mean_error"] = round(float(np.mean(errors)), 3) if errors else None
    out["units"] = train.units
    out["all_moves_accounted"] = (counts["decisions"] == counts["observed"] == counts["commanded"]
                                  == counts["scored"] == counts["epochs"]) and counts["decisions"] > 0
    cost = record_cost()
    history = load_twin_config(ROOT / twin).world.history
    out["world_record_bytes"] = round(cost, 1)
    out["world_history"] = history
    out["memory"] = verdict(samples, warmup, {"twin": cost / 2**20})
    rate = out["memory"]["world_records"] / max(out["memory"]["minutes"], 1e-9)
    out["twin_history_plateau"] = {
        "records_per_min": round(rate, 1), "full_after_min": round(history / rate, 1) if rate else None,
        "mib": round(history * cost / 2**20, 1)}
    out["warmup_sample"] = next(({k: v for k, v in row.items()} for t, row in samples if t >= warmup), None)
    out["first_sample"] = samples[0][1]
    procs = out["memory"]["processes"]
    out["verdict"] = {
        "rss": all(p["rss_ok"] for p in procs.values()),
        "fds": all(p["fds_ok"] for p in procs.values()),
        "threads": all(p["threads_ok"] for p in procs.values()),
        "moves": out["all_moves_accounted"],
    }
    out["ok"] = all(out["verdict"].values())
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=120.0, help="soak time after the warm-up (default 120)")
    ap.add_argument("--warmup", type=float, default=20.0, help="manipulation before the start sample (default 20)")
    ap.add_argument("--hand", choices=tuple(RIGS), default="m2")
    ap.add_argument("--frames", type=int, default=3, help="K frames per class and per decision (default 3)")
    ap.add_argument("--sample-s", type=float, default=5.0, help="sampling period (default 5)")
    a = ap.parse_args()
    if not 10 <= a.seconds <= 3600:
        ap.error("--seconds must be 10..3600")
    if not 0 <= a.warmup <= 600 or not 0.5 <= a.sample_s <= 60:
        ap.error("--warmup must be 0..600 and --sample-s 0.5..60")
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    r = run(a.hand, a.frames, a.seconds, a.warmup, a.sample_s)
    m, mem = r["moves"], r["memory"]
    print(f"soak on the {a.hand.upper()} twin: {mem['minutes']} min after a {a.warmup:g} s warm-up "
          f"(training set of {a.frames} frames/class collected in {r['collect_s']} s), {mem['samples']} samples")
    print(f"moves: {m['decisions']} decisions in {m['trajectories']} trajectories ({r['moves_per_s']}/s); "
          f"observed {m['observed']}, epochs {m['epochs']}, commanded {m['commanded']} "
          f"({m['moved']} non-zero), scored {m['scored']}: "
          f"{'all accounted for' if r['all_moves_accounted'] else 'MISMATCH'}; "
          f"mean error {r['mean_error']} {r['units']}")
    print(f"{'process':<16} {'RSS start':>9} {'RSS end':>8} {'MiB/min':>8} {'fitted':>7} {'design':>7} "
          f"{'thresh':>7} {'fds':>7} {'threads':>8}  verdict")
    for name, p in mem["processes"].items():
        ok = "ok" if p["rss_ok"] and p["fds_ok"] and p["threads_ok"] else "GROWS"
        print(f"{name:<16} {p['rss_start_mib']:>9.1f} {p['rss_end_mib']:>8.1f} {p['rss_growth_mib_per_min']:>8.3f} "
              f"{p['rss_fitted_growth_mib']:>7.2f} {p['rss_by_design_mib']:>7.2f} {p['rss_threshold_mib']:>7.2f} "
              f"{p['fds_start']:>3}->{p['fds_end']:<3} {p['threads_start']:>3}->{p['threads_end']:<3}  {ok}")
    h = r["twin_history_plateau"]
    print(f"twin ground truth: {mem['world_records']} records during the soak ({h['records_per_min']}/min) at "
          f"{r['world_record_bytes']} B each (measured here) = the twin's 'design' growth; its deque of "
          f"{r['world_history']} records is full after {h['full_after_min']} min, at ~{h['mib']} MiB")
    print(f"verdict: {'PASS' if r['ok'] else 'FAIL'} {r['verdict']} (RSS: fitted growth less design "
          f"growth <= max({RSS_FLOOR_MIB:g} MiB, 3 x the samples' scatter around their trend), see bench/soak.py)")
    print(json.dumps(r))
    return 0 if r["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
