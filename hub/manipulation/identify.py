"""Simultaneous identification of the object and its location: a joint discrete Bayes filter.

Both seed papers name this as future work (seed 000 Sec. V, seed 001 Sec. V: "simultaneous
object localization and identification"). The hand holds one of O known objects (cylinders),
each with its own trained location model over C classes. The joint belief over (object o,
class c) factorises exactly as::

    p(o, c | z_1..t) = p(o | z_1..t) * p(c | o, z_1..t)

so each object keeps its own location filter (:mod:`inhand.hub.manipulation.filter`: shift by the
move, optional motion-noise blur, Bayes update), and the object posterior is the prior times
each object's accumulated **evidence**, the sum over moves of the log predictive likelihood
``log sum_c prior_o(c) * exp(ll_o(c))`` of that move under object o. Objects do not change
during a run, so no mass moves between objects.

Shapes: beliefs ``(O, C)`` (each row a probability vector over the object's classes), log
likelihoods ``(O, C)`` natural log (one offset shared by all objects: they must come from one
model, or models whose likelihoods are comparable, e.g. histograms on shared bin edges),
log evidence ``(O,)``. Pure numpy; the loop that drives a hand with it lives with the
experiment (:mod:`inhand.experiments.identification`).
"""

from __future__ import annotations

import numpy as np

from inhand.hub.manipulation.filter import Estimator, Fill, estimate, predict, update

__all__ = ["certain_at", "joint_estimate", "joint_predict", "joint_update", "object_posterior",
           "uniform_beliefs"]


def _check_beliefs(p: np.ndarray, name: str = "beliefs") -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    if p.ndim != 2 or p.shape[0] == 0 or p.shape[1] == 0:
        raise ValueError(f"{name} must be a non-empty (O, C) array, got shape {p.shape}")
    return p


def uniform_beliefs(n_objects: int, n_classes: int) -> tuple[np.ndarray, np.ndarray]:
    """The start of a run: a uniform location belief per object (O, C) and zero evidence (O,)."""
    if n_objects < 1 or n_classes < 1:
        raise ValueError(f"need at least one object and one class, got {n_objects} x {n_classes}")
    return np.full((n_objects, n_classes), 1.0 / n_classes), np.zeros(n_objects)


def _log_predictive(prior: np.ndarray, ll: np.ndarray) -> float:
    """``log sum_c prior(c) exp(ll(c))`` for one object, stable; -inf if nothing is possible."""
    with np.errstate(divide="ignore"):
        lp = np.log(prior) + ll
    top = lp.max()
    if not np.isfinite(top):
        return -np.inf
    return float(top + np.log(np.exp(lp - top).sum()))


def joint_update(priors: np.ndarray, log_evidence: np.ndarray,
                 log_likelihoods: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One move's evidence: per object the Bayes update, and its log evidence accumulated.

    ``priors`` (O, C), ``log_evidence`` (O,), ``log_likelihoods`` (O, C). Returns the
    posteriors (O, C) (rows from :func:`inhand.hub.manipulation.filter.update`) and the new log
    evidence (O,). An object under which this move is impossible gets -inf evidence; its
    location belief is kept as it was.
    """
    priors = _check_beliefs(priors, "priors")
    ll = np.asarray(log_likelihoods, dtype=np.float64)
    ev = np.asarray(log_evidence, dtype=np.float64)
    if ll.shape != priors.shape:
        raise ValueError(f"log_likelihoods shape {ll.shape} != priors shape {priors.shape}")
    if ev.shape != (priors.shape[0],):
        raise ValueError(f"log_evidence must have shape ({priors.shape[0]},), got {ev.shape}")
    if np.isnan(ev).any() or np.isposinf(ev).any():
        raise ValueError("log_evidence contains NaN or +inf")
    post = np.empty_like(priors)
    new_ev = ev.copy()
    for o in range(priors.shape[0]):  # a handful of objects; each row is vectorised
        post[o] = update(priors[o], ll[o])
        total = priors[o].sum()
        if not total > 0:
            raise ValueError(f"priors row {o} has no mass")
        # -inf stays -inf: an object ruled out once is ruled out for the run
        new_ev[o] += _log_predictive(priors[o] / total, ll[o])
    return post, new_ev


def joint_predict(posteriors: np.ndarray, move: float, kernel: np.ndarray | None = None,
                  fill: Fill = "uniform") -> np.ndarray:
    """The prediction step of every object's filter: shift by ``move`` classes, blur by
    ``kernel`` (see :func:`inhand.hub.manipulation.filter.predict`). Returns the priors (O, C)."""
    posteriors = _check_beliefs(posteriors, "posteriors")
    return np.stack([predict(p, move, kernel, fill) for p in posteriors])


def object_posterior(log_evidence: np.ndarray, log_prior: np.ndarray | None = None) -> np.ndarray:
    """``p(o | z_1..t)`` (O,) from the accumulated log evidence (O,) and an optional log prior
    over objects (O,; default uniform). If every object is impossible, uniform."""
    ev = np.asarray(log_evidence, dtype=np.float64)
    if ev.ndim != 1 or ev.size == 0:
        raise ValueError(f"log_evidence must be a non-empty (O,) vector, got shape {ev.shape}")
    lp = ev
    if log_prior is not None:
        prior = np.asarray(log_prior, dtype=np.float64)
        if prior.shape != ev.shape:
            raise ValueError(f"log_prior shape {prior.shape} != log_evidence shape {ev.shape}")
        lp = ev + prior
    top = lp.max()
    if not np.isfinite(top):
        return np.full(ev.size, 1.0 / ev.size)
    p = np.exp(lp - top)
    return p / p.sum()


def joint_estimate(posteriors: np.ndarray, log_evidence: np.ndarray,
                   method: Estimator = "map") -> tuple[int, float, np.ndarray]:
    """The most probable object, its location estimate in class units (per ``method``, see
    :func:`inhand.hub.manipulation.filter.estimate`) and the object posterior (O,)."""
    posteriors = _check_beliefs(posteriors, "posteriors")
    po = object_posterior(log_evidence)
    if po.shape[0] != posteriors.shape[0]:
        raise ValueError(f"{po.shape[0]} objects of evidence, {posteriors.shape[0]} of beliefs")
    o = int(np.argmax(po))
    return o, estimate(posteriors[o], method), po


def certain_at(object_probs: np.ndarray, threshold: float = 0.95) -> int | None:
    """Moves until the identification became certain: the smallest t (1-based) such that from
    move t on the most probable object never changes and its probability stays >= threshold.

    ``object_probs`` (T, O), the object posterior after each move. None if never certain.
    """
    p = np.asarray(object_probs, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] == 0:
        raise ValueError(f"object_probs must be (T, O), got shape {p.shape}")
    if not 0.0 < threshold <= 1.0:
        raise ValueError(f"threshold must lie in (0, 1], got {threshold}")
    if p.shape[0] == 0:
        return None
    best = np.argmax(p, axis=1)
    ok = (best == best[-1]) & (p[np.arange(p.shape[0]), best] >= threshold)
    if not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return 1 if bad.size == 0 else int(bad[-1]) + 2
