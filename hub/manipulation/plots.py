"""Figures for manipulation runs and passive errors, like the papers' (matplotlib, Agg, PNG)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np


def _plt():  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_trajectories(runs: Mapping[str, object], path: str | Path, *, title: str, units: str) -> Path:
    """Target and actual trajectories of several runs (seed 000 Figs. 9-11, seed 001 Fig. 9).

    ``runs``: label -> :class:`~inhand.hub.manipulation.loop.ManipulationRun`.
    """
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.6), dpi=110)
    first = True
    for label, run in runs.items():
        targets = np.asarray(run.targets)  # type: ignore[attr-defined]
        true = np.asarray(run.true)  # type: ignore[attr-defined]
        if first:
            ax.step(np.arange(targets.size), targets, where="post", color="k", lw=1.5, label="target")
            first = False
        ax.plot(np.arange(true.size), true, lw=1.2, label=f"actual: {label}")
    ax.set_xlabel("move")
    ax.set_ylabel(f"location ({units})")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_class_errors(per_method: Mapping[str, Sequence[tuple[float, float]]], path: str | Path, *,
                      title: str, units: str) -> Path:
    """Passive localisation error per location (seed 000 Fig. 8, seed 001 Figs. 7-8).

    ``per_method``: label -> [(location, error), ...].
    """
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.2), dpi=110)
    for label, rows in per_method.items():
        xy = np.asarray(rows, dtype=float)
        ax.plot(xy[:, 0], xy[:, 1], marker="o", ms=3, lw=1, label=label)
    ax.set_xlabel(f"location ({units})")
    ax.set_ylabel(f"mean absolute error ({units})")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path
