"""The contact model: geometry per hand and the pin displacement law."""

from __future__ import annotations

import math

import numpy as np
import pytest

from inhand.twin.config import SensorSection, build_sensor, contact_defaults
from inhand.twin.contact import (
    ContactParams,
    ContactState,
    contact_depth,
    gr2_contacts,
    grip_wave,
    no_contact,
    pin_displacements,
    thumb_contact,
)


def _reference(pins: np.ndarray, edge: np.ndarray, st: ContactState, p: ContactParams) -> np.ndarray:
    """The displacement law written out pin by pin, straight from its definition."""
    out = np.zeros((len(pins), 3))
    wx, wy = st.widths_mm
    for i, ((x, y), e) in enumerate(zip(pins, edge, strict=True)):
        dx = x - st.center_mm[0] - st.lag_mm
        dy = y - st.center_mm[1]
        g = math.exp(-0.5 * ((dx / wx) ** 2 + (dy / wy) ** 2))
        g *= 1.0 - math.exp(-0.5 * (e / p.edge_fade_mm) ** 2)
        # skin height z = depth * g: the pin tip moves by lever * (-grad z) ... away from the centre
        out[i, 0] = p.lever_mm * st.depth_mm * g * dx / wx**2 + st.shear_mm * g
        out[i, 1] = p.lever_mm * st.depth_mm * g * dy / wy**2
        out[i, 2] = p.normal_gain * st.depth_mm * g
    return out


def test_displacements_match_the_naive_reference(rng: np.random.Generator) -> None:
    params = ContactParams(lever_mm=3.0, edge_fade_mm=5.0, normal_gain=0.5)
    pins = rng.uniform(-20, 20, (200, 2))
    edge = rng.uniform(0, 15, 200)
    for _ in range(5):
        st = ContactState(center_mm=tuple(rng.uniform(-5, 5, 2)), depth_mm=float(rng.uniform(0.2, 3)),
                          widths_mm=tuple(rng.uniform(2, 10, 2)), shear_mm=float(rng.normal(0, 0.2)),
                          lag_mm=float(rng.normal(0, 0.1)), force_n=2.0)
        np.testing.assert_allclose(pin_displacements(pins, edge, st, params),
                                   _reference(pins, edge, st, params), rtol=1e-12, atol=1e-15)


def test_no_contact_moves_nothing() -> None:
    pins = np.zeros((5, 2))
    assert not pin_displacements(pins, np.ones(5), no_contact(), ContactParams()).any()
    assert thumb_contact(5.0, 25.0, force_n=0.0).in_contact is False


def test_displacement_falls_off_beyond_the_contact_width() -> None:
    params = ContactParams(edge_fade_mm=0.0)
    st = thumb_contact(10.0, 25.0, 3.0, params=params)
    wx = st.widths_mm[0]
    x = st.center_mm[0] + np.linspace(wx, 5 * wx, 40)  # a line of pins outward from one width
    pins = np.stack([x, np.zeros_like(x)], axis=1)
    d = pin_displacements(pins, np.full(40, 50.0), st, params)
    mag = np.linalg.norm(d, axis=1)
    assert (np.diff(mag) < 0).all()
    assert mag[-1] < 0.01 * mag[0]
    # and the in-plane bulge pushes pins away from the contact on both sides
    both = np.stack([st.center_mm[0] + np.array([-wx, wx]), [0.0, 0.0]], axis=1)
    dx = pin_displacements(both, np.full(2, 50.0), st, params)[:, 0]
    assert dx[0] < 0 < dx[1]


def test_displacement_grows_with_force_and_indentation() -> None:
    model, _ = build_sensor("thumb", SensorSection(kind="tacthumb"))
    prev_px = 0.0
    prev_depth = 0.0
    for force in (0.5, 1.0, 2.0, 4.0, 8.0):
        st = thumb_contact(10.0, 25.0, force, params=model.contact)
        assert st.depth_mm > prev_depth
        px = float(np.abs(model.pins_px(st) - model.rest_pins_px()).sum())
        assert px > prev_px
        prev_px, prev_depth = px, st.depth_mm
    assert contact_depth(1e6, ContactParams(max_depth_mm=4.0)) == 4.0


