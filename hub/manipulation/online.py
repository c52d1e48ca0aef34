"""Online manipulation on a rig: the real gripper, the real sensors, the loop of :mod:`.loop`.

:class:`RigEnvironment` is the loop's environment on a rig; the task that trains a method and
follows a trajectory with it is :func:`inhand.hub.tasks.manipulate_task`, its command line
:mod:`inhand.hub.manipulate_cmd`. On the twin, the error is measured against the world's true
pose; on hardware only the belief is recorded (there is no ground truth without an external
tracker).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from inhand.hub.collect import observe
from inhand.hub.config import HubConfig
from inhand.hub.fusion import GatherError, SensorLostError
from inhand.hub.manipulation.filter import learn_motion_kernel
from inhand.hub.manipulation.loop import FilterConfig, ManipulationRun
from inhand.hub.manipulation.trajectories import from_csv, sinusoid, stepped
from inhand.hub.perception.features import FeatureSet
from inhand.hub.rig import Rig
from inhand.hub.transient import redo

log = logging.getLogger(__name__)

T = TypeVar("T")


@dataclass
class SensorOutage:
    """A sensor lost during a run: before move ``move`` (0-based; moves done so far), lost at
    ``lost_s`` and back at ``back_s`` (monotonic s; None if it did not come back)."""

    sensor: str
    move: int
    lost_s: float
    back_s: float | None = None

    def as_dict(self) -> dict[str, object]:
        return {"sensor": self.sensor, "move": self.move,
                "seconds": None if self.back_s is None else round(self.back_s - self.lost_s, 3)}


class RigEnvironment:
    """The loop's :class:`~inhand.hub.manipulation.loop.Environment` on a live rig.

    A sensor lost while gathering (:class:`~inhand.hub.fusion.SensorLostError`) holds the hand at
    once; then ``[manipulate] on_sensor_lost`` decides: "abort" raises the error (naming the
    sensor, saying the hand is held), "resume" waits up to ``sensor_return_timeout_s`` for
    every sensor's liveliness, fetches the rest pins again (a restarted agent may have
    recalibrated; its pin count must not change) and gathers the same move again. Each
    outage is recorded in :attr:`outages`. ``should_stop()`` ends such a wait early.
    """

    def __init__(self, ctx: Rig, frames: int, *,
                 should_stop: Callable[[], bool] | None = None) -> None:
        self.ctx = ctx
        self.frames = frames
        self.should_stop = should_stop
        state = ctx.gripper.state()
        if state.class_position is None:
            raise RuntimeError("the gripper is not grasping: grasp before manipulating")
        self._pos = int(round(state.class_position))
        self.moves = 0
        self.outages: list[SensorOutage] = []
        self.exact: list[float | None] = []  # the twin's pose at each truth reading, with a truth camera

    def _redo(self, what: str, step: Callable[[], T]) -> T:
        ctx = self.ctx
        return redo(what, step, gripper=ctx.gripper, retries=ctx.retries, fusion=ctx.fusion,
                    alive_timeout_s=ctx.cfg.collect.online_timeout_s, should_stop=self.should_stop)

    def observe(self) -> np.ndarray:
        while True:
            try:
                pins, _seen, _cap, _epoch = self._redo(f"move {self.moves + 1}: gather",
                                                       lambda: observe(self.ctx, self.frames))
            except SensorLostError as exc:
                self._sensor_lost(exc)
                continue  # the sensors are back: gather this move's frames again
            return (pins - self.ctx.reference[None]).reshape(self.frames, -1)

    def _sensor_lost(self, exc: SensorLostError) -> None:
        """Hold, then abort or wait for the sensors as configured (raises on abort)."""
        ctx, m = self.ctx, self.ctx.cfg.manipulate
        ctx.gripper.hold()  # no further moves until every sensor is back
        outage = SensorOutage(exc.sensor, self.moves, time.monotonic())
        self.outages.append(outage)
        if m.on_sensor_lost == "abort":
            log.error("move %d: sensor %s lost; aborting (manipulate.on_sensor_lost = \"abort\"), "
                      "the hand is held", self.moves, exc.sensor)
            raise SensorLostError(exc.sensor, f"; manipulation aborted before move {self.moves + 1} "
                                  "(manipulate.on_sensor_lost = \"abort\"), the hand is held") from None
        timeout = m.sensor_return_timeout_s
        log.warning("move %d: sensor %s lost; the hand is held, waiting up to %.1f s for it to return",
                    self.moves, exc.sensor, timeout)
        t_end = time.monotonic() + timeout

        def on_wait() -> None:
            ctx.gripper.feed()  # the loop is alive, only waiting for its sensors
            if self.should_stop is not None and self.should_stop():
                raise SensorLostError(exc.sensor, "; stopped while waiting for it to return, the hand is held")

        try:
            ctx.fusion.wait_alive(timeout, on_wait=on_wait)
            refs = ctx.fusion.fetch_references(timeout=max(1.0, t_end - time.monotonic()))
        except GatherError:
            raise SensorLostError(exc.sensor, f"; it did not return within {timeout:.1f} s "
                                  "(manipulate.sensor_return_timeout_s): manipulation aborted, the "
                                  "hand is held") from None
        for s, ref in refs.items():
            old = ctx.references[s]
            if ref.pins.shape != old.shape:
                raise SensorLostError(s, f"; it came back with {ref.pins.shape[0]} reference pins instead "
                                      f"of {old.shape[0]}: recollect the training sets after "
                                      "recalibrating; the hand is held")
            ctx.references[s] = ref.pins.astype(np.float64)
        outage.back_s = time.monotonic()
        log.warning("sensor %s is back after %.2f s: resuming at move %d", exc.sensor,
                    outage.back_s - outage.lost_s, self.moves + 1)

    def move(self, steps: int) -> None:
        if steps:
            # move_to_class splits a move longer than the gripper's per-move bound into
            # settled segments (seed 000 moves a 5 mm step of the M2, 10 classes, at once).
            # A redo after a transient fault goes on to the same class from where it was held.
            goal = self._pos + steps
            self._redo(f"move {self.moves + 1}: to class {goal}", lambda: self.ctx.gripper.move_to_class(goal))
            self._pos = goal
        self.moves += 1
        self.ctx.gripper.feed()

    def position(self) -> int:
        return self._pos

    def true_location(self) -> float | None:
        if self.ctx.truth is None:
            return None
        pose = self.ctx.truth.settled_pose()
        if self.ctx.exact is not None:  # a truth camera on the twin: the exact pose beside it
            w = self.ctx.exact.latest()
            self.exact.append(None if w is None else float(w.pose))
        return pose


def make_targets(cfg: HubConfig, csv: str | None = None, *, lo: float | None = None,
                 hi: float | None = None) -> np.ndarray:
    """The configured trajectory (label units) over ``[object] label_lo..label_hi``, or over
    ``lo..hi`` where given (an offline run: the training sets' class range); ``csv``: a file's
    column ``target`` instead, checked against the range."""
    lo = cfg.object.label_lo if lo is None else lo
    hi = cfg.object.label_hi if hi is None else hi
    m = cfg.manipulate
    if csv:
        return from_csv(csv, lo=lo, hi=hi)
    if m.trajectory == "stepped":
        return stepped(lo, hi, step=m.step_mm, hold=m.hold)
    return sinusoid(lo, hi, moves=m.moves)


def motion_kernel(train: FeatureSet) -> tuple[float, ...] | None:
    """The motion-noise kernel of the training runs (:func:`learn_motion_kernel`), or None if
    their labels hold no truth (only the classes' nominal values, or missing values: then
    nothing says where the moves landed) or they hold no one-class steps (warned)."""
    labels, v = train.labels, train.class_values
    if train.X.shape[0] == 0 or not np.isfinite(labels).all() or np.allclose(labels, v[train.classes]):
        return None
    spacing = (v[-1] - v[0]) / (v.size - 1)
    _, first, inverse = np.unique(train.moves, return_index=True, return_inverse=True)
    # one entry per settled move, in time order (move ids count up through each run)
    landed = np.bincount(inverse, weights=(labels - v[0]) / spacing) / np.bincount(inverse)
    commanded = train.classes[first].astype(np.float64)
    try:
        return tuple(float(x) for x in learn_motion_kernel(commanded, landed))
    except ValueError as exc:  # e.g. sets recorded in steps of several classes
        log.warning("no motion kernel from these training sets: %s", exc)
        return None


def filter_config(cfg: HubConfig, train: FeatureSet | None = None) -> FilterConfig:
    """The configured filter; with ``[manipulate] motion_kernel = true`` the kernel is learnt
    from the training sets' true poses (warned and left out if they hold none)."""
    m = cfg.manipulate
    kernel = None
    if m.motion_kernel:
        kernel = motion_kernel(train) if train is not None else None
        if kernel is None:
            log.warning("motion_kernel = true, but the training sets hold no true poses (only nominal "
                        "class values): manipulating without the motion kernel; record the poses "
                        "(a tracker, or the twin) to learn it")
    return FilterConfig(fill=m.fill, kernel=kernel, estimator=m.estimator, evidence=m.evidence,
                        max_step=m.max_step, turn_classes=m.turn_classes)


def warn_one_way(fs: FeatureSet) -> None:
    """Warn when every training set was stepped the same way through the classes."""
    ways = np.unique(fs.directions[fs.directions != 0])
    if ways.size == 1:
        # docs/manipulation.md: trained one way, the improved model misreads 40 % of the moves
        # made the other way on the twin; the papers' histograms tolerate it better
        log.warning("the training sets were all stepped %s the classes: moves the other way look unlike "
                    "anything the model learnt (rolling friction shears the skin along the motion); "
                    "collect training sets with [collect] direction = \"alternate\" for manipulation",
                    "up" if ways[0] > 0 else "down")


def run_summary(run: ManipulationRun) -> dict[str, object]:
    out: dict[str, object] = {"units": run.units, "moves": int(run.targets.size)}
    if np.isfinite(run.true).all() and run.true.size:
        out.update(run.summary())
    out["targets"] = [round(float(v), 4) for v in run.targets]
    out["true"] = [None if not np.isfinite(v) else round(float(v), 4) for v in run.true]
    out["estimates"] = [round(float(v), 4) for v in run.estimates]
    out["commands"] = [int(v) for v in run.commands]
    return out
