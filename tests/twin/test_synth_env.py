"""The in-process online environment over the twin: moves walk the range, truth follows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from inhand.hub.manipulation.loop import FilterConfig, manipulate
from inhand.hub.perception.features import FeatureSet
from inhand.hub.perception.improved import make_method
from inhand.twin.config import load_twin_config
from inhand.twin.synth import SynthPlan, TwinSynth
from inhand.twin.synth_env import SynthEnvironment

pytestmark = pytest.mark.slow  # in-process twin sessions or a whole CLI run: not in make test-fast

REPO = Path(__file__).resolve().parents[2]
PLAN = SynthPlan(classes=8, frames_per_class=3, reference_frames=5, direction="alternate")


@pytest.fixture(scope="module")
def session() -> tuple[TwinSynth, FeatureSet]:
    synth = TwinSynth(load_twin_config(REPO / "deploy/rigs/gr2/twin.toml"), PLAN)
    train = FeatureSet.concat([synth.collect_set(i).feature_set(group=i) for i in range(2)])
    return synth, train


def test_moves_walk_the_range_and_the_true_pose_follows(session: tuple[TwinSynth, FeatureSet]) -> None:
    synth, train = session
    env = SynthEnvironment(synth, frames=2, start=4)
    assert env.position() == 4
    x = env.observe()
    assert x.shape == (2, train.X.shape[1]) and np.isfinite(x).all()
    before = env.true_location()
    env.move(2)
    after = env.true_location()
    spacing = float(np.diff(train.class_values).mean())
    assert env.position() == 6 and env.moves == 1
    assert after - before == pytest.approx(2 * spacing, abs=0.3 * spacing)
    with pytest.raises(ValueError, match="leaves the range"):
        env.move(5)
    with pytest.raises(ValueError, match="outside"):
        SynthEnvironment(synth, frames=2, start=8)


def test_the_loop_follows_targets_on_the_class_grid(session: tuple[TwinSynth, FeatureSet]) -> None:
    synth, train = session
    model = make_method("paper").fit(train.X, train.classes, train.n_classes, class_values=train.class_values)
    v = train.class_values
    targets = v[[2, 2, 6, 6, 4]]
    run = manipulate(SynthEnvironment(synth, frames=3, start=4), model, targets, v, FilterConfig(max_step=4))
    # 8 classes ~9.5 deg apart: the hand lands on the target class each time, within slip
    assert run.errors.max() < 0.5 * float(np.diff(v).mean())


def test_a_held_grasp_keeps_its_placement_and_a_new_one_draws_another(
        session: tuple[TwinSynth, FeatureSet]) -> None:
    """Successive runs (``holding``) start from the grasp the last run left: the same placement
    error, the object walked back to the start class; a new environment without it regrasps."""
    synth, _train = session
    assert synth.plant._slip_params.placement_sigma_mm > 0  # the shipped twin scatters its grasps
    first = SynthEnvironment(synth, frames=1, start=4)
    placed = synth.plant.placement_now
    first.move(2)
    again = SynthEnvironment(synth, frames=1, start=4, holding=first.position())
    assert again.position() == 4 and synth.plant.placement_now == placed
    assert synth.plant.state().in_contact
    fresh = SynthEnvironment(synth, frames=1, start=4)
    assert fresh.position() == 4 and synth.plant.placement_now != placed
    with pytest.raises(ValueError, match="holding class 9"):
        SynthEnvironment(synth, frames=1, start=4, holding=9)
