"""Pin deflections and the feature vector the likelihood models see.

A *frame* of one sensor is the tracked pins, ``(N, 2)`` pixel coordinates (x, y) in the
sensor's camera image, in the tracker's fixed identity order. A deflection is a frame's pins
minus the sensor's reference (rest) pins, in px. Both seed papers use the x and y deflection
of every pin of every sensor as the features, and so do all models here.

Feature ordering (the one contract every model, dataset and tool relies on): sensors in the
order given, then pins in identity order, then x before y. Feature ``2 * (offset_s + i) + a``
is axis ``a`` (0 = x, 1 = y) of pin ``i`` of sensor ``s``, where ``offset_s`` is the number of
pins of the sensors before ``s``. This is exactly ``deflections.reshape(S, -1)`` of the
C-ordered ``(S, P, 2)`` array of all sensors' pins concatenated along the pin axis.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

AXES = ("x", "y")


def deflections(pins: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Pins minus rest pins, px.

    ``pins`` is ``(N, 2)`` or ``(S, N, 2)`` (S frames), ``reference`` is ``(N, 2)``; the result
    has the shape of ``pins``, float64. Raises ``ValueError`` on mismatched shapes or on
    non-finite values (a lost pin must be filled by the tracker, not passed on as NaN).
    """
    p = np.asarray(pins, dtype=np.float64)
    r = np.asarray(reference, dtype=np.float64)
    if r.ndim != 2 or r.shape[1] != 2:
        raise ValueError(f"reference pins must have shape (N, 2), got {r.shape}")
    if p.ndim not in (2, 3) or p.shape[-2:] != r.shape:
        raise ValueError(f"pins must have shape (N, 2) or (S, N, 2) with N = {r.shape[0]}, got {p.shape}")
    if not (np.isfinite(p).all() and np.isfinite(r).all()):
        raise ValueError("pins or reference pins contain NaN or infinity; fill lost pins before computing deflections")
    return p - r


def stack_sensors(per_sensor: Sequence[np.ndarray]) -> np.ndarray:
    """Concatenate per-sensor deflections ``[(S, N_s, 2), ...]`` into features ``(S, F)``.

    ``F = 2 * sum(N_s)``, ordered as the module docstring says. All sensors must have the same
    number of frames S (one frame per sensor per sample, gathered by the fusion layer).
    """
    if len(per_sensor) == 0:
        raise ValueError("need at least one sensor's deflections")
    arrays = [np.asarray(a, dtype=np.float64) for a in per_sensor]
    for i, a in enumerate(arrays):
        if a.ndim != 3 or a.shape[2] != 2:
            raise ValueError(f"sensor {i}: deflections must have shape (S, N, 2), got {a.shape}")
    counts = {a.shape[0] for a in arrays}
    if len(counts) != 1:
        raise ValueError(f"all sensors need the same number of frames, got {[a.shape[0] for a in arrays]}")
    joined = np.concatenate(arrays, axis=1)
    return joined.reshape(joined.shape[0], -1)


def feature_vector(
    pins: Sequence[np.ndarray], references: Sequence[np.ndarray]
) -> np.ndarray:
    """Features ``(S, F)`` from per-sensor pins ``[(S, N_s, 2) px, ...]`` and rest pins ``[(N_s, 2) px]``.

    The deflection of each sensor, stacked; ``F = 2 * sum(N_s)``.
    """
    if len(pins) != len(references):
        raise ValueError(f"got pins for {len(pins)} sensors but reference pins for {len(references)}")
    return stack_sensors([deflections(p, r) for p, r in zip(pins, references, strict=True)])


