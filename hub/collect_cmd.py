"""``inhand-hub collect --config HUB.toml --sets N --out DIR [--resume]``: training runs.

Grasps the object and collects N training sets (:func:`inhand.hub.tasks.collect_task`; what a
set holds: :mod:`inhand.hub.collect`). ``--resume`` keeps every set already on disk that
verifies and collects the rest. The run is recorded in ``DIR/collect.mcap`` (a resumed run:
``collect-2.mcap``, ...; docs/recording.md); ``--no-record``: not.

Example (on the twin, see ``inhand-hub twin``)::

    inhand-hub collect --config deploy/rigs/m2/hub.toml --port /dev/pts/5 --sets 2 --out out/m2
"""

from __future__ import annotations

import argparse
from pathlib import Path

from inhand.common.session import StopFlag, ZenohOptions, add_zenoh_arguments, make_config
from inhand.hub.collect import CollectError
from inhand.hub.config import load_hub_config, load_rig_gripper
from inhand.hub.recording.recorder import recording_path
from inhand.hub.rig import open_rig
from inhand.hub.tasks import collect_task


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="hub TOML file, e.g. deploy/rigs/m2/hub.toml")
    parser.add_argument("--sets", type=int, default=1, help="training sets to collect (1..10 in the papers)")
    parser.add_argument("--out", required=True, help="folder for set_NN.npz files")
    parser.add_argument("--resume", action="store_true", help="keep complete sets already in --out")
    parser.add_argument("--no-record", action="store_true", help="do not record the run (DIR/collect.mcap)")
    parser.add_argument("--port", help="servo port (overrides the gripper file), e.g. the twin's /dev/pts/N")
    parser.add_argument("--protocol", type=int, choices=(1, 2), help="Dynamixel protocol override")
    add_zenoh_arguments(parser)


def main(args: argparse.Namespace) -> int:
    if not 1 <= args.sets <= 100:
        raise CollectError(f"--sets must be 1..100, got {args.sets}")
    cfg = load_hub_config(args.config)
    gcfg = load_rig_gripper(cfg).with_overrides(port=args.port, protocol=args.protocol)
    conf = make_config(cfg.zenoh, ZenohOptions.from_args(args))
    with StopFlag() as stop, open_rig(cfg, conf, gcfg) as ctx:
        out = Path(args.out)
        record = None if args.no_record or not cfg.record.enabled else recording_path(out, "collect")
        files = collect_task(ctx, out, args.sets, resume=args.resume, stop=stop, record=record)
    redone = f" ({ctx.retries.count} step(s) redone after transient faults, see the log)" if ctx.retries.count else ""
    print(f"collected {len(files)} set(s) in {args.out}{redone}")
    return 0
