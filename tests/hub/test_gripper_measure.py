"""``gripper measure``: a hand's class map found on the hand, here a twin hand whose physics
differ from the shipped config (an M2 that rolls 0.4 mm per configured step, a GR2 holding a
25 mm cylinder with the 20 mm one's range), read through the plant's pose, then checked by
moving with what was saved; and the CLI through the twin's world over Zenoh."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from inhand.hub.gripper import make_gripper
from inhand.hub.gripper.calibration import load_calibration
from inhand.hub.gripper.measure import MeasureError, measure
from inhand.hub.hands.gr2 import Gr2Classes
from inhand.hub.hands.m2 import M2Classes
from inhand.twin.rig import TwinRig
from tests.conftest import REPO
from tests.gripper_rig import twin_rig

pytestmark = [pytest.mark.system, pytest.mark.timeout(180)]


def test_the_m2_step_is_scaled_to_roll_half_a_millimetre_a_class() -> None:
    with twin_rig("m2", 2, speed=8.0, plant={"mm_per_step": 0.4}) as rig, make_gripper(rig.config) as g:
        read = lambda: rig.plant.state().pose  # noqa: E731
        cal, report = measure(g, read, per_class=0.5, trial=10)
        assert report["rolled_mm_per_class"] == pytest.approx(0.4, abs=0.02)
        assert isinstance(cal.classes, M2Classes)
        assert cal.classes.step_antagonist == pytest.approx(0.0125, rel=0.05)
        assert cal.classes.step_agonist / cal.classes.step_antagonist == pytest.approx(0.5)  # the 2:1 kept
        # the measured classes fit the configured range: the saved limits stay the config's (the
        # servos' own, the whole turn here, bounded only the measuring)
        assert (cal.servos["antagonist"].min_ticks, cal.servos["antagonist"].max_ticks) == (205, 2457)
        # with what was measured, 20 classes roll 10 mm
        start = read()
        g.move_to_class(20)
        assert read() - start == pytest.approx(10.0, abs=0.3)


def test_the_gr2_range_is_where_the_object_stops_turning() -> None:
    with twin_rig("gr2", 2, speed=8.0, diameter_mm=25.0) as rig, make_gripper(rig.config) as g:
        read = lambda: rig.plant.state().pose  # noqa: E731
        cal, report = measure(g, read)
        assert isinstance(cal.classes, Gr2Classes)
        lo, hi = rig.plant.d_range  # the fingertips' travel for this cylinder
        inc = 0.291 / 39  # the walk's step: the shipped range's increment
        assert cal.classes.range_lo == pytest.approx(lo * 0.98, abs=1.5 * inc)
        assert cal.classes.range_hi == pytest.approx(hi * 0.98, abs=1.5 * inc)
        assert report["end_lo"] == report["end_hi"] == "the object stopped turning"
        # the orientations at the ends: seed 001 Table I's 25 mm cylinder, -26.9..26.0 deg
        assert report["pose_lo"] == pytest.approx(-26.9, abs=2.5) and report["pose_hi"] == pytest.approx(26.0, abs=2.5)
        g.move_to_class(0)
        assert read() == pytest.approx(report["pose_lo"], abs=2.0)


def test_a_gr2_without_a_pose_to_watch_is_refused_before_it_moves() -> None:
    with twin_rig("gr2", 2, speed=8.0) as rig, make_gripper(rig.config) as g:
        with pytest.raises(MeasureError, match="watching the object turn"):
            measure(g, lambda: None)
        assert g.state().grasped  # the grasp it made first is kept; nothing else moved


@pytest.mark.slow
def test_the_command_reads_the_twins_world_and_saves_what_it_measured(tmp_path: Path) -> None:
    m2 = REPO / "deploy" / "rigs" / "m2"
    with TwinRig(m2 / "twin.toml", [], tmp_path / "logs") as twin:
        cal = tmp_path / "cal.toml"
        base = [sys.executable, "-m", "inhand.hub.cli", "gripper", "--config", str(m2 / "gripper.toml"), "--port",
                twin.port, "--calibration", str(cal)]
        refused = subprocess.run([*base, "measure", "--truth", str(m2 / "hub.toml")], cwd=REPO, capture_output=True,
                                 text=True, timeout=60)
        assert refused.returncode == 2 and "run `inhand-hub gripper ... calibrate` first" in refused.stderr
        assert subprocess.run([*base, "calibrate"], cwd=REPO, capture_output=True, timeout=60).returncode == 0
        done = subprocess.run(
            [sys.executable, "-m", "inhand.hub.cli", "gripper", "--config", str(m2 / "gripper.toml"), "--port",
             twin.port, "--calibration", str(cal), "measure", "--truth", str(m2 / "hub.toml"),
             "--connect", twin.endpoint, "--mode", "client", "--json"],
            cwd=REPO, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stdout + done.stderr
    saved = load_calibration(cal)
    assert saved.source == "bus" and saved.grasp
    assert isinstance(saved.classes, M2Classes)
    # the shipped twin rolls 0.5 mm a class: the step stays what it was, within the reading's noise
    assert saved.classes.step_antagonist == pytest.approx(0.01, rel=0.05)
    assert '"measured"' in done.stdout and dataclasses.is_dataclass(saved)


def test_the_saved_limits_widen_only_as_far_as_the_measured_classes_need() -> None:
    """An M2 rolling 0.25 mm a step needs twice the step: 39 of them take the antagonist below
    the configured range (a < 0) but not below its servo's own limit."""
    with twin_rig("m2", 2, speed=8.0, plant={"mm_per_step": 0.25}) as rig, make_gripper(rig.config) as g:
        cal, report = measure(g, lambda: rig.plant.state().pose, per_class=0.5, trial=10)
        ant = cal.servos["antagonist"]
        lowest = ant.to_ticks(g.start_pose()["antagonist"] - 39 * cal.classes.step_antagonist)  # type: ignore[attr-defined]
        margin = round(0.02 * 4095 * (ant.hi - ant.lo))  # for a later grasp a little elsewhere
        assert 0 <= ant.min_ticks < 205 and abs(ant.min_ticks - max(0, lowest - margin)) <= 1, (ant.min_ticks, lowest)
        assert ant.max_ticks == 2457  # nothing needed above: the config's
        g.move_to_class(39)  # and the hand goes there
