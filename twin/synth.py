"""Training and test sets from the digital twin, in one process, as a collect run makes them.

The fast path for calibrating the twin and for tests: no Zenoh, no servo bus, but the same
physics and the same real software on every frame::

    World.step(servo positions) -> SensorContact.pins (true pin pixels)
        -> inhand.twin.render.FrameRenderer.render -> inhand.edge.detect.PinDetector.detect
        -> inhand.edge.track.PinTracker.update -> tracked pins (what an edge agent publishes)

A run walks the hand as seed 000/001 collect their training sets (Sec. III-B): the hand opens
(at the very start the rest frames calibrate the reference pins, as an edge agent does when it
starts), grasps, goes to one end of the range (M2: the grasp is that end; GR2: from the central
grasp to the most negative orientation), then steps through the location classes (40 by
default, the plant's ``range_positions``) with the plant's slip and backlash, taking K frames
per class after the move settled (15 for the M2, 10 for the GR2), and releases. Each set is one
such pass: a fresh grasp (so each set has its own placement error), one file per set in the
:mod:`inhand.hub.dataset` format, with the twin's true pose of every frame. The over-Zenoh ``collect``
writes the same format.

The clock is simulated (``SynthPlan.fps``, ``settle_s``): capture times, drift and epochs
follow it, so the twin runs as fast as the CPU renders. Labels are the classes' nominal
locations (seed 000: 0.5 mm steps from the grasp; seed 001: equal steps over the cylinder's
Table I range, the papers' line fit); ``true_pose`` holds the pose the plant really reached.
"""

from __future__ import annotations

import argparse
import logging
import math
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from inhand.common.config import setting
from inhand.common.errors import UsageError
from inhand.common.progress import Progress
from inhand.edge.detect import DetectParams, PinDetector
from inhand.edge.track import PinTracker, TrackParams, reference_from_frames
from inhand.hub.dataset import Dataset, Sensor, save_dataset
from inhand.hub.gripper.hand import get_hand
from inhand.twin.config import TwinConfig, load_twin_config
from inhand.twin.hand import twin_hand
from inhand.twin.render import FrameRenderer, RenderParams
from inhand.twin.world import World

log = logging.getLogger(__name__)

__all__ = [
    "SynthPlan",
    "TwinSynth",
    "class_values",
    "frames_per_set",
    "synth_sets",
    "twin_settings",
    "write_sets",
]

#: The true-pose fields stored per frame: those of ``inhand.hub.truth.WorldTruth`` (what ``collect``
#: stores on the twin), then the plant's slip (pose units) and friction state (-1..1).
POSE_FIELDS = ("pose", "grip_force", "placement_mm", "world_seq", "slip", "friction")


@dataclass(frozen=True)
class SynthPlan:
    """How a synthetic collect run proceeds (simulated clock: s, Hz).

    ``classes`` location classes per set; ``frames_per_class`` K (0: the hand's paper value);
    ``fps`` the camera rate (both papers ~20 fps); ``settle_s`` the time from a move's command
    to its first frame; ``reference_frames`` rest frames for the reference pins at the start;
    ``transit_ticks`` the largest servo motion between two frames while going to the start of
    the range (the tracker follows the pins through it, as a running agent does).
    """

    classes: int = setting(40, lo=3, hi=1000)
    frames_per_class: int = setting(0, lo=0, hi=1000)
    fps: float = setting(20.0, lo=0.1, hi=10000.0)
    settle_s: float = setting(0.5, lo=0.0, hi=60.0)
    reference_frames: int = setting(20, lo=1, hi=1000)
    transit_ticks: int = setting(20, lo=1, hi=4095)
    direction: str = "up"  # "up" or "alternate" (odd-numbered sets step down), as [collect]

    def __post_init__(self) -> None:
        if self.direction not in ("up", "alternate"):
            raise ValueError(f"direction must be 'up' or 'alternate', got {self.direction!r}")

    def frames_for(self, hand: str) -> int:
        """K: this plan's, else the hand's paper value (its twin's ``frames_per_class``)."""
        return self.frames_per_class or twin_hand(hand)[1].frames_per_class


def class_values(cfg: TwinConfig, classes: int = 40) -> np.ndarray:
    """Nominal location of each class ``(C,)`` in the hand's units, equally spaced (the hand's
    twin's ``class_values``).

    M2: ``mm_per_step`` per class from the grasp (seed 000 Fig. 6: 0.5 mm); GR2: the cylinder's
    orientation range in equal increments, ends included (seed 001 Fig. 4, Table I).
    """
    return twin_hand(cfg.rig.hand)[1].class_values(cfg.plant, cfg.object, classes)


