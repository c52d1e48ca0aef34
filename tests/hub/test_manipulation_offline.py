"""Offline manipulation in the virtual environment on a separable synthetic world."""

from __future__ import annotations

import numpy as np
import pytest

from inhand.experiments.ablations import ABLATIONS  # noqa: F401 - registers the ablation variants
from inhand.hub.manipulation.loop import FilterConfig, TestSetEnvironment, manipulate
from inhand.hub.manipulation.trajectories import sinusoid, stepped
from inhand.hub.perception.features import FeatureSet
from inhand.hub.perception.improved import make_method


def synthetic_world(rng: np.random.Generator, sets: int, noise: float) -> FeatureSet:
    """40 classes, 20 features whose means move smoothly with location; 5 frames per move."""
    c, f, k = 40, 20, 5
    centres = np.linspace(0, 39, f)
    mean = np.exp(-((np.arange(c)[:, None] - centres[None, :]) / 4.0) ** 2) * 3.0  # (C, F)
    X, cls, moves, groups = [], [], [], []
    for s in range(sets):
        for j in range(c):
            X.append(mean[j] + rng.normal(0, noise, (k, f)))
            cls += [j] * k
            moves += [s * c + j] * k
            groups += [s] * k
    values = np.linspace(0.0, 19.5, c)  # 0.5 mm classes, like the TacThumb
    cls_a = np.array(cls)
    return FeatureSet(X=np.concatenate(X), classes=cls_a, labels=values[cls_a], moves=np.array(moves),
                      groups=np.array(groups), class_values=values, units="mm")


@pytest.mark.parametrize("method", ["paper", "lda+cal"])
def test_offline_tracks_a_separable_world(method: str) -> None:
    rng = np.random.default_rng(3)
    train, test = synthetic_world(rng, 5, 0.05), synthetic_world(rng, 2, 0.05)
    model = make_method(method).fit(train.X, train.classes, 40, class_values=train.class_values,
                                    groups=train.groups, moves=train.moves)
    targets = stepped(0.0, 19.0, step=5.0, hold=8)  # centre 9.5 mm: a class value
    env = TestSetEnvironment(test, start=0, seed=1)
    run = manipulate(env, model, targets, train.class_values, FilterConfig(max_step=5), units="mm")
    assert run.targets.shape == run.true.shape == (56,)
    assert run.posteriors.shape == (56, 40)
    # after reaching the first target, tracking is exact (the papers' "0 mm deviation")
    settled = run.errors[8:]
    assert np.median(settled) == 0.0
    assert run.summary()["mean_error"] < 0.6  # only the transitions (at most 5 classes a move) cost
    assert np.all(np.abs(run.commands) <= 5)


def test_the_papers_model_weighs_a_move_by_its_mean_log_likelihood() -> None:
    """"auto" evidence: the papers' uncalibrated histogram averages each move's log likelihood
    over its K frames and F features; a calibrated model's is used as it is."""
    from inhand.hub.manipulation.loop import evidence_for

    rng = np.random.default_rng(5)
    train, test = synthetic_world(rng, 3, 1.2), synthetic_world(rng, 1, 1.2)
    paper = make_method("paper").fit(train.X, train.classes, 40, class_values=train.class_values)
    cal = make_method("paper+cal").fit(train.X, train.classes, 40, class_values=train.class_values,
                                       groups=train.groups, moves=train.moves)
    assert evidence_for(paper) == "mean" and evidence_for(cal) == "sum"
    assert evidence_for(paper, "sum") == "sum" and evidence_for(cal, "mean") == "mean"
    with pytest.raises(ValueError, match="evidence"):
        FilterConfig(evidence="median")  # type: ignore[arg-type]
    targets = np.full(3, 9.5)
    runs = {e: manipulate(TestSetEnvironment(test, seed=2), paper, targets, train.class_values,
                          FilterConfig(evidence=e)) for e in ("auto", "mean", "sum")}
    np.testing.assert_allclose(runs["auto"].posteriors, runs["mean"].posteriors)
    # the first posterior is Bayes rule on a flat prior with the move's mean log likelihood
    frames = TestSetEnvironment(test, seed=2).observe()
    ll = paper.log_likelihood(frames) / frames.size
    want = np.exp(ll - ll.max()) / np.exp(ll - ll.max()).sum()
    np.testing.assert_allclose(runs["mean"].posteriors[0], want, rtol=1e-9)
    # summed, one noisy move is near-certain; averaged, the belief stays open to the next moves
    assert runs["sum"].posteriors[0].max() > 0.99 > runs["mean"].posteriors[0].max()


