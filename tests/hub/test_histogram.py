"""The papers' histogram model against a naive reference built with explicit loops."""

from __future__ import annotations

import math

import numpy as np
import pytest

from inhand.hub.perception.histogram import (
    HistogramModel,
    ModelFileError,
    bin_index,
    product_blocks,
    sum_log_counts,
)


def naive_log_likelihood(Xtr, ytr, n_classes, bins, floor, Xte):
    """The method as the papers describe it, one class, feature, bin and frame at a time."""
    s, f = Xtr.shape
    total = [0.0] * n_classes
    for c in range(n_classes):
        rows = [i for i in range(s) if ytr[i] == c]
        for j in range(f):
            lo = min(Xtr[i, j] for i in range(s))
            hi = max(Xtr[i, j] for i in range(s))
            width = (hi - lo) / bins if hi > lo else 1.0

            def which(v, lo=lo, width=width):
                return min(max(int(math.floor((v - lo) / width)), 0), bins - 1)

            counts = [0] * bins
            for i in rows:
                counts[which(Xtr[i, j])] += 1
            p = [counts[b] / len(rows) if counts[b] else floor for b in range(bins)]
            norm = sum(p)
            for k in range(Xte.shape[0]):
                total[c] += math.log(p[which(Xte[k, j])] / norm)
    return np.array(total)


def _data(rng, n_classes=4, per_class=12, n_features=5):
    y = np.repeat(np.arange(n_classes), per_class)
    X = rng.normal(size=(y.size, n_features)) + 0.8 * y[:, None] * rng.normal(size=n_features)
    return X, y


def test_log_likelihood_matches_naive_loops(rng):
    X, y = _data(rng)
    test = rng.normal(size=(3, X.shape[1])) * 2  # some values fall outside the training range
    model = HistogramModel.fit(X, y, 4, bins=7, floor=1e-3)
    want = naive_log_likelihood(X, y, 4, 7, 1e-3, test)
    np.testing.assert_allclose(model.log_likelihood(test), want, rtol=1e-12)
    np.testing.assert_allclose(model.frame_log_likelihood(test).sum(axis=0), want, rtol=1e-12)


def test_frame_log_likelihood_of_many_frames_matches_single_calls(rng):
    X, y = _data(rng, per_class=40)
    model = HistogramModel.fit(X, y, 4)
    fl = model.frame_log_likelihood(X)  # more frames than one internal block
    assert fl.shape == (X.shape[0], 4)
    for i in (0, 63, 64, 150):
        np.testing.assert_allclose(fl[i], model.log_likelihood(X[i:i + 1]))


def test_values_outside_the_range_count_in_the_edge_bins(rng):
    X, y = _data(rng)
    model = HistogramModel.fit(X, y, 4, bins=10)
    at_lo = model.lo[None, :].copy()
    below = at_lo - 100.0
    np.testing.assert_array_equal(model.log_likelihood(below), model.log_likelihood(at_lo))
    above = model.hi[None, :] + 1e6
    np.testing.assert_array_equal(model.log_likelihood(above), model.log_likelihood(model.hi[None, :]))


def test_empty_bins_get_the_floor_and_histograms_are_normalised(rng):
    X, y = _data(rng)
    model = HistogramModel.fit(X, y, 4, bins=50, floor=1e-4)
    p = np.exp(model.log_table)  # (F, bins, C)
    np.testing.assert_allclose(p.sum(axis=1), 1.0)
    empty = model.counts.transpose(1, 2, 0) == 0
    assert empty.any()
    assert np.all(p[empty] > 0) and np.all(p[empty] < 2e-4)


def test_constant_feature_carries_no_information(rng):
    X, y = _data(rng)
    X[:, 2] = 3.0
    model = HistogramModel.fit(X, y, 4)
    t = rng.normal(size=(2, X.shape[1]))
    t2 = t.copy()
    t2[:, 2] = -50.0
    d1 = model.log_likelihood(t)
    d2 = model.log_likelihood(t2)
    np.testing.assert_allclose(d1 - d1[0], d2 - d2[0])


def test_decides_separable_classes(rng):
    centres = rng.normal(size=(6, 8)) * 10
    y = np.repeat(np.arange(6), 15)
    X = centres[y] + rng.normal(size=(y.size, 8)) * 0.3
    model = HistogramModel.fit(X, y, 6)
    for c in range(6):
        frames = centres[c] + rng.normal(size=(10, 8)) * 0.3
        assert model.decide(frames) == c