def test_bigger_cylinder_deforms_a_wider_area() -> None:
    widths = [thumb_contact(5.0, d, 3.0).widths_mm[0] for d in (20.0, 25.0, 30.0)]
    assert widths[0] < widths[1] < widths[2]


def test_hysteresis_rolling_up_and_down_differ_with_the_motion_sign() -> None:
    model, _ = build_sensor("thumb", SensorSection(kind="tacthumb"))
    rest = model.rest_pins_px()
    down = thumb_contact(10.0, 25.0, 3.0, friction=+1.0, params=model.contact)  # arrived rolling +x
    up = thumb_contact(10.0, 25.0, 3.0, friction=-1.0, params=model.contact)
    near = np.abs(model.layout.pins_mm[:, 0] - down.center_mm[0]) < 2 * down.widths_mm[0]
    dx_down = (model.pins_px(down) - rest)[near, 0].mean()
    dx_up = (model.pins_px(up) - rest)[near, 0].mean()
    # the skin is dragged along the motion: + after rolling towards +x (the palm)
    assert dx_down > dx_up
    # small: a fraction of the displacement itself, much less than a pitch
    span = np.abs(model.pins_px(down) - rest).max()
    assert 0.02 * span < dx_down - dx_up < 0.5 * span


def test_fewer_pins_are_displaced_near_the_thumb_tip() -> None:
    model, _ = build_sensor("thumb", SensorSection(kind="tacthumb"))

    def moved(pose: float) -> int:
        d = model.displacements_mm(thumb_contact(pose, 25.0, 3.0, params=model.contact))
        return int((np.hypot(d[:, 0], d[:, 1]) > 0.1).sum())

    near_tip = [moved(p) for p in (0.0, 1.0, 2.0)]
    far = [moved(p) for p in (12.0, 15.0, 19.5)]
    assert max(near_tip) < min(far)


def test_gr2_contacts_are_on_opposite_sides_and_placement_shifts_both() -> None:
    params = contact_defaults("tactip")
    c = gr2_contacts(20.0, 20.0, 3.0, params=params)
    s = 10.0 * math.radians(20.0)
    assert c["left"].center_mm[0] == pytest.approx(-s)
    assert c["right"].center_mm[0] == pytest.approx(+s)
    shifted = gr2_contacts(20.0, 20.0, 3.0, placement_mm=2.0, params=params)
    for side in ("left", "right"):
        assert shifted[side].center_mm[0] - c[side].center_mm[0] == pytest.approx(2.0)
    # friction follows each sensor's own contact motion: opposite shears
    moving = gr2_contacts(0.0, 20.0, 3.0, friction=1.0, params=params)
    assert moving["left"].shear_mm < 0 < moving["right"].shear_mm


def test_gr2_pins_differ_between_orientations_more_than_noise() -> None:
    model, _ = build_sensor("left", SensorSection(kind="tactip", side="left"))
    a = model.pins_px(gr2_contacts(0.0, 20.0, 3.0, params=model.contact)["left"])
    b = model.pins_px(gr2_contacts(1.7, 20.0, 3.0, params=model.contact)["left"])  # one class step
    assert np.abs(a - b).max() > 0.5  # px; the renderer's jitter is 0.08 px


def test_grip_wave_rises_and_falls_along_the_range() -> None:
    u = np.linspace(0, 1, 101)
    w = np.array([grip_wave(x, 0.25, 1.0, 0.6) for x in u])
    assert w.max() == pytest.approx(1.25, abs=1e-3)
    assert u[np.argmax(w)] == pytest.approx(0.6)
    assert w.min() >= 0.75 - 1e-9
    slope = np.abs(np.gradient(w, u))
    assert slope[60] < 0.1 * slope.max()  # flat top: the paper's least informative region
