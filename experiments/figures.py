"""The experiments' figures beyond :mod:`inhand.hub.manipulation.plots` (same backend: matplotlib, Agg, PNG).

- :func:`plot_mean_trajectories` — seed 001 Figs. 9-11: per condition the actual trajectory
  averaged over runs, with the spread between runs as error bars every ``bar_every`` moves.
- :func:`plot_errors_by` — Table III as a figure: error against a condition (placement), one
  line per training regime, with the spread.
- :func:`plot_object_posteriors` — identification: the true object's probability per move.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from inhand.hub.manipulation.loop import ManipulationRun


def _plt():  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | Path) -> Path:  # type: ignore[no-untyped-def]
    path = Path(path)
    fig.tight_layout()
    fig.savefig(path)
    _plt().close(fig)
    return path


def plot_mean_trajectories(groups: Mapping[str, Sequence[ManipulationRun]], path: str | Path, *,
                           title: str, units: str, bar_every: int = 10) -> Path:
    """One panel per group (label -> runs along the same targets): target, mean actual, spread."""
    plt = _plt()
    n = max(1, len(groups))
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.4 * n + 0.6), dpi=110, squeeze=False)
    for ax, (label, runs) in zip(axes[:, 0], groups.items(), strict=False):
        if not runs:
            continue
        targets = np.asarray(runs[0].targets)
        true = np.stack([np.asarray(r.true) for r in runs])
        t = np.arange(targets.size)
        ax.step(t, targets, where="post", color="k", lw=1.3, label="target")
        mean, sd = true.mean(axis=0), true.std(axis=0, ddof=1) if len(runs) > 1 else np.zeros(targets.size)
        ax.plot(t, mean, lw=1.2, label=f"actual, mean of {len(runs)} run(s)")
        idx = t[::bar_every]
        if len(runs) > 1:
            ax.errorbar(idx, mean[idx], yerr=sd[idx], fmt="none", ecolor="C1", capsize=2, lw=0.8)
        ax.set_title(label, fontsize=9)
        ax.set_ylabel(units)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("move")
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def plot_errors_by(x: Sequence[float], series: Mapping[str, tuple[Sequence[float], Sequence[float]]],
                   path: str | Path, *, title: str, xlabel: str, units: str) -> Path:
    """``series``: label -> (means, spreads), one value per ``x``; lines with error bars."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 3.4), dpi=110)
    for label, (mean, sd) in series.items():
        ax.errorbar(np.asarray(x, float), np.asarray(mean, float), yerr=np.asarray(sd, float),
                    marker="o", ms=4, capsize=3, lw=1.2, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(f"mean |target - actual| ({units})")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_object_posteriors(curves: Mapping[str, np.ndarray], path: str | Path, *, title: str) -> Path:
    """``curves``: label -> (T,) probability of the true object after each move."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.2), dpi=110)
    for label, p in curves.items():
        p = np.asarray(p, float)
        ax.plot(np.arange(1, p.size + 1), p, lw=1.2, label=label)
    ax.set_xlabel("move")
    ax.set_ylabel("p(true object)")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    return _save(fig, path)
