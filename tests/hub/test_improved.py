"""The improved methods: each part checked against naive formulas, and each beating the paper's
method on a synthetic problem whose pin features share correlated nuisances."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from inhand.experiments.ablations import ABLATIONS  # noqa: F401 - registers the ablation variants
from inhand.hub.dataset import join_feature_sets
from inhand.hub.perception.features import FeatureSet
from inhand.hub.perception.improved import (
    METHODS,
    GaussianMethod,
    LocationMethod,
    fit_temperature,
    ledoit_wolf_shrinkage,
    local_mean_index,
    make_method,
    parabola_index,
    softmax,
)
from inhand.hub.perception.validate import validate
from inhand.twin.config import load_twin_config
from inhand.twin.synth import SynthPlan, TwinSynth, config_with
from tests.conftest import REPO


def synthetic_sets(n_sets: int, seed: int, *, n_classes: int = 40, n_pins: int = 60, frames: int = 10,
                   shear: float = 0.3, force: float = 0.1, noise: float = 0.05, drift: float = 0.05,
                   jitter: float = 0.05, spread: float = 0.0, travel_shear: float = 0.0,
                   directions: tuple[int, ...] = ()) -> FeatureSet:
    """Pins along a 30 mm pad pushed by a contact at 0.5 mm class spacing (like seed 000).

    The signal is a bump of deflection around the contact. Each move adds a shear common to
    every pin (px), a grip-force gain and a small location jitter (mm); each set a drift per
    pin; each frame independent noise. ``spread`` moves test contacts uniformly within
    +-spread mm of the class, and ``labels`` hold the true contact location. Set i is stepped
    in direction ``directions[i]`` (+1 up, -1 down; default up), and rolling friction adds a
    shear of ``travel_shear`` px along the pad, its sign the direction's, under the contact.
    """
    rng = np.random.default_rng(seed)
    u = np.linspace(-5, 25, n_pins)
    v = np.tile([-1.0, 0.0, 1.0], n_pins // 3 + 1)[:n_pins]
    cv = 0.5 * np.arange(n_classes)
    parts = []
    for i in range(n_sets):
        way = directions[i] if directions else 1
        off = rng.normal(0, drift, (n_pins, 2))
        X, y, lab, mv = [], [], [], []
        for c in range(n_classes):
            f = 1 + force * rng.normal()
            sh = shear * rng.normal(size=2)
            yy = cv[c] + jitter * rng.normal() + spread * rng.uniform(-1, 1)
            d = (u - yy) / 4.0
            g = np.exp(-0.5 * d**2)
            base = np.stack([3 * f * g * v, -3 * f * d * g + way * travel_shear * g], axis=1) + sh + off
            fr = base[None] + noise * rng.normal(size=(frames, n_pins, 2))
            X.append(fr.reshape(frames, -1))
            y += [c] * frames
            lab += [yy] * frames
            mv += [c] * frames
        parts.append(FeatureSet(np.concatenate(X), np.array(y), np.array(lab), np.array(mv),
                                np.zeros(len(y), np.int64), cv, "mm", np.full(len(y), way, np.int8)))
    return FeatureSet.concat(parts)


def run(name: str, train: FeatureSet, test: FeatureSet, **overrides):
    return validate(make_method(name, **overrides), train, test, iterations=200, seed=3)


@pytest.fixture(scope="module")
def hard():
    """5 training sets, 3 test sets at continuous locations, strong correlated nuisances."""
    return synthetic_sets(5, 1), synthetic_sets(3, 2, spread=0.25)


# --- pure functions -----------------------------------------------------------------------


def test_parabola_recovers_the_vertex_of_a_quadratic():
    idx = np.arange(10.0)
    for peak in (3.3, 5.0, 6.74):
        ll = -2.0 * (idx - peak) ** 2 + 7
        assert parabola_index(ll) == pytest.approx(peak)
    # at an edge the estimate stays inside the range
    assert 0.0 <= parabola_index(-(idx + 0.7) ** 2) <= 0.5
    batch = np.stack([-(idx - 2.25) ** 2, -(idx - 7.5) ** 2])
    np.testing.assert_allclose(parabola_index(batch), [2.25, 7.5])


def test_local_mean_of_a_symmetric_posterior_is_its_centre():
    ll = np.log(np.array([1e-9, 0.1, 0.2, 0.4, 0.2, 0.1, 1e-9, 0.05]))
    assert local_mean_index(ll, window=2) == pytest.approx(3.0)


def test_fit_temperature_recovers_a_known_temperature(rng):
    n, c = 4000, 12
    true_ll = rng.normal(size=(n, c)) * 2.0
    p = softmax(true_ll)
    y = np.array([rng.choice(c, p=row) for row in p])
    assert fit_temperature(true_ll * 7.0, y) == pytest.approx(7.0, rel=0.1)
    assert fit_temperature(true_ll, y) == pytest.approx(1.0, rel=0.1)


def test_ledoit_wolf_shrinks_more_with_fewer_samples(rng):
    few = rng.normal(size=(10, 50))
    many = rng.normal(size=(5000, 50)) @ np.diag(np.linspace(0.2, 3, 50))
    assert ledoit_wolf_shrinkage(few - few.mean(0)) > 0.5
    assert ledoit_wolf_shrinkage(many - many.mean(0)) < 0.05


@pytest.mark.parametrize("covariance", ["diag", "shrunk"])
def test_gaussian_log_likelihood_matches_the_formula(rng, covariance):
    y = np.repeat(np.arange(3), 30)
    X = rng.normal(size=(90, 4)) @ rng.normal(size=(4, 4)) + y[:, None] * np.array([1.0, -2, 0.5, 0])
    m = GaussianMethod(covariance=covariance, shrinkage=0.2, var_floor=0.0).fit(X, y, 3)
    mu = np.stack([X[y == c].mean(0) for c in range(3)])
    R = X - mu[y]
    cov = R.T @ R / (90 - 3)
    if covariance == "diag":
        cov = np.diag(np.diag(cov))
    else:
        cov = 0.8 * cov + 0.2 * np.trace(cov) / 4 * np.eye(4)
    inv = np.linalg.inv(cov)
    t = rng.normal(size=(5, 4))
    for k in range(5):
        for c in range(3):
            d = t[k] - mu[c]
            assert m.frame_log_likelihood(t[k:k + 1])[0, c] == pytest.approx(-0.5 * d @ inv @ d)


def two_way_world(rng):
    """3 classes x 2 directions of 20 frames (4 features): the frames, their classes and
    directions, the fitted direction-aware diagonal model, and its naive reference: the mean
    per (class, direction) and the variance about those means."""
    y = np.tile(np.repeat(np.arange(3), 20), 2)
    way = np.repeat([1, -1], 60)
    X = rng.normal(size=(120, 4)) + y[:, None] * np.array([1.0, -2, 0.5, 0]) \
        + way[:, None] * np.array([0.0, 0.7, 0, 1.5])
    m = GaussianMethod(var_floor=0.0).fit(X, y, 3, directions=way)
    mu = {(c, w): X[(y == c) & (way == w)].mean(0) for c in range(3) for w in (1, -1)}
    R = X - np.stack([mu[c, w] for c, w in zip(y, way, strict=True)])
    return X, y, way, m, mu, (R * R).sum(0) / (120 - 6)


def test_direction_mixture_matches_the_formula(rng):
    """Frames of two directions: one mean per (class, direction), the covariance about those;
    a frame of known direction scored by its direction's Gaussian, one of unknown direction by
    the mean over a grid of looks between the two directions' means."""
    X, y, way, m, mu, var = two_way_world(rng)
    t = rng.normal(size=(5, 4))
    grid = np.linspace(0, 1, GaussianMethod.TURNING_LOOKS)
    for k in range(5):
        for c in range(3):
            dens = [np.exp(-0.5 * (((t[k] - mu[c, w]) ** 2) / var).sum()) for w in (1, -1)]
            between = [np.exp(-0.5 * (((t[k] - (a * mu[c, -1] + (1 - a) * mu[c, 1])) ** 2) / var).sum())
                       for a in grid]
            assert m.frame_log_likelihood(t[k:k + 1])[0, c] == pytest.approx(np.log(np.mean(between)))
            # A known direction: that direction's Gaussian alone; an unknown one: the looks between.
            assert m.frame_log_likelihood(t[k:k + 1], -1)[0, c] == pytest.approx(np.log(dens[1]))
            assert m.frame_log_likelihood(t[k:k + 1], 0)[0, c] == pytest.approx(np.log(np.mean(between)))
    per_frame = m.frame_log_likelihood(t, np.array([1, -1, 0, 1, -1]))
    np.testing.assert_allclose(per_frame[1], m.frame_log_likelihood(t[1:2], -1)[0])
    np.testing.assert_allclose(per_frame[2], m.frame_log_likelihood(t[2:3])[0])
    # Some frames of unknown direction (0): one mean per class, as without directions.
    partly = GaussianMethod(var_floor=0.0).fit(X, y, 3, directions=np.where(np.arange(120) < 10, 0, way))
    np.testing.assert_allclose(partly.frame_log_likelihood(t, -1),
                               GaussianMethod(var_floor=0.0).fit(X, y, 3).frame_log_likelihood(t))
    # One direction only: the same model as without directions.
    one = GaussianMethod(var_floor=0.0).fit(X[:60], y[:60], 3, directions=way[:60])
    plain = GaussianMethod(var_floor=0.0).fit(X[:60], y[:60], 3)
    np.testing.assert_allclose(one.frame_log_likelihood(t), plain.frame_log_likelihood(t))


