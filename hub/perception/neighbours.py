"""Evidence from the nearest training frames, and a product of location methods.

A Gaussian per class (:class:`~inhand.hub.perception.improved.GaussianMethod`) draws each class
as one look plus a shared spread. On real taps that carry a nuisance the label does not name
(the 331-pin set's random tilt and shear), a class's looks are not one blob: the skin at a
depth tilted one way looks unlike the same depth tilted the other way, and the nuisance moves
deep taps further than shallow ones. The training frames nearest a new frame (in raw
deflections) see through that without a model of it, which is why the seed papers' per-pin
histograms still win the shallow taps there. :class:`NeighbourMethod` turns those neighbours'
classes into a likelihood over the classes; :class:`ProductMethod` multiplies the likelihoods of
several methods (sums their tempered log likelihoods, each weighted), so a Gaussian and the
neighbours vote together. How the choice was made (on the 331-pin set's ``val/`` only):
``docs/notebook/2026-12-22-depth-by-neighbours.md``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import numpy as np

from inhand.hub.perception.method import BaseMethod

log = logging.getLogger(__name__)

__all__ = ["NeighbourMethod", "ProductMethod"]


class NeighbourMethod(BaseMethod):
    """Likelihood over the classes from a frame's ``k`` nearest training frames.

    Distance: Euclidean in the raw features (px deflections). Each neighbour ``j`` of class
    ``y_j`` votes for class ``c`` with a Gaussian of ``c - y_j`` of sd ``width`` classes; the
    mean vote ``p(c | x)`` (floored at ``floor / C`` so no class is ruled out by one frame)
    over the training prior is the likelihood: ``ll_c = log p(c | x) - log prior_c``.
    The direction of travel is not used: a class's neighbours come from both of its looks.
    """

    name = "neighbours"

    def __init__(self, k: int = 5, width: float = 3.0, floor: float = 1e-3, **kw: Any) -> None:
        super().__init__(**kw)
        if k < 1:
            raise ValueError("k must be at least 1")
        if not width > 0:
            raise ValueError("width must be positive (classes)")
        if not 0 < floor < 1:
            raise ValueError("floor must lie in (0, 1)")
        self.k, self.width, self.floor = int(k), float(width), float(floor)
        self._X = np.zeros((0, 0))
        self._sq = np.zeros(0)
        self._y = np.zeros(0)
        self._log_prior = np.zeros(0)

    def _params(self) -> dict[str, Any]:
        return {"k": self.k, "width": self.width, "floor": self.floor}

    def _fit(self, X: np.ndarray, y: np.ndarray, n_classes: int, moves: np.ndarray | None = None,
             modes: np.ndarray | None = None) -> None:
        self._X = np.array(X, dtype=np.float64)
        self._sq = (self._X * self._X).sum(axis=1)
        self._y = np.asarray(y, dtype=np.float64)
        counts = np.bincount(np.asarray(y), minlength=n_classes).astype(np.float64)
        self._log_prior = np.log(np.maximum(counts, 1.0) / counts.sum())

    def neighbours(self, X: np.ndarray) -> np.ndarray:
        """Indices ``(S, k)`` of each frame's ``k`` nearest training frames (any order)."""
        d2 = self._sq[None, :] - 2.0 * X @ self._X.T  # + |x|^2, the same for every neighbour
        k = min(self.k, self._X.shape[0])
        return np.argpartition(d2, k - 1, axis=1)[:, :k]

    def _raw_frame_ll(self, X: np.ndarray, directions: np.ndarray | int | None = None) -> np.ndarray:
        if self._X.shape[1] != X.shape[1]:
            raise ValueError(f"test features have {X.shape[1]} columns, the training frames {self._X.shape[1]}")
        votes = self._y[self.neighbours(X)]                                    # (S, k) classes
        c = np.arange(self._log_prior.size, dtype=np.float64)
        p = np.exp(-0.5 * ((c[None, None, :] - votes[:, :, None]) / self.width) ** 2).mean(axis=1)
        p /= p.sum(axis=1, keepdims=True)
        out: np.ndarray = np.log(p + self.floor / c.size) - self._log_prior[None, :]
        return out


class ProductMethod(BaseMethod):
    """Several location methods voting together: the weighted sum of their tempered log
    likelihoods (a product of their likelihoods, each to its weight).

    ``parts``: ``(method, weight)`` pairs, each method unfitted; :meth:`fit` fits every part on
    the same data. Each part keeps its own handling of K frames and of the direction of travel
    (:meth:`log_likelihood` sums the parts' own); each part calibrates itself (its
    ``calibrate``), so the product's temperature stays 1 unless ``calibrate`` is asked for.
    """

    name = "product"

    def __init__(self, parts: Sequence[tuple[BaseMethod, float]] = (), **kw: Any) -> None:
        super().__init__(**kw)
        if not parts:
            raise ValueError("a product needs at least one part")
        for _, w in parts:
            if not w > 0:
                raise ValueError(f"every part's weight must be positive, got {w}")
        self.parts = tuple((m, float(w)) for m, w in parts)

    def _params(self) -> dict[str, Any]:
        return {"parts": tuple((m.clone(), w) for m, w in self.parts)}

    def fit(self, X: np.ndarray, y: np.ndarray, n_classes: int, *,
            class_values: np.ndarray | None = None, groups: np.ndarray | None = None,
            moves: np.ndarray | None = None, directions: np.ndarray | None = None) -> ProductMethod:
        for m, _ in self.parts:
            m.fit(X, y, n_classes, class_values=class_values, groups=groups, moves=moves, directions=directions)
        super().fit(X, y, n_classes, class_values=class_values, groups=groups, moves=moves, directions=directions)
        return self

    def _fit(self, X: np.ndarray, y: np.ndarray, n_classes: int, moves: np.ndarray | None = None,
             modes: np.ndarray | None = None) -> None:
        # fit() has fitted the parts; a cross-validation fold's copy (fresh parts) fits them here
        if any(m.n_classes == 0 for m, _ in self.parts):
            for m, _ in self.parts:
                m.fit(X, y, n_classes, class_values=self.class_values, moves=moves)

    def _raw_frame_ll(self, X: np.ndarray, directions: np.ndarray | int | None = None) -> np.ndarray:
        out: np.ndarray = sum(w * m.frame_log_likelihood(X, directions) for m, w in self.parts)  # type: ignore[assignment]
        return out

    def log_likelihood(self, X: np.ndarray, direction: int | None = None) -> np.ndarray:
        """Tempered ``(C,)`` of one move's K frames: the weighted sum of the parts' own."""
        self._check_fitted()
        X = self._check_frames(X)
        out: np.ndarray = sum(w * m.log_likelihood(X, direction) for m, w in self.parts) / self.temperature  # type: ignore[assignment]
        return out
