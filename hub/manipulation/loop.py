"""The active manipulation loop, one environment interface, and the papers' virtual environment.

Every move: observe K frames -> likelihood -> Bayes update -> estimate -> command toward the
target -> move -> shift (and optionally blur) the posterior into the next prior. The same loop
drives the hand online (:mod:`inhand.hub.manipulation.online`) and the offline "virtual environment"
both papers use (:class:`TestSetEnvironment`: frames sampled from a test set at the true
location, the true location shifted by each command).

Positions inside the loop are class indices (0..C-1, uniform spacing); targets and errors are
in label units (mm or degrees) through the classes' nominal values.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

from inhand.hub.manipulation.controller import Controller
from inhand.hub.manipulation.filter import (
    Estimator,
    Evidence,
    Fill,
    estimate,
    predict,
    update,
    weigh_evidence,
)
from inhand.hub.perception.features import FeatureSet
from inhand.hub.perception.improved import LocationMethod, PaperMethod

log = logging.getLogger(__name__)

#: ``FilterConfig.evidence``: a form of :data:`inhand.hub.manipulation.filter.Evidence`, or "auto"
EvidenceSetting = Literal["auto", "mean", "sum"]


class Environment(Protocol):
    """Where the loop acts: the real rig (online) or a test set (offline)."""

    def observe(self) -> np.ndarray:
        """K frames of features at the current location: (K, F) px."""
        ...

    def move(self, steps: int) -> None:
        """Move the object by ``steps`` classes (already bounded by the controller)."""
        ...

    def position(self) -> int:
        """The hand's commanded position in classes (what the range limits apply to)."""
        ...

    def true_location(self) -> float | None:
        """The object's true location in label units, if anything knows it (twin, tracker)."""
        ...


@dataclass(frozen=True)
class FilterConfig:
    """How the belief is carried from move to move.

    The papers: ``fill="uniform"``, no kernel, ``estimator="map"``, each move's log likelihood
    averaged over its frames and features (``evidence="mean"``,
    :func:`inhand.hub.manipulation.filter.weigh_evidence`). Improvements: ``kernel`` (the
    motion-noise prediction step), ``estimator="local"`` (continuous). ``evidence="auto"``
    takes the form that suits the model (:func:`evidence_for`).
    """

    fill: Fill = "uniform"
    kernel: tuple[float, ...] | None = None
    estimator: Estimator = "map"
    max_step: int = 5
    # after a reversal, frames count as of unknown direction until the hand has gone this many
    # classes the new way (:class:`Travel`); 0: the new direction at once
    turn_classes: int = 2
    # how each move's log likelihood enters Bayes rule (:func:`evidence_for`)
    evidence: EvidenceSetting = "auto"

    def __post_init__(self) -> None:
        if self.evidence not in ("auto", "mean", "sum"):
            raise ValueError(f"evidence must be 'auto', 'mean' or 'sum', got {self.evidence!r}")

    @property
    def kernel_array(self) -> np.ndarray | None:
        return None if self.kernel is None else np.asarray(self.kernel, dtype=np.float64)


def evidence_for(method: LocationMethod, evidence: EvidenceSetting = "auto") -> Evidence:
    """How ``method``'s move log likelihood enters Bayes rule: ``evidence`` unless "auto";
    "auto" is "mean" for the papers' histogram model as the papers use it (uncalibrated: its
    summed log likelihood of hundreds of independent-looking features makes every posterior
    near-certain) and "sum" for every other model, whose move log likelihood is calibrated as
    it is (a temperature from held-out sets, frames of a move modelled as correlated)."""
    if evidence != "auto":
        return evidence
    return "mean" if isinstance(method, PaperMethod) and not method.calibrate else "sum"


