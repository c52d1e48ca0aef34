"""The demo's plans: what each hand runs, quick and full."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from inhand.common.errors import ConfigError
from inhand.experiments.end_to_end import (
    GR2_ONLINE_PLACEMENT_MM,
    GR2_ONLINE_PLACEMENT_SIGMA_MM,
    _configure,
    online_twin,
    plans,
    run_hand,
)
from inhand.hub.manipulation.online import make_targets
from inhand.twin.config import load_twin_config
from inhand.twin.rig import TwinRigError
from tests.conftest import REPO

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast


def test_quick_follows_the_start_of_the_paper_paced_sinusoid_not_a_faster_one() -> None:
    quick = {p.hand: p for p in plans(quick=True)}
    full = {p.hand: p for p in plans(quick=False)}
    gr2_quick, gr2_full = _configure(quick["gr2"]), _configure(full["gr2"])
    assert gr2_quick.manipulate.moves == gr2_full.manipulate.moves == 200
    fast = make_targets(gr2_full)
    run = make_targets(gr2_quick)[:quick["gr2"].run_moves]
    assert len(run) == 40 and np.array_equal(run, fast[:40])
    # at the paper's pace no target is further from the last than the per-move bound allows
    spacing = (gr2_full.object.label_hi - gr2_full.object.label_lo) / 39
    assert np.abs(np.diff(fast)).max() < gr2_full.manipulate.max_step * spacing


def test_both_hands_train_up_and_down_in_turn() -> None:
    for plan in plans(quick=True) + plans(quick=False):
        assert _configure(plan).collect.direction == "alternate"


def test_the_gr2_runs_online_at_the_calibrated_placement_and_the_m2_where_it_trained() -> None:
    for quick in (True, False):
        by = {p.hand: p for p in plans(quick)}
        assert by["gr2"].online_placement_mm == GR2_ONLINE_PLACEMENT_MM != 0.0
        assert by["m2"].online_placement_mm == 0.0
        assert {p.hand: p.online_placement_mm for p in plans(quick, 0.0)} == {"m2": 0.0, "gr2": 0.0}
        assert {p.hand: p.online_placement_mm for p in plans(quick, -0.5)}["gr2"] == -0.5


def test_the_online_twin_moves_the_object_and_draws_new_grasps(tmp_path: Path) -> None:
    base = REPO / "deploy/rigs/gr2/twin.toml"
    cfg = load_twin_config(base)
    out = online_twin(base, tmp_path / "twin-online.toml", -1.25)
    online = load_twin_config(out)
    assert online.object.placement_mm == cfg.object.placement_mm - 1.25
    assert online.seed == cfg.seed + 1  # not a replay of the training session's grasps
    # everything else is the calibrated twin
    assert dataclasses.replace(online, seed=cfg.seed, object=cfg.object) == cfg


def test_the_online_twin_places_the_object_from_the_training_grasps_within_a_jig(tmp_path: Path) -> None:
    base = REPO / "deploy/rigs/gr2/twin.toml"
    cfg = load_twin_config(base)
    out = online_twin(base, tmp_path / "twin-online.toml", -1.25, reference_mm=0.3,
                      placement_sigma_mm=GR2_ONLINE_PLACEMENT_SIGMA_MM)
    online = load_twin_config(out)
    assert online.object.placement_mm == pytest.approx(0.3 - 1.25)
    assert online.plant.slip.placement_sigma_mm == GR2_ONLINE_PLACEMENT_SIGMA_MM
    assert cfg.plant.slip.placement_sigma_mm > GR2_ONLINE_PLACEMENT_SIGMA_MM  # tighter than training
    # the rest of the slip model is the calibrated twin's
    assert dataclasses.replace(online.plant.slip, placement_sigma_mm=cfg.plant.slip.placement_sigma_mm) \
        == cfg.plant.slip
    gr2 = next(p for p in plans(quick=True) if p.hand == "gr2")
    assert gr2.online_placement_sigma_mm == GR2_ONLINE_PLACEMENT_SIGMA_MM
    assert next(p for p in plans(quick=True) if p.hand == "m2").online_placement_sigma_mm is None
    # the M2's twin has no placement scatter to set: said, not written silently
    with pytest.raises(TwinRigError, match="placement_sigma_mm"):
        online_twin(REPO / "deploy/rigs/m2/twin.toml", tmp_path / "m2.toml", 0.0, placement_sigma_mm=0.1)


def test_an_online_placement_the_twin_refuses_fails_before_anything_is_collected(tmp_path: Path) -> None:
    gr2 = next(p for p in plans(quick=True, online_placement_mm=20.0) if p.hand == "gr2")
    with pytest.raises(ConfigError, match="placement_mm"):
        run_hand(gr2, tmp_path)
    assert not (tmp_path / "gr2" / "logs").exists()  # no twin was started
