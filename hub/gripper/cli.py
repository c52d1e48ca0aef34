"""Bring up and drive a gripper on its servo bus, one action per run.

    inhand-hub gripper --config deploy/rigs/m2/gripper.toml ping
    inhand-hub gripper --config deploy/rigs/m2/gripper.toml calibrate   # object in the hand
    inhand-hub gripper --config deploy/rigs/m2/gripper.toml grasp
    inhand-hub gripper --config deploy/rigs/m2/gripper.toml step 5      # + = down (M2) / positive (GR2)
    inhand-hub gripper --config deploy/rigs/m2/gripper.toml status --json
    inhand-hub gripper --config deploy/rigs/m2/gripper.toml home
    inhand-hub gripper --config deploy/rigs/m2/gripper.toml release
    inhand-hub gripper --config deploy/rigs/m2/gripper.toml measure --truth /etc/inhand/hub.toml

``--port`` overrides the config's serial port (the twin prints its /dev/pts/N: pass that),
``--protocol`` the firmware protocol, ``--calibration`` the calibration file, ``--exit-policy``
what happens to the torque when the program ends ("hold" or "release"), also on SIGTERM.

``grasp`` saves the start pose into the calibration file, so later runs (``step``, ``home``,
``status``) continue from it while the servos keep their torque on. ``ping`` talks to the bus
directly (no calibration needed) and reports each servo's model, firmware, baud rate, Return
Delay Time and hardware status. ``measure`` finds the hand's class map on the hand itself (the
M2's step that rolls the object ``--per-class`` mm, the GR2's range of orientations), bounded
by the servos' own limits rather than the configured range, and saves it with those limits
(:mod:`inhand.hub.gripper.measure`); it reads the object's pose from the truth of the hub config
given with ``--truth`` (a truth camera, or the twin), or, for the M2 without one, asks for a
ruler reading. Exit status: 0 done, 1 a servo missing (ping), 2 an error,
128 + signal when stopped by SIGTERM/SIGINT (after the exit policy was applied).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from inhand.common.errors import UsageError
from inhand.common.session import StopFlag, ZenohOptions, add_zenoh_arguments, make_config, open_session
from inhand.hub.dynamixel.bus import ServoBus
from inhand.hub.dynamixel.control_table import baud_from_register
from inhand.hub.dynamixel.errors import ServoError, ServoHardwareError
from inhand.hub.gripper import make_gripper
from inhand.hub.gripper.base import (
    GripperConfig,
    GripperInterrupted,
    GripperState,
    load_gripper_config,
)
from inhand.hub.gripper.calibrate import calibrate
from inhand.hub.gripper.calibration import (
    Calibration,
    calibration_path,
    load_calibration,
    save_calibration,
)
from inhand.hub.gripper.driver import ServoGripper
from inhand.hub.gripper.hand import get_hand
from inhand.hub.gripper.measure import ReadPose, measure

log = logging.getLogger(__name__)

FIRST_TRUTH_S = 5.0  # s: measure waits this long for the truth source's first reading
ACTIONS = ("ping", "status", "calibrate", "measure", "grasp", "step", "home", "release")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="gripper TOML, e.g. deploy/rigs/m2/gripper.toml")
    parser.add_argument("--port", help="serial port, overrides bus.port (e.g. /dev/ttyUSB0 or the twin's /dev/pts/N)")
    parser.add_argument("--protocol", type=int, choices=(1, 2), help="firmware protocol, overrides bus.protocol")
    parser.add_argument("--calibration", help="calibration file (default: the config's, else the state folder)")
    parser.add_argument("--exit-policy", choices=("hold", "release"), help="overrides safety.exit_policy")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")
    # --json also after the action; SUPPRESS keeps a subparser from resetting the main value
    late = argparse.ArgumentParser(add_help=False)
    late.add_argument("--json", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    for name, text in (
        ("ping", "find the servos; model, firmware, baud, return delay, hardware status"),
        ("status", "positions, loads, class position, errors"),
        ("calibrate", "find limits, directions and the grasp pose (object in the hand); save"),
        ("measure", "find the class map on the hand (M2 step, GR2 range) within the servos' own limits; save"),
        ("grasp", "close on the object until contact; save the start pose"),
        ("step", "move N classes (split into moves of at most motion.max_steps_per_move)"),
        ("home", "back to the start pose"),
        ("release", "open the hand"),
    ):
        p = sub.add_parser(name, help=text, parents=[late])
        if name == "step":
            p.add_argument("n", type=int, metavar="N")
        if name == "measure":
            p.add_argument("--truth", metavar="HUB.toml",
                           help="read the object's pose from this hub config's truth ([truth]: a truth camera, or "
                                "the twin's world) over its Zenoh section (and the options below)")
            p.add_argument("--per-class", type=float, default=0.5, metavar="MM",
                           help="M2: the roll per class to set the step for (default 0.5 mm, seed 000)")
            p.add_argument("--trial", type=int, default=10, metavar="N",
                           help="M2: classes rolled with the present step to measure it (default 10)")
            add_zenoh_arguments(p)


def _calibration_path(args: argparse.Namespace, cfg: GripperConfig) -> Path:
    return calibration_path(cfg, args.calibration)


def _print_state(state: GripperState, args: argparse.Namespace, **extra: object) -> None:
    if args.json:
        print(json.dumps({"action": args.action, **extra, "state": state.as_dict()}))
        return
    where = "not grasped" if state.class_position is None else (
        f"class {state.class_position:.2f} of 0..{state.n_classes - 1}"
        + ("" if state.measured_class is None else f" (measured {state.measured_class:.2f})"))
    print(f"{state.hand}: {where}{', FAULTED' if state.faulted else ''}")
    for role, s in state.servos.items():
        if s.error:
            print(f"  servo {s.id} {role}: {s.error}")
            continue
        print(f"  servo {s.id} {role}: {s.position} ticks (goal {s.goal}, a = {s.norm:.4f}), load {s.load:+.3f}, "
              f"torque {'on' if s.torque_on else 'off'}{', moving' if s.moving else ''}")
    for e in state.errors:
        print(f"  ! {e}")
    for k, v in extra.items():
        print(f"  {k}: {v}")


def _ping(cfg: GripperConfig, args: argparse.Namespace) -> int:
    found = {}
    with ServoBus(cfg.bus) as bus:
        for role, s in cfg.servos.items():
            info: dict[str, object] = {"id": s.id}
            try:
                info["model"] = bus.ping(s.id)
                info["firmware"] = bus.read(s.id, "Firmware Version")
                info["baudrate"] = baud_from_register(cfg.bus.protocol, bus.read(s.id, "Baud Rate"))
                info["return_delay_us"] = 2 * bus.read(s.id, "Return Delay Time")
                info["hardware"] = str(bus.hardware_error(s.id))
            except ServoHardwareError as exc:
                info["hardware"] = str(exc)
            except ServoError as exc:
                info["error"] = str(exc)
            found[role] = info
    missing = [r for r, i in found.items() if "error" in i]
    if args.json:
        print(json.dumps({"action": "ping", "port": cfg.bus.port, "protocol": cfg.bus.protocol, "servos": found}))
    else:
        for role, i in found.items():
            if "error" in i:
                print(f"servo {i['id']} {role}: NOT FOUND: {i['error']}")
                continue
            hint = "" if i.get("return_delay_us") in (0, None) else "  (set Return Delay Time to 0)"
            print(f"servo {i['id']} {role}: model {i.get('model')}, firmware {i.get('firmware')}, "
                  f"{i.get('baudrate')} bps, return delay {i.get('return_delay_us')} us{hint}; {i.get('hardware')}")
    return 1 if missing else 0


def _run(gripper: ServoGripper, args: argparse.Namespace, path: Path) -> int:
    action = args.action
    if action == "status":
        _print_state(gripper.state(), args)
    elif action == "calibrate":
        cal = calibrate(gripper)
        save_calibration(cal, path)
        _print_state(gripper.state(), args, calibration=str(path))
    elif action == "measure":
        with _pose_reader(args, gripper.config) as read_pose:
            cal, report = measure(gripper, read_pose, per_class=args.per_class, trial=args.trial,
                                  by_hand=not args.truth)
        save_calibration(cal, path)
        _print_state(gripper.state(), args, calibration=str(path), measured=report)
    elif action == "grasp":
        gripper.grasp()
        save_calibration(gripper.calibration.with_grasp(gripper.start_pose()), path)
        _print_state(gripper.state(), args, calibration=str(path))
    elif action == "step":
        bound = gripper.config.motion.max_steps_per_move
        left = args.n
        while left:
            chunk = max(-bound, min(bound, left))
            gripper.step(chunk)
            gripper.feed()
            left -= chunk
        _print_state(gripper.state(), args)
    elif action == "home":
        _print_state(gripper.home(), args)
    elif action == "release":
        _print_state(gripper.release(), args)
    else:  # argparse keeps this out
        raise UsageError(f"unknown action {action!r}; one of {', '.join(ACTIONS)}")
    return 0


@contextlib.contextmanager
def _pose_reader(args: argparse.Namespace, gcfg: GripperConfig) -> Iterator[ReadPose]:
    """The object's pose from ``--truth``'s hub config, else (a person at a terminal) a ruler."""
    if not args.truth:
        if not sys.stdin.isatty():
            raise UsageError("measure needs --truth HUB.toml (a truth camera, or the twin) or a person at a "
                             "terminal to read a ruler")

        def ask() -> float | None:
            text = input(f"{gcfg.hand}: the object's position on a ruler along its path ({get_hand(gcfg.hand).units}), "
                         "then Enter: ").strip()
            try:
                return float(text)
            except ValueError:
                return None

        yield ask
        return
    from inhand.hub.config import load_hub_config
    from inhand.hub.truth import open_truth

    cfg = load_hub_config(args.truth)
    if cfg.rig.hand != gcfg.hand:
        raise UsageError(f"--truth {args.truth} is the {cfg.rig.hand}'s hub config, this is the {gcfg.hand}")
    t = cfg.truth
    # this process owns the rig while it measures (the daemon is stopped): as collect does, it is
    # the hub on the network, and the truth camera connects to it
    with open_session(make_config(cfg.zenoh, ZenohOptions.from_args(args))) as session:
        truth, exact = open_truth(session, cfg.rig.name, t.source, t.camera, t.wait_s)
        try:
            deadline = time.monotonic() + FIRST_TRUTH_S  # the subscription's first sample
            while truth.latest() is None:
                if time.monotonic() > deadline:
                    raise UsageError(f"--truth {args.truth}: no {t.source} truth arrived within {FIRST_TRUTH_S:g} s "
                                     "(is the truth camera, or the twin, running and on this network?)")
                time.sleep(0.05)
            yield truth.settled_pose
        finally:
            truth.close()
            if exact is not None:
                exact.close()


def main(args: argparse.Namespace) -> int:
    cfg = load_gripper_config(args.config).with_overrides(
        port=args.port, protocol=args.protocol, exit_policy=args.exit_policy)
    if args.action == "ping":
        return _ping(cfg, args)
    path = _calibration_path(args, cfg)
    cal: Calibration | None = None
    if path.is_file() and args.action != "calibrate":
        cal = load_calibration(path)
        log.info("calibration from %s", path)
    if args.action == "measure" and cal is None:
        raise UsageError(f"measure starts from the hand's calibration ({path} not found): run "
                         "`inhand-hub gripper ... calibrate` first")
    with StopFlag() as stop:
        gripper = make_gripper(cfg, cal, stop=stop)
        try:
            with gripper:
                rc = _run(gripper, args, path)
        except GripperInterrupted as exc:
            print(f"inhand-hub gripper: {exc}; exit policy {cfg.safety.exit_policy!r} applied", file=sys.stderr)
            return 128 + (stop.signal or 15)
        if stop.is_set():
            return 128 + (stop.signal or 15)
    return rc


if __name__ == "__main__":
    from inhand.common.cli import Command, run

    raise SystemExit(run("inhand-hub", "gripper bring-up", [Command("gripper", "inhand.hub.gripper.cli", "gripper")],
                         ["gripper", *sys.argv[1:]]))
