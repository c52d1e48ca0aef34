"""The simulated hands: monotonic, within the published ranges, slip as configured."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from inhand.twin.contact import grip_wave
from inhand.twin.gr2_plant import GR2_RANGES_DEG, Gr2Params, Gr2Plant, gr2_range_deg
from inhand.twin.m2_plant import M2Params, M2Plant
from inhand.twin.plant import ServoMap, SlipParams

NO_SLIP = SlipParams(sigma=0.0, bias=0.0, recovery=0.0, regrasp_sigma=0.0)


def _m2(**kw: object) -> M2Plant:
    kw.setdefault("slip", NO_SLIP)
    return M2Plant(M2Params(**kw), seed=3)  # type: ignore[arg-type]


def test_servo_map_round_trips_and_mirrors() -> None:
    m = ServoMap(id=1, lo=0.05, hi=0.6)
    r = ServoMap(id=2, lo=0.05, hi=0.6, reversed=True)
    for a in (0.0, 0.25, 0.5, 1.0):
        assert m.to_norm(m.to_ticks(a)) == pytest.approx(a, abs=1e-3)
        assert r.to_norm(r.to_ticks(a)) == pytest.approx(a, abs=1e-3)
    assert m.to_ticks(0.0) == round(0.05 * 4095) and r.to_ticks(0.0) == round(0.6 * 4095)
    with pytest.raises(ValueError, match="below"):
        ServoMap(id=1, lo=0.6, hi=0.5)


def test_m2_training_run_is_monotonic_about_half_a_mm_per_step() -> None:
    plant = _m2(backlash_steps=0.0)
    poses = np.array([plant.update(p).pose for p in plant.range_positions(40)])
    assert (np.diff(poses) > 0).all()
    steps = np.diff(poses)
    assert steps.mean() == pytest.approx(0.5, abs=0.02)
    assert steps.min() > 0.4 and steps.max() < 0.6  # "nearly linear"
    assert poses[0] == pytest.approx(0.0, abs=0.02)
    assert poses[-1] == pytest.approx(19.5, abs=0.1)  # 40 locations over ~20 mm
    st = plant.state()
    assert st.units == "mm" and st.in_contact and st.grip_force_n > 0


def test_m2_backlash_shows_on_reversal() -> None:
    plant = _m2(backlash_steps=0.4)
    down = [plant.update(plant.step_positions(k)).pose for k in range(0, 11)]
    up = [plant.update(plant.step_positions(k)).pose for k in range(10, -1, -1)][::-1]
    gap = np.array(down[1:-1]) - np.array(up[1:-1])
    # rolling down, the output trails the input by half the band; rolling up, it leads by it
    np.testing.assert_allclose(gap, -0.4 * 0.5, atol=0.02)


def test_m2_loses_contact_when_the_agonist_lets_go() -> None:
    plant = _m2()
    plant.update(plant.step_positions(4))
    held = plant.state().pose
    st = plant.update(plant.open_positions())
    assert not st.in_contact and st.grip_force_n == 0.0
    assert st.pose == held  # released: the object stays put
    assert all(not c.in_contact for c in st.contacts.values())


@pytest.mark.parametrize("sliced", [1, 8])
def test_m2_slip_per_step_has_the_configured_statistics(sliced: int) -> None:
    sigma, bias = 0.05, 0.01
    plant = M2Plant(M2Params(backlash_steps=0.0, nonlinearity_mm=0.0,
                             slip=SlipParams(sigma=sigma, bias=bias, recovery=0.0, regrasp_sigma=0.0)), seed=11)
    plant.update(plant.grasp_positions())
    increments = []
    k = 0.0
    for i in range(1500):
        direction = 1.0 if (i // 20) % 2 == 0 else -1.0  # up and down the range
        before = plant.state().slip
        for j in range(1, sliced + 1):  # a move may arrive in many emulator ticks
            plant.update(plant.step_positions(k + direction * j / sliced))
        k += direction
        increments.append((plant.state().slip - before, direction))
    inc = np.array(increments)
    noise = inc[:, 0] - bias * inc[:, 1]
    assert noise.std() == pytest.approx(sigma, rel=0.1)
    assert (inc[:, 0] * inc[:, 1]).mean() == pytest.approx(bias, abs=3 * sigma / math.sqrt(len(inc)))


def test_regrasp_draws_a_new_placement_error() -> None:
    plant = M2Plant(M2Params(slip=SlipParams(sigma=0.0, bias=0.0, recovery=0.0, regrasp_sigma=0.2)), seed=5)
    errors = []
    for _ in range(400):
        plant.update(plant.open_positions())
        errors.append(plant.update(plant.grasp_positions()).slip)
    assert np.std(errors) == pytest.approx(0.2, rel=0.15)


def test_placement_walk_is_off_by_default_and_wanders_as_set_when_on() -> None:
    """``[plant.<hand>.slip] placement_walk_mm`` (bench/online_synth.py --online-walk sets it on a
    running plant): an OU process about the grasp's placement while the object rolls (rms,
    correlation in steps of travel), reset at a grasp."""
    plant = _m2(backlash_steps=0.0)
    plant.update(plant.grasp_positions())
    rolled = [plant.update(plant.step_positions(k % 30)).placement_mm for k in range(60)]
    assert set(rolled) == {0.0}  # off: the placement stays the grasp's
    walking = dataclasses.replace(NO_SLIP, placement_walk_mm=0.3, placement_walk_steps=2.0)
    plant = M2Plant(M2Params(slip=walking, backlash_steps=0.0), placement_mm=1.0, seed=4)
    walk = []
    for _ in range(40):  # grasps, each rolled 20 steps down and back
        plant.update(plant.open_positions())
        assert plant.update(plant.grasp_positions()).placement_mm == 1.0  # reset at each grasp
        for k in list(range(1, 21)) + list(range(19, -1, -1)):
            walk.append(plant.update(plant.step_positions(k)).placement_mm - 1.0)
    w = np.array(walk)
    assert np.std(w) == pytest.approx(0.3, rel=0.15)
    lag1 = np.corrcoef(w[:-1], w[1:])[0, 1]  # one step of travel apart: exp(-1/2)
    assert lag1 == pytest.approx(math.exp(-0.5), abs=0.1)
    plant.placement_walk_mm = 0.0  # turned off while holding: the wander dies out
    for k in range(1, 21):
        last = plant.update(plant.step_positions(k)).placement_mm
    assert abs(last - 1.0) < 1e-3


def test_m2_load_hook_stops_a_torque_limited_agonist() -> None:
    plant = _m2()
    plant.on_tick(plant.grasp_positions())
    ago = plant.p.agonist.id
    grasp = plant.grasp_positions()[ago]
    open_ticks = plant.open_positions()[ago]
    assert plant.external_load(ago, open_ticks) == 0.0
    at_grasp = plant.external_load(ago, grasp)
    assert at_grasp == pytest.approx(plant.state().grip_force_n / plant.p.full_load_n, rel=0.01)
    assert at_grasp > 0  # the object pushes the agonist back towards lower ticks
    assert plant.external_load(ago, grasp + 40) > at_grasp  # harder the further it closes
    stop = plant.yield_position(ago, 0.4)
    assert abs(plant.external_load(ago, stop)) >= 0.4 > abs(plant.external_load(ago, stop - 1))
    assert plant.external_load(99, 100) == 0.0


@pytest.mark.parametrize("diameter", sorted(GR2_RANGES_DEG))
def test_gr2_range_per_cylinder_matches_table_1(diameter: float) -> None:
    plant = Gr2Plant(Gr2Params(slip=NO_SLIP, backlash=0.0), diameter_mm=diameter, seed=1)
    poses = np.array([plant.update(p).pose for p in plant.range_positions(40)])
    lo, hi = GR2_RANGES_DEG[diameter]
    assert (np.diff(poses) > 0).all()
    assert poses[0] == pytest.approx(lo, abs=0.05)
    assert poses[-1] == pytest.approx(hi, abs=0.05)
    assert plant.update(plant.grasp_positions()).pose == pytest.approx(0.0, abs=0.5)
    assert plant.state().units == "deg"
    # beyond the range the object does not turn further
    below = plant.positions_at(plant.d_range[0] - 0.05)
    assert plant.update(below).pose == pytest.approx(lo, abs=0.05)


def test_gr2_range_interpolates_between_cylinders() -> None:
    lo, hi = gr2_range_deg(22.5)
    assert GR2_RANGES_DEG[20.0][0] < lo < GR2_RANGES_DEG[25.0][0]
    assert GR2_RANGES_DEG[25.0][1] < hi < GR2_RANGES_DEG[20.0][1]
    with pytest.raises(ValueError, match="GR2"):
        gr2_range_deg(80.0)


def test_gr2_grip_force_is_wave_like_along_the_range() -> None:
    plant = Gr2Plant(Gr2Params(slip=NO_SLIP), diameter_mm=20.0, seed=1)
    force = np.array([plant.update(p).grip_force_n for p in plant.range_positions(40)])
    k = int(np.argmax(force))
    assert 5 < k < 35  # rises, then falls: an interior maximum
    assert force.max() / force.min() > 1.3


def test_gr2_torque_limited_finger_keeps_the_grasp_force() -> None:
    plant = Gr2Plant(Gr2Params(slip=NO_SLIP, nonlinearity=0.0), diameter_mm=25.0, seed=1)
    left, right = plant.p.left.id, plant.p.right.id
    start = plant.positions_at(0.0)
    plant.on_tick(start)
    # left pushes (position control); right, torque-limited at 0.2, yields to where it holds
    for d in np.linspace(0.0, 0.1, 6):
        pos = plant.positions_at(d)
        plant.on_tick({left: pos[left], right: plant.state().positions[right]})
        held = plant.yield_position(right, 0.2)
        st = plant.update({left: pos[left], right: held})
        assert abs(plant.external_load(right, held)) >= 0.2
        assert st.grip_force_n / _wave(plant, st.pose) == pytest.approx(0.2 * plant.p.full_load_n, rel=0.02)
    assert st.pose > 5.0  # the push turned the object clockwise
    # the signs of the load follow each servo's direction of closing
    assert plant.external_load(left, pos[left]) > 0 > plant.external_load(right, held)


def _wave(plant: Gr2Plant, pose: float) -> float:
    p = plant.p
    lo, hi = plant.range_deg
    return grip_wave((pose - lo) / (hi - lo), p.wave_amplitude, p.wave_cycles, p.wave_peak)


def test_gr2_placement_shifts_both_contacts_alike() -> None:
    a = Gr2Plant(Gr2Params(slip=NO_SLIP), diameter_mm=20.0, placement_mm=0.0, seed=1)
    b = Gr2Plant(Gr2Params(slip=NO_SLIP), diameter_mm=20.0, placement_mm=3.0, seed=1)
    pa, pb = a.update(a.grasp_positions()), b.update(b.grasp_positions())
    for side in ("left", "right"):
        assert pb.contacts[side].center_mm[0] - pa.contacts[side].center_mm[0] == pytest.approx(3.0, abs=0.05)


def test_plants_refuse_bad_positions() -> None:
    plant = _m2()
    with pytest.raises(ValueError, match="no position for servo"):
        plant.update({1: 100})
    with pytest.raises(ValueError, match="outside"):
        plant.update({1: 5000, 2: 100})
    with pytest.raises(ValueError, match="share servo id"):
        M2Params(antagonist=ServoMap(id=3), agonist=ServoMap(id=3))
    with pytest.raises(ValueError, match="non-monotonic"):
        M2Params(nonlinearity_mm=10.0)
