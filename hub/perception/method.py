"""The location-method interface, and the behaviour every method shares.

:class:`LocationMethod` is what the validation and the manipulation loop use: ``fit`` on
training features, ``frame_log_likelihood`` per frame and class, ``log_likelihood`` of K
frames (their sum: frames independent given the class; how the manipulation filter weighs it:
:func:`inhand.hub.manipulation.filter.weigh_evidence`), ``decide``
(most likely class), ``estimate`` (a continuous location in label units) and ``posterior``.
:class:`BaseMethod` implements it around two hooks a concrete method fills (``_fit``,
``_raw_frame_ll``): input checks, the continuous estimators (pure functions below), the
direction of travel of each training frame as a mode index, and the temperature learnt by
cross-validation over training sets (``calibrate=True``). The concrete methods and their
registry are in :mod:`inhand.hub.perception.improved`.
"""

from __future__ import annotations

import abc
import logging
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.special import logsumexp

from inhand.hub.perception.features import FeatureSet
from inhand.hub.perception.histogram import check_training

log = logging.getLogger(__name__)

ESTIMATORS = ("argmax", "parabola", "local-mean")
LOCAL_WINDOW = 2


@runtime_checkable
class LocationMethod(Protocol):
    """What every location model offers; shapes: X (K, F) or (S, F) px, C classes."""

    name: str

    @property
    def class_values(self) -> np.ndarray: ...

    def fit(
        self, X: np.ndarray, y: np.ndarray, n_classes: int, *,
        class_values: np.ndarray | None = None, groups: np.ndarray | None = None,
        moves: np.ndarray | None = None, directions: np.ndarray | None = None,
    ) -> LocationMethod: ...

    def fit_set(self, fs: FeatureSet) -> LocationMethod: ...

    def frame_log_likelihood(self, X: np.ndarray, directions: np.ndarray | int | None = None) -> np.ndarray: ...

    def log_likelihood(self, X: np.ndarray, direction: int | None = None) -> np.ndarray: ...

    def decide(self, X: np.ndarray) -> int: ...

    def estimate(self, X: np.ndarray) -> float: ...

    def estimate_from_log_likelihood(self, ll: np.ndarray) -> np.ndarray: ...

    def posterior(self, X: np.ndarray) -> np.ndarray: ...


# --- estimators on log likelihoods (pure functions) -------------------------------------------


def parabola_index(ll: np.ndarray) -> np.ndarray:
    """Sub-class position ``(...,)`` in class-index units of the peak of ``ll`` (..., C).

    The vertex of the parabola through the best class and its neighbours (at an edge, the
    three classes nearest it), kept within [0, C-1]; C < 3 gives the argmax.
    """
    ll = np.asarray(ll, dtype=np.float64)
    c = ll.shape[-1]
    best = np.argmax(ll, axis=-1)
    if c < 3:
        return best.astype(np.float64)
    mid = np.clip(best, 1, c - 2)
    l0 = np.take_along_axis(ll, (mid - 1)[..., None], -1)[..., 0]
    l1 = np.take_along_axis(ll, mid[..., None], -1)[..., 0]
    l2 = np.take_along_axis(ll, (mid + 1)[..., None], -1)[..., 0]
    curv = l0 - 2.0 * l1 + l2
    with np.errstate(divide="ignore", invalid="ignore"):
        offset = np.where(curv < 0, 0.5 * (l0 - l2) / curv, 0.0)
    pos = np.where(np.isfinite(offset), mid + offset, best)
    # The vertex can fall beyond the best class only at an edge; keep it near the best class.
    return np.clip(pos, np.maximum(best - 1.0, 0.0), np.minimum(best + 1.0, c - 1.0))


