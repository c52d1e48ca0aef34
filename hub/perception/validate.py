"""Passive validation as both seed papers do it: Monte Carlo decisions on a held-out test set.

For each location class y, ``iterations`` times (1,000 by default; seed 001 uses 10,000): pick
one of the test set's moves at that class at random and take its frames (seed 000 Sec. III-B3:
"randomly sample testing data from single moves"; a decision uses one move's frames), or
``frames=K`` of them at random; decide; record the error ``|y - y_dec|`` in label units. The
mean absolute error e(y) per class, its mean over classes, and its mean over regions of the
range (seed 000 reports 0-5 mm and 5-20 mm) are the papers' figures (000 Fig. 8, 001 Fig. 7/8,
Table I).

Two errors are kept for every method, side by side: the *decision* error (class value of the
decision minus class value of the truth, the papers' e(y)) and the *estimate* error (the
method's continuous estimate minus the best known true location of the sampled frames, which
for a class decision includes the class's own quantisation). ``mean_error`` is the estimate
error; for the papers' method on data labelled with nominal class values the two are equal.

Every decision's posterior (uniform prior) is scored for calibration as well
(:func:`calibration_report`): accuracy vs mean max-posterior, expected calibration error,
negative log likelihood, Brier score.

Frames are independent given the class in every model here, so the per-frame log likelihoods
of the whole test set are computed once and each decision is a sum of rows: the Monte Carlo
costs almost nothing beyond one pass over the test set.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from scipy.special import logsumexp

from inhand.hub.perception.features import FeatureSet
from inhand.hub.perception.improved import LocationMethod

log = logging.getLogger(__name__)

DEFAULT_ITERATIONS = 1000
RESULTS_SCHEMA = "inhand-validation-results/1"

class Scorer(Protocol):
    """What the Monte Carlo needs of a fitted model (any :class:`LocationMethod`, or the bare
    :class:`~inhand.hub.perception.histogram.HistogramModel`)."""

    @property
    def class_values(self) -> np.ndarray: ...

    def frame_log_likelihood(self, X: np.ndarray, directions: np.ndarray | int | None = None) -> np.ndarray: ...

    def estimate_from_log_likelihood(self, ll: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class Calibration:
    """How well posteriors match outcomes over N decisions (probabilities of the class index)."""

    n: int
    accuracy: float          # fraction of decisions on the true class
    within_one: float        # fraction within one class of the truth
    mean_confidence: float   # mean max-posterior; equals accuracy when calibrated
    ece: float               # expected calibration error, equal-width confidence bins
    nll: float               # mean -log posterior of the true class, nats
    brier: float             # mean squared error of the posterior vector
    reliability: tuple[tuple[float, float, int, float, float], ...] = ()  # (lo, hi, n, conf, acc)


def calibration_report(ll: np.ndarray, y: np.ndarray, n_bins: int = 10) -> Calibration:
    """Calibration of decisions with log likelihoods ``ll`` (N, C) and true classes ``y`` (N,)."""
    ll = np.asarray(ll, dtype=np.float64)
    y = np.asarray(y, dtype=np.int64)
    if ll.ndim != 2 or y.shape != (ll.shape[0],) or ll.shape[0] == 0:
        raise ValueError(f"need ll (N, C) and y (N,) with N > 0, got {ll.shape} and {y.shape}")
    log_norm = logsumexp(ll, axis=1)
    p = np.exp(ll - log_norm[:, None])
    pred = np.argmax(ll, axis=1)
    conf = p[np.arange(len(y)), pred]
    correct = pred == y
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    which = np.clip(np.digitize(conf, edges[1:-1]), 0, n_bins - 1)
    ece, rel = 0.0, []
    for b in range(n_bins):
        sel = which == b
        if not sel.any():
            continue
        cb, ab = float(conf[sel].mean()), float(correct[sel].mean())
        ece += sel.mean() * abs(cb - ab)
        rel.append((float(edges[b]), float(edges[b + 1]), int(sel.sum()), cb, ab))
    onehot = np.zeros_like(p)
    onehot[np.arange(len(y)), y] = 1.0
    return Calibration(
        n=int(len(y)),
        accuracy=float(correct.mean()),
        within_one=float((np.abs(pred - y) <= 1).mean()),
        mean_confidence=float(conf.mean()),
        ece=float(ece),
        nll=float(np.mean(log_norm - ll[np.arange(len(y)), y])),
        brier=float(np.mean(((p - onehot) ** 2).sum(axis=1))),
        reliability=tuple(rel),
    )


@dataclass(frozen=True)
class ClassError:
    """Errors at one true class, label units."""

    index: int
    value: float
    error: float            # mean |truth - estimate|
    decision_error: float   # mean |class value - decided class value| (the papers' e(y))
    accuracy: float         # fraction of decisions on this class
    n_moves: int            # distinct test moves at this class
    n_frames: int


@dataclass(frozen=True)
class RegionError:
    lo: float
    hi: float
    error: float
    decision_error: float
    n_classes: int


@dataclass(frozen=True)
class ValidationResult:
    """One method's Monte Carlo validation; :meth:`to_dict` is the ``results.json`` schema."""

    method: str
    units: str
    mean_error: float
    mean_decision_error: float
    per_class: tuple[ClassError, ...]
    regions: Mapping[str, RegionError]
    iterations: int
    frames_per_decision: int | None
    pooled: bool
    seed: int
    n_test_frames: int
    calibration: Calibration
    extra: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (NaN and infinity become null)."""
        d = asdict(self)
        d = {"schema": RESULTS_SCHEMA, **d}
        d["regions"] = {k: asdict(v) for k, v in self.regions.items()}
        d["extra"] = dict(self.extra)
        return _json_clean(d)

    def write_json(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")


def _json_clean(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _json_clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_clean(v) for v in x]
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def _sample_frames(
    rng: np.random.Generator, index: np.ndarray, moves: np.ndarray, iterations: int,
    frames: int | None, pooled: bool,
) -> list[np.ndarray] | np.ndarray:
    """Frame indices of ``iterations`` decisions among frames ``index`` of one class.

    Returns an (iterations, K) array, or with ``frames`` None a list of per-decision arrays
    (whole moves may differ in length).
    """
    groups = [index] if pooled else [index[moves == m] for m in np.unique(moves)]
    pick = rng.integers(len(groups), size=iterations)
    if frames is None:
        return [groups[i] for i in pick]
    short = [len(g) for g in groups if len(g) < frames]
    if short:
        raise ValueError(
            f"cannot sample {frames} frames from a move of {min(short)} frames; "
            "use fewer frames, frames=None (whole moves) or pooled=True")
    width = max(len(g) for g in groups)
    table = np.full((len(groups), width), -1, np.int64)
    for i, g in enumerate(groups):
        table[i, :len(g)] = g
    rows = table[pick]
    keys = np.where(rows >= 0, rng.random(rows.shape), np.inf)
    order = np.argsort(keys, axis=1)[:, :frames]
    return np.take_along_axis(rows, order, axis=1)


def monte_carlo(
    method: Scorer,
    test: FeatureSet,
    iterations: int = DEFAULT_ITERATIONS,
    frames: int | None = None,
    seed: int = 0,
    regions: Mapping[str, tuple[float, float]] | None = None,
    pooled: bool = False,
    extra: Mapping[str, Any] | None = None,
) -> ValidationResult:
    """Validate a fitted ``method`` on ``test`` by Monte Carlo sampling per class.

    ``frames`` None: each decision uses all frames of one random test move at the class;
    ``frames=K``: K distinct random frames of one random move (``pooled=True``: of all test
    frames at the class, ignoring moves). ``regions`` maps names to half-open ranges
    ``[lo, hi)`` of class values in label units. Seeded by ``seed``.
    """
    if iterations < 1:
        raise ValueError("iterations must be at least 1")
    if frames is not None and frames < 1:
        raise ValueError("frames must be at least 1 (or None for whole moves)")
    if pooled and frames is None:
        raise ValueError("pooled sampling needs a frame count (frames=K)")
    cv = np.asarray(method.class_values, dtype=np.float64)
    if cv.shape[0] != test.n_classes:
        raise ValueError(f"method has {cv.shape[0]} classes but the test set {test.n_classes}")
    rng = np.random.default_rng(seed)
    # each test frame scored in its set's direction of travel (models that do not tell
    # directions apart ignore it)
    frame_ll = method.frame_log_likelihood(test.X, test.directions)
    per_class, all_ll, all_y = [], [], []
    for c in range(test.n_classes):
        at = np.flatnonzero(test.classes == c)
        if at.size == 0:
            per_class.append(ClassError(c, float(cv[c]), math.nan, math.nan, math.nan, 0, 0))
            continue
        picks = _sample_frames(rng, at, test.moves[at], iterations, frames, pooled)
        if isinstance(picks, list):
            ll = np.stack([frame_ll[p].sum(axis=0) for p in picks])
            truth = np.array([test.labels[p].mean() for p in picks])
        else:
            ll = frame_ll[picks].sum(axis=1)
            truth = test.labels[picks].mean(axis=1)
        decided = np.argmax(ll, axis=1)
        est = np.asarray(method.estimate_from_log_likelihood(ll), dtype=np.float64)
        per_class.append(ClassError(
            index=c, value=float(cv[c]),
            error=float(np.mean(np.abs(truth - est))),
            decision_error=float(np.mean(np.abs(cv[c] - cv[decided]))),
            accuracy=float(np.mean(decided == c)),
            n_moves=int(np.unique(test.moves[at]).size), n_frames=int(at.size),
        ))
        all_ll.append(ll)
        all_y.append(np.full(iterations, c))
    if not all_ll:
        raise ValueError("the test set has no frames")
    errs = np.array([p.error for p in per_class])
    derrs = np.array([p.decision_error for p in per_class])
    region_out = {}
    for name, (lo, hi) in (regions or {}).items():
        sel = (cv >= lo) & (cv < hi) & np.isfinite(errs)
        region_out[name] = RegionError(
            float(lo), float(hi),
            float(errs[sel].mean()) if sel.any() else math.nan,
            float(derrs[sel].mean()) if sel.any() else math.nan,
            int(sel.sum()),
        )
    result = ValidationResult(
        method=str(getattr(method, "name", type(method).__name__)),
        units=test.units,
        mean_error=float(np.nanmean(errs)),
        mean_decision_error=float(np.nanmean(derrs)),
        per_class=tuple(per_class),
        regions=region_out,
        iterations=iterations,
        frames_per_decision=frames,
        pooled=pooled,
        seed=seed,
        n_test_frames=int(test.X.shape[0]),
        calibration=calibration_report(np.concatenate(all_ll), np.concatenate(all_y)),
        extra=dict(extra or {}),
    )
    log.info("%s: mean error %.4g %s (decision %.4g), accuracy %.3f, ECE %.3f",
             result.method, result.mean_error, result.units, result.mean_decision_error,
             result.calibration.accuracy, result.calibration.ece)
    return result


def validate(
    method: LocationMethod, train: FeatureSet, test: FeatureSet, **kwargs: Any,
) -> ValidationResult:
    """Fit ``method`` on ``train`` and run :func:`monte_carlo` on ``test`` (kwargs passed on)."""
    if train.X.shape[1] != test.X.shape[1]:
        raise ValueError(f"train has {train.X.shape[1]} features, test {test.X.shape[1]}")
    method.fit_set(train)
    return monte_carlo(method, test, **kwargs)


def random_split(data: FeatureSet, n_train: int, seed: int = 0) -> tuple[FeatureSet, FeatureSet]:
    """A seeded random split into (train, test) by whole moves; train holds at most ``n_train`` frames.

    Never split by position in a recording: collection order usually sweeps the location, so
    the last frames would test extrapolation, not localisation.
    """
    moves, sizes = np.unique(data.moves, return_counts=True)
    order = np.random.default_rng(seed).permutation(moves.size)
    chosen = moves[order][np.cumsum(sizes[order]) <= n_train]
    train = np.isin(data.moves, chosen)
    if not train.any() or train.all():
        raise ValueError(f"cannot split {data.X.shape[0]} frames into {n_train} for training and the rest")
    return data.subset(train), data.subset(~train)


def stratified_split(data: FeatureSet, test_fraction: float = 0.2,
                     seed: int = 0) -> tuple[FeatureSet, FeatureSet]:
    """A seeded random split into (train, test) by whole moves, class by class.

    Each class gives ``round(test_fraction * its moves)`` of its moves (at least one, and at
    least one left for training) to the test set, so that a virtual environment built on the
    test set (:class:`inhand.hub.manipulation.loop.TestSetEnvironment`) has every class, which a
    plain random split of a few frames per class does not guarantee. Raises ``ValueError``
    for a class with fewer than two moves.
    """
    if not 0.0 < test_fraction < 1.0:
        raise ValueError(f"test_fraction must lie strictly between 0 and 1, got {test_fraction}")
    rng = np.random.default_rng(seed)
    test_moves: list[np.ndarray] = []
    for k in range(data.n_classes):
        moves = np.unique(data.moves[data.classes == k])
        if moves.size < 2:
            raise ValueError(f"class {k} has {moves.size} move(s): a split needs at least 2 per class")
        n = min(max(1, round(test_fraction * moves.size)), moves.size - 1)
        test_moves.append(rng.choice(moves, size=n, replace=False))
    in_test = np.zeros(data.X.shape[0], bool)
    for k, chosen in enumerate(test_moves):
        # by (class, move): an id reused in another class is not taken with it
        in_test |= (data.classes == k) & np.isin(data.moves, chosen)
    return data.subset(~in_test), data.subset(in_test)


def markdown_summary(results: Sequence[ValidationResult]) -> str:
    """A side-by-side markdown table of methods: errors, regions, calibration."""
    if not results:
        return ""
    units = results[0].units
    region_names = list(results[0].regions)
    head = ["method", f"mean error ({units})", f"decision error ({units})"]
    head += [f"{r} ({units})" for r in region_names]
    head += ["accuracy", "mean max-posterior", "ECE", "NLL (nats)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        cal = r.calibration
        row = [r.method, f"{r.mean_error:.3f}", f"{r.mean_decision_error:.3f}"]
        row += [f"{r.regions[n].error:.3f}" if n in r.regions else "" for n in region_names]
        row += [f"{cal.accuracy:.3f}", f"{cal.mean_confidence:.3f}", f"{cal.ece:.3f}", f"{cal.nll:.3g}"]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def markdown_per_class(results: Sequence[ValidationResult]) -> str:
    """Per-class errors e(y) of several methods side by side (rows: classes)."""
    if not results:
        return ""
    units = results[0].units
    head = [f"class value ({units})"] + [f"{r.method}" for r in results]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i, pc in enumerate(results[0].per_class):
        row = [f"{pc.value:.2f}"] + [f"{r.per_class[i].error:.3f}" for r in results]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"