def test_noisy_world_tracks_worse_and_the_filter_helps() -> None:
    rng = np.random.default_rng(4)
    train, test = synthetic_world(rng, 3, 1.2), synthetic_world(rng, 2, 1.2)
    model = make_method("paper").fit(train.X, train.classes, 40, class_values=train.class_values)
    targets = sinusoid(0.0, 19.5, moves=200)
    errs = []
    for seed in range(3):
        env = TestSetEnvironment(test, seed=seed)
        errs.append(manipulate(env, model, targets, train.class_values).summary()["mean_error"])
    assert 0.2 < np.mean(errs) < 6.0  # noise costs accuracy, yet the trajectory is followed


class _Recorder:
    """A fitted-method stand-in that records the direction each decision was asked in; its
    likelihood peaks at the class its frames hold (so the filter knows the position)."""

    name = "recorder"

    def __init__(self, n: int, peak: bool = True) -> None:
        self.class_values = np.arange(n, dtype=np.float64)
        self.peak = peak
        self.directions: list[int | None] = []

    def log_likelihood(self, X: np.ndarray, direction: int | None = None) -> np.ndarray:
        self.directions.append(direction)
        return -10.0 * (self.class_values - X[0, 0]) ** 2 if self.peak else np.zeros(self.class_values.size)


class _Line:
    """An environment on a line of classes: it moves where it is told (clipped); its frames
    hold the class it is at."""

    def __init__(self, n: int, start: int) -> None:
        self.n, self.cls = n, start

    def observe(self) -> np.ndarray:
        return np.full((2, 3), float(self.cls))

    def move(self, steps: int) -> None:
        self.cls = int(np.clip(self.cls + steps, 0, self.n - 1))

    def position(self) -> int:
        return self.cls

    def true_location(self) -> float:
        return float(self.cls)


def test_frames_are_scored_in_the_direction_of_the_last_move_that_went_somewhere() -> None:
    rec = _Recorder(10)
    # from class 5: up to 8, hold (no move: the skin stays sheared up), down to 2, then at
    # the range's end a command down that does not move (still down), then up
    targets = np.array([8.0, 8.0, 2.0, 0.0, -3.0, 4.0, 4.0])
    manipulate(_Line(10, 5), rec, targets, rec.class_values, FilterConfig(max_step=10))
    assert rec.directions == [None, 1, 1, -1, -1, -1, 1]
    # A short reversal: the skin is between its looks until the hand has gone 2 classes back.
    rec = _Recorder(10)
    targets = np.array([8.0, 7.0, 7.0, 6.0, 7.0, 8.0, 8.0])
    manipulate(_Line(10, 5), rec, targets, rec.class_values, FilterConfig(max_step=10))
    assert rec.directions == [None, 1, None, None, -1, None, 1]
    # ... and so is it after the first class of travel from the grasp
    rec = _Recorder(10)
    manipulate(_Line(10, 5), rec, np.array([6.0, 7.0, 7.0]), rec.class_values, FilterConfig(max_step=10))
    assert rec.directions == [None, None, 1]
    rec = _Recorder(10)
    manipulate(_Line(10, 5), rec, targets, rec.class_values, FilterConfig(max_step=10, turn_classes=0))
    assert rec.directions == [None, 1, -1, -1, -1, 1, 1]
    # The virtual environment's frames keep their test set's direction, whatever the commands.
    down = synthetic_world(np.random.default_rng(0), 1, 0.05)
    down = FeatureSet(down.X, down.classes, down.labels, down.moves, down.groups, down.class_values,
                      down.units, np.full(down.X.shape[0], -1, np.int8))
    rec = _Recorder(40, peak=False)
    manipulate(TestSetEnvironment(down, start=0, seed=0), rec, np.full(4, 10.0), down.class_values)
    assert rec.directions == [-1, -1, -1, -1]


def test_the_offline_task_repeats_for_a_seed_and_scores_every_move(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from inhand.hub.config import load_hub_config
    from inhand.hub.tasks import manipulate_offline_task
    from tests.conftest import REPO

    cfg = load_hub_config(REPO / "deploy" / "rigs" / "m2" / "hub.toml")
    rng = np.random.default_rng(5)
    train, test = synthetic_world(rng, 3, 1.0), synthetic_world(rng, 2, 1.0)  # noisy: draws matter

    def run(seed: int) -> dict[str, object]:
        return manipulate_offline_task(cfg, "paper", train, test, names=["a"], test_names=["b"], seed=seed, moves=30)

    a, b, c = run(1), run(1), run(2)
    assert a == b and a["estimates"] != c["estimates"]
    assert a["mode"] == "offline" and a["moves"] == 30 and a["start_class"] == 0  # the M2 grasps at class 0
    assert isinstance(a["mean_error"], float) and len(a["true"]) == 30
    assert min(a["targets"]) >= train.class_values[0] and max(a["targets"]) <= train.class_values[-1]