def test_the_model_itself_can_be_validated(rng):
    from inhand.hub.perception.features import FeatureSet
    from inhand.hub.perception.validate import monte_carlo

    centres = rng.normal(size=(5, 8)) * 10
    y = np.repeat(np.arange(5), 12)
    X = centres[y] + rng.normal(size=(y.size, 8)) * 0.3
    cv = np.arange(5) * 0.5
    model = HistogramModel.fit(X, y, 5, class_values=cv)
    test = FeatureSet(X, y, cv[y], np.arange(y.size) // 4, np.zeros(y.size, np.int64), cv, "mm")
    assert monte_carlo(model, test, iterations=20).mean_error == 0.0


def test_save_and_load_round_trip(tmp_path, rng):
    X, y = _data(rng)
    model = HistogramModel.fit(X, y, 4, bins=20, floor=2e-4, class_values=np.array([0.0, 0.5, 1.0, 1.5]),
                               metadata={"units": "mm", "sensors": ["thumb"]})
    path = tmp_path / "model.npz"
    model.save(path)
    back = HistogramModel.load(path)
    assert back.metadata == {"units": "mm", "sensors": ["thumb"]}
    assert back.floor == 2e-4 and back.bins == 20
    np.testing.assert_array_equal(back.class_values, model.class_values)
    t = rng.normal(size=(5, X.shape[1]))
    np.testing.assert_array_equal(back.log_likelihood(t), model.log_likelihood(t))


def test_load_rejects_other_files(tmp_path):
    bad = tmp_path / "x.npz"
    bad.write_bytes(b"not a zip at all")
    with pytest.raises(ModelFileError, match="x.npz"):
        HistogramModel.load(bad)
    other = tmp_path / "other.npz"
    np.savez(other, header=np.frombuffer(b'{"format": "something-else"}', np.uint8))
    with pytest.raises(ModelFileError, match="not a histogram model"):
        HistogramModel.load(other)


@pytest.mark.parametrize(
    "X, y, msg",
    [
        (np.zeros((4, 2)), np.array([0, 0, 1, 1]), "classes \\[2\\] have no training frames"),
        (np.zeros((4, 2)), np.array([0, 1, 2, 3]), "lie in 0..2"),
        (np.zeros((4, 2)), np.array([0.0, 1, 2, 2]), "integers"),
        (np.zeros((4,)), np.array([0, 1, 2, 2]), "shape"),
    ],
)
def test_fit_rejects_bad_training_data(X, y, msg):
    with pytest.raises(ValueError, match=msg):
        HistogramModel.fit(X, y, 3)


def test_wrong_feature_count_at_decision_time(rng):
    X, y = _data(rng)
    model = HistogramModel.fit(X, y, 4)
    with pytest.raises(ValueError, match="shape"):
        model.log_likelihood(np.zeros((2, X.shape[1] + 1)))


# --- the decision's fast path (counts gathered, logs of products) against references ----------


def log_table_gather(model, X):
    """The previous implementation: per frame, gather each feature's row of the float64 log
    table and sum; (K, C). A reference for sizes the naive loops are too slow for."""
    X = np.atleast_2d(np.asarray(X, dtype=np.float64))
    idx = bin_index(X, model.lo, model.hi, model.bins)
    return model.log_table[np.arange(model.n_features)[None, :], idx].sum(axis=1)


def _unbalanced(rng, n_classes=5, n_features=30):
    """Classes with different numbers of training frames (so n_c differs), one constant feature."""
    y = np.concatenate([np.full(8 + 3 * c, c) for c in range(n_classes)])
    X = rng.normal(size=(y.size, n_features)) + 0.7 * y[:, None] * rng.normal(size=n_features)
    X[:, 3] = 1.5
    return X, y


@pytest.mark.parametrize("k", [1, 10])
def test_fast_decision_matches_naive_loops(rng, k):
    """K = 1 and K = 10 frames, unbalanced classes, values far outside the training range."""
    X, y = _unbalanced(rng)
    test = rng.normal(size=(k, X.shape[1])) * 3
    test[0, :4] = [-1e6, 1e6, 1e300, -1e300]  # beyond the edges: counted in the edge bins
    if k > 1:
        test[1] = X.min(axis=0) - 5.0
    model = HistogramModel.fit(X, y, 5, bins=12, floor=1e-3)
    assert model._count_table is not None  # the fast path is the one tested
    want = naive_log_likelihood(X, y, 5, 12, 1e-3, test)
    got = model.log_likelihood(test)
    np.testing.assert_allclose(got, want, rtol=1e-12)
    assert model.decide(test) == int(np.argmax(want))
    per_frame = model.frame_log_likelihood(test)
    assert per_frame.shape == (k, 5)
    for i in range(k):
        np.testing.assert_allclose(per_frame[i], naive_log_likelihood(X, y, 5, 12, 1e-3, test[i:i + 1]),
                                   rtol=1e-12)


@pytest.mark.parametrize("k", [1, 10])
def test_fast_decision_matches_the_log_table_gather_at_gr2_size(k):
    """2 sensors x 331 pins x 2 = 1,324 features, 40 classes, 100 bins, as bench/perception.py."""
    rng = np.random.default_rng(7)
    f, c = 1324, 40
    phase = rng.uniform(0, 2 * np.pi, f)
    y = np.repeat(np.arange(c), 60)
    X = 2.0 * np.sin(y[:, None] / 6.0 + phase[None, :]) + rng.normal(0, 0.2, size=(y.size, f))
    model = HistogramModel.fit(X, y, c)
    for cls in (0, 17, 39):
        frames = 2.0 * np.sin(cls / 6.0 + phase[None, :]) + rng.normal(0, 0.25, size=(k, f))
        frames[:, :5] = [-40.0, 40.0, 1e9, -1e9, 0.0]
        want = log_table_gather(model, frames)
        np.testing.assert_allclose(model.log_likelihood(frames), want.sum(axis=0), rtol=1e-12)
        np.testing.assert_allclose(model.frame_log_likelihood(frames), want, rtol=1e-12)
        assert model.decide(frames) == int(np.argmax(want.sum(axis=0))) == cls


def test_counts_beyond_one_byte_match_the_log_table_gather(rng):
    """A class with 300 frames in one bin needs uint16 counts; the products still cannot overflow."""
    y = np.repeat(np.arange(3), [300, 20, 40])
    X = rng.normal(size=(y.size, 6)) + y[:, None]
    X[:, 0] = 0.0  # a pin that never moved: every frame of a class in one bin
    model = HistogramModel.fit(X, y, 3, bins=5)
    assert model._count_table is not None and model._count_table.dtype == np.uint16
    test = rng.normal(size=(10, 6)) * 2
    want = log_table_gather(model, test)
    np.testing.assert_allclose(model.log_likelihood(test), want.sum(axis=0), rtol=1e-12)
    np.testing.assert_allclose(model.frame_log_likelihood(test), want, rtol=1e-12)


def test_counts_not_from_fit_are_scored_by_the_log_table(rng):
    """Counts whose features hold different numbers of frames per class (never from fit) take
    the log-table path, with the same results."""
    counts = rng.integers(0, 4, size=(3, 5, 6))
    model = HistogramModel(np.zeros(5), np.ones(5), counts, floor=1e-3)
    assert model._count_table is None
    test = rng.uniform(-0.5, 1.5, size=(4, 5))
    want = log_table_gather(model, test)
    np.testing.assert_allclose(model.log_likelihood(test), want.sum(axis=0), rtol=1e-12)
    np.testing.assert_allclose(model.frame_log_likelihood(test), want, rtol=1e-12)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_test_values_are_rejected(rng, bad):
    X, y = _data(rng)
    model = HistogramModel.fit(X, y, 4)
    test = rng.normal(size=(3, X.shape[1]))
    test[1, 2] = bad
    for score in (model.log_likelihood, model.frame_log_likelihood, model.decide):
        with pytest.raises(ValueError, match="NaN or infinity"):
            score(test)


@pytest.mark.parametrize("max_count", [0, 1, 2, 26, 255, 300, 65535, 2**32 - 1])
def test_sum_log_counts_is_the_sum_of_logs(rng, max_count):
    """Against np.log summed directly; pairs and blocks of products must neither overflow nor
    lose more than rounding, for any count size."""
    table = rng.integers(0, max_count + 1, size=(50, 7), dtype=np.int64)
    table[rng.random(table.shape) < 0.4] = 0
    table[-1] = 0
    table = table.astype(np.min_scalar_type(max(max_count, 1)))
    rows = rng.integers(0, 50, size=(3, 997))
    log_sum, nonempty = sum_log_counts(table, rows, max_count)
    picked = table[rows].astype(np.float64)  # (3, 997, 7)
    want = np.where(picked > 0, np.log(np.maximum(picked, 1.0)), 0.0).sum(axis=1)
    np.testing.assert_allclose(log_sum, want, rtol=1e-13, atol=1e-12)
    np.testing.assert_array_equal(nonempty, (picked > 0).sum(axis=1))


@pytest.mark.parametrize("max_value", [0, 2, 676, 65025, 2**64])
@pytest.mark.parametrize("rows", [1, 7, 662, 6620, 13240])
def test_product_blocks_cover_the_rows_without_overflow(max_value, rows):
    n_blocks, block = product_blocks(max_value, rows)
    assert 1 <= block <= 255
    assert rows <= n_blocks * block < rows + n_blocks
    assert block * math.log(max(max_value, 2)) <= math.log(1e300)


def test_bin_index_is_the_clipped_floor_of_the_position(rng):
    """bin_index (in place, clip then truncate) against floor((x - lo) / width) clipped, on bin
    edges, just either side of them and far outside the range."""
    f, bins = 40, 17
    lo = rng.normal(size=f)
    hi = lo + np.where(np.arange(f) % 7 == 0, 0.0, np.abs(rng.normal(size=f)))  # some never moved
    edges = lo + (hi - lo) * rng.integers(0, bins + 1, size=(1, f)) / bins
    X = np.vstack([lo + (hi - lo) * rng.uniform(-0.5, 1.5, size=(20, f)), edges,
                   np.nextafter(edges, -np.inf), np.nextafter(edges, np.inf),
                   np.full((1, f), -1e300), np.full((1, f), 1e300)])
    width = np.where(hi > lo, (hi - lo) / bins, 1.0)
    want = np.clip(np.floor((X - lo) / width), 0, bins - 1).astype(np.int64)
    np.testing.assert_array_equal(bin_index(X, lo, hi, bins), want)
