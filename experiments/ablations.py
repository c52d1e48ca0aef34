"""The ablation variants of the improved method: each improvement switched on alone.

Importing this module registers them in :data:`inhand.hub.perception.improved.METHODS`, beside
the product's "paper" and "improved", so that the validation tools and the benches can compare
them by name. The letters are those of :mod:`inhand.hub.perception.improved`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.signal import fftconvolve

from inhand.hub.perception.histogram import DEFAULT_BINS, DEFAULT_FLOOR, bin_index, histogram_counts
from inhand.hub.perception.improved import (
    LDA_COMPONENTS,
    METHODS,
    PCA_COMPONENTS,
    GaussianMethod,
    PaperMethod,
    register_method,
)
from inhand.hub.perception.method import BaseMethod

__all__ = ["ABLATIONS", "SmoothHistogramMethod"]


class SmoothHistogramMethod(BaseMethod):
    """The papers' histograms, each smoothed by a Gaussian kernel (a KDE on the same bins).

    The kernel width for feature f is ``bandwidth_scale`` times Silverman's rule,
    ``0.9 * min(sd, IQR / 1.34) * n ** -0.2``, computed from the within-class residuals of f
    (pooled over classes) with n the mean number of frames per class; at least half a bin.
    Kernel mass falling beyond the edge bins is dropped before normalising.
    """

    name = "smooth"

    def __init__(self, bins: int = DEFAULT_BINS, floor: float = DEFAULT_FLOOR,
                 bandwidth_scale: float = 1.0, **kw: Any) -> None:
        super().__init__(**kw)
        if bandwidth_scale <= 0:
            raise ValueError("bandwidth_scale must be positive")
        self.bins = bins
        self.floor = floor
        self.bandwidth_scale = bandwidth_scale
        self.lo = self.hi = np.zeros(0)
        self.sigma_bins = np.zeros(0)
        self._flat = np.zeros((0, 0))
        self._row0 = np.zeros(0, np.int64)

    def _params(self) -> dict[str, Any]:
        return {"bins": self.bins, "floor": self.floor, "bandwidth_scale": self.bandwidth_scale}

    def _fit(self, X: np.ndarray, y: np.ndarray, n_classes: int, moves: np.ndarray | None = None,
             modes: np.ndarray | None = None) -> None:
        b = int(self.bins)
        lo, hi = X.min(axis=0), X.max(axis=0)
        counts = histogram_counts(bin_index(X, lo, hi, b), y, n_classes, b).astype(np.float64)
        means = np.zeros((n_classes, X.shape[1]))
        np.add.at(means, y, X)
        means /= np.bincount(y, minlength=n_classes)[:, None]
        resid = X - means[y]
        sd = resid.std(axis=0)
        iqr = np.subtract(*np.percentile(resid, [75, 25], axis=0)) / 1.34
        spread = np.where(iqr > 0, np.minimum(sd, iqr), sd)
        n = X.shape[0] / n_classes
        h = self.bandwidth_scale * 0.9 * spread * n ** -0.2
        width = np.where(hi > lo, (hi - lo) / b, 1.0)
        self.sigma_bins = np.maximum(h / width, 0.5)
        offsets = np.arange(-(b - 1), b, dtype=np.float64)
        kernel = np.exp(-0.5 * (offsets[None, :] / self.sigma_bins[:, None]) ** 2)
        smooth = np.clip(fftconvolve(counts, kernel[None], mode="same", axes=-1), 0.0, None)
        p = smooth / np.maximum(smooth.sum(axis=2, keepdims=True), 1e-300)
        p = np.maximum(p, self.floor)
        p /= p.sum(axis=2, keepdims=True)
        self.lo, self.hi = lo, hi
        table = np.ascontiguousarray(np.log(p).transpose(1, 2, 0))  # (F, bins, C)
        self._flat = table.reshape(-1, n_classes)
        self._row0 = np.arange(X.shape[1], dtype=np.int64) * b

    def _raw_frame_ll(self, X: np.ndarray, directions: np.ndarray | int | None = None) -> np.ndarray:
        out = np.empty((X.shape[0], self._flat.shape[1]))
        for start in range(0, X.shape[0], 64):
            rows = self._row0 + bin_index(X[start:start + 64], self.lo, self.hi, int(self.bins))
            out[start:start + 64] = self._flat[rows].sum(axis=1)
        return out


ABLATIONS: dict[str, Callable[[], BaseMethod]] = {
    # (a) alone: the same likelihood, a continuous estimate between classes.
    "paper+interp": lambda: PaperMethod(estimator="parabola"),
    # (d) alone: the same likelihood, tempered to be calibrated; local posterior mean.
    "paper+cal": lambda: PaperMethod(estimator="local-mean", calibrate=True),
    # (b): smoothed histograms (KDE), then with (a).
    "smooth": lambda: SmoothHistogramMethod(),
    "smooth+interp": lambda: SmoothHistogramMethod(estimator="parabola"),
    # (b): per-class Gaussian, shared diagonal variance.
    "gauss": lambda: GaussianMethod(),
    "gauss+interp": lambda: GaussianMethod(estimator="parabola"),
    # (c): PCA basis, then per-class Gaussian with shared diagonal variance.
    "pca-gauss": lambda: GaussianMethod(components=PCA_COMPONENTS),
    "pca-gauss+interp": lambda: GaussianMethod(components=PCA_COMPONENTS, estimator="parabola"),
    # (c): joint model, shared shrunk full covariance in a PCA subspace (LDA-like); with (a), (d).
    "lda": lambda: GaussianMethod(components=LDA_COMPONENTS, covariance="shrunk"),
    "lda+interp": lambda: GaussianMethod(components=LDA_COMPONENTS, covariance="shrunk",
                                         estimator="parabola"),
    "lda+cal": lambda: GaussianMethod(components=LDA_COMPONENTS, covariance="shrunk",
                                      estimator="parabola", calibrate=True),
    # (c) + move-level nuisance: frames of one move are not independent evidence.
    "move-lda": lambda: GaussianMethod(components=LDA_COMPONENTS, covariance="shrunk",
                                       move_covariance=True),
    # (b) on the joint model: class means smoothed over neighbouring classes (window by CV).
    "move-lda+smooth": lambda: GaussianMethod(components=LDA_COMPONENTS, covariance="shrunk",
                                              move_covariance=True, smooth_means="auto"),
}

for _name, _make in ABLATIONS.items():
    if _name not in METHODS:  # importing twice (or reloading) registers once
        register_method(_name, _make)