def split_features(features: np.ndarray, pin_counts: Sequence[int]) -> list[np.ndarray]:
    """Inverse of :func:`stack_sensors`: ``(S, F)`` -> ``[(S, N_s, 2), ...]``."""
    x = np.asarray(features)
    if x.ndim != 2 or x.shape[1] != 2 * sum(pin_counts):
        raise ValueError(f"features must have shape (S, {2 * sum(pin_counts)}), got {x.shape}")
    joined = x.reshape(x.shape[0], -1, 2)
    bounds = np.cumsum([0, *pin_counts])
    return [joined[:, a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def feature_names(sensor_names: Sequence[str], pin_counts: Sequence[int]) -> list[str]:
    """Names of the features in order, e.g. ``"left/17/x"`` (sensor / pin index / axis)."""
    if len(sensor_names) != len(pin_counts):
        raise ValueError("need one pin count per sensor name")
    return [f"{s}/{i}/{a}" for s, n in zip(sensor_names, pin_counts, strict=True) for i in range(n) for a in AXES]


@dataclass(frozen=True)
class FeatureSet:
    """Labelled frames as the models and the validation see them.

    ``X`` (S, F) deflection features, px; ``classes`` (S,) location class index in 0..C-1;
    ``labels`` (S,) the location of each frame in label units (mm or deg), the best truth known
    (the twin's true pose, or a recorded continuous label, or the class's nominal value);
    ``moves`` (S,) an id shared by the frames of one move (one settled position of one training
    set), the unit the papers sample for a decision; ``groups`` (S,) the training set each frame
    came from (for cross-validation that never splits a set); ``class_values`` (C,) the nominal
    location of each class in label units; ``units`` "mm" or "deg"; ``directions`` (S,) int8,
    the direction the training run was stepping in when the frame was taken: +1 up the
    classes, -1 down, 0 unknown (None: all unknown). Rolling friction's shear flips with the
    direction of travel, so a class looks different reached from below and from above.
    """

    X: np.ndarray
    classes: np.ndarray
    labels: np.ndarray
    moves: np.ndarray
    groups: np.ndarray
    class_values: np.ndarray
    units: str
    directions: np.ndarray = None  # type: ignore[assignment]  # None -> zeros in __post_init__

    def __post_init__(self) -> None:
        s = self.X.shape[0]
        if self.X.ndim != 2:
            raise ValueError(f"X must be (S, F), got {self.X.shape}")
        if self.directions is None:
            object.__setattr__(self, "directions", np.zeros(s, np.int8))
        for name in ("classes", "labels", "moves", "groups", "directions"):
            a = getattr(self, name)
            if a.shape != (s,):
                raise ValueError(f"{name} must have shape ({s},), got {a.shape}")
        c = self.class_values.shape[0]
        if s and (self.classes.min() < 0 or self.classes.max() >= c):
            raise ValueError(f"class indices must lie in 0..{c - 1}")

    @property
    def n_classes(self) -> int:
        return int(self.class_values.shape[0])

    @classmethod
    def concat(cls, parts: Sequence[FeatureSet]) -> FeatureSet:
        """Join sets (e.g. several training files); move and group ids are kept distinct per part."""
        if not parts:
            raise ValueError("nothing to concatenate")
        first = parts[0]
        for p in parts[1:]:
            if p.X.shape[1] != first.X.shape[1]:
                raise ValueError(f"feature counts differ: {first.X.shape[1]} vs {p.X.shape[1]}")
            if p.units != first.units or not np.allclose(p.class_values, first.class_values):
                raise ValueError("sets have different units or class values; they describe different ranges")
        moves, groups, off_m, off_g = [], [], 0, 0
        for p in parts:
            _, m = np.unique(p.moves, return_inverse=True)
            _, g = np.unique(p.groups, return_inverse=True)
            moves.append(m + off_m)
            groups.append(g + off_g)
            off_m += int(m.max()) + 1 if m.size else 0
            off_g += int(g.max()) + 1 if g.size else 0
        return cls(
            X=np.concatenate([p.X for p in parts]),
            classes=np.concatenate([p.classes for p in parts]),
            labels=np.concatenate([p.labels for p in parts]),
            moves=np.concatenate(moves),
            groups=np.concatenate(groups),
            class_values=first.class_values,
            units=first.units,
            directions=np.concatenate([p.directions for p in parts]),
        )

    def subset(self, index: np.ndarray) -> FeatureSet:
        """The frames at ``index`` (indices or a boolean mask)."""
        return FeatureSet(
            X=self.X[index], classes=self.classes[index], labels=self.labels[index],
            moves=self.moves[index], groups=self.groups[index],
            class_values=self.class_values, units=self.units, directions=self.directions[index],
        )
