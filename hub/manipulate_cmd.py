"""``inhand-hub manipulate --config HUB.toml --train SETS... --out DIR``: by touch alone.

Trains the configured (or ``--method``) location method on the given training sets, grasps,
and follows the configured trajectory (or ``--trajectory-csv``'s) by touch alone
(:func:`inhand.hub.tasks.manipulate_task`), then writes ``DIR/results.json``, the same fields as
the daemon's manipulate job (docs/results.md).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from inhand.common.atomic import write_text_atomic
from inhand.common.errors import UsageError
from inhand.common.session import StopFlag, ZenohOptions, add_zenoh_arguments, make_config
from inhand.hub.config import load_hub_config, load_rig_gripper
from inhand.hub.manipulation.online import make_targets
from inhand.hub.rig import open_rig
from inhand.hub.tasks import load_training, manipulate_task


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="hub TOML file")
    parser.add_argument("--train", nargs="+", required=True, help="training set files (set_NN.npz)")
    parser.add_argument("--method", default=None, help="location method (default: the config's)")
    parser.add_argument("--trajectory-csv", help="targets from a CSV column 'target' instead")
    parser.add_argument("--moves", type=int, default=None, help="only the first N moves of the trajectory")
    parser.add_argument("--out", required=True, help="folder for results.json")
    parser.add_argument("--port", help="servo port override (the twin's /dev/pts/N)")
    parser.add_argument("--protocol", type=int, choices=(1, 2))
    add_zenoh_arguments(parser)


def main(args: argparse.Namespace) -> int:
    cfg = load_hub_config(args.config)
    method = args.method or cfg.perception.method
    targets = make_targets(cfg, args.trajectory_csv)
    if args.moves is not None:
        if args.moves < 1:
            raise UsageError(f"--moves must be at least 1, got {args.moves}")
        targets = targets[:args.moves]
    train = load_training(cfg, [Path(p) for p in args.train])  # before the bus is opened
    gcfg = load_rig_gripper(cfg).with_overrides(port=args.port, protocol=args.protocol)
    conf = make_config(cfg.zenoh, ZenohOptions.from_args(args))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with StopFlag() as stop, open_rig(cfg, conf, gcfg) as rig:
        result = manipulate_task(rig, method, train, targets, stop=stop.is_set, names=args.train)
    write_text_atomic(out / "results.json", json.dumps(result, indent=2) + "\n")
    msg = f"{result['moves']} moves"
    if rig.retries.count:
        msg += f" ({rig.retries.count} redone after transient faults, see the log)"
    if "mean_error" in result:
        msg += f", mean error {result['mean_error']:.2f} {result['units']}"
    print(f"manipulate: {msg}; wrote {out / 'results.json'}")
    return 0
