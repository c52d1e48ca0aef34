"""The seed papers' likelihood model, exactly: per class and per feature a histogram.

Seed 000 Sec. III-B3 and seed 001 Sec. III-B3 (after Lepora et al.): each of the C location
classes gets, for each of the F features, a histogram of that feature's training values. The
bins (100 by default) span the feature's range over the whole training set (all classes), so
all classes share one set of bin edges per feature. A bin's probability is its share of the
class's training frames; empty bins get a small floor instead of zero, and each (class,
feature) histogram is renormalised to sum to one so that no class gains from having more empty
bins. A test value outside the training range counts in the nearest edge bin. The log
likelihood of K test frames under class c is the sum over frames and features of the log bin
probability; the decision is the most likely class. (Some re-implementations average instead
of summing; the argmax is the same, the posterior is not. :mod:`.improved` calibrates that.)

Shapes: training features ``X`` (S, F) px, classes ``y`` (S,) in 0..C-1; the precomputed log
table is ``(F, bins, C)`` so one decision is a single gather and a sum, with no Python loop
over classes or features.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from common.errors import InhandError

log = logging.getLogger(__name__)

DEFAULT_BINS = 100
DEFAULT_FLOOR = 1e-4
FORMAT = "inhand-histogram-model"
FORMAT_VERSION = 1
# Frames per block when computing per-frame likelihoods, bounding the (block, F, C) temporary.
_BLOCK = 64


class ModelFileError(InhandError, ValueError):
    """A saved model file is missing, corrupt or of another kind; the message names the file."""


def check_training(X: np.ndarray, y: np.ndarray, n_classes: int) -> tuple[np.ndarray, np.ndarray]:
    """Validated training features (S, F) float64 and classes (S,) int64; every class present."""
    X = np.asarray(X, dtype=np.float64)
    y = np.asarray(y)
    if X.ndim != 2 or X.shape[0] == 0 or X.shape[1] == 0:
        raise ValueError(f"training features must have shape (S, F) with S, F > 0, got {X.shape}")
    if y.shape != (X.shape[0],):
        raise ValueError(f"classes must have shape ({X.shape[0]},), got {y.shape}")
    if not np.issubdtype(y.dtype, np.integer):
        raise ValueError(f"classes must be integers, got dtype {y.dtype}")
    if n_classes < 1 or y.min() < 0 or y.max() >= n_classes:
        raise ValueError(f"classes must lie in 0..{n_classes - 1}, got {y.min()}..{y.max()}")
    if not np.isfinite(X).all():
        raise ValueError("training features contain NaN or infinity")
    present = np.bincount(y, minlength=n_classes)
    if (present == 0).any():
        missing = np.flatnonzero(present == 0).tolist()
        raise ValueError(f"classes {missing} have no training frames; every class needs some")
    return X, y.astype(np.int64)


def bin_index(X: np.ndarray, lo: np.ndarray, hi: np.ndarray, bins: int) -> np.ndarray:
    """Bin of each value, ``(S, F)`` int64 in 0..bins-1; values outside [lo, hi] go to the edge bins.

    A feature with ``hi == lo`` (it never moved in training) puts everything in an edge bin,
    which then carries no information because every class has the same histogram there.
    """
    width = (hi - lo) / bins
    width = np.where(width > 0, width, 1.0)
    idx = np.floor((np.asarray(X, dtype=np.float64) - lo) / width)
    return np.clip(idx, 0, bins - 1).astype(np.int64)


def histogram_counts(idx: np.ndarray, y: np.ndarray, n_classes: int, bins: int) -> np.ndarray:
    """Counts ``(C, F, bins)`` of training bin indices ``idx`` (S, F) per class ``y`` (S,)."""
    s, f = idx.shape
    flat = (y[:, None] * f + np.arange(f)[None, :]) * bins + idx
    return np.bincount(flat.ravel(), minlength=n_classes * f * bins).reshape(n_classes, f, bins)


def log_probabilities(counts: np.ndarray, floor: float) -> np.ndarray:
    """Log bin probabilities ``(C, F, bins)`` from counts: share of the class's frames, floor in
    empty bins, renormalised per (class, feature)."""
    n = counts.sum(axis=2, keepdims=True).astype(np.float64)
    p = np.where(counts > 0, counts / np.maximum(n, 1.0), floor)
    p /= p.sum(axis=2, keepdims=True)
    return np.log(p)


class HistogramModel:
    """The papers' histogram likelihood model, fitted with :meth:`fit`.

    ``lo``, ``hi`` (F,) the training range of each feature, px; ``counts`` (C, F, bins) the
    training histograms; ``floor`` the probability given to empty bins; ``class_values`` (C,)
    the location of each class in label units (class index if not given); ``metadata`` a JSON
    dict saved with the model (units, sensors, training files, ...).
    """

    name = "paper"

    def __init__(
        self,
        lo: np.ndarray,
        hi: np.ndarray,
        counts: np.ndarray,
        floor: float = DEFAULT_FLOOR,
        class_values: np.ndarray | None = None,
        metadata: dict[str, Any] | None = None,
    ) -> None:
        counts = np.asarray(counts)
        if counts.ndim != 3:
            raise ValueError(f"counts must be (C, F, bins), got {counts.shape}")
        c, f, b = counts.shape
        if np.shape(lo) != (f,) or np.shape(hi) != (f,):
            raise ValueError(f"lo and hi must have shape ({f},)")
        if not 0.0 < floor < 1.0 / b:
            raise ValueError(f"floor must lie in (0, 1/bins) = (0, {1.0 / b:g}), got {floor}")
        self.lo = np.asarray(lo, dtype=np.float64)
        self.hi = np.asarray(hi, dtype=np.float64)
        self.counts = counts
        self.floor = float(floor)
        self.class_values = (
            np.arange(c, dtype=np.float64) if class_values is None
            else np.asarray(class_values, dtype=np.float64)
        )
        if self.class_values.shape != (c,):
            raise ValueError(f"class_values must have shape ({c},), got {self.class_values.shape}")
        self.metadata = dict(metadata or {})
        # (F, bins, C) so a decision gathers contiguous rows of C values.
        self.log_table = np.ascontiguousarray(log_probabilities(counts, self.floor).transpose(1, 2, 0))
        self._flat = self.log_table.reshape(f * b, c)
        self._row0 = np.arange(f, dtype=np.int64) * b

    @classmethod
    def fit(
        cls,
        X: np.ndarray,
        y: np.ndarray,
        n_classes: int,
        bins: int = DEFAULT_BINS,
        floor: float = DEFAULT_FLOOR,
        class_values: np.ndarray | None = None,
        metadata: dict[str, Any] | None = None,
    ) -> HistogramModel:
        """Build the model from training features ``X`` (S, F) px and classes ``y`` (S,)."""
        if int(bins) < 1:
            raise ValueError(f"bins must be at least 1, got {bins}")
        X, y = check_training(X, y, n_classes)
        lo, hi = X.min(axis=0), X.max(axis=0)
        counts = histogram_counts(bin_index(X, lo, hi, int(bins)), y, n_classes, int(bins))
        return cls(lo, hi, counts, floor, class_values, metadata)

    @property
    def n_classes(self) -> int:
        return int(self.counts.shape[0])

    @property
    def n_features(self) -> int:
        return int(self.counts.shape[1])

    @property
    def bins(self) -> int:
        return int(self.counts.shape[2])

    def _frames(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        if X.ndim == 1:
            X = X[None, :]
        if X.ndim != 2 or X.shape[1] != self.n_features:
            raise ValueError(f"test features must have shape (K, {self.n_features}), got {X.shape}")
        if not np.isfinite(X).all():
            raise ValueError("test features contain NaN or infinity")
        return X

    def frame_log_likelihood(self, X: np.ndarray, directions: np.ndarray | int | None = None) -> np.ndarray:
        """Log likelihood of each frame under each class, ``(S, C)``; rows sum to :meth:`log_likelihood`.

        ``directions`` (each frame's direction of travel) is accepted and ignored: a class's
        histograms hold its looks from every direction it was trained in."""
        X = self._frames(X)
        out = np.empty((X.shape[0], self.n_classes))
        for start in range(0, X.shape[0], _BLOCK):
            rows = self._row0 + bin_index(X[start:start + _BLOCK], self.lo, self.hi, self.bins)
            out[start:start + _BLOCK] = self._flat[rows].sum(axis=1)
        return out

    def log_likelihood(self, X: np.ndarray) -> np.ndarray:
        """Log likelihood ``(C,)`` of K frames ``X`` (K, F): summed over frames and features."""
        X = self._frames(X)
        rows = self._row0 + bin_index(X, self.lo, self.hi, self.bins)
        return np.take(self._flat, rows.ravel(), axis=0).sum(axis=0)

    def decide(self, X: np.ndarray) -> int:
        """The most likely class of K frames ``X`` (K, F)."""
        return int(np.argmax(self.log_likelihood(X)))

    def estimate_from_log_likelihood(self, ll: np.ndarray) -> np.ndarray:
        """The papers' estimate: the value of the most likely class, from ``ll`` (..., C)."""
        return self.class_values[np.argmax(ll, axis=-1)]

    def save(self, path: str | Path) -> None:
        """Write the model and its metadata to an ``.npz`` file, atomically."""
        from hub.dataset import write_npz_atomic

        header = {
            "format": FORMAT, "format_version": FORMAT_VERSION,
            "floor": self.floor, "metadata": self.metadata,
        }
        dtype = np.uint16 if self.counts.max() < 2**16 else np.uint32
        write_npz_atomic(Path(path), {
            "header": np.frombuffer(json.dumps(header).encode(), dtype=np.uint8),
            "lo": self.lo, "hi": self.hi, "counts": self.counts.astype(dtype),
            "class_values": self.class_values,
        }, compressed=True)
        log.info("saved histogram model (%d classes, %d features, %d bins) to %s",
                 self.n_classes, self.n_features, self.bins, path)

    @classmethod
    def load(cls, path: str | Path) -> HistogramModel:
        """Read a model written by :meth:`save`; raises :class:`ModelFileError` naming the file."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                header = json.loads(bytes(z["header"]).decode()) if "header" in z.files else None
                if not isinstance(header, dict) or header.get("format") != FORMAT:
                    fmt = header.get("format") if isinstance(header, dict) else None
                    raise ModelFileError(f"{path}: not a histogram model (format {fmt!r}, expected {FORMAT!r})")
                arrays = {k: z[k] for k in ("lo", "hi", "counts", "class_values")}
        except (FileNotFoundError, ModelFileError):
            raise
        except Exception as exc:
            raise ModelFileError(f"{path}: not a readable histogram model file ({exc})") from exc
        if header.get("format_version") != FORMAT_VERSION:
            raise ModelFileError(f"{path}: model format version {header.get('format_version')} is not supported")
        try:
            return cls(arrays["lo"], arrays["hi"], arrays["counts"].astype(np.int64), float(header["floor"]),
                       arrays["class_values"], header.get("metadata"))
        except (ValueError, KeyError) as exc:
            raise ModelFileError(f"{path}: inconsistent model file: {exc}") from exc
