"""Location models that do better than the seed papers' on the same data, and the method registry.

Every method has the same small interface (:class:`~inhand.hub.perception.method.LocationMethod`,
with the shared behaviour in :mod:`inhand.hub.perception.method`). Each improvement can be switched
on alone, so its effect is measurable on its own:

(a) continuous estimate between classes: ``estimator="parabola"`` fits a parabola through the
    log likelihood at the best class and its two neighbours and takes its vertex (invariant to
    the likelihood's scale, so it works even on the papers' over-confident likelihood);
    ``estimator="local-mean"`` takes the posterior mean over the best class +-2 classes, which
    is only meaningful with a calibrated posterior (d).
(b) smoothing for few training sets: :class:`GaussianMethod` with ``covariance="diag"`` is a
    per-class Gaussian with a variance shared by the classes, and with ``smooth_means`` its
    class means are smoothed over neighbouring classes.
(c) decorrelated features or a joint model: :class:`GaussianMethod` with ``components=k``
    projects onto the k leading principal components of the training data; with
    ``covariance="shrunk"`` the classes share one full within-class covariance, shrunk toward
    a multiple of the identity by the Ledoit-Wolf rule and whitened (LDA-like), so that a
    nuisance common to many pins counts once, not hundreds of times; ``move_covariance=True``
    also models the nuisance shared by the K frames of one move.
(d) calibration: ``calibrate=True`` learns a temperature T by cross-validation on the
    training data (folds never split a training set; with one set only when its moves are
    single frames) minimising the held-out negative log posterior of decisions of
    ``calibration_frames`` frames (None: whole moves), so that ``softmax(log_likelihood)`` is
    calibrated for such decisions. ``log_likelihood`` and ``frame_log_likelihood`` return the
    tempered values (divided by T).
(e) direction of travel: given each training frame's direction (``fit(directions=...)``,
    from the sets' metadata), :class:`GaussianMethod` learns each class's mean per direction
    (rolling friction's shear flips with it, so a class reached from below looks unlike the
    same class reached from above); a frame whose direction is known (online: the last
    move's; a test set: its own) is scored by that direction's look, an unknown one by the
    equal mixture. One mean between the two looks fits neither (a histogram holds both modes
    by itself, and is scored the same either way).

:data:`METHODS` maps the names a user picks from ("paper", "improved") to constructors; the
variants that switch one improvement on at a time (and :class:`SmoothHistogramMethod`, a
kernel density estimate on the papers' bins) are research: :mod:`inhand.experiments.ablations`
registers them with :func:`register_method`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from functools import partial
from typing import Any, cast

import numpy as np
from scipy.signal import savgol_filter
from scipy.special import logsumexp

from inhand.hub.perception.histogram import (
    DEFAULT_BINS,
    DEFAULT_FLOOR,
    HistogramModel,
)
from inhand.hub.perception.method import (  # noqa: F401 - the interface is re-exported for its users
    ESTIMATORS,
    LOCAL_WINDOW,
    BaseMethod,
    LocationMethod,
    direction_modes,
    fit_temperature,
    index_to_value,
    local_mean_index,
    parabola_index,
    softmax,
)
from inhand.hub.perception.neighbours import NeighbourMethod, ProductMethod

log = logging.getLogger(__name__)


# --- the methods ------------------------------------------------------------------------------


class PaperMethod(BaseMethod):
    """The seed papers' histogram model (:class:`HistogramModel`) behind the common interface."""

    name = "paper"

    def __init__(self, bins: int = DEFAULT_BINS, floor: float = DEFAULT_FLOOR, **kw: Any) -> None:
        super().__init__(**kw)
        self.bins = bins
        self.floor = floor
        self.model: HistogramModel | None = None

    def _params(self) -> dict[str, Any]:
        return {"bins": self.bins, "floor": self.floor}

    def _fit(self, X: np.ndarray, y: np.ndarray, n_classes: int, moves: np.ndarray | None = None,
             modes: np.ndarray | None = None) -> None:
        # A histogram represents a class's looks from both directions already (its modes).
        self.model = HistogramModel.fit(X, y, n_classes, self.bins, self.floor, self._class_values)

    def _raw_frame_ll(self, X: np.ndarray, directions: np.ndarray | int | None = None) -> np.ndarray:
        if self.model is None:
            raise RuntimeError("method is not fitted yet; call fit() first")
        return self.model.frame_log_likelihood(X)


