"""Synthetic training sets from the twin: real renderer, detector and tracker per frame, true poses
stored, files verifiable; and the twin's calibration knobs (grasp placement, grip noise, rows)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from inhand.common.errors import UsageError
from inhand.edge.track import canonical_order
from inhand.hub.dataset import load_dataset
from inhand.twin.config import load_twin_config
from inhand.twin.gr2_plant import Gr2Params, Gr2Plant
from inhand.twin.m2_plant import M2Params, M2Plant
from inhand.twin.plant import SlipParams
from inhand.twin.synth import (
    SynthPlan,
    TwinSynth,
    class_values,
    config_with,
    synth_sets,
    write_sets,
)
from inhand.twin.world import World

pytestmark = pytest.mark.slow  # in-process twin sessions or a whole CLI run: not in make test-fast

REPO = Path(__file__).resolve().parents[2]
GR2 = REPO / "deploy/rigs/gr2/twin.toml"
M2 = REPO / "deploy/rigs/m2/twin.toml"
SMALL = SynthPlan(classes=8, frames_per_class=3, reference_frames=5)


@pytest.fixture(scope="module")
def gr2_sets() -> list:
    return list(synth_sets(load_twin_config(GR2), 2, SMALL))


def test_a_set_holds_k_frames_per_class_with_true_poses(gr2_sets: list) -> None:
    ds = gr2_sets[0]
    assert (ds.hand, ds.units, ds.sensor_names, ds.pin_counts) == ("gr2", "deg", ("left", "right"), (127, 127))
    assert ds.n_frames == 8 * 3 and ds.frames_per_move == 3
    assert np.array_equal(ds.classes, np.repeat(np.arange(8), 3))
    # labels are the classes' nominal orientations: Table I's range in equal steps
    assert ds.class_values[0] == pytest.approx(-34.4) and ds.class_values[-1] == pytest.approx(32.3)
    assert np.allclose(ds.labels, ds.class_values[ds.classes])
    # the twin's true pose per frame, close to (not equal to) the nominal one, rising with the class
    assert ds.true_pose_fields[:4] == ("pose", "grip_force", "placement_mm", "world_seq")
    assert ds.label_field == "pose"
    truth = ds.truth()
    assert np.array_equal(truth, ds.true_pose[:, 0])
    assert np.all(np.abs(truth - ds.labels) < 2.0) and not np.allclose(truth, ds.labels)
    assert np.all(np.diff(truth.reshape(8, 3).mean(axis=1)) > 5.0)
    assert np.all(ds.true_pose[:, 1] > 0)  # grip force while in contact
    # one move per class: frames of a move share an epoch; capture times follow the camera clock
    assert np.array_equal(ds.epochs.reshape(8, 3), np.repeat(ds.epochs[::3][:, None], 3, axis=1))
    assert len(np.unique(ds.epochs)) == 8
    t = ds.capture_ns[:, 0]
    assert np.all(np.diff(t) > 0) and np.array_equal(ds.capture_ns[:, 0], ds.capture_ns[:, 1])
    assert ds.seen.mean() > 0.99
    assert ds.extra["source"] == "twin-synth" and ds.extra["twin"]["plant"]["slip"]["placement_sigma_mm"] >= 0


def test_the_pins_are_tracked_from_rendered_frames_and_deflect_in_contact(gr2_sets: list) -> None:
    ds = gr2_sets[0]
    defl = np.linalg.norm(ds.deflections, axis=2)  # (S, P) px
    assert defl.max() > 2.0  # pins move a fraction of a pitch (28 px) in a grasp
    assert defl.max() < 15.0
    # the real detector's noise on one pin between frames of one move: small but not zero
    per_move = ds.pins.reshape(8, 3, -1, 2)
    spread = per_move.std(axis=1).mean()
    assert 0.005 < spread < 0.5


def test_reference_pins_are_the_detected_rest_pins() -> None:
    cfg = load_twin_config(GR2)
    synth = TwinSynth(cfg, SMALL)
    world = World.from_config(cfg)
    for name, ref in synth.references.items():
        true = world.references()[name].astype(np.float64)
        a, b = ref[canonical_order(ref)], true[canonical_order(true)]
        assert a.shape == b.shape
        assert np.abs(a - b).max() < 0.3  # px: the median of rendered rest frames


def test_sets_of_a_session_differ_and_a_seed_repeats_them(gr2_sets: list) -> None:
    a, b = gr2_sets
    assert not np.allclose(a.pins, b.pins)  # a new grasp, new placement error, new noise
    assert np.array_equal(a.reference, b.reference)  # one edge calibration per session
    # each set is a new grasp: its own placement error (twin.toml: 0.45 mm rms), fixed within it
    for ds in (a, b):
        assert np.ptp(ds.true_pose[:, 2]) == 0.0
        assert np.all(np.diff(ds.true_pose[:, 3]) >= 0)  # world seq
    assert a.true_pose[0, 2] != b.true_pose[0, 2]
    again = next(synth_sets(load_twin_config(GR2), 1, SMALL))
    assert np.array_equal(again.pins, a.pins) and np.array_equal(again.true_pose, a.true_pose)
    other = next(synth_sets(config_with(load_twin_config(GR2), seed=7), 1, SMALL))
    assert not np.allclose(other.true_pose[:, 0], a.true_pose[:, 0])


def test_m2_sets_step_half_a_millimetre_from_the_grasp(tmp_path: Path) -> None:
    cfg = load_twin_config(M2)
    assert np.allclose(class_values(cfg, 40), 0.5 * np.arange(40))
    plan = SynthPlan(classes=6, frames_per_class=0, reference_frames=5)  # 0: the paper's 15
    paths = write_sets(cfg, 1, tmp_path, plan, prefix="m2-")
    assert [p.name for p in paths] == ["m2-01.npz"]
    ds = load_dataset(paths[0])  # verifies the checksum and the manifest
    assert (ds.hand, ds.units, ds.frames_per_move, ds.n_frames) == ("m2", "mm", 15, 90)
    assert ds.sensor_names == ("thumb",) and ds.pin_counts == (26,)
    assert ds.label_field == "pose" and ds.object == "cylinder-25mm"
    means = ds.truth().reshape(6, 15).mean(axis=1)
    assert np.all(np.diff(means) > 0.2)


def test_the_cli_writes_the_files_and_reports(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from inhand.hub.cli import main

    rc = main(["synth", "--config", str(GR2), "--sets", "1", "--out", str(tmp_path / "o"), "--seed", "3",
               "--classes", "4", "--frames", "2", "--object-mm", "25"])
    assert rc == 0
    out = capsys.readouterr()
    assert "set_01.npz" in out.out and "1 sets of gr2 / 25 mm" in out.out
    assert "synth: 8/8 (100 %" in out.err  # the progress line
    ds = load_dataset(tmp_path / "o" / "set_01.npz")
    assert ds.class_values[0] == pytest.approx(-26.9) and ds.object == "cylinder-25mm"


@pytest.mark.parametrize("argv, message", [
    (["--sets", "0"], "--sets must be at least 1"),
    (["--sets", "1", "--object-mm", "60"], "--object-mm 60"),
    (["--sets", "1", "--seed", "-1"], "--seed must be >= 0"),
])
def test_the_cli_refuses_bad_arguments(tmp_path: Path, argv: list[str], message: str,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    from inhand.hub.cli import main

    assert main(["synth", "--config", str(GR2), "--out", str(tmp_path), *argv]) == 2
    assert message in capsys.readouterr().err
    with pytest.raises(UsageError):
        config_with(load_twin_config(GR2), object_mm=5.0)


# --- the calibration knobs of the plant and the layout --------------------------------------------

NO_SLIP = SlipParams(sigma=0.0, bias=0.0, recovery=0.0, regrasp_sigma=0.0)


def _grasps(plant: M2Plant | Gr2Plant, n: int) -> list:
    states = []
    for _ in range(n):
        plant.update(plant.open_positions())
        states.append(plant.update(plant.grasp_positions()))
    return states


def test_each_grasp_places_the_object_off_by_the_configured_rms() -> None:
    slip = replace(NO_SLIP, placement_sigma_mm=0.4)
    plant = Gr2Plant(Gr2Params(slip=slip), diameter_mm=20.0, placement_mm=1.0, seed=3)
    placements = np.array([s.placement_mm for s in _grasps(plant, 400)])
    assert abs(placements.mean() - 1.0) < 0.06 and placements.std() == pytest.approx(0.4, rel=0.12)
    # the contacts follow the grasp's placement: both tips shift alike (seed 001, Table III)
    s = plant.update(plant.grasp_positions())
    ref = Gr2Plant(Gr2Params(slip=NO_SLIP), diameter_mm=20.0, placement_mm=s.placement_mm, seed=3)
    r = ref.update(ref.grasp_positions())
    for name in ("left", "right"):
        assert s.contacts[name].center_mm[0] == pytest.approx(r.contacts[name].center_mm[0], abs=1e-9)
    # off by default: the configured placement exactly
    plain = Gr2Plant(Gr2Params(slip=NO_SLIP), diameter_mm=20.0, placement_mm=1.0, seed=3)
    assert {st.placement_mm for st in _grasps(plain, 5)} == {1.0}


def test_a_session_can_place_its_grasps_more_tightly_than_its_training_grasps() -> None:
    slip = replace(NO_SLIP, placement_sigma_mm=0.45)
    plant = Gr2Plant(Gr2Params(slip=slip), diameter_mm=20.0, placement_mm=-1.2, seed=5)
    assert plant.placement_sigma_mm == 0.45  # the slip parameters' by default
    plant.placement_sigma_mm = 0.1  # an online session's jig
    jig = np.array([s.placement_mm for s in _grasps(plant, 400)])
    assert abs(jig.mean() + 1.2) < 0.02 and jig.std() == pytest.approx(0.1, rel=0.12)
    plant.placement_sigma_mm = 0.0
    assert {s.placement_mm for s in _grasps(plant, 3)} == {-1.2}  # exactly, the last error dropped


@pytest.mark.parametrize("slices", [1, 7])
def test_grip_noise_has_the_configured_rms_however_moves_are_sliced(slices: int) -> None:
    slip = replace(NO_SLIP, force_rms=0.05, force_corr_steps=0.3)
    noisy = M2Plant(M2Params(slip=slip, backlash_steps=0.0, grip_variation=0.0), seed=11)
    clean = M2Plant(M2Params(slip=NO_SLIP, backlash_steps=0.0, grip_variation=0.0), seed=11)
    ratios = []
    for p in (noisy, clean):
        p.update(p.grasp_positions())
    for k in range(1, 301):
        for j in range(1, slices + 1):
            pos = noisy.step_positions((k - 1 + j / slices) % 30)
            a, b = noisy.update(pos), clean.update(pos)
        ratios.append(a.grip_force_n / b.grip_force_n - 1.0)
    r = np.array(ratios)
    assert r.std() == pytest.approx(0.05, rel=0.2)
    assert abs(np.corrcoef(r[:-1], r[1:])[0, 1]) < 0.25  # nearly independent from step to step
    # the servos' load (what stops a torque-limited finger) stays the noise-free one
    pos = noisy.step_positions(3)
    assert noisy.external_load(noisy.servo_ids[0], pos[noisy.servo_ids[0]]) == pytest.approx(
        clean.external_load(clean.servo_ids[0], pos[clean.servo_ids[0]]))


def test_the_calibrated_tacthumb_has_its_first_row_away_from_the_tip() -> None:
    world = World.from_config(load_twin_config(M2))
    xs = world.sensors["thumb"].layout.pins_mm[:, 0]
    assert xs.min() == pytest.approx(22.0) and xs.max() == pytest.approx(70.0)
    default = World.from_config(replace(load_twin_config(M2), sensors={}))
    assert default.sensors["thumb"].layout.pins_mm[:, 0].min() == pytest.approx(14.0)


def test_alternate_direction_steps_every_second_set_down_and_flips_the_friction() -> None:
    # Training both ways is what lets a model read the rolling friction's shear of either
    # direction (manipulation moves both ways); the stored rows stay in capture order.
    plan = replace(SMALL, direction="alternate")
    up, down = synth_sets(load_twin_config(GR2), 2, plan)
    assert (up.extra["direction"], down.extra["direction"]) == ("up", "down")
    assert np.array_equal(up.classes, np.repeat(np.arange(8), 3))
    assert np.array_equal(down.classes, np.repeat(np.arange(8)[::-1], 3))
    assert np.all(np.diff(down.capture_ns[:, 0]) > 0)
    friction = {ds.extra["direction"]: ds.true_pose[:, ds.true_pose_fields.index("friction")] for ds in (up, down)}
    assert friction["up"].mean() > 0.5 and friction["down"].mean() < -0.5
    # the true pose falls through a descending set
    assert np.all(np.diff(down.truth().reshape(8, 3).mean(axis=1)) < -5.0)
    with pytest.raises(ValueError, match="direction"):
        SynthPlan(direction="sideways")
