"""Manipulation on real TacTip frames, in the papers' virtual environment.

Both papers validate manipulation offline first: the hand is replaced by a test set, each move
draws recorded data of the true location class, and the true class shifts by each command
(seed 000 Sec. III-B4; :class:`inhand.hub.manipulation.loop.TestSetEnvironment`). Here the recorded
data are the 1,000 real 127-pin TacTip taps of ``../shared/data/tactip-127-surface2d``
(imported with the edge's detector and tracker, ``inhand.hub.import_images``), the label ``pose_6``
(surface angle, -30..30 deg) or ``pose_2`` (contact offset, -2..2 mm) binned into 40 classes,
and the trajectory seed 001's 200-move sinusoid over the classes' range. Each split holds out
a fifth of each class's taps (``inhand.hub.perception.validate.stratified_split``), so the virtual
environment has every class; one tap is one move's data (K = 1: each tap is a new contact with
its own random shear, the nuisance of these data).

Pipelines: *paper* (histogram model, MAP, shifted prior with uniform fill, the move's log
likelihood averaged over its features: the papers' form, ``inhand.hub.manipulation.filter.weigh_evidence``),
*paper-sum* (the same with the log likelihood summed instead: an ablation) and *improved* (the
registry's improved model and the local continuous estimate; no motion kernel, since the
virtual hand lands exactly where it is told). Errors are |target - true class value| per move,
in the label's units; the grid floor (a perfect estimate, whole-class moves) is about a quarter
of a class.

    .venv/bin/python -m bench.real_manipulation [--label pose_6] [--splits 3] [--runs 5]
        [--plot FILE.png]

About 10 s here. Prints a table, then one JSON object on the last line.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from inhand.common.logs import setup_logging
from inhand.hub.import_images import import_images, relabel
from inhand.hub.manipulation.loop import (
    FilterConfig,
    ManipulationRun,
    TestSetEnvironment,
    manipulate,
)
from inhand.hub.manipulation.plots import plot_trajectories
from inhand.hub.manipulation.trajectories import sinusoid
from inhand.hub.perception.features import FeatureSet
from inhand.hub.perception.improved import make_method
from inhand.hub.perception.method import LocationMethod
from inhand.hub.perception.validate import stratified_split

REPO = Path(__file__).resolve().parents[1]

# where tests/conftest.py looks too: $INHAND_SHARED, beside the checkout, the workplace's
_SHARED = [Path(os.environ["INHAND_SHARED"])] if os.environ.get("INHAND_SHARED") else []
_SHARED += [REPO.parent / "shared", Path("/work/shared")]
REAL = next((p / "data" / "tactip-127-surface2d" for p in _SHARED
             if (p / "data" / "tactip-127-surface2d" / "targets.csv").is_file()),
            _SHARED[0] / "data" / "tactip-127-surface2d")
UNITS = {"pose_6": "deg", "pose_2": "mm"}
PIPELINES = ("paper", "paper-sum", "improved")


def load(real: Path, label: str, n_classes: int = 40) -> FeatureSet:
    """The real taps as a FeatureSet with ``label`` binned into ``n_classes`` classes."""
    ds = import_images(real / "frames_bw", real / "targets.csv", "pose_6", "deg", n_classes=n_classes)
    if label != "pose_6":
        ds = relabel(ds, label, UNITS[label], n_classes)
    return ds.feature_set()


def pipelines(train: FeatureSet, max_step: int) -> dict[str, tuple[LocationMethod, FilterConfig]]:
    """Each pipeline's fitted model and filter, for ``train``."""
    fitted = {name: make_method(name).fit(train.X, train.classes, train.n_classes,
                                          class_values=train.class_values, groups=train.groups,
                                          moves=train.moves)
              for name in ("paper", "improved")}
    return {
        # one frame per move here, so the papers' mean is over the F features only
        "paper": (fitted["paper"], FilterConfig(max_step=max_step, evidence="mean")),
        "paper-sum": (fitted["paper"], FilterConfig(max_step=max_step, evidence="sum")),
        "improved": (fitted["improved"], FilterConfig(estimator="local", max_step=max_step)),
    }


