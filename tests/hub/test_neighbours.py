"""The nearest-frames likelihood and the product of methods: checked against naive loops on
seeded data, and the pair beating the improved method alone where one class has many looks."""

from __future__ import annotations

import numpy as np
import pytest

from inhand.hub.perception.improved import GaussianMethod, make_method
from inhand.hub.perception.neighbours import NeighbourMethod, ProductMethod


def _blobs(rng: np.random.Generator, n_classes: int = 8, per_class: int = 12, f: int = 6):
    centres = rng.normal(0, 3, (n_classes, f))
    y = np.repeat(np.arange(n_classes), per_class)
    return centres[y] + rng.normal(0, 1, (y.size, f)), y


def test_neighbour_likelihood_matches_a_naive_loop(rng):
    X, y = _blobs(rng)
    m = NeighbourMethod(k=4, width=1.5, floor=0.01).fit(X, y, 8)
    T = rng.normal(0, 3, (5, X.shape[1]))
    prior = np.bincount(y, minlength=8) / y.size
    ref = np.empty((5, 8))
    for s, t in enumerate(T):
        near = np.argsort(((X - t) ** 2).sum(axis=1))[:4]
        p = np.array([np.mean([np.exp(-0.5 * ((c - y[j]) / 1.5) ** 2) for j in near]) for c in range(8)])
        p /= p.sum()
        ref[s] = np.log(p + 0.01 / 8) - np.log(prior)
    assert np.allclose(m.frame_log_likelihood(T), ref)


def test_a_frame_on_a_training_frame_is_read_at_its_class(rng):
    X, y = _blobs(rng)
    m = NeighbourMethod(k=1, width=0.5).fit(X, y, 8)
    assert [m.decide(X[i]) for i in range(0, y.size, 7)] == list(y[::7])


def test_product_is_the_weighted_sum_of_its_parts(rng):
    X, y = _blobs(rng)
    moves = np.arange(y.size)
    g = GaussianMethod(covariance="shrunk", estimator="parabola")
    n = NeighbourMethod(k=3)
    prod = ProductMethod(parts=((g, 1.0), (n, 0.5))).fit(X, y, 8, moves=moves)
    g2 = GaussianMethod(covariance="shrunk", estimator="parabola").fit(X, y, 8, moves=moves)
    n2 = NeighbourMethod(k=3).fit(X, y, 8, moves=moves)
    T = rng.normal(0, 3, (4, X.shape[1]))
    assert np.allclose(prod.frame_log_likelihood(T), g2.frame_log_likelihood(T) + 0.5 * n2.frame_log_likelihood(T))
    assert np.allclose(prod.log_likelihood(T), g2.log_likelihood(T) + 0.5 * n2.log_likelihood(T))
    fresh = prod.clone()
    assert fresh.n_classes == 0 and all(m.n_classes == 0 for m, _ in fresh.parts)  # the parts are new too


def test_a_calibrated_product_refits_its_parts_in_each_fold(rng):
    X, y = _blobs(rng, per_class=20)
    prod = ProductMethod(parts=((NeighbourMethod(k=3), 1.0),), calibrate=True).fit(X, y, 8, moves=np.arange(y.size))
    assert np.isfinite(prod.temperature) and prod.temperature > 0
    assert prod.posterior(X[:3]).sum() == pytest.approx(1.0)


@pytest.mark.parametrize("bad", [{"k": 0}, {"width": 0.0}, {"floor": 1.0}])
def test_bad_neighbour_settings_are_refused(bad):
    with pytest.raises(ValueError):
        NeighbourMethod(**bad)


def test_a_product_needs_parts_of_positive_weight():
    with pytest.raises(ValueError):
        ProductMethod(parts=())
    with pytest.raises(ValueError):
        ProductMethod(parts=((NeighbourMethod(), 0.0),))


def _tilted_taps(seed: int, n_classes: int = 20, per_class: int = 30, n_pins: int = 40):
    """Depth taps with a tilt no label names: the contact slides with the tilt, so one depth
    has many looks, the way the 331-pin set's random tilts make it (depth 0.5..5.25 mm)."""
    rng = np.random.default_rng(seed)
    u = np.linspace(-10, 10, n_pins)
    X = []
    for c in range(n_classes):
        depth = 0.5 + 0.25 * c
        for _ in range(per_class):
            centre = 8.0 * rng.uniform(-1, 1)
            g = np.exp(-0.5 * ((u - centre) / (0.6 + 0.1 * depth)) ** 2)
            pins = np.stack([depth * g * np.sign(u - centre), 0.5 * depth * g], axis=1)
            X.append(pins.ravel() + 0.2 * rng.normal(size=2 * n_pins))
    return np.array(X), np.repeat(np.arange(n_classes), per_class)


def test_the_neighbours_help_where_a_class_has_many_looks():
    values = 0.5 + 0.25 * np.arange(20)
    Xt, yt = _tilted_taps(2)
    Xv, yv = _tilted_taps(3)
    err = {}
    for name in ("improved", "improved-knn"):
        m = make_method(name).fit(Xt, yt, 20, class_values=values, moves=np.arange(yt.size))
        err[name] = float(np.abs(m.estimate_from_log_likelihood(m.frame_log_likelihood(Xv)) - values[yv]).mean())
    # measured: 0.350 and 0.255 mm (the same on other seeds within 0.02)
    assert err["improved-knn"] < 0.85 * err["improved"], err
