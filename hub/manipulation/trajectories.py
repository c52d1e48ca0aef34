"""Target trajectories, in label units (mm or degrees), one target per move.

- :func:`stepped` — seed 000: to the centre, 5 mm toward the base, back, 5 mm toward the
  tip, back, 5 mm toward the base, back (each target held for ``hold`` moves).
- :func:`sinusoid` — seed 001: a sinusoid of varying amplitude over 200 moves, symmetric in
  time (the amplitude swells and shrinks) so the first and last 30 moves are comparable.
- :func:`from_csv` — any trajectory, one target per row.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from inhand.common.errors import InhandError


class TrajectoryError(InhandError, ValueError):
    """A trajectory file is missing, malformed or outside the range."""


def stepped(lo: float, hi: float, step: float = 5.0, hold: int = 10,
            base_is_high: bool = True) -> np.ndarray:
    """Seed 000's stepped trajectory over the range ``lo..hi`` (label units).

    Toward the base means increasing position when ``base_is_high`` (the M2 rolls the object
    down, toward the palm, as the class index grows). Returns (7*hold,) float64.
    """
    if not hi > lo:
        raise ValueError(f"range {lo}..{hi} must be increasing")
    c = (lo + hi) / 2.0
    base = step if base_is_high else -step
    if not (lo <= c - abs(step) and c + abs(step) <= hi):
        raise ValueError(f"steps of {step} from the centre {c} leave the range {lo}..{hi}")
    levels = [c, c + base, c, c - base, c, c + base, c]
    return np.repeat(np.array(levels, dtype=np.float64), hold)


def sinusoid(lo: float, hi: float, moves: int = 200, cycles: float = 4.0,
             margin: float = 0.1) -> np.ndarray:
    """Seed 001's sinusoid with a swelling-then-shrinking amplitude over ``moves`` moves.

    ``target[t] = c + A * sin(pi t/(T-1)) * sin(2 pi cycles t/(T-1))`` with
    ``A = (1 - margin) * (hi - lo) / 2``. Returns (moves,) float64, inside ``lo..hi``.
    """
    if not hi > lo:
        raise ValueError(f"range {lo}..{hi} must be increasing")
    if moves < 2:
        raise ValueError(f"moves must be >= 2, got {moves}")
    t = np.arange(moves) / (moves - 1)
    c, a = (lo + hi) / 2.0, (1.0 - margin) * (hi - lo) / 2.0
    return c + a * np.sin(np.pi * t) * np.sin(2 * np.pi * cycles * t)


def from_csv(path: str | Path, column: str = "target", lo: float | None = None,
             hi: float | None = None) -> np.ndarray:
    """Targets from column ``column`` of a CSV with a header row. Returns (M,) float64."""
    path = Path(path)
    try:
        with path.open(newline="") as f:
            rows = list(csv.DictReader(f))
    except FileNotFoundError:
        raise TrajectoryError(f"{path}: trajectory file not found") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise TrajectoryError(f"{path}: cannot read trajectory CSV: {exc}") from None
    if not rows:
        raise TrajectoryError(f"{path}: no rows")
    if column not in rows[0]:
        raise TrajectoryError(f"{path}: no column {column!r} (columns: {', '.join(rows[0])})")
    out = []
    for i, row in enumerate(rows, start=2):
        try:
            v = float(row[column])
        except (TypeError, ValueError):
            raise TrajectoryError(f"{path}: line {i}: {column}={row[column]!r} is not a number") from None
        if not np.isfinite(v):
            raise TrajectoryError(f"{path}: line {i}: {column} is not finite")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise TrajectoryError(f"{path}: line {i}: target {v} is outside {lo}..{hi}")
        out.append(v)
    return np.array(out)
