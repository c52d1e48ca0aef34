"""Passive validation of location methods on dataset files, with the seed papers' figures.

``inhand-hub validate --train FILES --test FILES --method NAME [NAME ...] --iterations N --out DIR``
fits each method on the training files and runs the papers' Monte Carlo on the test files
(:func:`inhand.hub.perception.validate.monte_carlo`: ``N`` decisions per location class, 1,000 by
default, each from the frames of one random test move), then writes into ``DIR``:

- ``results.json``: the first method's result at the top level (``method``, ``units``,
  ``mean_error``, ``mean_decision_error``, ``per_class``, ``regions``, ``calibration``, ...),
  every method's under ``methods``, the inputs (files, checksums) and, with ``--compare``, the
  table of training-set counts under ``compare``;
- ``report.md``: the tables in markdown;
- figures (PNG): ``training_data.png`` (seed 000 Fig. 7 / seed 001 Fig. 6),
  ``error_per_location.png`` (000 Fig. 8 / 001 Fig. 8), with ``--compare``
  ``training_sets.png`` (001 Fig. 7).

Two errors, both in the label's units (mm or deg): the papers' e(y), the *decision* error
``|class value - decided class value|`` (``mean_decision_error``), and the *estimate* error
``|true location - continuous estimate|`` against the best truth in the files (the twin's true
pose when stored; ``mean_error``). ``--compare`` fits every method on the first 1, 5 and 10
training files (``--sets``; ``--groups disjoint`` averages over disjoint groups of files
instead: each file alone for 1 set, ...), on the same test files, side by side.

Bad inputs stop with one clear line: a missing or damaged file, train and test files of
different hands, sensors, units or location classes, an unknown method.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from inhand.common.atomic import write_text_atomic
from inhand.common.errors import InhandError, UsageError
from inhand.common.progress import Progress
from inhand.hub.dataset import Dataset, provenance
from inhand.hub.perception.features import FeatureSet
from inhand.hub.perception.improved import METHODS
from inhand.hub.perception.validate import (
    DEFAULT_ITERATIONS,
    ValidationResult,
    markdown_summary,
)
from inhand.hub.tasks import (
    ValidationInputError,
    join_training,
    validate_task,
)
from inhand.hub.tasks import fit_and_validate as _fit_and_validate

log = logging.getLogger(__name__)

__all__ = [
    "CompareRow",
    "compare_jobs",
    "compare_training_sets",
    "set_groups",
    "write_outputs",
]

DEFAULT_SETS = (1, 5, 10)
COMPARE_METHODS = ("paper", "improved")


@dataclass(frozen=True)
class CompareRow:
    """One method trained on ``n_sets`` training files (mean over ``groups`` of files).

    Errors in label units: ``mean_decision_error`` (the papers' e), ``mean_error`` (estimate
    vs truth); ``per_class_decision`` / ``per_class_error`` (C,) averaged over the groups;
    ``regions`` {name: (estimate error, decision error)}; ``spread``: the decision error of
    each group.
    """

    method: str
    n_sets: int
    groups: tuple[tuple[int, ...], ...]
    mean_error: float
    mean_decision_error: float
    per_class_error: np.ndarray
    per_class_decision: np.ndarray
    regions: Mapping[str, tuple[float, float]]
    accuracy: float
    ece: float
    fit_s: float
    spread: tuple[float, ...] = field(default=())

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": self.method, "n_sets": self.n_sets, "groups": [list(g) for g in self.groups],
            "mean_error": _num(self.mean_error), "mean_decision_error": _num(self.mean_decision_error),
            "per_class_error": [_num(v) for v in self.per_class_error],
            "per_class_decision_error": [_num(v) for v in self.per_class_decision],
            "regions": {k: {"error": _num(e), "decision_error": _num(d)} for k, (e, d) in self.regions.items()},
            "accuracy": _num(self.accuracy), "ece": _num(self.ece), "fit_s": round(self.fit_s, 3),
            "group_decision_errors": [_num(v) for v in self.spread],
        }


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def compare_jobs(n_methods: int, n_files: int, counts: Sequence[int], groups: str) -> int:
    """How many fits :func:`compare_training_sets` makes."""
    return n_methods * sum(len(set_groups(n_files, n, groups)) for n in counts)


def set_groups(n_files: int, n_sets: int, how: str) -> list[tuple[int, ...]]:
    """Which training files make a training set of ``n_sets`` files: the first ones
    (``"first"``, the papers') or every disjoint group in order (``"disjoint"``)."""
    if not 1 <= n_sets <= n_files:
        raise UsageError(f"cannot train on {n_sets} sets: {n_files} training file(s) given")
    if how == "first":
        return [tuple(range(n_sets))]
    if how == "disjoint":
        return [tuple(range(i, i + n_sets)) for i in range(0, n_files - n_sets + 1, n_sets)]
    raise UsageError(f"groups must be 'first' or 'disjoint', got {how!r}")


def compare_training_sets(
    names: Sequence[str], train_sets: Sequence[FeatureSet], test: FeatureSet,
    counts: Sequence[int] = DEFAULT_SETS, *, groups: str = "first", iterations: int = DEFAULT_ITERATIONS,
    frames: int | None = None, seed: int = 0, regions: Mapping[str, tuple[float, float]] | None = None,
    class_values: str = "nominal", progress: Progress | None = None,
) -> tuple[list[CompareRow], dict[tuple[str, int], list[ValidationResult]]]:
    """Every method of ``names`` trained on ``counts`` training files (see :func:`set_groups`);
    ``progress`` advances by one per fit (:func:`compare_jobs` of them)."""
    plan = [(n, g) for n in counts for g in set_groups(len(train_sets), n, groups)]
    raw: dict[tuple[str, int], list[ValidationResult]] = {}
    for n, g in plan:
        train = join_training([train_sets[i] for i in g])
        for name in names:
            raw.setdefault((name, n), []).append(_fit_and_validate(
                name, train, test, iterations=iterations, frames=frames, seed=seed,
                regions=regions or {}, class_values=class_values, extra={"train_files": list(g)}))
            if progress is not None:
                progress.advance(note=f"{name} with {n} set{'s' if n != 1 else ''}")
    rows = []
    for n in counts:
        for name in names:
            rs = raw[(name, n)]
            rows.append(CompareRow(
                method=name, n_sets=n, groups=tuple(set_groups(len(train_sets), n, groups)),
                mean_error=float(np.mean([r.mean_error for r in rs])),
                mean_decision_error=float(np.mean([r.mean_decision_error for r in rs])),
                per_class_error=np.nanmean([[c.error for c in r.per_class] for r in rs], axis=0),
                per_class_decision=np.nanmean([[c.decision_error for c in r.per_class] for r in rs], axis=0),
                regions={k: (float(np.mean([r.regions[k].error for r in rs])),
                             float(np.mean([r.regions[k].decision_error for r in rs])))
                         for k in rs[0].regions},
                accuracy=float(np.mean([r.calibration.accuracy for r in rs])),
                ece=float(np.mean([r.calibration.ece for r in rs])),
                fit_s=float(np.mean([r.extra.get("fit_s", math.nan) for r in rs])),
                spread=tuple(r.mean_decision_error for r in rs),
            ))
    return rows, raw


# --- report ------------------------------------------------------------------------------------


def markdown_compare(rows: Sequence[CompareRow], units: str) -> str:
    """Methods x training-set counts: both errors, the papers' regions, accuracy, calibration."""
    if not rows:
        return ""
    region_names = list(rows[0].regions)
    head = ["method", "training sets", f"e, papers' decision error ({units})",
            f"estimate error vs truth ({units})"]
    head += [f"e in {r} ({units})" for r in region_names]
    head += ["accuracy", "ECE", "fit (s)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r.method, str(r.n_sets), f"{r.mean_decision_error:.3f}", f"{r.mean_error:.3f}"]
        cells += [f"{r.regions[n][1]:.3f}" for n in region_names]
        cells += [f"{r.accuracy:.3f}", f"{r.ece:.3f}", f"{r.fit_s:.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def markdown_per_location(results: Sequence[ValidationResult]) -> str:
    """e(y) per class: decision and estimate error of each method side by side."""
    if not results:
        return ""
    units = results[0].units
    head = [f"location ({units})"]
    for r in results:
        head += [f"{r.method}: e ({units})", f"{r.method}: estimate ({units})"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i, pc in enumerate(results[0].per_class):
        cells = [f"{pc.value:.2f}"]
        for r in results:
            cells += [f"{r.per_class[i].decision_error:.3f}", f"{r.per_class[i].error:.3f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_outputs(out: Path, results: Sequence[ValidationResult], inputs: Mapping[str, Any],
                  settings: Mapping[str, Any], compare: Sequence[CompareRow] = (),
                  figures: Sequence[Path] = ()) -> dict[str, Any]:
    """``results.json`` and ``report.md`` in ``out``; returns the JSON document."""
    first = results[0]
    doc = first.to_dict()
    doc["methods"] = [r.to_dict() for r in results]
    doc["inputs"] = dict(inputs)
    doc["settings"] = dict(settings)
    doc["compare"] = [r.to_dict() for r in compare]
    doc["figures"] = [p.name for p in figures]
    write_text_atomic(out / "results.json", json.dumps(doc, indent=2, allow_nan=False) + "\n", suffix=".partial")
    units = first.units
    md = [f"# Validation: {inputs.get('hand', '')} {inputs.get('object', '')}".rstrip(), ""]
    md.append(f"Training files: {', '.join(f['path'] for f in inputs['train']['files'])}  ")
    md.append(f"Test files: {', '.join(f['path'] for f in inputs['test']['files'])}  ")
    md.append(f"Monte Carlo: {settings['iterations']} decisions per location class, each from "
              f"{settings['frames'] or 'all'} frames of one random test move, seed {settings['seed']}.  ")
    md.append(f"Errors in {units}: *e* is the papers' decision error |class value - decided class value|; "
              "*estimate* is |true location - continuous estimate| (true pose when the files store it).")
    md += ["", "## Methods", "", markdown_summary(results)]
    if compare:
        md += ["## Training sets", "", markdown_compare(compare, units)]
    md += ["## Per location", "", markdown_per_location(results)]
    if figures:
        md += ["## Figures", ""] + [f"![{p.stem}]({p.name})" for p in figures] + [""]
    write_text_atomic(out / "report.md", "\n".join(md), suffix=".partial")
    return doc


def _inputs(train_ds: Sequence[Dataset], test_ds: Sequence[Dataset], train_paths: Sequence[str],
            test_paths: Sequence[str]) -> dict[str, Any]:
    first = train_ds[0]
    return {"hand": first.hand, "object": first.object, "rig": first.rig, "units": first.units,
            "train": provenance(train_ds, train_paths), "test": provenance(test_ds, test_paths)}


# --- command line ------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--train", nargs="+", required=True, metavar="FILE", help="training set files (.npz)")
    parser.add_argument("--test", nargs="+", required=True, metavar="FILE", help="test set files (.npz)")
    parser.add_argument("--method", nargs="+", default=None, metavar="NAME", choices=list(METHODS),
                        help=f"method(s), side by side (default paper; with --compare: "
                             f"{' '.join(COMPARE_METHODS)}); one of: {', '.join(METHODS)}")
    parser.add_argument("--iterations", type=int, default=DEFAULT_ITERATIONS,
                        help=f"Monte Carlo decisions per location class (default {DEFAULT_ITERATIONS})")
    parser.add_argument("--frames", type=int, default=None,
                        help="frames per decision (default: all frames of one test move)")
    parser.add_argument("--seed", type=int, default=0, help="Monte Carlo seed (default 0)")
    parser.add_argument("--out", required=True, help="output folder (created if needed)")
    parser.add_argument("--compare", action="store_true",
                        help="also train on 1, 5, 10 training files (--sets) and compare side by side")
    parser.add_argument("--sets", default=",".join(map(str, DEFAULT_SETS)),
                        help="training-set counts for --compare, comma separated (default 1,5,10)")
    parser.add_argument("--groups", choices=("first", "disjoint"), default="first",
                        help="--compare: the first N files (default, as the papers) or the mean over "
                             "disjoint groups of N files")
    parser.add_argument("--class-values", choices=("nominal", "measured"), default="nominal",
                        help="location of each class: the files' nominal values (default, as the papers) "
                             "or the mean true location of its training frames (the twin's pose)")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")


def _parse_sets(text: str) -> list[int]:
    try:
        counts = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise UsageError(f"--sets must be comma-separated integers, got {text!r}") from None
    if not counts or min(counts) < 1:
        raise UsageError(f"--sets must list positive counts, got {text!r}")
    return sorted(set(counts))


def main(args: argparse.Namespace) -> int:
    if args.iterations < 1:
        raise UsageError(f"--iterations must be at least 1, got {args.iterations}")
    if args.frames is not None and args.frames < 1:
        raise UsageError(f"--frames must be at least 1, got {args.frames}")
    names = list(args.method or (COMPARE_METHODS if args.compare else ("paper",)))
    counts = _parse_sets(args.sets) if args.compare else []
    if counts and max(counts) > len(args.train):
        raise UsageError(f"--sets {args.sets}: only {len(args.train)} training file(s) given")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    v = validate_task(args.train, args.test, names, iterations=args.iterations, frames=args.frames,
                      seed=args.seed, class_values=args.class_values,
                      progress=Progress(len(names), "validate"))
    train_sets, test, train_ds, test_ds, regions, results = (
        v.train_sets, v.test, v.train_datasets, v.test_datasets, v.regions, v.results)
    kw: dict[str, Any] = {"iterations": args.iterations, "frames": args.frames, "seed": args.seed,
                          "regions": regions, "class_values": args.class_values}
    try:
        rows: list[CompareRow] = []
        if counts:
            jobs = compare_jobs(len(names), len(train_sets), counts, args.groups)
            rows, _ = compare_training_sets(names, train_sets, test, counts, groups=args.groups,
                                            progress=Progress(jobs, "compare"), **kw)
    except ValueError as exc:
        if isinstance(exc, InhandError):
            raise
        raise ValidationInputError(f"cannot validate these files: {exc}") from exc
    figures: list[Path] = []
    if not args.no_figures:
        from inhand.hub.validate_figures import (
            plot_error_per_location,
            plot_training_data,
            plot_training_sets,
        )

        units = test.units
        figures.append(plot_training_data(train_ds[0], out / "training_data.png"))
        figures.append(plot_error_per_location(
            test.class_values, {r.method: np.array([c.decision_error for c in r.per_class]) for r in results},
            units, out / "error_per_location.png",
            title=f"e(y), {len(train_sets)} training set(s), {len(test_ds)} test set(s)",
            dashed={r.method: np.array([c.error for c in r.per_class]) for r in results}))
        if rows:
            figures.append(plot_training_sets(
                test.class_values,
                [{"method": r.method, "n_sets": r.n_sets, "per_class": r.per_class_decision,
                  "mean": r.mean_decision_error} for r in rows],
                units, out / "training_sets.png", title="e(y) against the number of training sets"))
    settings = {"iterations": args.iterations, "frames": args.frames, "seed": args.seed,
                "methods": names, "compare_sets": counts, "compare_groups": args.groups,
                "class_values": args.class_values,
                "regions": {k: [_num(v[0]), _num(v[1])] for k, v in regions.items()},
                "elapsed_s": round(time.perf_counter() - t0, 3)}
    write_outputs(out, results, _inputs(train_ds, test_ds, args.train, args.test), settings, rows, figures)
    units = test.units
    for r in results:
        print(f"{r.method}: e = {r.mean_decision_error:.3f} {units} (papers' decision error), "
              f"estimate error {r.mean_error:.3f} {units}, accuracy {r.calibration.accuracy:.3f}")
    for row in rows:
        print(f"  {row.method} with {row.n_sets} training set(s): e = {row.mean_decision_error:.3f} {units}")
    print(f"wrote {out / 'results.json'}, {out / 'report.md'}"
          + (f" and {len(figures)} figures" if figures else "")
          + f" in {time.perf_counter() - t0:.1f} s")
    return 0