def test_a_move_of_unknown_direction_shares_one_skin_state_between_the_looks(rng):
    """log_likelihood of K frames of unknown direction: the mean over the grid of looks of the
    product over frames (one state per move), against naive loops; known: the plain sum."""
    X, y, way, m, mu, var = two_way_world(rng)
    t = rng.normal(size=(4, 4))
    for c in range(3):
        logs = [sum(-0.5 * (((x - (a * mu[c, -1] + (1 - a) * mu[c, 1])) ** 2) / var).sum() for x in t)
                for a in np.linspace(0, 1, GaussianMethod.TURNING_LOOKS)]
        want = np.log(np.mean(np.exp(np.array(logs) - max(logs)))) + max(logs)
        assert m.log_likelihood(t)[c] == pytest.approx(want)
        assert m.log_likelihood(t, 0)[c] == pytest.approx(want)
    np.testing.assert_allclose(m.log_likelihood(t, 1), m.frame_log_likelihood(t, 1).sum(0))


def test_a_skin_between_its_two_looks_is_read_at_the_right_class(rng):
    """The direction shifts the look like a neighbouring class would (the hysteresis lag): a
    move half-way between the looks (just after a reversal) lies nearer the *next* classes'
    pure looks than its own; the mixture of the two pure looks misreads it, the looks between
    do not. Feature 0 is the location, feature 1 the skin's shear."""
    y = np.tile(np.repeat(np.arange(10), 30), 2)
    way = np.repeat([1, -1], 300)
    look = np.stack([y + 0.8 * way, 2.0 * way], axis=1).astype(float)
    m = GaussianMethod(var_floor=0.0).fit(look + 0.15 * rng.normal(size=look.shape), y, 10, directions=way)
    for c in range(2, 8):
        frames = np.array([[c, 0.0]]) + 0.15 * rng.normal(size=(10, 2))  # half-way: no shear yet
        # the old scoring of an unknown direction: the equal mixture of the two pure looks
        two_looks = np.logaddexp(m.log_likelihood(frames, -1), m.log_likelihood(frames, 1))
        assert np.argmax(two_looks) != c
        assert np.argmax(m.log_likelihood(frames)) == c


