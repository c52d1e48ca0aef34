"""The V fitted to error-by-placement curves (seed 001 Table III's shape)."""

from __future__ import annotations

import numpy as np
import pytest

from inhand.experiments.placement_curve import fit_v

PLACEMENTS = np.array([-3.0, -1.5, 0.0, 1.5, 3.0])


def sse(x: np.ndarray, y: np.ndarray, floor: float, at: float, slope: float) -> float:
    return float(((floor + slope * np.abs(x - at) - y) ** 2).sum())


def test_recovers_a_noise_free_v() -> None:
    y = 2.5 + 4.0 * np.abs(PLACEMENTS - 0.6)
    f = fit_v(PLACEMENTS, y, step_mm=0.01)
    assert f.at_mm == pytest.approx(0.6, abs=0.01)
    assert f.floor == pytest.approx(2.5, abs=0.05)
    assert f.slope == pytest.approx(4.0, abs=0.05)
    assert f.rms_residual < 0.05


@pytest.mark.parametrize("seed", range(5))
def test_no_worse_than_a_brute_force_search(seed: int) -> None:
    """The naive reference: every (floor >= 0, apex, slope >= 0) on a grid; the fit must not
    lose to it."""
    rng = np.random.default_rng(seed)
    x = np.sort(rng.uniform(-3, 3, 7))
    y = rng.uniform(0, 4) + rng.uniform(1, 8) * np.abs(x - rng.uniform(-2, 2)) + rng.normal(0, 1, 7)
    y = np.abs(y)
    f = fit_v(x, y, step_mm=0.002)
    fl, at, k = np.meshgrid(np.linspace(0, 10, 51), np.linspace(x.min(), x.max(), 61),
                            np.linspace(0, 12, 49), indexing="ij")
    model = fl[..., None] + k[..., None] * np.abs(x - at[..., None])  # (51, 61, 49, 7)
    best = float(((model - y) ** 2).sum(axis=-1).min())
    assert sse(x, y, f.floor, f.at_mm, f.slope) <= best + 1e-9
    assert f.floor >= 0 and f.slope >= 0
    assert f.rms_residual == pytest.approx(np.sqrt(sse(x, y, f.floor, f.at_mm, f.slope) / len(x)))


def test_floor_never_below_zero() -> None:
    # a sharp bottom at the class grid, as the twin's curve: the free V would dip below 0
    y = np.array([19.3, 10.9, 4.5, 1.4, 6.4])
    free_floor = np.polyfit(np.abs(PLACEMENTS - 1.27), y, 1)[1]
    assert free_floor < 0
    f = fit_v(PLACEMENTS, y)
    assert f.floor == 0.0
    assert 1.0 < f.at_mm < 1.5


def test_never_upside_down() -> None:
    # highest in the middle: the best V is flat (slope 0) at the mean, and no placement is best
    y = np.array([1.0, 3.0, 5.0, 3.0, 1.0])
    f = fit_v(PLACEMENTS, y)
    assert f.slope == 0.0 and f.at_mm is None
    assert f.floor == pytest.approx(y.mean())
    assert f.as_dict()["at_mm"] is None


def test_the_papers_table_iii() -> None:
    from inhand.experiments.paper_values import GR2_TABLE_III

    pl = sorted(GR2_TABLE_III)
    f = fit_v(pl, [GR2_TABLE_III[p]["active_mean_error"] for p in pl])
    # lowest on the + side of its 0, with ~3 degrees left there
    assert 0.3 < f.at_mm < 0.6
    assert 2.5 < f.floor < 4.0
    assert f.as_dict()["slope_per_mm"] == f.slope


@pytest.mark.parametrize("x, y, match", [
    ([0.0, 1.0, 2.0], [1.0, 2.0], "matching"),
    ([0.0, 1.0, 2.0], [1.0, np.nan, 2.0], "finite"),
    ([0.0, 0.0, 1.0], [1.0, 2.0, 3.0], "3 distinct"),
])
def test_bad_input(x: list[float], y: list[float], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        fit_v(x, y)
