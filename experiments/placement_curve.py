"""Where an error-by-placement curve is lowest: a V fitted to seed 001 Table III's shape.

Table III's online error rises on both sides of one placement: roughly
``e(d) = floor + slope * |d - at|``. The fit says two things the five numbers alone do not
show at a glance: how far from its nominal 0 the hand was best (``at``: where the online
object sat closest to where it was trained), and how much error is left there (``floor``:
the part of the online error that does not come from the placement). Comparing the twin's
curve with the paper's on those two figures is how docs/twin-calibration.md reads the
``seed001-placement`` experiment.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["VFit", "fit_v"]


@dataclass(frozen=True)
class VFit:
    """``e(d) = floor + slope * |d - at_mm|`` (units of e; ``at_mm`` mm; ``slope`` e per mm,
    ``>= 0``). ``at_mm`` is None when the best V is flat (slope 0): no placement is best."""

    floor: float
    at_mm: float | None
    slope: float
    rms_residual: float

    def as_dict(self) -> dict[str, float | None]:
        return {"floor": self.floor, "at_mm": self.at_mm, "slope_per_mm": self.slope,
                "rms_residual": self.rms_residual}


def fit_v(placements_mm: np.ndarray | list[float], errors: np.ndarray | list[float],
          step_mm: float = 0.005) -> VFit:
    """Least-squares V through (placement, error) points.

    ``placements_mm``, ``errors``: (N,) with N >= 3 distinct placements, finite. For a fixed
    apex ``at`` the model is linear in (floor, slope), so the apex is searched on a grid of
    ``step_mm`` over the placements' span (a minimum outside the measured span cannot be told
    from the edge) and each candidate solved exactly (with ``floor >= 0`` and ``slope >= 0``): the
    global optimum to within the step, with no starting guess to get wrong. A large
    ``rms_residual`` says the curve is no V. Returns the best :class:`VFit`.
    """
    x = np.asarray(placements_mm, dtype=np.float64)
    y = np.asarray(errors, dtype=np.float64)
    if x.ndim != 1 or x.shape != y.shape:
        raise ValueError(f"placements {x.shape} and errors {y.shape} must be matching 1-D arrays")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("placements and errors must be finite")
    if len(np.unique(x)) < 3:
        raise ValueError(f"a V needs at least 3 distinct placements, got {len(np.unique(x))}")
    if not step_mm > 0:
        raise ValueError(f"step_mm must be > 0, got {step_mm}")
    lo, hi = float(x.min()), float(x.max())
    apexes = np.linspace(lo, hi, int(np.ceil((hi - lo) / step_mm)) + 1)  # (A,)
    # design per apex: columns 1 and |x - at|; solve the 2x2 normal equations for all at once
    dist = np.abs(x[None, :] - apexes[:, None])  # (A, N)
    n = float(len(x))
    sd, sdd = dist.sum(axis=1), (dist * dist).sum(axis=1)
    sy, sdy = float(y.sum()), dist @ y
    det = n * sdd - sd * sd
    det = np.where(np.abs(det) < 1e-12, np.nan, det)  # degenerate: every point equidistant
    free_slope = (n * sdy - sd * sy) / det
    free_floor = (sy - free_slope * sd) / n
    # an error is never below 0, nor a V upside down: the best (floor, slope) in floor >= 0,
    # slope >= 0 is the free one if it lies there, else the best on one of the two edges (a
    # convex quadratic); a curve that comes down to the class grid, as the twin's does, has a
    # sharp bottom and lands on floor 0, a flat one on slope 0
    cands = [
        (np.where((free_floor >= 0) & (free_slope >= 0), free_floor, np.nan), free_slope),
        (np.zeros_like(sd), np.maximum(sdy / np.where(sdd > 0, sdd, np.nan), 0.0)),
        (np.full_like(sd, max(sy / n, 0.0)), np.zeros_like(sd)),
    ]
    best_sse, best = np.inf, (0.0, 0.0, 0.0)
    for fl, k in cands:
        sse = ((fl[:, None] + k[:, None] * dist - y[None, :]) ** 2).sum(axis=1)
        if np.all(np.isnan(sse)):
            continue
        i = int(np.nanargmin(sse))
        if sse[i] < best_sse - 1e-12:
            best_sse, best = float(sse[i]), (float(fl[i]), float(apexes[i]), float(k[i]))
    floor, at, slope = best
    return VFit(floor=floor, at_mm=at if slope > 0 else None, slope=slope,
                rms_residual=float(np.sqrt(best_sse / n)))
