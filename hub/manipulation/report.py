"""What one manipulation run leaves in its folder, the same from the CLI and the daemon's job:
``results.json`` (every move's target, estimate, command and, where a truth is known, true
location; the summary figures), ``trajectory.png`` (target, estimate and true location per
move) and ``report.md`` (the summary and the figure, for a person to read)."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import cast

import numpy as np

from inhand.common.atomic import write_text_atomic

__all__ = ["RESULTS_FILE", "plot_result", "write_run"]

RESULTS_FILE = "results.json"
FIGURE_FILE = "trajectory.png"
REPORT_FILE = "report.md"


def plot_result(result: Mapping[str, object], path: Path) -> Path:
    """Target, estimate and (where known) the true location of each move of ``result``."""
    from matplotlib.figure import Figure

    targets = np.asarray(result["targets"], dtype=np.float64)
    estimates = np.asarray(result["estimates"], dtype=np.float64)
    true = np.array([np.nan if v is None else v for v in cast(Sequence[float | None], result["true"])],
                    dtype=np.float64)
    moves = np.arange(targets.size)
    fig = Figure(figsize=(8, 3.6), dpi=110)
    ax = fig.subplots()
    ax.step(moves, targets, where="post", color="k", lw=1.5, label="target")
    ax.plot(moves, estimates, lw=1.0, ls="--", label="estimate")
    if np.isfinite(true).any():
        ax.plot(moves, true, lw=1.2, label="true")
    ax.set_xlabel("move")
    ax.set_ylabel(f"location ({result['units']})")
    err = result.get("mean_error")
    title = f"{result['hand']} {result['mode']}, {result['method']}"
    if isinstance(err, float):
        title += f": mean |target - true| {err:.2f} {result['units']}"
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    # savefig to a temporary name and rename: a crash leaves no half figure
    tmp = path.with_name(f".{path.name}.tmp")
    fig.savefig(tmp, format="png")
    tmp.replace(path)
    return path


def _report(result: Mapping[str, object], figure: bool) -> str:
    units = result.get("units", "")
    rows = [("hand", result.get("hand")), ("object", result.get("object")), ("mode", result.get("mode")),
            ("method", result.get("method")), ("moves", result.get("moves"))]
    train = result.get("train")
    if isinstance(train, list):
        rows.append(("training sets", ", ".join(map(str, train))))
    test = result.get("test")
    if isinstance(test, list):
        rows.append(("test sets", ", ".join(map(str, test))))
    for key, label in (("mean_error", "mean error, target - true"), ("first30_error", "first 30 moves"),
                       ("last30_error", "last 30 moves"), ("estimate_error", "estimate - true")):
        v = result.get(key)
        if isinstance(v, float):
            rows.append((label, f"{v:.3f} {units}"))
    truth = result.get("truth")
    if truth is not None:
        rows.append(("truth", {"world": "the twin's exact pose", "camera": "the truth camera",
                               "none": "none"}.get(str(truth), str(truth))))
    te = result.get("truth_error")
    if isinstance(te, dict):
        rows.append(("truth camera - exact pose", f"{te['mean']:.4f} {units} mean, {te['max']:.4f} max "
                                                  f"({te['moves']} moves)"))
    if "mean_error" not in result:
        why = ("no truth source on the rig" if truth in (None, "none")
               else "the truth was missing at some moves (see `true`)")
        rows.append(("error", f"not scored ({why}): targets and estimates only"))
    outages = result.get("sensor_outages")
    if isinstance(outages, list):
        rows.append(("sensor outages", len(outages)))
    lines = [f"# Manipulation: {result.get('hand')} {result.get('mode')}, {result.get('method')}", "",
             "| | |", "|---|---|", *(f"| {k} | {v} |" for k, v in rows), ""]
    if figure:
        lines += [f"![target, estimate and true location per move]({FIGURE_FILE})", ""]
    lines += [f"Every move's target, estimate, command and true location: `{RESULTS_FILE}`.", ""]
    return "\n".join(lines)


def write_run(result: Mapping[str, object], out: Path, *, figure: bool = True) -> list[Path]:
    """Write the run's ``results.json``, ``trajectory.png`` (unless ``figure`` is False or there
    were no moves) and ``report.md`` into ``out`` (made if missing), each atomically. Returns
    the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / RESULTS_FILE, json.dumps(result, indent=2) + "\n")
    wrote = [out / RESULTS_FILE]
    draw = figure and bool(result.get("moves"))
    if draw:
        wrote.append(plot_result(result, out / FIGURE_FILE))
    write_text_atomic(out / REPORT_FILE, _report(result, draw))
    wrote.append(out / REPORT_FILE)
    return wrote
