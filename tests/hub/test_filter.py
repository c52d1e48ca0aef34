"""The Bayesian filter against naive loop references on seeded data."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from inhand.hub.manipulation.filter import (
    estimate,
    learn_motion_kernel,
    predict,
    shift,
    update,
    weigh_evidence,
)


def naive_shift_int(p, m, fill):
    c = len(p)
    out = []
    for i in range(c):
        j = i - m
        if 0 <= j < c:
            out.append(p[j])
        elif fill == "uniform":
            out.append(1.0 / c)
        elif fill == "edge":
            out.append(p[0] if j < 0 else p[c - 1])
        else:
            out.append(0.0)
    s = sum(out)
    return [v / s for v in out]


def naive_update(prior, ll):
    m = max(ll)
    post = [pr * math.exp(v - m) for pr, v in zip(prior, ll, strict=True)]
    s = sum(post)
    return [v / s for v in post]


@pytest.mark.parametrize("fill", ["uniform", "edge", "zero"])
@pytest.mark.parametrize("m", [-41, -7, -1, 0, 1, 3, 39, 45])
def test_shift_matches_naive(rng, fill, m) -> None:
    p = rng.random(40)
    p /= p.sum()
    want = naive_shift_int(list(p), m, fill) if not (fill == "zero" and abs(m) >= 40) else [1 / 40] * 40
    assert np.allclose(shift(p, m, fill), want)


def test_fractional_shift_interpolates(rng) -> None:
    p = rng.random(40)
    p /= p.sum()
    a, b = np.array(naive_shift_int(list(p), 2, "edge")), np.array(naive_shift_int(list(p), 3, "edge"))
    got = shift(p, 2.25, "edge")
    want = 0.75 * a * 1 + 0.25 * b  # both normalised already; combination then renormalised
    assert np.allclose(got, want / want.sum())


def test_update_matches_naive(rng) -> None:
    for _ in range(20):
        prior = rng.random(40)
        prior /= prior.sum()
        ll = rng.normal(0, 50, 40)  # large log-likelihood ranges: needs the log domain
        assert np.allclose(update(prior, ll), naive_update(list(prior), list(ll)))


def test_update_is_safe() -> None:
    prior = np.full(5, 0.2)
    assert np.allclose(update(prior, np.full(5, -np.inf)), prior)  # no evidence wipes the belief
    with pytest.raises(ValueError, match="NaN"):
        update(prior, np.array([0, 0, np.nan, 0, 0]))
    with pytest.raises(ValueError, match="shape"):
        update(prior, np.zeros(4))
    with pytest.raises(ValueError, match="non-negative"):
        update(np.array([0.5, -0.1, 0.6]), np.zeros(3))


def test_weigh_evidence_matches_naive_mean_and_sum(rng) -> None:
    k, f, c = 10, 508, 40
    per = rng.normal(-3.0, 1.0, (k, f, c))  # per frame, feature and class log probabilities
    move = per.sum(axis=(0, 1))  # what a model gives: the move's summed log likelihood (C,)
    naive = [sum(per[i, j, n] for i in range(k) for j in range(f)) / (k * f) for n in range(c)]
    assert np.allclose(weigh_evidence(move, k * f, "mean"), naive)
    assert np.array_equal(weigh_evidence(move, k * f, "sum"), move)
    # the move's own decision is the same either way; the posterior is far softer
    assert np.argmax(weigh_evidence(move, k * f, "mean")) == np.argmax(move)
    flat = np.full(c, 1.0 / c)
    assert update(flat, weigh_evidence(move, k * f, "mean")).max() < update(flat, move).max()
    with pytest.raises(ValueError, match="evidence"):
        weigh_evidence(move, k * f, "median")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="n_values"):
        weigh_evidence(move, 0, "mean")


def test_predict_blur_matches_naive_convolution(rng) -> None:
    p = rng.random(40)
    p /= p.sum()
    k = np.array([0.1, 0.2, 0.4, 0.2, 0.1])
    q = shift(p, 1, "uniform")
    want = np.zeros(40)
    for i in range(40):
        for j, w in enumerate(k):
            want[min(39, max(0, i + j - 2))] += w * q[i]
    assert np.allclose(predict(p, 1, k), want / want.sum())
    assert np.allclose(predict(p, 1, None), q)
    with pytest.raises(ValueError, match="odd"):
        predict(p, 0, np.ones(4))


def test_estimates() -> None:
    p = np.zeros(40)
    p[10], p[11] = 0.6, 0.4
    assert estimate(p, "map") == 10
    assert estimate(p, "local") == pytest.approx(10.4)
    p[35] = 0.5  # a far second mode pulls the mean, not the local estimate
    assert estimate(p, "local") == pytest.approx(10.4)
    assert estimate(p, "mean") > 15


def _naive_kernel(cmd: np.ndarray, landed: np.ndarray, h: int, smoothing: float) -> np.ndarray:
    counts = np.full(2 * h + 1, smoothing)
    for k in range(1, cmd.size):
        if abs(cmd[k] - cmd[k - 1]) != 1:
            continue
        e = min(h, max(-h, (landed[k] - landed[k - 1]) - (cmd[k] - cmd[k - 1]))) + h
        j = int(math.floor(e))
        counts[j] += 1 - (e - j)
        if j + 1 <= 2 * h:
            counts[j + 1] += e - j
    return counts / counts.sum()


def test_learn_motion_kernel_counts_what_each_step_adds() -> None:
    cmd = np.arange(100, dtype=float)
    landed = cmd + np.tile([0, 0, 1, -1, 0], 20)  # steps add 0, +1, -2, +1, 0, 0, +1, -2, ...
    k = learn_motion_kernel(cmd, landed, half_width=2, smoothing=0.0)
    inc = np.diff(landed) - 1
    want = np.array([np.mean(inc == d) for d in (-2, -1, 0, 1, 2)])
    assert np.allclose(k, want)
    # a constant offset (nominal values off the truth) adds nothing; nor does a new run's jump
    cmd2 = np.concatenate([np.arange(40.0), np.arange(40.0)])
    k = learn_motion_kernel(cmd2, cmd2 + 0.45, half_width=2, smoothing=0.0)
    assert np.allclose(k, [0, 0, 1, 0, 0])
    with pytest.raises(ValueError, match="one-class steps"):
        learn_motion_kernel(np.arange(0.0, 20.0, 2.0), np.arange(0.0, 20.0, 2.0))
    # against the naive reference, fractional errors and mixed commands
    rng = np.random.default_rng(3)
    for _ in range(10):
        cmd3 = np.cumsum(rng.choice([-1, 1, 1, 3], size=80)).astype(float)
        landed3 = cmd3 + np.cumsum(rng.normal(0, 0.7, size=80))
        assert np.allclose(learn_motion_kernel(cmd3, landed3, half_width=3, smoothing=0.5),
                           _naive_kernel(cmd3, landed3, 3, 0.5))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(0, 1), min_size=2, max_size=60), st.floats(-70, 70),
       st.sampled_from(["uniform", "edge", "zero"]))
def test_shift_always_a_distribution(p, move, fill) -> None:
    q = shift(np.array(p), move, fill)
    assert q.shape == (len(p),)
    assert np.isfinite(q).all() and (q >= 0).all() and math.isclose(q.sum(), 1.0)


def test_median_estimate_minimises_the_expected_absolute_error_of_the_spread_belief() -> None:
    """Naive reference: spread each class's mass evenly over [c - 1/2, c + 1/2] on a fine grid
    and take the point of least expected |x - pose| by brute force."""
    rng = np.random.default_rng(7)
    grid = np.linspace(-0.5, 11.5, 12 * 400 + 1)
    for _ in range(20):
        p = rng.dirichlet(np.full(12, 0.3))
        fine = np.repeat(p, 400) / 400  # mass per fine cell of class c
        centres = (np.arange(fine.size) + 0.5) / 400 - 0.5
        cost = np.abs(grid[:, None] - centres[None, :]) @ fine
        want = float(np.clip(grid[np.argmin(cost)], 0, 11))
        assert estimate(p, "median") == pytest.approx(want, abs=2e-3)
    p = np.zeros(40)
    p[3] = p[4] = 0.5
    assert estimate(p, "median") == pytest.approx(3.5)
    p = np.zeros(40)
    p[0] = 1.0
    assert estimate(p, "median") == 0.0  # kept inside the range