def run_split(data: FeatureSet, split: int, runs: int, moves: int,
              max_step: int) -> dict[str, list[ManipulationRun]]:
    """All pipelines' runs on one stratified split: ``runs`` runs each, the same seeds."""
    train, test = stratified_split(data, 0.2, seed=split)
    cv = train.class_values
    targets = sinusoid(float(cv[0]), float(cv[-1]), moves)
    out: dict[str, list[ManipulationRun]] = {}
    for name, (method, cfg) in pipelines(train, max_step).items():
        for r in range(runs):
            env = TestSetEnvironment(test, start=train.n_classes // 2, frames=1, seed=1000 * split + r)
            out.setdefault(name, []).append(manipulate(env, method, targets, cv, cfg, units=train.units))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--real", type=Path, default=REAL, help="the real data folder (frames_bw/, targets.csv)")
    ap.add_argument("--label", choices=tuple(UNITS), default="pose_6")
    ap.add_argument("--splits", type=int, default=3, help="stratified train/test splits (seeds 0..N-1)")
    ap.add_argument("--runs", type=int, default=5, help="runs per split and pipeline")
    ap.add_argument("--moves", type=int, default=200, help="length of the sinusoid")
    ap.add_argument("--max-step", type=int, default=5, help="per-move bound, classes")
    ap.add_argument("--plot", type=Path, default=None, help="write a PNG of one run of each pipeline")
    a = ap.parse_args()
    if not (a.real / "targets.csv").is_file():
        sys.exit(f"no real data at {a.real} (expected frames_bw/ and targets.csv): pass --real DIR "
                 "or set INHAND_SHARED to the folder holding data/tactip-127-surface2d")
    if a.splits < 1 or a.runs < 1 or a.moves < 2:
        sys.exit("--splits and --runs must be at least 1, --moves at least 2")
    setup_logging("ERROR")
    t0 = time.perf_counter()
    data = load(a.real, a.label)
    t_load = time.perf_counter() - t0
    runs: dict[str, list[ManipulationRun]] = {}
    for split in range(a.splits):
        for name, rs in run_split(data, split, a.runs, a.moves, a.max_step).items():
            runs.setdefault(name, []).extend(rs)
        print(f"  split {split} done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    units = UNITS[a.label]
    spacing = float(np.mean(np.diff(data.class_values)))
    print(f"{a.label}: 40 classes of {spacing:.3g} {units}; {a.splits} split(s) x {a.runs} run(s); "
          f"|target - true| ({units})")
    print(f"{'pipeline':11s} {'mean':>6s} {'spread':>7s} {'first30':>8s} {'last30':>7s} {'worst run':>9s}")
    figures: dict[str, dict[str, float]] = {}
    for name in PIPELINES:
        s = [r.summary() for r in runs[name]]
        means = np.array([x["mean_error"] for x in s])
        figures[name] = {
            "mean_error": round(float(means.mean()), 4),
            "spread": round(float(means.std(ddof=1)) if means.size > 1 else 0.0, 4),
            "first30_error": round(float(np.mean([x["first30_error"] for x in s])), 4),
            "last30_error": round(float(np.mean([x["last30_error"] for x in s])), 4),
            "worst_run": round(float(means.max()), 4),
        }
        f = figures[name]
        print(f"{name:11s} {f['mean_error']:6.2f} {f['spread']:7.2f} {f['first30_error']:8.2f} "
              f"{f['last30_error']:7.2f} {f['worst_run']:9.2f}")
    ratio = figures["improved"]["mean_error"] / figures["paper"]["mean_error"]
    print(f"improved / paper: {ratio:.3f}; grid floor about {abs(spacing) / 4:.3g} {units}")
    if a.plot is not None:
        one = {f"{name} ({runs[name][0].summary()['mean_error']:.2f} {units})": runs[name][0] for name in PIPELINES}
        plot_trajectories(one, a.plot, units=units,
                          title=f"real TacTip taps ({a.label}), the papers' virtual environment: one run each")
        print(f"figure: {a.plot}")
    print(json.dumps({"label": a.label, "units": units, "class_spacing": round(spacing, 4),
                      "splits": a.splits, "runs": a.runs, "moves": a.moves, "max_step": a.max_step,
                      "load_s": round(t_load, 1), "elapsed_s": round(time.perf_counter() - t0, 1),
                      "ratio_improved_to_paper": round(ratio, 3), "results": figures}))


if __name__ == "__main__":
    main()