def local_mean_index(ll: np.ndarray, window: int = LOCAL_WINDOW) -> np.ndarray:
    """Posterior mean index ``(...,)`` over the best class +- ``window`` classes of ``ll`` (..., C)."""
    ll = np.asarray(ll, dtype=np.float64)
    c = ll.shape[-1]
    best = np.argmax(ll, axis=-1)
    idx = np.arange(c)
    near = np.abs(idx - best[..., None]) <= window
    w = np.where(near, ll - np.max(ll, axis=-1, keepdims=True), -np.inf)
    p = np.exp(w)
    return (p * idx).sum(-1) / p.sum(-1)


def index_to_value(index: np.ndarray, class_values: np.ndarray) -> np.ndarray:
    """Fractional class index -> label units, linear between class values."""
    return np.interp(index, np.arange(class_values.shape[0]), class_values)


def softmax(ll: np.ndarray) -> np.ndarray:
    """Posterior ``(..., C)`` from log likelihoods under a uniform prior."""
    ll = np.asarray(ll, dtype=np.float64)
    return np.exp(ll - logsumexp(ll, axis=-1, keepdims=True))


def fit_temperature(ll: np.ndarray, y: np.ndarray) -> float:
    """Temperature T minimising the mean negative log posterior of ``softmax(ll / T)``.

    ``ll`` (N, C) held-out log likelihoods of N decisions, ``y`` (N,) their true classes.
    The NLL is convex in 1/T; searched over T in [1e-3, 1e7].
    """
    ll = np.asarray(ll, dtype=np.float64)
    y = np.asarray(y)
    ll = ll - ll.max(axis=1, keepdims=True)
    true = ll[np.arange(len(y)), y]

    def nll(log_beta: float) -> float:
        b = np.exp(log_beta)
        return float(np.mean(logsumexp(b * ll, axis=1) - b * true))

    res = minimize_scalar(nll, bounds=(np.log(1e-7), np.log(1e3)), method="bounded",
                          options={"xatol": 1e-4})
    return float(np.exp(-res.x))


# --- shared behaviour ---------------------------------------------------------------------------


