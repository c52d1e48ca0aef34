"""Pin layouts of the simulated TacThumb and TacTips."""

from __future__ import annotations

import math

import numpy as np
import pytest

from inhand.twin.layouts import (
    CapGeometry,
    hex_count,
    hex_rings,
    hexagonal_grid,
    tacthumb_layout,
    tactip_layout,
)


def _nearest(pts: np.ndarray) -> np.ndarray:
    """Naive O(N^2) nearest-neighbour distance of every point."""
    out = np.empty(len(pts))
    for i, p in enumerate(pts):
        d = [math.dist(p, q) for j, q in enumerate(pts) if j != i]
        out[i] = min(d)
    return out


@pytest.mark.parametrize(("count", "rings"), [(7, 1), (127, 6), (331, 10)])
def test_tactip_counts_are_complete_hex_rings(count: int, rings: int) -> None:
    layout = tactip_layout(count)
    assert layout.count == count
    assert hex_rings(count) == rings
    assert hex_count(rings) == count


def test_tacthumb_has_26_pins_in_13_rows_of_2_at_4mm() -> None:
    layout = tacthumb_layout()
    assert layout.count == 26
    xs = np.unique(layout.pins_mm[:, 0])
    ys = np.unique(layout.pins_mm[:, 1])
    np.testing.assert_allclose(xs, 14.0 + 4.0 * np.arange(13))
    np.testing.assert_allclose(ys, [-2.0, 2.0])
    np.testing.assert_allclose(_nearest(layout.pins_mm), 4.0)
    # distance to the nearer end of the 100 mm pad (the tip is at x = 0)
    np.testing.assert_allclose(layout.edge_mm, np.minimum(layout.pins_mm[:, 0], 100.0 - layout.pins_mm[:, 0]))
    assert layout.edge_mm[0] == 14.0


def test_incomplete_ring_count_is_refused_with_suggestions() -> None:
    with pytest.raises(ValueError, match="127"):
        tactip_layout(128)
    with pytest.raises(ValueError, match="331"):
        hex_rings(300)


def test_hex_grid_neighbours_are_one_pitch_apart_and_rings_have_6k_pins() -> None:
    pts = hexagonal_grid(4, pitch=2.5)
    np.testing.assert_allclose(_nearest(pts), 2.5, atol=1e-9)
    # ring k: 6k pins starting right after the previous rings, on the hexagon of circumradius
    # k pitches (corners at 30 + 60j deg, so side normals at 0 + 60j deg)
    normals = np.array([[math.cos(math.radians(60 * j)), math.sin(math.radians(60 * j))] for j in range(6)])
    start = 1
    for k in range(1, 5):
        ring = pts[start:start + 6 * k]
        assert len(ring) == 6 * k
        np.testing.assert_allclose((ring @ normals.T).max(axis=1), 2.5 * k * math.sqrt(3) / 2, atol=1e-9)
        assert np.hypot(ring[:, 0], ring[:, 1]).max() == pytest.approx(2.5 * k)
        start += 6 * k
    assert len(np.unique(np.round(pts, 9), axis=0)) == len(pts)


def test_hexagon_corners_point_up_and_down_like_real_frames() -> None:
    pts = tactip_layout(127).pins_mm
    top = pts[np.argmax(pts[:, 1])]
    assert top[0] == pytest.approx(0.0, abs=1e-9)
    assert np.sum(np.isclose(pts[:, 1], pts[:, 1].max())) == 1  # a corner, not a flat side


def test_tactip_pins_lie_on_the_dome_within_the_rim() -> None:
    cap = CapGeometry(40.0, 20.0)
    assert cap.sphere_radius_mm == pytest.approx(20.0)
    assert cap.rim_angle_rad == pytest.approx(math.pi / 2)
    for count in (127, 331):
        layout = tactip_layout(count, cap, coverage=0.8)
        rho = np.hypot(layout.pins_mm[:, 0], layout.pins_mm[:, 1])
        assert rho.max() == pytest.approx(0.8 * cap.rim_arc_mm)
        assert (layout.edge_mm >= 0).all()
        np.testing.assert_allclose(layout.edge_mm, cap.rim_arc_mm - rho)
    flat = CapGeometry(40.0, 8.0)
    assert flat.sphere_radius_mm == pytest.approx((400 + 64) / 16)
    with pytest.raises(ValueError, match="beyond the rim"):
        tactip_layout(331, flat, pitch_mm=3.0)


def test_layout_arrays_are_read_only() -> None:
    layout = tactip_layout(19)
    with pytest.raises(ValueError):
        layout.pins_mm[0, 0] = 1.0
