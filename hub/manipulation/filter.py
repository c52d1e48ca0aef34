"""The discrete Bayesian filter over location classes, as pure numpy functions.

Beliefs are (C,) float64 probability vectors over C location classes (class index 0..C-1,
spaced uniformly along the manipulation range). The papers' active loop is::

    prior     = shift(posterior, move)        # egocentric: the belief moves with the object
    posterior = update(prior, evidence)       # Bayes rule with the new move's evidence

with the classes uncovered by the shift filled per ``fill``, and the move's evidence its log
likelihood weighed per :func:`weigh_evidence` (the papers' histogram method: averaged over the
move's frames and features). :func:`predict` adds what the papers lack: a motion-noise kernel
(the spread of where a commanded move really lands, learnt from training runs) blurring the
shifted prior.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

Fill = Literal["uniform", "edge", "zero"]
Evidence = Literal["mean", "sum"]

__all__ = ["Estimator", "Evidence", "estimate", "learn_motion_kernel", "normalise", "predict", "shift",
           "update", "weigh_evidence"]


def _check_belief(p: np.ndarray, name: str = "belief") -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    if p.ndim != 1 or p.size == 0:
        raise ValueError(f"{name} must be a non-empty (C,) vector, got shape {p.shape}")
    if not np.isfinite(p).all() or (p < 0).any():
        raise ValueError(f"{name} must be finite and non-negative")
    return p


def normalise(p: np.ndarray) -> np.ndarray:
    """``p / p.sum()``; a vector with no mass becomes uniform (C,)."""
    p = _check_belief(p)
    s = p.sum()
    return p / s if s > 0 else np.full_like(p, 1.0 / p.size)


def shift(p: np.ndarray, move: float, fill: Fill = "uniform") -> np.ndarray:
    """Shift belief ``p`` (C,) by ``move`` classes: ``out[c] = p[c - move]``.

    A fractional move interpolates linearly between the two integer shifts. Classes whose
    source lies outside 0..C-1 get ``fill``: "uniform" (mass 1/C each, the papers' public
    re-implementations), "edge" (the edge class's value, i.e. the object was at the end
    stop) or "zero". The result is normalised. Returns (C,) float64.
    """
    p = _check_belief(p)
    if not np.isfinite(move):
        raise ValueError(f"move must be finite, got {move}")
    lo = int(np.floor(move))
    frac = float(move - lo)
    out = (1.0 - frac) * normalise(_shift_int(p, lo, fill))
    if frac > 0:
        out += frac * normalise(_shift_int(p, lo + 1, fill))
    return normalise(out)


def _shift_int(p: np.ndarray, m: int, fill: Fill) -> np.ndarray:
    c = p.size
    src = np.arange(c) - m
    inside = (src >= 0) & (src < c)
    out = np.empty(c)
    out[inside] = p[src[inside]]
    if fill == "uniform":
        out[~inside] = 1.0 / c
    elif fill == "edge":
        out[~inside] = p[np.clip(src[~inside], 0, c - 1)]
    elif fill == "zero":
        out[~inside] = 0.0
    else:
        raise ValueError(f"fill must be 'uniform', 'edge' or 'zero', got {fill!r}")
    return out


def predict(p: np.ndarray, move: float, kernel: np.ndarray | None = None,
            fill: Fill = "uniform") -> np.ndarray:
    """The prediction step: :func:`shift` by ``move``, then blur by ``kernel``.

    ``kernel``: (2h+1,) non-negative weights over landing errors -h..+h classes (centre =
    no error), e.g. from :func:`learn_motion_kernel`; None means no blur (the papers).
    Mass blurred past either end is folded back onto the end classes (the object cannot
    leave the range). Returns (C,).
    """
    q = shift(p, move, fill)
    if kernel is None:
        return q
    k = _check_belief(kernel, "kernel")
    if k.size % 2 != 1:
        raise ValueError(f"kernel must have odd length, got {k.size}")
    k = k / k.sum()
    h = k.size // 2
    c = q.size
    out = np.zeros(c)
    for j, w in enumerate(k):  # loop over kernel taps (a handful), vectorised over classes
        off = j - h
        idx = np.clip(np.arange(c) + off, 0, c - 1)
        np.add.at(out, idx, w * q)
    return normalise(out)


def update(prior: np.ndarray, log_likelihood: np.ndarray) -> np.ndarray:
    """Bayes rule in the log domain: ``posterior ∝ prior * exp(log_likelihood)``.

    ``prior`` (C,), ``log_likelihood`` (C,) natural-log values (any offset; -inf allowed for
    impossible classes). If every class is impossible the prior is returned unchanged, so
    one wild measurement cannot wipe out the belief. Returns (C,) float64.
    """
    prior = _check_belief(prior, "prior")
    ll = np.asarray(log_likelihood, dtype=np.float64)
    if ll.shape != prior.shape:
        raise ValueError(f"log_likelihood shape {ll.shape} != prior shape {prior.shape}")
    if np.isnan(ll).any() or np.isposinf(ll).any():
        raise ValueError("log_likelihood contains NaN or +inf")
    with np.errstate(divide="ignore"):
        lp = np.log(prior) + ll
    top = lp.max()
    if not np.isfinite(top):
        return normalise(prior)
    post = np.exp(lp - top)
    return post / post.sum()


def weigh_evidence(log_likelihood: np.ndarray, n_values: int, evidence: Evidence = "mean") -> np.ndarray:
    """A move's log likelihood ``(C,)`` as it enters :func:`update`.

    ``n_values`` = K frames x F features of the move. ``"sum"``: as given (the frames' and
    features' log likelihoods summed: independent evidence). ``"mean"``: divided by
    ``n_values``, their average, as some public re-implementations of the papers' histogram
    method do (the papers do not print their formula); the decision of the move alone (its
    argmax) is the same, but one move no longer swamps the shifted prior, so the belief
    gathers evidence over moves (seed 001: errors fall "as more test data is collected, a
    consequence of our use of Bayesian update algorithms", which the summed form's
    near-certain posteriors cannot give). Returns (C,) float64.
    """
    ll = np.asarray(log_likelihood, dtype=np.float64)
    if evidence == "sum":
        return ll
    if evidence != "mean":
        raise ValueError(f"evidence must be 'mean' or 'sum', got {evidence!r}")
    if n_values < 1:
        raise ValueError(f"n_values must be at least 1, got {n_values}")
    return ll / float(n_values)


Estimator = Literal["map", "mean", "local", "median"]


def estimate(p: np.ndarray, method: Estimator = "map", window: int = 3) -> float:
    """Location estimate in class units from belief ``p`` (C,).

    "map": the most probable class (the papers); "mean": the posterior mean; "local": the
    mean over ``window`` classes either side of the MAP class (continuous, robust to a
    second mode far away); "median": the posterior median, continuous, with each class's mass
    spread evenly over its half-class either side (the estimate minimising the expected
    absolute error, the trajectory error's own measure; 0.5 mass each on classes 3 and 4
    gives 3.5).
    """
    p = normalise(p)
    if method == "median":
        cdf = np.cumsum(p)
        c = int(np.searchsorted(cdf, 0.5))  # first class whose cumulative mass reaches 1/2
        c = min(c, p.size - 1)
        below = cdf[c] - p[c]
        x = c - 0.5 + (0.5 - below) / p[c]
        return float(np.clip(x, 0.0, p.size - 1))
    if method == "map":
        return float(np.argmax(p))
    if method == "mean":
        return float(np.dot(np.arange(p.size), p))
    if method == "local":
        m = int(np.argmax(p))
        lo, hi = max(0, m - window), min(p.size, m + window + 1)
        w = p[lo:hi]
        return float(np.dot(np.arange(lo, hi), w) / w.sum())
    raise ValueError(f"unknown estimate method {method!r}")


def learn_motion_kernel(commanded: np.ndarray, landed: np.ndarray, half_width: int = 3,
                        smoothing: float = 0.5) -> np.ndarray:
    """The motion-noise kernel from training runs: what a commanded move adds to the landing error.

    ``commanded``, ``landed``: (M,) class positions of successive settled moves in time order
    (the commanded class, and the true class the object was at, e.g. from the twin's ground
    truth or an optical tracker). The prediction step shifts the belief by the command, so what
    it must blur by is the error a move *adds*: ``(landed[k] - landed[k-1]) - (commanded[k] -
    commanded[k-1])``, over consecutive pairs whose commands differ by exactly one class (a
    training run's steps; any other jump starts a new run or grasp). A constant offset between
    landed and commanded (nominal class values that sit off the truth) adds nothing: the model
    learnt each class's look at that same offset.

    Each increment's unit of weight is split linearly between the two classes around it, so a
    spread smaller than a class still shows. Returns the (2*half_width+1,) normalised
    histogram over -half_width..+half_width classes (clipped there), with ``smoothing``
    pseudo-counts per class so no error is impossible. Raises ValueError without a single
    one-class step.
    """
    commanded = np.asarray(commanded, dtype=np.float64)
    landed = np.asarray(landed, dtype=np.float64)
    if commanded.shape != landed.shape or commanded.ndim != 1:
        raise ValueError(f"commanded {commanded.shape} and landed {landed.shape} must be equal (M,)")
    if not (np.isfinite(commanded).all() and np.isfinite(landed).all()):
        raise ValueError("commanded and landed must be finite")
    dc = np.diff(commanded)
    step = np.abs(dc) == 1.0
    if not step.any():
        # the smoothing alone would be a uniform blur over +-half_width classes every move
        raise ValueError("no consecutive one-class steps to learn the motion kernel from")
    inc = np.clip((np.diff(landed) - dc)[step], -half_width, half_width) + half_width
    lo = np.floor(inc).astype(int)
    frac = inc - lo
    hi = np.minimum(lo + 1, 2 * half_width)
    n = 2 * half_width + 1
    counts = (np.bincount(lo, weights=1.0 - frac, minlength=n)
              + np.bincount(hi, weights=frac, minlength=n))[:n] + smoothing
    return counts / counts.sum()