@dataclass
class ManipulationRun:
    """One run along a trajectory; arrays have one entry per move (T,).

    ``targets``, ``true`` (location after the move), ``estimates`` (belief before the move,
    label units), ``commands`` (classes), ``posteriors`` (T, C).
    """

    targets: np.ndarray
    true: np.ndarray
    estimates: np.ndarray
    commands: np.ndarray
    posteriors: np.ndarray
    units: str
    extras: dict[str, object] = field(default_factory=dict)

    @property
    def errors(self) -> np.ndarray:
        """|target - actual| per move (label units): the papers' trajectory error."""
        return np.abs(self.targets - self.true)

    def summary(self) -> dict[str, float]:
        e = self.errors
        return {
            "mean_error": float(np.mean(e)),
            "first30_error": float(np.mean(e[:30])),
            "last30_error": float(np.mean(e[-30:])),
            "estimate_error": float(np.mean(np.abs(self.estimates - self.true_before))),
        }

    @property
    def true_before(self) -> np.ndarray:
        """The true location when each estimate was made (before that move)."""
        start = self.extras.get("true_start")
        first = float(start) if isinstance(start, int | float) else float(self.true[0])
        return np.concatenate([[first], self.true[:-1]])


@dataclass(frozen=True)
class Step:
    """One move of a run as it was decided, for a recording (:mod:`inhand.hub.recording`).

    ``frames`` (K, F) the features the decision used and ``direction`` their direction of
    travel (None: unknown); ``posterior`` (C,); ``estimate`` and ``estimate_std`` (the
    posterior's standard deviation) and ``target`` in label units; ``command`` (classes) from
    ``position`` (the commanded class before the move); ``true`` the location after the move
    (None: unknown); ``stamp_ns`` when the decision was taken (wall clock, ns).
    """

    move: int
    frames: np.ndarray
    direction: int | None
    posterior: np.ndarray
    estimate: float
    estimate_std: float
    target: float
    command: int
    position: int
    true: float | None
    stamp_ns: int


def posterior_std(posterior: np.ndarray, class_values: np.ndarray) -> float:
    """The standard deviation of the belief over the classes' locations (label units)."""
    p = np.asarray(posterior, dtype=np.float64)
    mean = float(np.dot(p, class_values))
    return float(np.sqrt(max(0.0, float(np.dot(p, (class_values - mean) ** 2)))))


class Travel:
    """An environment's observations with the direction of travel they were taken in.

    The direction is that of the last move that went somewhere (+1 up the classes, -1 down;
    None before any): rolling friction keeps the skin sheared that way, so the frames look
    like a training set stepped that way, and a model that learnt each direction's look
    scores them by it. The shear flips over some travel, not at once: until the hand has gone
    ``turn_classes`` classes the new way after a reversal (or its first way after the grasp,
    which leaves the skin sheared neither way), the skin is between its two looks,
    and the direction is reported unknown (None) so that such a model scores the frames at
    the looks between (:class:`inhand.hub.perception.improved.GaussianMethod`). An environment
    whose frames do not follow the hand (a recorded test set) says their direction itself, by
    a ``frames_direction()`` method.
    """

    def __init__(self, env: Environment, turn_classes: int = 2) -> None:
        if turn_classes < 0:
            raise ValueError(f"turn_classes must be >= 0, got {turn_classes}")
        self.env = env
        self.turn_classes = int(turn_classes)
        self.last = 0
        self.run = 0  # classes travelled in direction ``last`` since it last changed
        self._frames_direction: Callable[[], int] | None = getattr(env, "frames_direction", None)

    def observe(self) -> tuple[np.ndarray, int | None]:
        """K frames (K, F) and their direction of travel (None: unknown)."""
        frames = self.env.observe()
        if self._frames_direction is not None:
            return frames, (int(self._frames_direction()) or None)
        if self.run < self.turn_classes:
            # just reversed, or the first moves after the grasp (whose shear is neither way)
            return frames, None
        return frames, (self.last or None)

    def move(self, steps: int) -> None:
        before = self.env.position()
        self.env.move(steps)
        moved = self.env.position() - before
        if moved:
            way = 1 if moved > 0 else -1
            if way == self.last:
                self.run += abs(moved)
            else:
                self.last, self.run = way, abs(moved)