def ledoit_wolf_shrinkage(R: np.ndarray) -> float:
    """Ledoit-Wolf shrinkage intensity in [0, 1] toward ``mu * I`` for centred rows ``R`` (n, p)."""
    n, p = R.shape
    S = R.T @ R / n
    mu = np.trace(S) / p
    delta = (np.sum(S * S) - 2 * mu * np.trace(S) + mu * mu * p) / p
    if delta <= 0:
        return 1.0
    beta = (np.sum(np.sum(R * R, axis=1) ** 2) / n - np.sum(S * S)) / (n * p)
    return float(np.clip(min(beta, delta) / delta, 0.0, 1.0))


class GaussianMethod(BaseMethod):
    """Class-conditional Gaussians with a covariance shared by the classes.

    ``components`` None works on the raw features; an int k first projects the centred
    features onto the k leading principal components of the training set (learnt without
    labels). ``covariance="diag"`` keeps one variance per (projected) feature: naive Bayes with
    Gaussians, i.e. the histogram model smoothed to its first two moments. ``"shrunk"`` keeps
    the full within-class covariance, shrunk by Ledoit-Wolf (or by ``shrinkage`` if given),
    and whitens with it: linear discriminant analysis written as a likelihood.

    ``move_covariance=True`` models what the papers' independence assumption misses twice over:
    the frames of one move share that move's nuisance (grip force, slip, drift), so K frames
    are not K independent pieces of evidence. With a move-level covariance M (move means about
    their class) and a frame-level covariance N (frames about their move mean), the mean of K
    frames of a move has covariance M + N / K; giving each frame the covariance K M + N makes
    the sum of the K frames' log likelihoods equal, up to class-independent terms, to the exact
    log likelihood of their mean, so decisions stay sums over frames. K is
    ``frames_per_decision`` (default: the median move length in training). With one move per
    class (a single training set), M is estimated from the move means about a curve smoothed
    over neighbouring classes.

    With training frames of more than one direction of travel (``directions`` in :meth:`fit`),
    every class has one mean per direction (smoothed per direction), the covariances are
    about those means, and a frame's likelihood is that of its direction's mean when its
    direction is given. When it is not (a set without the field, the start of a run, or just
    after the hand reversed: rolling friction flips the skin's shear over some travel, so for
    a class or two the skin is between its two looks), the skin's state is a latent point
    ``a`` on the line between the two directions' means, ``mu_a = a mu_down + (1 - a) mu_up``,
    ``a`` on a uniform grid of :attr:`TURNING_LOOKS` points over 0..1: a frame's likelihood is
    the mean over the grid, and :meth:`log_likelihood` of one move's K frames gives them one
    shared state (the mean over the grid of the product over frames), so it is then not the
    sum of the frames' own. (More than two directions: the equal mixture of their means.)

    ``smooth_means=w`` (odd, >= 5) replaces each class mean by a quadratic Savitzky-Golay fit
    over w neighbouring classes: the means vary smoothly with location, so a few training sets
    go further. ``"auto"`` picks w from :data:`SMOOTH_WINDOWS` (0 = off) by the cross-validated
    decision error (7 when no honest folds exist).

    The log likelihood of a frame is ``-0.5 * |W (x - mu_c)|^2`` (the class-independent
    normaliser dropped: it does not change posteriors).
    """

    name = "gauss"
    #: points of the latent skin state between the two directions' looks (ends included)
    TURNING_LOOKS = 5

    def __init__(self, components: int | None = None, covariance: str = "diag",
                 shrinkage: float | None = None, var_floor: float = 1e-6,
                 move_covariance: bool = False, frames_per_decision: int | None = None,
                 smooth_means: int | str = 0, **kw: Any) -> None:
        super().__init__(**kw)
        if covariance not in ("diag", "shrunk"):
            raise ValueError(f"covariance must be 'diag' or 'shrunk', got {covariance!r}")
        if components is not None and components < 1:
            raise ValueError("components must be at least 1")
        if shrinkage is not None and not 0.0 <= shrinkage <= 1.0:
            raise ValueError("shrinkage must lie in [0, 1]")
        if smooth_means != "auto" and (not isinstance(smooth_means, int) or (
                smooth_means and (smooth_means < 5 or smooth_means % 2 == 0))):
            raise ValueError("smooth_means must be 0 (off), 'auto' or an odd window of at least 5 classes")
        if frames_per_decision is not None and frames_per_decision < 1:
            raise ValueError("frames_per_decision must be at least 1")
        self.components = components
        self.covariance = covariance
        self.shrinkage = shrinkage
        self.var_floor = var_floor
        self.move_covariance = move_covariance
        self.frames_per_decision = frames_per_decision
        self.smooth_means = smooth_means
        self.offset = np.zeros(0)
        self.A = np.zeros((0, 0))       # (F, k) projection then whitening
        self.means = np.zeros((0, 0))   # (C * D, k) whitened class means, D per class
        self.modes = 1                   # D: directions of travel the means were learnt for
        self.used_shrinkage: float | None = None
        self.used_frames: int = 1
        self.window: int = 0 if smooth_means == "auto" else int(smooth_means)
        self._projection: tuple[np.ndarray, np.ndarray] | None = None

    def _prepare(self, X: np.ndarray, y: np.ndarray, n_classes: int,
                 groups: np.ndarray | None, moves: np.ndarray | None, modes: np.ndarray | None) -> None:
        # The principal components are learnt without labels, once, and shared by the folds.
        self._projection = None
        self._projection = self._project(X)[:2]
        if self.smooth_means != "auto":
            return
        best: tuple[float, int] | None = None
        cv = self.class_values
        for w in (w for w in SMOOTH_WINDOWS if w <= n_classes):
            out = self.held_out(X, y, n_classes, groups, moves, modes, make=partial(self._inner, window=w))
            if out is None:
                break
            err = float(np.mean(np.abs(cv[np.argmax(out[0], axis=1)] - cv[out[1]])))
            log.debug("%s: smoothing window %d: cross-validated decision error %.4g", self.name, w, err)
            if best is None or err < best[0]:
                best = (err, w)
        self.window = 7 if best is None else best[1]
        log.info("%s: class-mean smoothing window %d classes", self.name, self.window)

    def _inner(self, window: int | None = None, **overrides: Any) -> BaseMethod:
        inner = cast(GaussianMethod, super()._inner(**overrides))
        inner._projection = self._projection
        inner.window = self.window if window is None else window
        return inner

    def _params(self) -> dict[str, Any]:
        return {"components": self.components, "covariance": self.covariance,
                "shrinkage": self.shrinkage, "var_floor": self.var_floor,
                "move_covariance": self.move_covariance,
                "frames_per_decision": self.frames_per_decision, "smooth_means": self.smooth_means}

    def _project(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Offset (F,), projection (F, k) and the projected training frames (S, k)."""
        if self._projection is not None:
            offset, P = self._projection
            return offset, P, (X - offset) @ P
        offset = X.mean(axis=0)
        Xc = X - offset
        if self.components is None:
            return offset, np.eye(X.shape[1]), Xc
        k = max(1, min(self.components, min(Xc.shape) - 1))
        _, _, vt = np.linalg.svd(Xc, full_matrices=False)
        P = vt[:k].T
        return offset, P, Xc @ P

    def _shrunk(self, R: np.ndarray, dof: float) -> np.ndarray:
        """Covariance of residual rows ``R`` (n, k) with ``dof`` degrees of freedom, regularised."""
        if self.covariance == "diag":
            return np.diag((R * R).sum(axis=0) / max(dof, 1.0))
        cov = R.T @ R / max(dof, 1.0)
        alpha = ledoit_wolf_shrinkage(R) if self.shrinkage is None else self.shrinkage
        self.used_shrinkage = alpha
        target = np.trace(cov) / cov.shape[0]
        return (1.0 - alpha) * cov + alpha * target * np.eye(cov.shape[0])

    def _fit(self, X: np.ndarray, y: np.ndarray, n_classes: int, moves: np.ndarray | None = None,
             modes: np.ndarray | None = None) -> None:
        offset, P, Z = self._project(X)
        d = 1 if modes is None else int(modes.max()) + 1
        mode = np.zeros(y.size, np.int64) if modes is None else modes
        means = self._class_means(Z, y, mode, n_classes, d)
        curve = means
        window = self.window or 7
        if (self.window or (self.move_covariance and moves is not None)) and n_classes >= window:
            # along the classes, each direction's means on their own
            curve = savgol_filter(means, window, 2, axis=0, mode="interp")
        templates = curve if self.window else means
        if self.move_covariance and moves is not None:
            cov = self._move_level_covariance(Z, y, mode, n_classes, np.asarray(moves), means, curve)
        else:
            self.used_frames = 1
            present = np.unique(y * d + mode).size
            cov = self._shrunk(Z - means[y, mode], Z.shape[0] - present)
        evals, evecs = np.linalg.eigh(cov)
        evals = np.maximum(evals, self.var_floor * max(float(evals.max()), 1e-300))
        W = evecs / np.sqrt(evals)
        self.offset = offset
        self.A = P @ W
        self.modes = d
        self.means = (templates @ W).reshape(n_classes * d, -1)

    @staticmethod
    def _class_means(Z: np.ndarray, y: np.ndarray, mode: np.ndarray, n_classes: int, d: int) -> np.ndarray:
        """Mean (C, D, k) of each class in each direction; a direction a class was never
        reached in takes the class's mean over the directions it was."""
        sums = np.zeros((n_classes, d, Z.shape[1]))
        np.add.at(sums, (y, mode), Z)
        counts = np.zeros((n_classes, d))
        np.add.at(counts, (y, mode), 1.0)
        pooled = sums.sum(axis=1) / counts.sum(axis=1)[:, None]
        seen = counts > 0
        return np.where(seen[:, :, None], sums / np.maximum(counts, 1.0)[:, :, None], pooled[:, None, :])

    def _move_level_covariance(self, Z: np.ndarray, y: np.ndarray, mode: np.ndarray, n_classes: int,
                               moves: np.ndarray, means: np.ndarray, curve: np.ndarray) -> np.ndarray:
        # A move is a (move id, class) pair so that a reused epoch number never merges classes.
        key = moves.astype(np.int64) * n_classes + y
        _, move_of, sizes = np.unique(key, return_inverse=True, return_counts=True)
        n_moves = sizes.size
        mm = np.zeros((n_moves, Z.shape[1]))
        np.add.at(mm, move_of, Z)
        mm /= sizes[:, None]
        move_class = np.zeros(n_moves, np.int64)
        move_class[move_of] = y
        move_mode = np.zeros(n_moves, np.int64)
        move_mode[move_of] = mode
        k = self.frames_per_decision or int(np.median(sizes))
        self.used_frames = k
        d = means.shape[1]
        per_sub = np.bincount(move_class * d + move_mode, minlength=n_classes * d)
        if per_sub[per_sub > 0].min() >= 2:
            Rm, dof_m = mm - means[move_class, move_mode], n_moves - int((per_sub > 0).sum())
        else:
            Rm, dof_m = mm - curve[move_class, move_mode], n_moves
        cov_m = self._shrunk(Rm, dof_m)
        if sizes.max() > 1:
            cov_f = self._shrunk(Z - mm[move_of], Z.shape[0] - n_moves)
        else:
            cov_f = np.zeros_like(cov_m)
        # Move means already hold N / (mean move size) of frame noise; keep the remainder.
        return k * cov_m + max(0.0, 1.0 - k / float(sizes.mean())) * cov_f

    def _raw_frame_ll(self, X: np.ndarray, directions: np.ndarray | int | None = None) -> np.ndarray:
        Z = (X - self.offset) @ self.A
        # -0.5 |z - m|^2 expanded so the (S, C, k) difference array is never built.
        ll = Z @ self.means.T - 0.5 * (self.means * self.means).sum(1)[None, :] \
            - 0.5 * (Z * Z).sum(1)[:, None]
        if self.modes == 1:
            return ll
        per_mode = ll.reshape(ll.shape[0], -1, self.modes)
        if directions is None:
            d, known = np.zeros(ll.shape[0], np.int64), np.zeros(ll.shape[0], bool)
        else:
            d = np.broadcast_to(np.asarray(directions), (ll.shape[0],))
            known = np.isin(d, self.mode_values)
        out = np.empty(per_mode.shape[:2])
        if known.any():
            out[known] = per_mode[np.flatnonzero(known), :, np.searchsorted(self.mode_values, d[known])]
        if not known.all():
            # Unknown direction: the skin anywhere between the class's two looks (more than
            # two directions: the equal mixture of their looks). Only these frames pay for it.
            if self.modes == 2:
                looks = self._looks_ll(Z[~known])
                out[~known] = logsumexp(looks, axis=2) - np.log(looks.shape[2])
            else:
                out[~known] = logsumexp(per_mode[~known], axis=2) - np.log(self.modes)
        return out

    def _looks_ll(self, Z: np.ndarray) -> np.ndarray:
        """Log likelihood ``(S, C, L)`` of whitened frames ``Z`` (S, k) at the L looks between
        each class's two directions' means (two directions only)."""
        m = self.means.reshape(-1, 2, self.means.shape[1])                    # (C, 2, k)
        a = np.linspace(0.0, 1.0, self.TURNING_LOOKS)[:, None, None]
        mu = a * m[None, :, 0] + (1.0 - a) * m[None, :, 1]                    # (L, C, k)
        ll: np.ndarray = np.einsum("sk,lck->scl", Z, mu) - 0.5 * (mu * mu).sum(-1).T[None] \
            - 0.5 * (Z * Z).sum(1)[:, None, None]
        return ll

    def log_likelihood(self, X: np.ndarray, direction: int | None = None) -> np.ndarray:
        """Tempered log likelihood ``(C,)`` of one move's K frames ``X`` (K, F).

        A known ``direction`` (or a model of one direction): the sum over frames. Unknown, on
        a model of two directions: the K frames share one latent skin state between the two
        looks (see the class docstring), marginalised over its grid."""
        if self.modes != 2 or (direction is not None and bool(np.isin(direction, self.mode_values))):
            return super().log_likelihood(X, direction)
        self._check_fitted()
        X = self._check_frames(X)
        looks = self._looks_ll((X - self.offset) @ self.A).sum(axis=0)        # (C, L)
        out: np.ndarray = (logsumexp(looks, axis=1) - np.log(looks.shape[1])) / self.temperature
        return out


# --- the registry -----------------------------------------------------------------------------

# What a user picks from: the papers' method and the improved one. The research side adds its
# ablation variants with register_method (inhand.experiments.ablations).
SMOOTH_WINDOWS = (0, 5, 7, 11, 15, 21)
PCA_COMPONENTS = 40
LDA_COMPONENTS = 200


def _named(name: str, make: Callable[[], BaseMethod]) -> Callable[[], BaseMethod]:
    def build() -> BaseMethod:
        m = make()
        m.name = name
        return m
    return build


METHODS: dict[str, Callable[[], BaseMethod]] = {
    # The papers' method, exactly: histogram likelihood, most likely class.
    "paper": _named("paper", lambda: PaperMethod()),
    # Everything together: (a) + (b) + (c) + (d) + (e). The recommended method.
    "improved": _named("improved", lambda: GaussianMethod(
        components=LDA_COMPONENTS, covariance="shrunk", move_covariance=True, smooth_means="auto",
        estimator="parabola", calibrate=True)),
    # The improved method (on more principal components) and the nearest training frames
    # voting together (inhand.hub.perception.neighbours): for real taps whose looks the label
    # does not fix (an unnamed tilt and shear). Chosen on the 331-pin set's val/ split.
    "improved-knn": _named("improved-knn", lambda: ProductMethod(parts=(
        (GaussianMethod(components=2 * LDA_COMPONENTS, covariance="shrunk", move_covariance=True,
                        smooth_means="auto", estimator="parabola", calibrate=True), 1.0),
        (NeighbourMethod(k=5, width=3.0, estimator="parabola", calibrate=True), 0.5)), estimator="parabola")),
}


def register_method(name: str, make: Callable[[], BaseMethod]) -> None:
    """Offer another method under ``name`` (``make`` builds it unfitted); a name is taken once."""
    if name in METHODS:
        raise ValueError(f"method {name!r} is already registered")
    METHODS[name] = _named(name, make)


def make_method(name: str, **overrides: Any) -> BaseMethod:
    """A fresh, unfitted method by registry name, with any constructor parameter overridden."""
    try:
        make = METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; known: {', '.join(METHODS)}") from None
    m = make()
    return m.clone(**overrides) if overrides else m
