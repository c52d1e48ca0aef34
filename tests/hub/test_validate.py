"""Monte Carlo validation: sampling, errors per class and region, calibration, results.json."""

from __future__ import annotations

import json

import numpy as np
import pytest

from inhand.hub.gripper.hand import get_hand
from inhand.hub.perception.features import FeatureSet
from inhand.hub.perception.improved import make_method
from inhand.hub.perception.validate import (
    _sample_frames,
    calibration_report,
    markdown_per_class,
    markdown_summary,
    monte_carlo,
    random_split,
    stratified_split,
    validate,
)


class OffByOne:
    """A fake fitted method: frame feature 0 holds the true class; it decides the next class up."""

    name = "off-by-one"

    def __init__(self, n_classes: int, spacing: float) -> None:
        self.class_values = spacing * np.arange(n_classes)

    def frame_log_likelihood(self, X, directions=None):
        c = np.minimum(X[:, 0].astype(int) + 1, self.class_values.size - 1)
        ll = np.full((X.shape[0], self.class_values.size), -10.0)
        ll[np.arange(X.shape[0]), c] = 0.0
        return ll

    def estimate_from_log_likelihood(self, ll):
        return self.class_values[np.argmax(ll, axis=-1)]


def toy_test(n_classes=8, moves_per_class=3, frames=5, spacing=0.5):
    y = np.repeat(np.arange(n_classes), moves_per_class * frames)
    moves = np.repeat(np.arange(n_classes * moves_per_class), frames)
    X = np.stack([y.astype(float), np.zeros(y.size)], axis=1)
    cv = spacing * np.arange(n_classes)
    return FeatureSet(X, y, cv[y], moves, np.zeros(y.size, np.int64), cv, "mm")


def test_errors_per_class_overall_and_by_region():
    test = toy_test()
    r = monte_carlo(OffByOne(8, 0.5), test, iterations=50, regions={"low": (0.0, 1.0), "high": (1.0, 99.0)})
    errs = [p.decision_error for p in r.per_class]
    assert errs == pytest.approx([0.5] * 7 + [0.0])
    assert r.mean_decision_error == pytest.approx(0.5 * 7 / 8)
    assert r.mean_error == pytest.approx(r.mean_decision_error)
    assert r.regions["low"].error == pytest.approx(0.5) and r.regions["low"].n_classes == 2
    assert r.regions["high"].error == pytest.approx(0.5 * 5 / 6)
    assert [p.accuracy for p in r.per_class] == [0.0] * 7 + [1.0]
    assert all(p.n_moves == 3 and p.n_frames == 15 for p in r.per_class)


def test_paper_regions_split_the_tacthumb_range():
    test = toy_test(n_classes=40)
    r = monte_carlo(OffByOne(40, 0.5), test, iterations=5, regions=get_hand("m2").regions)
    assert r.regions["0-5 mm"].n_classes == 10 and r.regions["5-20 mm"].n_classes == 30
    assert r.to_dict()["regions"]["5-20 mm"]["hi"] is None  # infinity is not JSON


def test_sampling_takes_frames_of_one_move(rng):
    test = toy_test()
    at = np.flatnonzero(test.classes == 2)
    whole = _sample_frames(rng, at, test.moves[at], 20, None, False)
    assert all(len(p) == 5 and np.unique(test.moves[p]).size == 1 for p in whole)
    some = _sample_frames(rng, at, test.moves[at], 200, 3, False)
    assert some.shape == (200, 3)
    for row in some:
        assert np.unique(test.moves[row]).size == 1 and np.unique(row).size == 3
    # every move gets sampled
    assert set(test.moves[some[:, 0]]) == set(test.moves[at])
    pooled = _sample_frames(rng, at, test.moves[at], 200, 8, True)
    assert any(np.unique(test.moves[row]).size > 1 for row in pooled)
    with pytest.raises(ValueError, match="cannot sample 6 frames"):
        _sample_frames(rng, at, test.moves[at], 5, 6, False)


def test_results_are_seeded():
    train = toy_test()
    train = FeatureSet(train.X + np.random.default_rng(0).normal(size=train.X.shape), train.classes,
                       train.labels, train.moves, train.groups, train.class_values, "mm")
    m = make_method("paper").fit(train.X, train.classes, 8, class_values=train.class_values)
    a = monte_carlo(m, train, iterations=30, frames=1, seed=4)
    b = monte_carlo(m, train, iterations=30, frames=1, seed=4)
    assert a.to_dict() == b.to_dict()


