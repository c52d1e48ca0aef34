"""``inhand-hub experiment NAME [--quick] [--runs N] [--out DIR]``: one of the papers' experiments.

NAME is one of ``seed000-tracking`` (seed 000 Figs. 9-11), ``seed001-training-sets`` (seed 001
Figs. 9-10, Table II), ``seed001-placement`` (seed 001 Table III, and training over several
placements) and ``identify`` (which cylinder and where, while manipulating). Everything runs on
the twin, the edge agents and the twin as separate processes, over real Zenoh. Writes
``OUT/results.json`` (docs/results.md, docs/experiments.md), ``OUT/report.md`` with the tables
and figures, and the datasets and logs of each twin session under ``OUT/``. Progress goes to
stderr; Ctrl-C stops cleanly and writes what finished. Durations: docs/experiments.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import logging
import shutil
from pathlib import Path

from inhand.common.errors import UsageError
from inhand.common.session import StopFlag
from inhand.experiments import EXPERIMENTS
from inhand.experiments.end_to_end import GR2_ONLINE_PLACEMENT_MM, GR2_ONLINE_PLACEMENT_SIGMA_MM
from inhand.experiments.rig import Interrupted
from inhand.experiments.runner import Experiment, fmt
from inhand.hub.collect import CollectError

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", choices=sorted(EXPERIMENTS), metavar="NAME",
                        help="; ".join(f"{k}: {h}" for k, (_m, h) in EXPERIMENTS.items()))
    parser.add_argument("--quick", action="store_true", help="fewer sets, frames and runs, shorter trajectories")
    parser.add_argument("--runs", type=int, default=None,
                        help="online runs per condition (default: the paper's, see docs/experiments.md)")
    parser.add_argument("--out", default=None, help="output folder (default out/experiments/NAME)")
    parser.add_argument("--online-placement", type=float, default=None, metavar="MM",
                        help="seed001-*: put the online grasps MM along the palm axis from where the "
                             f"training grasps sat (default {GR2_ONLINE_PLACEMENT_MM:g}: the twin's calibration "
                             "to seed 001's online figures, docs/twin-calibration.md; 0: where the training was); "
                             "MM is the 20 mm cylinder's, the larger ones' scaled with the radius")
    parser.add_argument("--online-grasp", choices=("successive", "each"), default=None,
                        help="successive (default): a condition's online runs from one grasp, shared by the "
                             "pipelines, the hand returning the object to the start between runs (seed 001's "
                             "\"five successive runs\"); each: a new grasp, so a new placement, before every run")
    parser.add_argument("--online-sigma", type=float, default=None, metavar="MM",
                        help="seed001-*: rms error (mm) of each online grasp's placement about its offset "
                             f"(default {GR2_ONLINE_PLACEMENT_SIGMA_MM:g}: a jig, docs/twin-calibration.md; the "
                             "twin's training grasps scatter 0.33-0.45)")


def _prepare_out(out: Path) -> None:
    """A rerun replaces the previous run of an experiment, never an unrelated folder."""
    if out.exists() and any(out.iterdir()):
        if not (out / "results.json").exists():
            raise UsageError(f"--out {out} exists and holds no experiment results: choose another folder")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)


def plan_for(name: str, quick: bool = False, runs: int | None = None,
             online_placement_mm: float | None = None, online_grasp: str | None = None,
             online_sigma_mm: float | None = None) -> object:
    """Experiment ``name``'s ``plan(quick, runs)``, with ``online_placement_mm``,
    ``online_grasp`` and ``online_sigma_mm`` (its ``online_placement_sigma_mm``) in place of the
    plan's own where given (a :class:`UsageError` for an experiment that has none)."""
    p = importlib.import_module(EXPERIMENTS[name][0]).plan(quick, runs)
    if online_grasp is not None:
        if not any(f.name == "online_grasp" for f in dataclasses.fields(p)):
            raise UsageError(f"--online-grasp: {name} grasps its own way (it has no online_grasp setting)")
        if online_grasp not in ("successive", "each"):
            raise UsageError(f"--online-grasp must be 'successive' or 'each', got {online_grasp!r}")
        p = dataclasses.replace(p, online_grasp=online_grasp)
    if online_sigma_mm is not None:
        if not any(f.name == "online_placement_sigma_mm" for f in dataclasses.fields(p)):
            raise UsageError(f"--online-sigma: {name} has no online placement to set (only the seed001-* "
                             "experiments do)")
        if not 0.0 <= online_sigma_mm <= 10.0:
            raise UsageError(f"--online-sigma must be within 0..10 mm, got {online_sigma_mm}")
        p = dataclasses.replace(p, online_placement_sigma_mm=online_sigma_mm)
    if online_placement_mm is None:
        return p
    if not any(f.name == "online_placement_mm" for f in dataclasses.fields(p)):
        raise UsageError(f"--online-placement: {name} has no online placement to set (only the seed001-* "
                         "experiments do)")
    return dataclasses.replace(p, online_placement_mm=online_placement_mm)


def run_experiment(name: str, out: Path, *, quick: bool = False, runs: int | None = None,
                   plan: object | None = None, stop: StopFlag | None = None,
                   online_placement_mm: float | None = None, online_grasp: str | None = None,
                   online_sigma_mm: float | None = None) -> Experiment:
    """Run experiment ``name`` into ``out`` (with its ``plan(quick, runs)`` unless ``plan`` is
    given; ``online_placement_mm``, ``online_grasp`` and ``online_sigma_mm`` replace the plan's,
    see :func:`plan_for`) and write its results, partial ones too if interrupted or failed."""
    module = importlib.import_module(EXPERIMENTS[name][0])
    p = plan if plan is not None else plan_for(name, quick, runs, online_placement_mm, online_grasp,
                                               online_sigma_mm)
    _prepare_out(out)
    ex = Experiment(name, out, quick, stop, plan=p)
    try:
        module.run(ex, p)
    except (Interrupted, CollectError) as exc:
        if stop is None or not stop.is_set():
            _write_failed(ex, exc)
            raise
        ex.interrupted = True
        ex.say(f"stopped by a signal ({type(exc).__name__}); writing what finished")
    except BaseException as exc:
        _write_failed(ex, exc)
        raise
    ex.write()
    return ex


def _write_failed(ex: Experiment, exc: BaseException) -> None:
    ex.interrupted = True
    ex.extra["error"] = f"{type(exc).__name__}: {exc}"
    ex.write()


def main(args: argparse.Namespace) -> int:
    if args.runs is not None and not 1 <= args.runs <= 100:
        raise UsageError(f"--runs must be 1..100, got {args.runs}")
    out = Path(args.out or f"out/experiments/{args.name}")
    with StopFlag() as stop:
        ex = run_experiment(args.name, out, quick=args.quick, runs=args.runs, stop=stop,
                            online_placement_mm=args.online_placement, online_grasp=args.online_grasp,
                            online_sigma_mm=args.online_sigma)
    for r in ex.runs:
        print(f"{args.name}: {r['hand'].upper()} {r['object']} {r['method']:<8} sets {r['training_sets']:>2} "
              + " ".join(f"{k}={v}" for k, v in (r.get("condition") or {}).items())
              + f" passive {fmt(r.get('passive_mean_error'))} online {fmt(r.get('active_mean_error'))} {r['units']}",
              flush=True)
    print(f"{args.name}: {'interrupted' if ex.interrupted else 'done'} in {ex.elapsed_s:.0f} s; wrote "
          f"{out / 'report.md'} and {out / 'results.json'}")
    return 1 if ex.interrupted else 0
