"""The joint (object, location) filter against a naive joint-table reference, and on separable
synthetic objects."""

from __future__ import annotations

import numpy as np
import pytest

from inhand.hub.manipulation.filter import shift
from inhand.hub.manipulation.identify import (
    certain_at,
    joint_estimate,
    joint_predict,
    joint_update,
    object_posterior,
    uniform_beliefs,
)


def _naive_run(lls: np.ndarray, moves: list[int], kernel: np.ndarray | None) -> np.ndarray:
    """The joint belief as one (O, C) table: p(o, c) updated cell by cell, every object's
    slice shifted (and blurred) keeping that object's mass. Returns the table after each move."""
    t_max, n_obj, n_cls = lls.shape
    joint = np.full((n_obj, n_cls), 1.0 / (n_obj * n_cls))
    out = []
    for t in range(t_max):
        for o in range(n_obj):
            for c in range(n_cls):
                joint[o, c] *= np.exp(lls[t, o, c])
        joint /= joint.sum()
        out.append(joint.copy())
        for o in range(n_obj):
            mass = joint[o].sum()
            row = shift(joint[o] / mass, moves[t], "uniform")
            if kernel is not None:
                blurred = np.zeros(n_cls)
                h = kernel.size // 2
                for c in range(n_cls):
                    for j, w in enumerate(kernel / kernel.sum()):
                        blurred[min(max(c + j - h, 0), n_cls - 1)] += w * row[c]
                row = blurred / blurred.sum()
            joint[o] = mass * row
    return np.array(out)


@pytest.mark.parametrize("with_kernel", [False, True])
def test_factored_filter_equals_the_naive_joint_table(rng: np.random.Generator, with_kernel: bool) -> None:
    n_obj, n_cls, t_max = 3, 12, 15
    lls = rng.normal(0.0, 2.0, size=(t_max, n_obj, n_cls))
    moves = [int(m) for m in rng.integers(-3, 4, size=t_max)]
    kernel = np.array([0.1, 0.2, 0.4, 0.2, 0.1]) if with_kernel else None
    ref = _naive_run(lls, moves, kernel)
    priors, ev = uniform_beliefs(n_obj, n_cls)
    for t in range(t_max):
        post, ev = joint_update(priors, ev, lls[t])
        po = object_posterior(ev)
        np.testing.assert_allclose(po, ref[t].sum(axis=1), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(post, ref[t] / ref[t].sum(axis=1, keepdims=True), rtol=1e-9, atol=1e-12)
        priors = joint_predict(post, moves[t], kernel)


def test_separable_objects_are_identified_and_located(rng: np.random.Generator) -> None:
    """Three synthetic objects whose features differ by an object-specific offset: the filter
    names the right object within a few moves and tracks the location of the right one."""
    n_obj, n_cls, feats = 3, 20, 6
    centres = rng.normal(0.0, 1.0, size=(n_obj, n_cls, feats)) + np.arange(n_obj)[:, None, None] * 0.8
    sigma = 1.0

    def ll_of(x: np.ndarray) -> np.ndarray:  # (O, C): Gaussian log likelihoods, one shared offset
        return -0.5 * ((x[None, None, :] - centres) ** 2).sum(-1) / sigma**2

    for true_obj in range(n_obj):
        priors, ev = uniform_beliefs(n_obj, n_cls)
        cls = 10
        probs = []
        for _t in range(12):
            x = centres[true_obj, cls] + rng.normal(0.0, sigma, size=feats)
            post, ev = joint_update(priors, ev, ll_of(x))
            o, est, po = joint_estimate(post, ev, "map")
            probs.append(po)
            move = int(rng.integers(-2, 3))
            move = max(-cls, min(n_cls - 1 - cls, move))
            cls += move
            priors = joint_predict(post, move)
        assert o == true_obj
        assert abs(est - (cls - move)) <= 1.0  # the estimate was made before the last move
        t = certain_at(np.array(probs), 0.95)
        assert t is not None and t <= 6, t


def test_impossible_object_is_ruled_out_and_stays_out() -> None:
    priors, ev = uniform_beliefs(2, 4)
    ll = np.array([[0.0, 0.0, 0.0, 0.0], [-np.inf] * 4])
    post, ev = joint_update(priors, ev, ll)
    assert np.isneginf(ev[1]) and np.isfinite(ev[0])
    np.testing.assert_allclose(post[1], priors[1])  # nothing to update on: belief kept
    post, ev = joint_update(joint_predict(post, 1), ev, np.zeros((2, 4)))
    np.testing.assert_allclose(object_posterior(ev), [1.0, 0.0])


def test_certain_at_counts_from_the_last_change() -> None:
    p = np.array([[0.5, 0.5], [0.97, 0.03], [0.4, 0.6], [0.02, 0.98], [0.01, 0.99]])
    assert certain_at(p, 0.95) == 4
    assert certain_at(p[:3], 0.95) is None
    assert certain_at(np.array([[0.99, 0.01]]), 0.95) == 1


def test_shapes_are_checked() -> None:
    priors, ev = uniform_beliefs(2, 5)
    with pytest.raises(ValueError, match="shape"):
        joint_update(priors, ev, np.zeros((2, 4)))
    with pytest.raises(ValueError, match="log_evidence"):
        joint_update(priors, np.zeros(3), np.zeros((2, 5)))
    with pytest.raises(ValueError, match=r"\(O, C\)"):
        joint_predict(np.zeros(5), 1)
    with pytest.raises(ValueError, match="threshold"):
        certain_at(np.ones((2, 2)) / 2, 0.0)
