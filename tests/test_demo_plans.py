"""The demo's plans: what each hand runs, quick and full."""

from __future__ import annotations

import numpy as np

from hub.experiment import _configure, plans
from hub.manipulation.online import make_targets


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
