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

Shapes: training features ``X`` (S, F) px, classes ``y`` (S,) in 0..C-1; the log table
:attr:`HistogramModel.log_table` is ``(F, bins, C)``.

How a decision is computed (the figures are the GR2's: K = 10 frames, F = 1,324 features,
C = 40 classes, 100 bins). The sum over K*F values of C log probabilities touches 530,000
table entries; gathered from the float64 log table (42 MB, far beyond the caches) that is
4.2 MB of scattered reads per decision, and that traffic, not arithmetic, was its cost. A log
probability is a function of the bin's training count and of its (class, feature) alone:
``log p = log(count / n_c) - log s_cf`` for a non-empty bin, ``log(floor) - log s_cf`` for an
empty one, with ``n_c`` the class's training frames and ``s_cf`` the renormaliser of the
(class, feature) histogram. Summed over K frames, every feature is met K times, so

    ll_c = sum over non-empty entries of log(count) - nonempty_c * log(n_c)
           + (K*F - nonempty_c) * log(floor) - K * sum_f log(s_cf),

and only the counts need gathering: one byte per class while they are below 256 (a 5.3 MB
table, :func:`count_table`), 8 times less traffic. The sum of logs over the entries is the log
of their product, taken over blocks of rows small enough that float64 cannot overflow
(:func:`sum_log_counts`), so a decision costs 2,500 logs, not 530,000. The result is the
same sum to about 1e-14 relative (tests/hub/test_histogram.py checks it against the loops of the
papers' description and against the log-table gather).
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from inhand.common.errors import InhandError

log = logging.getLogger(__name__)

DEFAULT_BINS = 100
DEFAULT_FLOOR = 1e-4
FORMAT = "inhand-histogram-model"
FORMAT_VERSION = 1
# Frames per block when computing per-frame likelihoods, bounding the (block, F, C) temporary.
_BLOCK = 64
# Products of counts are kept below this, well inside float64's range (1.8e308).
_PRODUCT_LIMIT = 1e300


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
    # In place: at decision time this runs on K*F values and each temporary costs as much as
    # the arithmetic. Clipping before truncating gives floor's bins: what is left is >= 0.
    idx = np.subtract(X, lo, dtype=np.float64)
    idx /= width
    np.clip(idx, 0, bins - 1, out=idx)
    return idx.astype(np.int64)


def histogram_counts(idx: np.ndarray, y: np.ndarray, n_classes: int, bins: int) -> np.ndarray:
    """Counts ``(C, F, bins)`` of training bin indices ``idx`` (S, F) per class ``y`` (S,)."""
    s, f = idx.shape
    flat = (y[:, None] * f + np.arange(f)[None, :]) * bins + idx
    return np.bincount(flat.ravel(), minlength=n_classes * f * bins).reshape(n_classes, f, bins)


def unnormalised_probabilities(counts: np.ndarray, floor: float) -> tuple[np.ndarray, np.ndarray]:
    """Bin probabilities before renormalising, ``(C, F, bins)``: the share of the (class,
    feature) histogram's frames, ``floor`` in empty bins; and their sums ``(C, F)``, the
    renormaliser ``s_cf`` (1 + floor * empty bins)."""
    n = counts.sum(axis=2, keepdims=True).astype(np.float64)
    p = np.where(counts > 0, counts / np.maximum(n, 1.0), floor)
    return p, p.sum(axis=2)


def log_probabilities(counts: np.ndarray, floor: float) -> np.ndarray:
    """Log bin probabilities ``(C, F, bins)`` from counts: share of the class's frames, floor in
    empty bins, renormalised per (class, feature)."""
    p, s = unnormalised_probabilities(counts, floor)
    return np.log(p / s[:, :, None])


def count_table(counts: np.ndarray) -> np.ndarray:
    """Training counts ``(C, F, bins)`` as a table ``(F * bins + 1, C)`` of the smallest unsigned
    integer type that holds them.

    Row ``f * bins + b`` holds bin b of feature f for every class, so the bins of K frames
    gather K * F short contiguous rows. The last row is all zeros (an empty bin of every class):
    :func:`sum_log_counts` pads groups of rows with it.
    """
    c, f, b = counts.shape
    table = np.zeros((f * b + 1, c), np.min_scalar_type(max(int(counts.max(initial=0)), 1)))
    table[:-1] = counts.transpose(1, 2, 0).reshape(f * b, c)
    return table


def product_blocks(max_value: int, rows: int) -> tuple[int, int]:
    """How to split ``rows`` values up to ``max_value`` into blocks whose products stay below
    1e300: ``(n_blocks, block)`` with ``n_blocks * block >= rows``, blocks as even as possible
    (so padding adds fewer rows than there are blocks) and at most 255 rows (so that
    :func:`sum_log_counts` can count a block's empty entries in a uint8)."""
    most = max(1, min(255, int(math.log(_PRODUCT_LIMIT) / math.log(max(max_value, 2)))))
    n_blocks = -(-max(rows, 1) // most)
    return n_blocks, -(-max(rows, 1) // n_blocks)


def sum_log_counts(table: np.ndarray, rows: np.ndarray, max_count: int) -> tuple[np.ndarray, np.ndarray]:
    """Per group of table rows: the sum of log(count) over non-empty entries, and their number.

    ``table`` (T, C) non-negative integer counts up to ``max_count`` whose last row is all
    zeros (:func:`count_table`); ``rows`` (G, R) indices into it. Returns ``log_sum`` (G, C)
    float64, for each group and class the sum over its R rows of log(count) where count > 0,
    and ``nonempty`` (G, C) int64, how many of the R rows had count > 0.

    The sum of logs is taken as the log of products, because a log costs far more than a
    multiply: first pairs of rows are multiplied in the next wider integer type (exact), then
    blocks of pairs in float64 (:func:`product_blocks`: no overflow). Integer products are exact
    in float64 up to 2**53 and every multiply beyond rounds by at most 1.1e-16 relative, so this
    equals the sum of the logs to about 1e-14 relative. The rows are padded with the zero row;
    each step works on long contiguous slices (``reshape`` puts rows ``j, j + n, j + 2n, ...``
    in one product), which is what makes numpy fast here.
    """
    g, r = rows.shape
    c = table.shape[1]
    n_blocks, block = product_blocks(max_count ** 2, -(-r // 2))
    half = n_blocks * block
    padded = np.full((g, 2 * half), table.shape[0] - 1, np.intp)
    padded[:, :r] = rows
    counts = np.take(table, padded, axis=0)  # (G, 2 * half, C)
    empty = counts == 0
    counts += empty.view(np.uint8)  # an empty entry multiplies by 1 (log 1 = 0)
    wide = {1: np.uint16, 2: np.uint32}.get(counts.itemsize, np.uint64)
    pairs = counts[:, :half].astype(wide)
    pairs *= counts[:, half:]
    products = np.multiply.reduce(pairs.reshape(g, block, n_blocks, c), axis=1, dtype=np.float64)
    log_sum = np.log(products).sum(axis=1)
    n_empty = np.add.reduce(empty.reshape(g, block, 2 * n_blocks, c), axis=1, dtype=np.uint8)
    return log_sum, 2 * half - n_empty.sum(axis=1, dtype=np.int64)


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
        # (F, bins, C): bin b of feature f for every class in one contiguous row.
        shares, norm = unnormalised_probabilities(counts, self.floor)
        self.log_table = np.ascontiguousarray(np.log(shares / norm[:, :, None]).transpose(1, 2, 0))
        self._flat = self.log_table.reshape(f * b, c)
        self._row0 = np.arange(f, dtype=np.int64) * b
        # What a decision gathers instead of log_table (see the module docstring): the counts,
        # and per class log(n_c) and sum_f log(s_cf). That needs the same n_c for every feature
        # of a class, as fit() gives (each frame falls in one bin per feature), and counts in
        # 0..2**32-1 (pairs of them multiply exactly in uint64); other counts (only ever
        # passed in by hand) are scored by gathering the log table.
        n = counts.sum(axis=2)
        self._count_table: np.ndarray | None = None
        if (n == n[:, :1]).all() and counts.min(initial=0) >= 0 and counts.max(initial=0) < 2**32:
            self._count_table = count_table(counts)
            self._max_count = int(counts.max(initial=0))
            self._log_n = np.log(np.maximum(n[:, 0], 1).astype(np.float64))
            self._log_norm = np.log(norm).sum(axis=1)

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
            out[start:start + _BLOCK] = self._group_log_likelihood(rows, 1)
        return out

    def log_likelihood(self, X: np.ndarray) -> np.ndarray:
        """Log likelihood ``(C,)`` of K frames ``X`` (K, F): summed over frames and features."""
        X = self._frames(X)
        rows = self._row0 + bin_index(X, self.lo, self.hi, self.bins)
        ll: np.ndarray = self._group_log_likelihood(rows.reshape(1, -1), X.shape[0])[0]
        return ll

    def _group_log_likelihood(self, rows: np.ndarray, frames: int) -> np.ndarray:
        """Log likelihood ``(G, C)`` of G groups of ``frames`` frames each, from their rows
        ``(G, frames * F)`` into the (F * bins, C) tables (``f * bins + bin``)."""
        if self._count_table is None:
            dense: np.ndarray = self._flat[rows].sum(axis=1)
            return dense
        log_sum, nonempty = sum_log_counts(self._count_table, rows, self._max_count)
        empty = rows.shape[1] - nonempty
        ll: np.ndarray = (log_sum - nonempty * self._log_n + empty * math.log(self.floor)
                          - frames * self._log_norm)
        return ll

    def decide(self, X: np.ndarray) -> int:
        """The most likely class of K frames ``X`` (K, F)."""
        return int(np.argmax(self.log_likelihood(X)))

    def estimate_from_log_likelihood(self, ll: np.ndarray) -> np.ndarray:
        """The papers' estimate: the value of the most likely class, from ``ll`` (..., C)."""
        return self.class_values[np.argmax(ll, axis=-1)]

    def save(self, path: str | Path) -> None:
        """Write the model and its metadata to an ``.npz`` file, atomically."""
        from inhand.hub.dataset import write_npz_atomic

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
