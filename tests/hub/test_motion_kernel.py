"""The motion kernel a pipeline learns from its training sets, and the config that asks for it."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

from inhand.hub.config import load_hub_config
from inhand.hub.manipulation.online import filter_config, motion_kernel
from inhand.hub.perception.features import FeatureSet
from tests.conftest import REPO

K = 3  # frames per move


def _runs(offsets: np.ndarray, values: np.ndarray) -> FeatureSet:
    """Two upward training runs over C classes; ``offsets`` (2, C) true - nominal, label units."""
    n_runs, c = offsets.shape
    classes = np.tile(np.repeat(np.arange(c), K), n_runs)
    moves = np.repeat(np.arange(n_runs * c), K)
    labels = values[classes] + np.repeat(offsets.ravel(), K)
    return FeatureSet(np.zeros((classes.size, 2)), classes, labels, moves, np.repeat(np.arange(n_runs), c * K),
                      values, "mm")


VALUES = np.arange(40) * 0.5


def test_a_constant_offset_from_the_nominal_values_is_no_motion_noise() -> None:
    k = np.array(motion_kernel(_runs(np.full((2, 40), 0.23), VALUES)))  # 0.46 classes ahead
    assert k.argmax() == 3 and k[3] > 0.95
    assert np.isclose(k[:3].sum(), k[4:].sum())  # centred: the prediction does not drift


def test_a_random_walk_slip_shows_as_its_per_step_spread() -> None:
    rng = np.random.default_rng(0)
    slip = np.cumsum(rng.normal(0.0, 0.25, size=(2, 40)), axis=1)  # mm: half a class rms per step
    k = np.array(motion_kernel(_runs(slip, VALUES)))
    spread = float(np.sqrt(np.dot(k, (np.arange(7) - 3.0) ** 2)))
    assert 0.3 < spread < 0.8  # classes; the walk's 0.5 per step, seen through linear binning


def test_nominal_labels_hold_no_truth_so_no_kernel_and_the_config_says_so(caplog: pytest.LogCaptureFixture) -> None:
    nominal = _runs(np.zeros((2, 40)), VALUES)
    assert motion_kernel(nominal) is None
    cfg = load_hub_config(REPO / "deploy/rigs/m2/hub.toml")
    cfg = dataclasses.replace(cfg, manipulate=dataclasses.replace(cfg.manipulate, motion_kernel=True))
    with caplog.at_level(logging.WARNING):
        assert filter_config(cfg, nominal).kernel is None
    assert "no true poses" in caplog.text
    truth = _runs(np.full((2, 40), 0.1), VALUES)
    assert filter_config(cfg, truth).kernel == motion_kernel(truth)
