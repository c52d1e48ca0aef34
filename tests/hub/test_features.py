"""Deflection features: values, ordering, inverse, validation."""

from __future__ import annotations

import numpy as np
import pytest

from inhand.hub.perception.features import (
    FeatureSet,
    deflections,
    feature_names,
    feature_vector,
    split_features,
    stack_sensors,
)


def test_deflections_subtract_reference(rng):
    ref = rng.normal(size=(7, 2)) * 100
    pins = ref + rng.normal(size=(5, 7, 2))
    d = deflections(pins, ref)
    assert d.shape == (5, 7, 2)
    np.testing.assert_allclose(d, pins - ref[None])
    np.testing.assert_allclose(deflections(pins[0], ref), pins[0] - ref)


def test_feature_order_matches_the_documented_formula(rng):
    counts = [4, 3]
    refs = [rng.normal(size=(n, 2)) for n in counts]
    pins = [r[None] + rng.normal(size=(6, n, 2)) for r, n in zip(refs, counts, strict=True)]
    X = feature_vector(pins, refs)
    assert X.shape == (6, 2 * sum(counts))
    names = feature_names(["left", "right"], counts)
    offsets = [0, counts[0]]
    for s, n in enumerate(counts):
        for i in range(n):
            for a in range(2):
                f = 2 * (offsets[s] + i) + a
                np.testing.assert_allclose(X[:, f], pins[s][:, i, a] - refs[s][i, a])
                assert names[f] == f"{['left', 'right'][s]}/{i}/{'xy'[a]}"


def test_split_features_inverts_stack(rng):
    parts = [rng.normal(size=(3, 5, 2)), rng.normal(size=(3, 2, 2))]
    back = split_features(stack_sensors(parts), [5, 2])
    for a, b in zip(parts, back, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    "pins, ref",
    [
        (np.zeros((3, 4, 2)), np.zeros((5, 2))),     # pin count mismatch
        (np.zeros((3, 4, 3)), np.zeros((4, 3))),     # not (x, y)
        (np.full((3, 4, 2), np.nan), np.zeros((4, 2))),  # lost pins passed as NaN
    ],
)
def test_deflections_reject_bad_input(pins, ref):
    with pytest.raises(ValueError):
        deflections(pins, ref)


def test_stack_rejects_different_frame_counts():
    with pytest.raises(ValueError, match="same number of frames"):
        stack_sensors([np.zeros((3, 4, 2)), np.zeros((2, 4, 2))])


def _fs(n: int, moves: np.ndarray) -> FeatureSet:
    return FeatureSet(np.zeros((n, 2)), np.zeros(n, np.int64), np.zeros(n), moves,
                      np.zeros(n, np.int64), np.array([0.0, 1.0]), "mm")


def test_concat_keeps_moves_and_groups_distinct():
    a = _fs(4, np.array([0, 0, 1, 1]))
    b = _fs(2, np.array([0, 0]))
    j = FeatureSet.concat([a, b])
    assert j.moves.tolist() == [0, 0, 1, 1, 2, 2]
    assert j.groups.tolist() == [0, 0, 0, 0, 1, 1]
    assert j.subset(j.groups == 1).X.shape == (2, 2)


def test_featureset_validates_shapes():
    with pytest.raises(ValueError, match="labels"):
        FeatureSet(np.zeros((3, 2)), np.zeros(3, np.int64), np.zeros(2), np.zeros(3), np.zeros(3),
                   np.array([0.0]), "mm")
    with pytest.raises(ValueError, match="class indices"):
        FeatureSet(np.zeros((1, 2)), np.array([3]), np.zeros(1), np.zeros(1), np.zeros(1),
                   np.array([0.0]), "mm")
