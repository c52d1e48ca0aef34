"""Passive localisation on 1,000 real TacTip frames, so that it never silently gets worse.

Seeded random 800 / 200 split (never by position: the rows sweep the angle), each frame one
tap, decisions from single frames. Measured when written (1,000 iterations per class): pose_6
binned into 40 classes, paper 4.51 deg, improved 0.80 deg; pose_2, paper 0.50 mm, improved
0.105 mm. The bounds below leave room for Monte Carlo noise, not for regressions.
"""

from __future__ import annotations

import numpy as np
import pytest

from inhand.hub.import_images import import_images, relabel
from inhand.hub.manipulation.loop import FilterConfig, TestSetEnvironment, manipulate
from inhand.hub.manipulation.trajectories import sinusoid
from inhand.hub.perception.improved import make_method
from inhand.hub.perception.validate import monte_carlo, random_split, stratified_split


@pytest.fixture(scope="module")
def pose6(real_data):
    return import_images(real_data / "frames_bw", real_data / "targets.csv", "pose_6", "deg", n_classes=40)


def errors(dataset):
    train, test = random_split(dataset.feature_set(), 800, seed=0)
    assert (train.X.shape[0], test.X.shape[0]) == (800, 200)
    out = {}
    for name in ("paper", "improved"):
        m = make_method(name).fit(train.X, train.classes, train.n_classes,
                                  class_values=train.class_values, groups=train.groups, moves=train.moves)
        out[name] = monte_carlo(m, test, iterations=300, frames=1, seed=1)
    return out["paper"], out["improved"]


def test_pins_are_found_and_tracked(pose6):
    assert pose6.n_frames == 1000 and pose6.pin_counts == (127,)
    assert pose6.seen.mean() > 0.995


def test_orientation_pose_6_in_degrees(pose6):
    paper, improved = errors(pose6)
    assert paper.units == "deg"
    assert paper.mean_error < 5.5
    assert improved.mean_error < 1.0
    assert improved.mean_error < 0.25 * paper.mean_error
    assert improved.calibration.nll < 0.05 * paper.calibration.nll


def test_offset_pose_2_in_mm(pose6):
    paper, improved = errors(relabel(pose6, "pose_2", "mm", 40))
    assert paper.units == "mm"
    assert paper.mean_error < 0.6
    assert improved.mean_error < 0.13
    assert improved.mean_error < 0.3 * paper.mean_error


def test_manipulation_on_real_taps_in_the_papers_virtual_environment(pose6):
    """Seed 001's 200-move sinusoid over the 40 pose_6 classes (1.5 deg), the hand replaced by
    the held-out taps (one random tap of the true class per move, K = 1), as the papers'
    offline manipulation. Measured with ``bench/real_manipulation.py --splits 10`` (10 splits x
    5 runs): paper 1.91 deg (first 30 moves 3.05, last 30 1.60; worst run 3.1), improved 0.40
    deg (the grid floor is 0.37); ``--splits 1 --runs 3``, this test's runs: 1.77 (3.07 ->
    1.53) and 0.39. The bounds leave room for that."""
    train, test = stratified_split(pose6.feature_set(), 0.2, seed=0)
    cv = train.class_values
    targets = sinusoid(float(cv[0]), float(cv[-1]), 200)
    errors, first, last = {}, {}, {}
    for name, cfg in (("paper", FilterConfig()), ("improved", FilterConfig(estimator="local"))):
        m = make_method(name).fit(train.X, train.classes, train.n_classes, class_values=cv,
                                  groups=train.groups, moves=train.moves)
        runs = [manipulate(TestSetEnvironment(test, start=20, frames=1, seed=r), m, targets, cv, cfg)
                for r in range(3)]
        errors[name] = float(np.mean([r.summary()["mean_error"] for r in runs]))
        first[name] = float(np.mean([r.summary()["first30_error"] for r in runs]))
        last[name] = float(np.mean([r.summary()["last30_error"] for r in runs]))
    # the papers' pipeline errs on real taps by about a class, and its error falls over the run
    # as the belief gathers evidence (seed 001 Table II); the improved one tracks at the floor
    assert errors["paper"] > 1.0
    assert first["paper"] > 1.5 * last["paper"]
    assert errors["improved"] < 0.6
    assert errors["improved"] < 0.5 * errors["paper"]