def test_validate_end_to_end_on_separable_classes(rng):
    centres = rng.normal(size=(10, 6)) * 10
    def sets(n, seed):
        g = np.random.default_rng(seed)
        y = np.tile(np.repeat(np.arange(10), 4), n)
        moves = np.arange(y.size) // 4
        X = centres[y] + 0.2 * g.normal(size=(y.size, 6))
        cv = np.linspace(-30, 30, 10)
        return FeatureSet(X, y, cv[y], moves, np.repeat(np.arange(n), 40), cv, "deg")
    r = validate(make_method("paper"), sets(3, 1), sets(2, 2), iterations=100)
    assert r.mean_error == 0.0 and r.mean_decision_error == 0.0
    assert r.units == "deg" and r.frames_per_decision is None
    d = r.to_dict()
    for key in ("method", "units", "mean_error", "per_class", "regions", "calibration", "iterations"):
        assert key in d
    json.loads(json.dumps(d, allow_nan=False))
    assert d["per_class"][3]["value"] == pytest.approx(-30 + 3 * 60 / 9)
    assert "| paper |" in markdown_summary([r]) and "paper" in markdown_per_class([r])


def test_missing_test_class_is_nan_in_memory_and_null_in_json():
    test = toy_test()
    test = test.subset(test.classes != 3)
    r = monte_carlo(OffByOne(8, 0.5), test, iterations=10)
    assert np.isnan(r.per_class[3].error)
    assert r.to_dict()["per_class"][3]["error"] is None
    assert r.mean_decision_error == pytest.approx(0.5 * 6 / 7)


def test_random_split_keeps_moves_whole_and_is_seeded():
    test = toy_test()
    a_train, a_test = random_split(test, 60, seed=2)
    b_train, _ = random_split(test, 60, seed=2)
    assert a_train.X.shape[0] == 60 and a_test.X.shape[0] == 60
    assert set(a_train.moves).isdisjoint(a_test.moves)
    np.testing.assert_array_equal(a_train.moves, b_train.moves)
    assert not np.array_equal(random_split(test, 60, seed=3)[0].moves, a_train.moves)


def test_stratified_split_holds_out_whole_moves_of_every_class():
    data = toy_test(n_classes=8, moves_per_class=10, frames=3)
    train, test = stratified_split(data, 0.2, seed=4)
    assert set(train.moves).isdisjoint(test.moves)
    assert train.X.shape[0] + test.X.shape[0] == data.X.shape[0]
    for k in range(8):
        # 2 of each class's 10 moves, whole (3 frames each), the other 8 in training
        assert len(set(test.moves[test.classes == k])) == 2
        assert (test.classes == k).sum() == 6 and (train.classes == k).sum() == 24
    again, _ = stratified_split(data, 0.2, seed=4)
    np.testing.assert_array_equal(again.moves, train.moves)
    assert not np.array_equal(stratified_split(data, 0.2, seed=5)[0].moves, train.moves)


def test_stratified_split_keeps_one_move_each_side_and_refuses_what_it_cannot_split():
    train, test = stratified_split(toy_test(n_classes=3, moves_per_class=2, frames=1), 0.9, seed=0)
    assert np.bincount(train.classes).tolist() == [1, 1, 1] and np.bincount(test.classes).tolist() == [1, 1, 1]
    with pytest.raises(ValueError, match="class 0 has 1 move"):
        stratified_split(toy_test(n_classes=3, moves_per_class=1), 0.2)
    with pytest.raises(ValueError, match="strictly between"):
        stratified_split(toy_test(), 1.0)


def naive_ece(ll, y, n_bins):
    p = np.exp(ll - ll.max(1, keepdims=True))
    p /= p.sum(1, keepdims=True)
    total = 0.0
    for b in range(n_bins):
        lo, hi = b / n_bins, (b + 1) / n_bins
        members = [i for i in range(len(y)) if (lo <= p[i].max() < hi) or (b == n_bins - 1 and p[i].max() == 1.0)]
        if members:
            conf = np.mean([p[i].max() for i in members])
            acc = np.mean([p[i].argmax() == y[i] for i in members])
            total += len(members) / len(y) * abs(conf - acc)
    return total


def test_calibration_report_against_naive_loops(rng):
    ll = rng.normal(size=(500, 6)) * 2
    y = rng.integers(0, 6, size=500)
    rep = calibration_report(ll, y, n_bins=10)
    assert rep.ece == pytest.approx(naive_ece(ll, y, 10))
    p = np.exp(ll) / np.exp(ll).sum(1, keepdims=True)
    assert rep.nll == pytest.approx(np.mean(-np.log(p[np.arange(500), y])))
    assert rep.accuracy == pytest.approx(np.mean(p.argmax(1) == y))
    assert rep.brier == pytest.approx(np.mean(((p - np.eye(6)[y]) ** 2).sum(1)))
    assert sum(b[2] for b in rep.reliability) == 500


def test_calibrated_posteriors_score_well_and_overconfident_ones_badly(rng):
    ll = rng.normal(size=(5000, 10)) * 1.5
    p = np.exp(ll) / np.exp(ll).sum(1, keepdims=True)
    y = np.array([rng.choice(10, p=row) for row in p])
    good = calibration_report(ll, y)
    bad = calibration_report(ll * 50, y)
    assert good.ece < 0.03
    assert bad.ece > 0.3 and bad.mean_confidence > 0.95
    assert bad.nll > 5 * good.nll