def manipulate(
    env: Environment,
    method: LocationMethod,
    targets: np.ndarray,
    class_values: np.ndarray,
    cfg: FilterConfig = FilterConfig(),
    *,
    units: str = "",
    on_move: Callable[[int, np.ndarray, float, float], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    on_step: Callable[[Step], None] | None = None,
) -> ManipulationRun:
    """Run the active loop along ``targets`` (T,) label units; ``class_values`` (C,) label units.

    ``on_move(t, posterior, estimate, target)`` is called after each decision (progress,
    publishing state); ``on_step(step)`` after each move with everything of it (:class:`Step`:
    a recording). ``should_stop()`` is polled before each move.
    """
    class_values = np.asarray(class_values, dtype=np.float64)
    c = class_values.size
    spacing = (class_values[-1] - class_values[0]) / (c - 1)
    ctl = Controller(c, cfg.max_step)
    kernel = cfg.kernel_array
    prior = np.full(c, 1.0 / c)
    rows: dict[str, list] = {k: [] for k in ("targets", "true", "estimates", "commands", "posteriors")}
    start = env.true_location()
    travel = Travel(env, cfg.turn_classes)
    weigh = evidence_for(method, cfg.evidence)
    for t, target in enumerate(np.asarray(targets, dtype=np.float64)):
        if should_stop is not None and should_stop():
            log.info("manipulation stopped at move %d of %d", t, len(targets))
            break
        frames, direction = travel.observe()
        ll = weigh_evidence(method.log_likelihood(frames, direction), np.size(frames), weigh)
        posterior = update(prior, ll)
        est_cls = estimate(posterior, cfg.estimator)
        est = class_values[0] + spacing * est_cls
        tgt_cls = (target - class_values[0]) / spacing
        stamp = time.time_ns()
        position = env.position()
        cmd = ctl.command(tgt_cls, est_cls, position)
        if on_move is not None:
            on_move(t, posterior, est, float(target))
        travel.move(cmd)
        prior = predict(posterior, cmd, kernel, cfg.fill)
        truth = env.true_location()
        if on_step is not None:
            on_step(Step(t, frames, direction, posterior, float(est), posterior_std(posterior, class_values),
                         float(target), int(cmd), int(position), truth, stamp))
        rows["targets"].append(target)
        rows["true"].append(np.nan if truth is None else truth)
        rows["estimates"].append(est)
        rows["commands"].append(cmd)
        rows["posteriors"].append(posterior)
    return ManipulationRun(
        targets=np.array(rows["targets"]), true=np.array(rows["true"]),
        estimates=np.array(rows["estimates"]), commands=np.array(rows["commands"], dtype=int),
        posteriors=np.array(rows["posteriors"]).reshape(-1, c), units=units,
        extras={"true_start": start},
    )


class TestSetEnvironment:
    """The papers' virtual environment: data sampled from a test set at the true location.

    Each :meth:`observe` draws one recorded move (all its frames, or ``frames`` of them) of
    the true class at random; :meth:`move` shifts the true class by the command, clipped to
    the range. ``start`` is the initial class (default: the middle). Seeded.
    """

    __test__ = False  # not a pytest test class

    def __init__(self, test: FeatureSet, *, start: int | None = None, frames: int | None = None,
                 seed: int = 0) -> None:
        self.test = test
        self.frames = frames
        self._rng = np.random.default_rng(seed)
        c = test.n_classes
        self._cls = c // 2 if start is None else int(start)
        if not 0 <= self._cls < c:
            raise ValueError(f"start class {start} is outside 0..{c - 1}")
        self._direction = 0
        self._moves_by_class: list[list[np.ndarray]] = []
        for k in range(c):
            idx = np.flatnonzero(test.classes == k)
            if idx.size == 0:
                raise ValueError(f"the test set has no frames of class {k}")
            self._moves_by_class.append([idx[test.moves[idx] == m] for m in np.unique(test.moves[idx])])

    def observe(self) -> np.ndarray:
        moves = self._moves_by_class[self._cls]
        rows = moves[self._rng.integers(len(moves))]
        if self.frames is not None:
            rows = self._rng.choice(rows, size=self.frames, replace=rows.size < self.frames)
        self._direction = int(self.test.directions[rows[0]])
        return self.test.X[rows]

    def frames_direction(self) -> int:
        """The direction the last observed frames were recorded in (their test set's), not
        the virtual hand's: the data come from the test set whatever the commands."""
        return self._direction

    def move(self, steps: int) -> None:
        self._cls = int(np.clip(self._cls + steps, 0, self.test.n_classes - 1))

    def position(self) -> int:
        return self._cls

    def true_location(self) -> float:
        return float(self.test.class_values[self._cls])