def test_per_frame_covariance_K_M_plus_N_equals_the_mean_of_K_frames(rng):
    """Summing K frames' log likelihoods under K*M + N equals the log likelihood of their mean
    under M + N/K, up to terms that do not depend on the class."""
    k = 6
    a, b = rng.normal(size=(2, 3, 3))
    M, N = a @ a.T, b @ b.T
    frames = rng.normal(size=(k, 3))
    mus = rng.normal(size=(4, 3))
    per_frame = np.linalg.inv(k * M + N)
    summed = np.array([sum(-0.5 * (x - mu) @ per_frame @ (x - mu) for x in frames) for mu in mus])
    xbar = frames.mean(0)
    exact = np.array([-0.5 * (xbar - mu) @ np.linalg.inv(M + N / k) @ (xbar - mu) for mu in mus])
    np.testing.assert_allclose(summed - summed[0], exact - exact[0], rtol=1e-9)


# --- the common interface -------------------------------------------------------------------


@pytest.mark.parametrize("name", list(METHODS))
def test_every_registered_method_has_the_common_interface(name):
    train = synthetic_sets(2, 5, n_classes=12, n_pins=15, frames=4)
    m = make_method(name)
    assert isinstance(m, LocationMethod)
    assert m.name == name
    m.fit(train.X, train.classes, train.n_classes, class_values=train.class_values,
          groups=train.groups, moves=train.moves)
    frames = train.X[train.classes == 5][:4]
    fl = m.frame_log_likelihood(frames)
    assert fl.shape == (4, 12)
    np.testing.assert_allclose(m.log_likelihood(frames), fl.sum(axis=0))
    assert m.decide(frames) == int(np.argmax(fl.sum(axis=0)))
    assert train.class_values[0] <= m.estimate(frames) <= train.class_values[-1]
    post = m.posterior(frames)
    assert post.shape == (12,) and post.sum() == pytest.approx(1.0)
    assert m.clone().name == name


def test_unknown_method_name_lists_the_known_ones():
    with pytest.raises(ValueError, match="paper"):
        make_method("nonsense")


def test_unfitted_method_says_so():
    with pytest.raises(RuntimeError, match="fit"):
        make_method("lda").log_likelihood(np.zeros((1, 4)))


# --- measured improvements on the same data ----------------------------------------------------


def test_improved_method_at_least_halves_the_papers_error(hard):
    train, test = hard
    paper = run("paper", train, test)
    best = run("improved", train, test)
    assert best.mean_error < 0.5 * paper.mean_error
    assert best.mean_decision_error < 0.5 * paper.mean_decision_error