def twin_settings(cfg: TwinConfig, world: World | None = None) -> dict[str, Any]:
    """The twin's physics and camera settings as plain JSON (stored with every synthetic set)."""
    world = world or World.from_config(cfg)
    plant = cfg.plant
    return _jsonable({
        "seed": cfg.seed,
        "object": asdict(cfg.object),
        "plant": asdict(plant),
        "sensors": {
            name: {"drift_mm": s.drift_mm, "drift_tau_s": s.drift_tau_s,
                   "contact": asdict(world.sensors[name].contact), "render": asdict(world.render[name])}
            for name, s in cfg.sensors.items()
        },
    })


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


class _Pipeline:
    """One sensor's real edge software: renderer (the twin's camera), detector, tracker."""

    def __init__(self, params: RenderParams, seed: int, detect: DetectParams | None,
                 track: TrackParams | None) -> None:
        self.renderer = FrameRenderer(params, seed)
        self.detector = PinDetector(detect)
        self.track_params = track
        self.tracker: PinTracker | None = None

    def calibrate(self, rest_pins_px: np.ndarray, frames: int) -> np.ndarray:
        """Reference pins (N, 2) px from ``frames`` rendered rest frames (edge calibrate)."""
        dets = [self.detector.detect(self.renderer.render(rest_pins_px).image) for _ in range(frames)]
        reference = reference_from_frames(dets, self.track_params)
        self.tracker = PinTracker(reference, self.track_params)
        return reference

    def frame(self, pins_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tracked pins (N, 2) float32 px and seen (N,) bool of one frame of the scene."""
        if self.tracker is None:
            raise RuntimeError("calibrate() the pipeline before taking frames")
        result = self.tracker.update(self.detector.detect(self.renderer.render(pins_px).image))
        return result.pins, result.seen


class TwinSynth:
    """The twin's world with one real camera pipeline per sensor, on a simulated clock.

    ``collect_set(index)`` -> :class:`~inhand.hub.dataset.Dataset` of one pass through the range.
    Successive sets continue the same world (plant, slip, drift) and the same edge software
    (reference pins, trackers), as successive training runs of one session do.
    """

    def __init__(self, cfg: TwinConfig, plan: SynthPlan | None = None, *,
                 detect: DetectParams | None = None, track: TrackParams | None = None,
                 source: str = "") -> None:
        self.cfg = cfg
        self.plan = plan or SynthPlan()
        self.world = World.from_config(cfg)
        self.plant = self.world.plant
        self.hand = self.world.hand
        self.hand_spec = get_hand(self.hand)
        self.units = self.hand_spec.units
        self.frames_per_class = self.plan.frames_for(self.hand)
        self.class_values = class_values(cfg, self.plan.classes)
        self.source = source
        self.names = list(self.world.sensors)
        seeds = np.random.SeedSequence([cfg.seed, 0x5E17]).generate_state(len(self.names))
        self.pipelines = {name: _Pipeline(self.world.render[name], int(s), detect, track)
                          for name, s in zip(self.names, seeds, strict=True)}
        self.clock_ns = 0
        self.epoch = 0
        self._positions = self.plant.open_positions()
        self.settings = twin_settings(cfg, self.world)
        state, contacts = self.world.step(self._positions, self.clock_ns)
        self.references = {name: p.calibrate(contacts[name].pins, self.plan.reference_frames)
                           for name, p in self.pipelines.items()}
        for name, ref in self.references.items():
            if len(ref) != self.world.sensors[name].count:
                log.warning("%s: the detector found %d reference pins, the sensor has %d",
                            name, len(ref), self.world.sensors[name].count)
        self.sensors = tuple(Sensor(n, int(len(self.references[n]))) for n in self.names)

    def tick(self, seconds: float) -> None:
        self.clock_ns += int(round(seconds * 1e9))

    def frame(self, positions: Mapping[int, int]) -> tuple[Any, np.ndarray, np.ndarray]:
        """One camera frame of every sensor at ``positions``: (WorldState, pins (P, 2), seen (P,))."""
        state, contacts = self.world.step(positions, self.clock_ns)
        out = [self.pipelines[n].frame(contacts[n].pins) for n in self.names]
        self.tick(1.0 / self.plan.fps)
        return state, np.concatenate([p for p, _ in out]), np.concatenate([s for _, s in out])

    def go(self, target: Mapping[int, int]) -> None:
        """Move to ``target`` in slices of at most ``transit_ticks``, one frame per slice."""
        start = dict(self._positions)
        span = max(abs(int(target[i]) - int(start[i])) for i in self.plant.servo_ids)
        n = max(1, math.ceil(span / self.plan.transit_ticks))
        for k in range(1, n + 1):
            pos = {i: int(round(start[i] + (target[i] - start[i]) * k / n)) for i in self.plant.servo_ids}
            self.frame(pos)
        self._positions = dict(target)

    def _path_to_start(self, route: list[dict[int, int]], start: int = 0) -> list[dict[int, int]]:
        """From the grasp to class ``start`` through the range positions between (from the one
        nearest the grasp: the M2 grasps at class 0, the GR2 in the centre)."""
        grasp = self.plant.grasp_positions()
        ids = self.plant.servo_ids
        centre = min(range(len(route)), key=lambda k: sum(abs(route[k][i] - grasp[i]) for i in ids))
        step = -1 if start <= centre else 1
        path = [route[k] for k in range(centre, start + step, step)]
        if len(path) > 1 and path[0] == grasp:
            path = path[1:]  # already there
        return path

    def collect_set(self, index: int = 0, progress: Progress | None = None) -> Dataset:
        """One pass: open, grasp, go to the start, K frames at each class, open. ``progress``
        advances by K frames per class."""
        plan = self.plan
        k_frames = self.frames_per_class
        route = self.plant.range_positions(plan.classes)
        t0 = time.perf_counter()
        self.go(self.plant.open_positions())
        self.go(self.plant.grasp_positions())
        down = plan.direction == "alternate" and index % 2 == 1
        order = list(range(len(route)))[::-1] if down else list(range(len(route)))
        for pos in self._path_to_start(route, order[0]):
            self.go(pos)
        pins, seen, pose, capture, epochs, classes = [], [], [], [], [], []
        for c in order:
            pos = route[c]
            self.go(pos)  # the move itself (slip, backlash); its frames come after it settled
            self.tick(plan.settle_s)
            self.epoch += 1
            for _ in range(k_frames):
                t = self.clock_ns
                state, p, s = self.frame(pos)
                ps = self.plant.state()
                pins.append(p)
                seen.append(s)
                pose.append((state.pose, state.grip_force, state.placement_mm, float(state.seq),
                             ps.slip, ps.friction))
                capture.append([t] * len(self.names))
                epochs.append(self.epoch)
                classes.append(c)
            if progress is not None:
                progress.advance(k_frames, note=f"set {index + 1} class {c + 1}/{plan.classes}")
        self.go(self.plant.open_positions())
        seen_arr = np.array(seen)
        elapsed = time.perf_counter() - t0
        log.info("set %d: %d frames in %.1f s (%.1f ms/frame, all sensors), %.2f%% of pins seen",
                 index + 1, len(pins), elapsed, 1e3 * elapsed / max(len(pins), 1), 100 * seen_arr.mean())
        cls = np.array(classes, np.int64)
        return Dataset.create(
            np.array(pins, np.float64), np.concatenate([self.references[n] for n in self.names]),
            self.class_values[cls], cls, self.class_values, self.sensors, self.units,
            seen=seen_arr, epochs=np.array(epochs), capture_ns=np.array(capture, np.int64),
            label_name=self.hand_spec.label,
            hand=self.hand, object=f"cylinder-{self.cfg.object.diameter_mm:g}mm", rig=self.cfg.rig.name,
            frames_per_move=k_frames, true_pose=np.array(pose, np.float64), true_pose_fields=POSE_FIELDS,
            label_field="pose",
            extra={"source": "twin-synth", "direction": "down" if down else "up", "twin_config": self.source,
                   "set_index": index, "clock": "simulated", "fps": plan.fps, "settle_s": plan.settle_s,
                   "reference": f"per-pin median of {plan.reference_frames} rest frames at the start",
                   "twin": self.settings},
        )


def frames_per_set(cfg: TwinConfig, plan: SynthPlan | None = None) -> int:
    """Frames (of every sensor) a set of this config and plan holds: classes x K."""
    plan = plan or SynthPlan()
    return plan.classes * plan.frames_for(cfg.rig.hand)


def synth_sets(cfg: TwinConfig, n_sets: int, plan: SynthPlan | None = None, *,
               progress: Progress | None = None, source: str = "",
               detect: DetectParams | None = None, track: TrackParams | None = None) -> Iterator[Dataset]:
    """``n_sets`` successive sets of one twin session (see :class:`TwinSynth`), lazily;
    ``progress`` advances by one per frame (total: ``n_sets * frames_per_set``)."""
    if n_sets < 1:
        raise ValueError(f"need at least one set, got {n_sets}")
    synth = TwinSynth(cfg, plan, detect=detect, track=track, source=source)
    for i in range(n_sets):
        yield synth.collect_set(i, progress)


def write_sets(cfg: TwinConfig, n_sets: int, out_dir: str | Path, plan: SynthPlan | None = None, *,
               prefix: str = "set_", progress: Progress | None = None, source: str = "",
               on_written: Callable[[Path, Dataset], None] | None = None) -> list[Path]:
    """Collect ``n_sets`` sets and write them as ``out_dir/<prefix>01.npz``, ... (atomically;
    ``set_01.npz`` ... by default, the names ``collect`` uses)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    width = max(2, len(str(n_sets)))
    for i, ds in enumerate(synth_sets(cfg, n_sets, plan, progress=progress, source=source)):
        path = out / f"{prefix}{i + 1:0{width}d}.npz"
        save_dataset(ds, path)
        paths.append(path)
        if on_written is not None:
            on_written(path, ds)
    return paths


# --- command line --------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="twin TOML file, e.g. deploy/rigs/gr2/twin.toml")
    parser.add_argument("--sets", type=int, required=True, help="number of sets (one pass through the range each)")
    parser.add_argument("--out", required=True, help="folder for the set files (created if needed)")
    parser.add_argument("--seed", type=int, default=None, help="overrides the config's seed")
    parser.add_argument("--object-mm", type=float, default=None,
                        help="cylinder diameter, mm (overrides [object] diameter_mm)")
    parser.add_argument("--frames", type=int, default=0, help="frames per class (default: 15 M2, 10 GR2)")
    parser.add_argument("--classes", type=int, default=40, help="location classes (default 40)")
    parser.add_argument("--direction", choices=("up", "alternate"), default="up",
                        help="'up': every set from the first class up (the papers); 'alternate': "
                             "every second set from the last class down")
    parser.add_argument("--prefix", default="set_", help="file name prefix (default 'set_': set_01.npz ...)")


def config_with(cfg: TwinConfig, seed: int | None = None, object_mm: float | None = None) -> TwinConfig:
    """``cfg`` with another seed and/or cylinder diameter (validated as the config loader does)."""
    if object_mm is not None:
        if not 10.0 <= object_mm <= 50.0:
            raise UsageError(f"--object-mm {object_mm}: the twin holds cylinders of 10..50 mm")
        try:
            cfg = replace(cfg, object=replace(cfg.object, diameter_mm=float(object_mm)))
        except ValueError as exc:
            raise UsageError(f"--object-mm {object_mm}: {exc}") from exc
    if seed is not None:
        if seed < 0:
            raise UsageError(f"--seed must be >= 0, got {seed}")
        cfg = replace(cfg, seed=int(seed))
    return cfg


def main(args: argparse.Namespace) -> int:
    if args.sets < 1:
        raise UsageError(f"--sets must be at least 1, got {args.sets}")
    if not 3 <= args.classes <= 1000 or not 0 <= args.frames <= 1000:
        raise UsageError("--classes must be in 3..1000 and --frames in 0..1000")
    cfg = config_with(load_twin_config(args.config), args.seed, args.object_mm)
    plan = SynthPlan(classes=args.classes, frames_per_class=args.frames, direction=args.direction)
    t0 = time.perf_counter()
    progress = Progress(args.sets * frames_per_set(cfg, plan), "synth")
    paths = write_sets(cfg, args.sets, args.out, plan, prefix=args.prefix,
                       progress=progress, source=str(args.config))
    elapsed = time.perf_counter() - t0
    for p in paths:
        print(p)
    print(f"{len(paths)} sets of {cfg.rig.hand} / {cfg.object.diameter_mm:g} mm cylinder in {elapsed:.1f} s "
          "(simulated camera clock)")
    return 0
