"""``inhand-hub``: the desktop hub, its tools, and the digital twin."""

from __future__ import annotations

from collections.abc import Sequence

from inhand.common.cli import Command, run

COMMANDS = [
    Command("monitor", "inhand.hub.monitor", "per-sensor rate, latency, drops and bad messages"),
    Command("view", "inhand.hub.view.view_cmd",
            "a live web page of a rig: pins, belief, job, servos (read-only, loopback by default)"),
    Command("twin", "inhand.twin.run", "run the digital twin: emulated servo bus + simulated world"),
    Command("collect", "inhand.hub.collect_cmd", "training runs: step through the classes, K frames per sensor each"),
    Command("manipulate", "inhand.hub.manipulate_cmd", "move the object along a trajectory by touch alone"),
    Command("demo", "inhand.experiments.demo", "the main job: run the largest end-to-end path on the twin"),
    Command("experiment", "inhand.experiments.cli",
            "one of the papers' experiments on the twin: results.json, tables, figures"),
    Command("import-images", "inhand.hub.import_images",
            "build a dataset from recorded sensor images and a labels CSV"),
    Command("synth", "inhand.twin.synth", "training/test sets from the digital twin, in-process (fast path)"),
    Command("validate", "inhand.hub.validate_cmd", "Monte Carlo validation of location methods, report and figures"),
    Command("replay", "inhand.hub.recording.replay_cmd",
            "re-run a recorded manipulation's perception and filter on its MCAP file"),
    Command("export", "inhand.hub.export_cmd", "export dataset files (--mat: MATLAB)"),
    Command("run", "inhand.hub.daemon", "the hub daemon: owns the servos and sensors, runs jobs asked over Zenoh"),
    Command("job", "inhand.hub.client", "ask the hub daemon to collect, validate, manipulate; status, cancel, watch"),
    Command("gripper", "inhand.hub.gripper.cli",
            "gripper bring-up: ping, status, calibrate, grasp, step N, home, release"),
]


def main(argv: Sequence[str] | None = None) -> int:
    return run("inhand-hub", __doc__ or "", COMMANDS, argv)


if __name__ == "__main__":
    raise SystemExit(main())