@pytest.mark.parametrize("seed", [1, 2])
def test_improved_halves_the_papers_error_on_twin_sets_stepped_both_ways(seed):
    """The M2 twin trained on one set stepped up and one stepped down (the demo's protocol),
    tested on a set stepped up: rolling friction makes a class look unlike itself reached
    from the other side. One mean per class sits between the two looks and does no better than
    the papers' histograms (which hold both); a mean per direction halves the papers' error
    (decided vs nominal class, as the papers score it)."""
    synth = TwinSynth(config_with(load_twin_config(REPO / "deploy/rigs/m2/twin.toml"), seed=seed),
                      SynthPlan(frames_per_class=5, reference_frames=5, direction="alternate"))
    sets = [synth.collect_set(i) for i in range(3)]
    assert [s.extra["direction"] for s in sets] == ["up", "down", "up"]
    train, test = join_feature_sets(sets[:2]), join_feature_sets(sets[2:])
    paper = validate(make_method("paper"), train, test, iterations=200, seed=1)
    blind = validate(make_method("improved"), dataclasses.replace(train, directions=None), test,
                     iterations=200, seed=1)
    aware = validate(make_method("improved"), train, test, iterations=200, seed=1)
    # seed 2: the two tie (0.4875) with the detector's defaults of 2026-12-22 (docs/twin.md)
    assert blind.mean_decision_error >= paper.mean_decision_error
    assert aware.mean_decision_error < 0.5 * paper.mean_decision_error
    assert aware.mean_error < paper.mean_error


def test_improved_beats_paper_with_one_training_set():
    train, test = synthetic_sets(1, 11), synthetic_sets(2, 12, spread=0.25)
    assert run("improved", train, test).mean_error < 0.3 * run("paper", train, test).mean_error


def test_a_continuous_estimate_resolves_below_the_class_spacing():
    """(a) alone: same likelihood, estimate between classes; truth spread within each class."""
    easy = dict(shear=0.0, force=0.0, drift=0.0, jitter=0.0)
    train, test = synthetic_sets(3, 21, **easy), synthetic_sets(2, 22, spread=0.25, **easy)
    paper, interp = run("paper", train, test), run("paper+interp", train, test)
    assert interp.mean_error < 0.7 * paper.mean_error
    lda, lda_interp = run("lda", train, test), run("lda+interp", train, test)
    assert lda_interp.mean_error < 0.2 * lda.mean_error
    assert lda_interp.mean_error < 0.05  # mm: ten times finer than the 0.5 mm classes


def test_smoothing_makes_few_training_sets_go_further(hard):
    """(b) alone, histograms: the KDE beats the raw histograms on the same few sets."""
    train, test = hard
    assert run("smooth", train, test).mean_error < 0.85 * run("paper", train, test).mean_error
    one = synthetic_sets(1, 31)
    assert (run("move-lda+smooth", one, test).mean_decision_error
            < 0.85 * run("move-lda", one, test).mean_decision_error)


def test_decorrelated_features_beat_independent_ones(hard):
    """(c) alone: a PCA basis, or the shared full covariance, vs the same Gaussian on raw pins."""
    train, test = hard
    gauss = run("gauss", train, test).mean_decision_error
    assert run("pca-gauss", train, test).mean_decision_error < 0.6 * gauss
    assert run("lda", train, test).mean_decision_error < 0.4 * gauss


def test_calibration_repairs_the_papers_overconfidence(hard):
    """(d) alone: the same decisions, a tempered posterior that matches the hit rate."""
    train, test = hard
    paper, cal = run("paper", train, test), run("paper+cal", train, test)
    assert paper.calibration.mean_confidence > 0.95 > paper.calibration.accuracy + 0.3
    assert paper.calibration.ece > 0.5
    assert cal.calibration.ece < 0.15
    assert cal.calibration.nll < 0.05 * paper.calibration.nll
    assert cal.mean_decision_error == pytest.approx(paper.mean_decision_error)


def test_a_scaled_likelihood_keeps_the_decision_and_scales_the_evidence():
    from inhand.hub.perception.method import ScaledLikelihood

    train = synthetic_sets(1, seed=3, n_classes=10, n_pins=12, frames=4)
    paper = make_method("paper").fit(train.X, train.classes, train.n_classes, class_values=train.class_values)
    mean = ScaledLikelihood(paper, 1.0 / (4 * train.X.shape[1]))
    X = train.X[train.moves == train.moves[0]]
    np.testing.assert_allclose(mean.log_likelihood(X), paper.log_likelihood(X) / (4 * train.X.shape[1]))
    assert np.argmax(mean.log_likelihood(X)) == paper.decide(X)
    # everything else is the wrapped method's
    np.testing.assert_array_equal(mean.class_values, paper.class_values)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="positive"):
            ScaledLikelihood(paper, bad)
