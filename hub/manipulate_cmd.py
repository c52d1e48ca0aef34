"""``inhand-hub manipulate``: move an object by touch alone, on the rig or offline.

Online (``--config HUB.toml --train SETS... --out DIR``): trains the configured (or
``--method``) location method on the training sets, grasps, and follows the configured
trajectory (or ``--trajectory-csv``'s) by touch alone (:func:`inhand.hub.tasks.manipulate_task`).

Offline (``--offline --train SETS... --test SETS...``): the papers' virtual environment on
recorded sets, no rig: the same filter and trajectory steer a virtual hand whose observations
are moves drawn from the test sets at its true class (:func:`inhand.hub.tasks.manipulate_offline_task`);
``--seed`` makes the draw repeatable.

Both write ``DIR/results.json`` (the fields of the daemon's manipulate job, docs/results.md),
``DIR/trajectory.png`` (target, estimate and, where known, the true location per move) and
``DIR/report.md`` (the summary and the figure): :mod:`inhand.hub.manipulation.report`, and
the run's recording ``DIR/run.mcap`` (docs/recording.md; ``--no-record``: none), which
``inhand-hub replay`` re-runs.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from inhand.common.errors import UsageError
from inhand.common.session import StopFlag, ZenohOptions, add_zenoh_arguments, make_config
from inhand.hub.config import load_hub_config, load_rig_gripper
from inhand.hub.dataset import load_dataset
from inhand.hub.manipulation.online import make_targets
from inhand.hub.manipulation.report import write_run
from inhand.hub.recording.recorder import recording_path
from inhand.hub.rig import open_rig
from inhand.hub.tasks import load_offline, load_training, manipulate_offline_task, manipulate_task


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="hub TOML file (the rig; offline: its filter and trajectory)")
    parser.add_argument("--train", nargs="+", required=True, help="training set files (set_NN.npz)")
    parser.add_argument("--offline", action="store_true",
                        help="the papers' virtual environment on --test sets instead of the rig")
    parser.add_argument("--test", nargs="+", help="offline: test set files the virtual hand observes")
    parser.add_argument("--seed", type=int, default=0, help="offline: seed of the draws from the test sets")
    parser.add_argument("--method", default=None, help="location method (default: the config's)")
    parser.add_argument("--trajectory-csv", help="targets from a CSV column 'target' instead")
    parser.add_argument("--moves", type=int, default=None, help="only the first N moves of the trajectory")
    parser.add_argument("--class-values", choices=("nominal", "measured"), default="nominal",
                        help="online: each class at its nominal location (default, as the papers) or at the mean "
                             "true location of its training frames (sets recorded with the twin's or a truth "
                             "camera's truth)")
    parser.add_argument("--frames", type=int, default=None,
                        help="frames per decision (default: the config's [manipulate] frames)")
    parser.add_argument("--out", required=True, help="folder for results.json, trajectory.png and report.md")
    parser.add_argument("--no-figure", action="store_true", help="write results.json only")
    parser.add_argument("--no-record", action="store_true", help="do not record the run (DIR/run.mcap)")
    parser.add_argument("--port", help="servo port override (the twin's /dev/pts/N)")
    parser.add_argument("--protocol", type=int, choices=(1, 2))
    add_zenoh_arguments(parser)


def pin_counts(path: str | Path) -> list[int]:
    """The pin count of each sensor of a set file (an offline recording splits its frames so)."""
    return list(load_dataset(path).pin_counts)


def main(args: argparse.Namespace) -> int:
    cfg = load_hub_config(args.config)
    method = args.method or cfg.perception.method
    if args.moves is not None and args.moves < 1:
        raise UsageError(f"--moves must be at least 1, got {args.moves}")
    if args.frames is not None:
        if args.frames < 1:
            raise UsageError(f"--frames must be at least 1, got {args.frames}")
        cfg = dataclasses.replace(cfg, manipulate=dataclasses.replace(cfg.manipulate, frames=args.frames))
    if args.offline != bool(args.test):
        raise UsageError("--offline needs --test SETS..., and --test is only for --offline")
    if args.offline and args.class_values != "nominal":
        raise UsageError("--class-values is for online runs: offline, the virtual hand's classes are the test sets'")
    out = Path(args.out)
    record = None if args.no_record or not cfg.record.enabled else recording_path(out, "run")
    if args.offline:
        train, test = load_offline(args.train, args.test)
        out.mkdir(parents=True, exist_ok=True)
        with StopFlag() as stop:
            result = manipulate_offline_task(cfg, method, train, test, names=args.train, test_names=args.test,
                                             seed=args.seed, moves=args.moves, csv=args.trajectory_csv,
                                             stop=stop.is_set, record=record,
                                             pin_counts=pin_counts(args.test[0]) if record else None)
        redone = 0
    else:
        targets = make_targets(cfg, args.trajectory_csv)[:args.moves]
        train = load_training(cfg, [Path(p) for p in args.train], args.class_values)  # before the bus is opened
        gcfg = load_rig_gripper(cfg).with_overrides(port=args.port, protocol=args.protocol)
        conf = make_config(cfg.zenoh, ZenohOptions.from_args(args))
        out.mkdir(parents=True, exist_ok=True)
        with StopFlag() as stop, open_rig(cfg, conf, gcfg) as rig:
            result = manipulate_task(rig, method, train, targets, stop=stop.is_set, names=args.train,
                                     record=record, class_values=args.class_values)
        redone = rig.retries.count
    msg = f"{result['moves']} {result['mode']} moves"
    if redone:
        msg += f" ({redone} redone after transient faults, see the log)"
    if "mean_error" in result:
        msg += f", mean error {result['mean_error']:.2f} {result['units']}"
    wrote = write_run(result, out, figure=not args.no_figure)
    if record is not None and record.exists():
        wrote.append(record)
    print(f"manipulate: {msg}; wrote {', '.join(map(str, wrote))}")
    return 0
