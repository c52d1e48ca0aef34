"""Figures of a validation run, drawn like the seed papers' (matplotlib, Agg, PNG).

- :func:`plot_training_data`: the deflection of every pin over one training set, x and y per
  sensor, pins coloured by where they sit on the skin (seed 000 Fig. 7, seed 001 Fig. 6).
- :func:`plot_error_per_location`: the mean absolute error e(y) at each location class, one
  line per method (seed 000 Fig. 8, seed 001 Fig. 8).
- :func:`plot_training_sets`: e(y) per location with 1, 5, 10 training sets, one panel per
  method, and the mean error against the number of sets (seed 001 Fig. 7).

Figures are built on :class:`matplotlib.figure.Figure` directly (no pyplot, no global
backend state), so they are safe to draw from any thread or test.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from inhand.hub.dataset import Dataset

log = logging.getLogger(__name__)

__all__ = ["plot_error_per_location", "plot_training_data", "plot_training_sets"]

#: Pins drawn per sensor at most (seed 001 Fig. 6 shows 22 "for clarity").
MAX_PINS = 26


def _figure(width: float, height: float) -> Any:
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), dpi=100, layout="constrained")


def _save(fig: Any, path: str | Path) -> Path:
    path = Path(path)
    fig.savefig(path, format="png")
    log.info("wrote figure %s", path)
    return path


def _pins_to_show(defl: np.ndarray, limit: int) -> np.ndarray:
    """Indices of the pins (N,) with the largest deflection ranges, at most ``limit``, in pin order."""
    if defl.shape[1] <= limit:
        return np.arange(defl.shape[1])
    span = np.ptp(defl, axis=0).max(axis=1)
    return np.sort(np.argsort(span)[::-1][:limit])


def plot_training_data(dataset: Dataset, path: str | Path, max_pins: int = MAX_PINS) -> Path:
    """Deflections (px) of the pins of every sensor over the frames of ``dataset``.

    Rows: sensors x axes (x, y deflection); the frame index runs along the set, so a step is a
    move to the next location class. The right-hand panel of each sensor shows its reference
    pins in the camera image with the same colours (colour = position along the image x axis,
    i.e. the skin's rolling direction, over the pins drawn). At most ``max_pins`` pins per sensor (those that move
    most) are drawn.
    """
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    bounds = np.cumsum([0, *dataset.pin_counts])
    n_s = len(dataset.sensors)
    fig = _figure(11.0, 2.6 * 2 * n_s)
    grid = fig.add_gridspec(2 * n_s, 2, width_ratios=[5, 1])
    frames = np.arange(dataset.n_frames)
    for s, sensor in enumerate(dataset.sensors):
        defl = dataset.deflections[:, bounds[s]:bounds[s + 1]]
        ref = dataset.reference[bounds[s]:bounds[s + 1]]
        show = _pins_to_show(defl, max_pins)
        xs = ref[show, 0]
        colours = cmap((xs - xs.min()) / (np.ptp(xs) or 1.0))
        for a, axis in enumerate(("x", "y")):
            ax = fig.add_subplot(grid[2 * s + a, 0])
            for k, i in enumerate(show):
                ax.plot(frames, defl[:, i, a], color=colours[k], lw=0.8)
            ax.set_ylabel(f"{sensor.name}: {axis} deflection (px)")
            ax.grid(alpha=0.3)
            if a == 1:
                ax.set_xlabel(f"frame ({dataset.frames_per_move or '?'} per location, "
                              f"{dataset.n_classes} locations)")
        key = fig.add_subplot(grid[2 * s:2 * s + 2, 1])
        key.scatter(ref[:, 0], ref[:, 1], s=8, c="lightgrey")
        key.scatter(ref[show, 0], ref[show, 1], s=18, c=colours)
        key.invert_yaxis()
        key.set_aspect("equal")
        key.set_title(f"{sensor.name} pins ({len(show)}/{sensor.n_pins})", fontsize=9)
        key.set_xticks([])
        key.set_yticks([])
    title = f"Training data: {dataset.hand} / {dataset.object}".strip(" /")
    fig.suptitle(title)
    return _save(fig, path)


def plot_error_per_location(
    class_values: np.ndarray, curves: Mapping[str, np.ndarray], units: str, path: str | Path,
    title: str = "", ylabel: str = "", dashed: Mapping[str, np.ndarray] | None = None,
) -> Path:
    """e(y) per location: ``curves`` maps a label (method) to ``(C,)`` errors in ``units``;
    ``dashed`` (same labels) adds a second error per method as a dashed line of its colour
    (the estimate against the true location)."""
    fig = _figure(8.0, 4.2)
    ax = fig.add_subplot()
    for label, err in curves.items():
        (line,) = ax.plot(class_values, err, marker="o", ms=3, lw=1.2, label=f"{label}: e")
        if dashed and label in dashed:
            ax.plot(class_values, dashed[label], ls="--", lw=1.0, color=line.get_color(),
                    label=f"{label}: estimate vs truth")
    ax.set_xlabel(f"location ({units})")
    ax.set_ylabel(ylabel or f"mean absolute error e(y) ({units})")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend()
    if title:
        ax.set_title(title)
    return _save(fig, path)


def plot_training_sets(
    class_values: np.ndarray, rows: Sequence[Mapping[str, Any]], units: str, path: str | Path,
    title: str = "",
) -> Path:
    """e(y) per location for each number of training sets, one panel per method, and the mean
    error against the number of sets. ``rows``: dicts with ``method``, ``n_sets``,
    ``per_class`` (C,) and ``mean`` (the papers' decision error)."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    fig = _figure(4.0 * len(methods) + 4.0, 4.0)
    grid = fig.add_gridspec(1, len(methods) + 1)
    top = max(float(np.nanmax(r["per_class"])) for r in rows) if rows else 1.0
    for m, method in enumerate(methods):
        ax = fig.add_subplot(grid[0, m])
        for r in (r for r in rows if r["method"] == method):
            ax.plot(class_values, r["per_class"], marker="o", ms=2.5, lw=1.0,
                    label=f"{r['n_sets']} set{'s' if r['n_sets'] != 1 else ''}")
        ax.set_title(method)
        ax.set_xlabel(f"location ({units})")
        ax.set_ylim(0, top * 1.05 or 1.0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        if m == 0:
            ax.set_ylabel(f"e(y) ({units})")
    ax = fig.add_subplot(grid[0, -1])
    for method in methods:
        sel = [r for r in rows if r["method"] == method]
        ax.plot([r["n_sets"] for r in sel], [r["mean"] for r in sel], marker="o", label=method)
    ax.set_xticks(sorted({int(r["n_sets"]) for r in rows}))
    ax.set_xlabel("training sets")
    ax.set_ylabel(f"mean e ({units})")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return _save(fig, path)