class BaseMethod(abc.ABC):
    """Common parts: estimators, posterior, temperature calibration, cloning."""

    name = "method"

    def __init__(self, *, estimator: str = "argmax", calibrate: bool = False,
                 calibration_frames: int | None = None, calibration_folds: int = 5,
                 seed: int = 0) -> None:
        if estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
        if calibration_folds < 2:
            raise ValueError("calibration_folds must be at least 2")
        self.estimator = estimator
        self.calibrate = calibrate
        self.calibration_frames = calibration_frames
        self.calibration_folds = calibration_folds
        self.seed = seed
        self.temperature = 1.0
        self._class_values = np.zeros(0)
        # (D,) the direction labels of the training frames (sorted), when there were several
        self.mode_values: np.ndarray = np.zeros(0)

    # subclasses: _params() (constructor kwargs of their own), _fit(X, y, C), _raw_frame_ll(X)
    def _params(self) -> dict[str, Any]:
        return {}

    @abc.abstractmethod
    def _fit(self, X: np.ndarray, y: np.ndarray, n_classes: int, moves: np.ndarray | None = None,
             modes: np.ndarray | None = None) -> None:
        ...

    @abc.abstractmethod
    def _raw_frame_ll(self, X: np.ndarray, directions: np.ndarray | int | None = None) -> np.ndarray:
        ...

    def params(self) -> dict[str, Any]:
        return {"estimator": self.estimator, "calibrate": self.calibrate,
                "calibration_frames": self.calibration_frames,
                "calibration_folds": self.calibration_folds, "seed": self.seed, **self._params()}

    def clone(self, **overrides: Any) -> BaseMethod:
        """A fresh, unfitted method with the same parameters (and any overridden)."""
        new = type(self)(**{**self.params(), **overrides})
        new.name = self.name
        return new

    @property
    def class_values(self) -> np.ndarray:
        """Location of each class ``(C,)`` in label units; empty before :meth:`fit`."""
        return self._class_values

    @property
    def n_classes(self) -> int:
        return int(self.class_values.shape[0])

    def fit(self, X: np.ndarray, y: np.ndarray, n_classes: int, *,
            class_values: np.ndarray | None = None, groups: np.ndarray | None = None,
            moves: np.ndarray | None = None, directions: np.ndarray | None = None) -> BaseMethod:
        """Fit on ``X`` (S, F) px, ``y`` (S,) classes; ``class_values`` (C,) label units.

        ``groups`` (S,) training-set ids and ``moves`` (S,) move ids set the folds of any
        cross-validation (temperature, smoothing window) and, for ``move_covariance``, which
        frames share a move. ``directions`` (S,): the direction of travel each frame was
        taken in (any labels, 0 for unknown; see :attr:`FeatureSet.directions`); with more
        than one and none unknown, models
        that need it (:class:`GaussianMethod`) learn each class's look per direction.
        Returns self.
        """
        X, y = check_training(X, y, n_classes)
        modes = direction_modes(directions, y.size)
        self.mode_values = np.zeros(0) if modes is None else np.unique(np.asarray(directions))
        cv = np.arange(n_classes, dtype=np.float64) if class_values is None else np.asarray(class_values, float)
        if cv.shape != (n_classes,):
            raise ValueError(f"class_values must have shape ({n_classes},), got {cv.shape}")
        self._class_values = cv
        self.temperature = 1.0
        moves = None if moves is None else np.asarray(moves)
        groups = None if groups is None else np.asarray(groups)
        self._prepare(X, y, n_classes, groups, moves, modes)
        if self.calibrate:
            self.temperature = self._cross_validated_temperature(X, y, n_classes, groups, moves, modes)
        self._fit(X, y, n_classes, moves, modes)
        log.debug("fitted %s on %d frames, %d features, %d classes (T=%.3g)",
                  self.name, X.shape[0], X.shape[1], n_classes, self.temperature)
        return self

    def fit_set(self, fs: FeatureSet) -> BaseMethod:
        """:meth:`fit` on a :class:`FeatureSet`: its classes, values, groups, moves and directions."""
        return self.fit(fs.X, fs.classes, fs.n_classes, class_values=fs.class_values, groups=fs.groups,
                        moves=fs.moves, directions=fs.directions)

    def _check_frames(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        if X.ndim == 1:
            X = X[None, :]
        if X.ndim != 2:
            raise ValueError(f"test features must have shape (K, F), got {X.shape}")
        if not np.isfinite(X).all():
            raise ValueError("test features contain NaN or infinity")
        return X

    def frame_log_likelihood(self, X: np.ndarray, directions: np.ndarray | int | None = None) -> np.ndarray:
        """Tempered log likelihood of each frame under each class, ``(S, C)``.

        ``directions``: the direction of travel each frame was taken in ((S,) or one for all,
        labelled as in :meth:`fit`; None or a label not seen in training: unknown). Models
        that learnt each class's look per direction score a frame by its direction's look,
        an unknown one by the mixture; the others ignore it.
        """
        self._check_fitted()
        return self._raw_frame_ll(self._check_frames(X), directions) / self.temperature

    def _check_fitted(self) -> None:
        if self._class_values.size == 0:
            raise RuntimeError(f"method {self.name!r} is not fitted yet; call fit() first")

    def log_likelihood(self, X: np.ndarray, direction: int | None = None) -> np.ndarray:
        """Tempered log likelihood ``(C,)`` of K frames ``X`` (K, F) taken in ``direction``
        (see :meth:`frame_log_likelihood`), summed over frames."""
        return self.frame_log_likelihood(X, direction).sum(axis=0)

    def decide(self, X: np.ndarray) -> int:
        return int(np.argmax(self.log_likelihood(X)))

    def estimate_from_log_likelihood(self, ll: np.ndarray) -> np.ndarray:
        """Continuous location(s) in label units from log likelihoods ``(..., C)``."""
        ll = np.asarray(ll, dtype=np.float64)
        if self.estimator == "argmax":
            return self.class_values[np.argmax(ll, axis=-1)]
        if self.estimator == "parabola":
            return index_to_value(parabola_index(ll), self.class_values)
        return index_to_value(local_mean_index(ll), self.class_values)

    def estimate(self, X: np.ndarray) -> float:
        """Location of K frames ``X`` (K, F) in label units."""
        return float(self.estimate_from_log_likelihood(self.log_likelihood(X)))

    def posterior(self, X: np.ndarray) -> np.ndarray:
        """Posterior ``(C,)`` of K frames under a uniform prior (calibrated if ``calibrate``)."""
        return softmax(self.log_likelihood(X))

    # --- calibration ---------------------------------------------------------------------

    def _folds(self, y: np.ndarray, groups: np.ndarray | None, moves: np.ndarray | None) -> np.ndarray | None:
        """Fold of each frame: whole training sets when there are several; with one set whose
        moves are single frames (independent taps), class-stratified frames; else None."""
        rng = np.random.default_rng(self.seed)
        if groups is not None and np.unique(groups).size >= 2:
            uniq = np.unique(groups)
            k = min(self.calibration_folds, uniq.size)
            fold_of = dict(zip(uniq.tolist(), rng.permutation(uniq.size) % k, strict=True))
            return np.array([fold_of[g] for g in groups.tolist()])
        if moves is not None and np.unique(moves).size < y.size:
            # Held-out frames of a move whose other frames were trained on look far more
            # familiar than a new move will: such folds would make the posterior sharper, not
            # honest. Leaving a move out removes its class. So: no calibration from one set.
            return None
        folds = np.empty(y.size, np.int64)
        for c in np.unique(y):
            at = np.flatnonzero(y == c)
            folds[at] = (rng.permutation(at.size) + rng.integers(self.calibration_folds)) % self.calibration_folds
        return folds

    def _prepare(self, X: np.ndarray, y: np.ndarray, n_classes: int,  # noqa: B027 - optional hook
                 groups: np.ndarray | None, moves: np.ndarray | None, modes: np.ndarray | None) -> None:
        """Hook run once per fit before any cross-validation (e.g. choices made by CV)."""

    def _inner(self, **overrides: Any) -> BaseMethod:
        """An unfitted copy for a cross-validation fold, sharing what :meth:`_prepare` chose."""
        inner = self.clone(calibrate=False, **overrides)
        inner._class_values = self._class_values
        return inner

    def held_out(self, X: np.ndarray, y: np.ndarray, n_classes: int, groups: np.ndarray | None,
                 moves: np.ndarray | None, modes: np.ndarray | None = None,
                 make: Callable[[], BaseMethod] | None = None,
                 ) -> tuple[np.ndarray, np.ndarray] | None:
        """Cross-validated log likelihoods of decisions: ``(N, C)`` untempered and true classes ``(N,)``.

        Folds never split a training set when there are several (see :meth:`_folds`); a
        decision is ``calibration_frames`` frames of one held-out move (None: the whole move).
        ``make`` builds each fold's model (default: :meth:`_inner`). None when no honest folds
        exist (a single training set of multi-frame moves).
        """
        folds = self._folds(y, groups, moves)
        if folds is None:
            return None
        mv = np.arange(y.size) if moves is None else moves
        rng = np.random.default_rng(self.seed + 1)
        blocks_ll, blocks_y = [], []
        for f in np.unique(folds):
            train, test = folds != f, folds == f
            if np.unique(y[train]).size < n_classes:
                continue
            inner = (make or self._inner)()
            inner._fit(X[train], y[train], n_classes, None if moves is None else mv[train],
                       None if modes is None else modes[train])
            if modes is not None:
                # held-out frames are scored by their direction's look, as online
                inner.mode_values = np.arange(int(modes.max()) + 1)
            ll_b, y_b = decision_blocks(inner._raw_frame_ll(X[test], None if modes is None else modes[test]),
                                         y[test], mv[test], self.calibration_frames, rng)
            blocks_ll.append(ll_b)
            blocks_y.append(y_b)
        if not blocks_ll:
            return None
        return np.concatenate(blocks_ll), np.concatenate(blocks_y)

    def _cross_validated_temperature(self, X: np.ndarray, y: np.ndarray, n_classes: int,
                                     groups: np.ndarray | None, moves: np.ndarray | None,
                                     modes: np.ndarray | None) -> float:
        out = self.held_out(X, y, n_classes, groups, moves, modes)
        if out is None:
            log.warning("%s: cannot calibrate: no honest cross-validation folds (a single training "
                        "set of multi-frame moves, or too few frames per class); temperature left at 1",
                        self.name)
            return 1.0
        t = fit_temperature(*out)
        log.info("%s: cross-validated temperature %.4g for %s-frame decisions", self.name, t,
                 self.calibration_frames or "whole-move")
        return t


def direction_modes(directions: np.ndarray | None, n: int) -> np.ndarray | None:
    """Mode index (S,) int in 0..D-1 of each frame's direction label, or None when the frames
    hold fewer than two directions (a single mode: the model is the same as without)."""
    if directions is None:
        return None
    d = np.asarray(directions).reshape(-1)
    if d.shape != (n,):
        raise ValueError(f"directions must have shape ({n},), got {d.shape}")
    values, modes = np.unique(d, return_inverse=True)
    if values.size >= 2 and (values == 0).any():
        # 0 is "unknown" (a set without the field): its frames belong to no direction's look
        log.warning("the direction of travel is known for only some training frames (%d of %d): "
                    "one mean per class, as without directions", int((d != 0).sum()), n)
        return None
    return modes.astype(np.int64) if values.size >= 2 else None


def decision_blocks(ll: np.ndarray, y: np.ndarray, moves: np.ndarray, k: int | None,
                     rng: np.random.Generator, per_move: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Sum frame log likelihoods ``(S, C)`` into decisions of ``k`` frames of one move each.

    ``k`` None: one decision per whole move. Otherwise up to ``per_move`` random k-subsets per
    move (moves shorter than k use all their frames).
    """
    out_ll, out_y = [], []
    # A move is a (move id, class) pair, so that a reused id never merges two classes.
    key = np.asarray(moves, dtype=np.int64) * (int(y.max()) + 1) + y
    for m in np.unique(key):
        at = np.flatnonzero(key == m)
        if k is None or at.size <= k:
            out_ll.append(ll[at].sum(axis=0))
            out_y.append(y[at[0]])
            continue
        for _ in range(per_move):
            pick = rng.choice(at, size=k, replace=False)
            out_ll.append(ll[pick].sum(axis=0))
            out_y.append(y[at[0]])
    return np.array(out_ll), np.array(out_y)


class ScaledLikelihood:
    """A location method whose move log likelihoods (C,) are multiplied by ``scale`` > 0.

    For ablations of how much one move's evidence weighs against the shifted prior: the
    decision of a move is unchanged, its posterior is not (``bench/online_synth.py
    --improved-ll-scale``). The papers' mean over K frames and F features is not done here but
    in the manipulation filter, :func:`inhand.hub.manipulation.filter.weigh_evidence`. Every other
    attribute is the wrapped method's.
    """

    def __init__(self, method: LocationMethod, scale: float) -> None:
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be a positive number, got {scale}")
        self._m = method
        self.scale = float(scale)

    def log_likelihood(self, X: np.ndarray, direction: int | None = None) -> np.ndarray:
        ll: np.ndarray = self.scale * self._m.log_likelihood(X, direction)
        return ll

    def __getattr__(self, name: str) -> Any:
        return getattr(self._m, name)
