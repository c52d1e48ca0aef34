"""``inhand-edge``: the programs that run on each sensor's Raspberry Pi."""

from __future__ import annotations

from collections.abc import Sequence

from inhand.common.cli import Command, run

COMMANDS = [
    Command("fake", "inhand.edge.fake", "publish plausible moving PinFrames (tests and bring-up)"),
    Command("run", "inhand.edge.agent", "the edge agent: capture, detect, track, publish pins over Zenoh"),
    Command("calibrate", "inhand.edge.calibrate", "take the reference (rest) pins: median over N frames"),
    Command("capture", "inhand.edge.capture", "save raw frames from the live source (for autotune, show, detect)"),
    Command("detect", "inhand.edge.detect_cmd", "find (and track) the pins in image files; --json for machines"),
    Command("show", "inhand.edge.show_cmd", "draw the pins and their displacements found in an image"),
    Command("marker", "inhand.edge.marker_cmd", "ArUco markers in images: centre and angle of each (ground truth)"),
    Command("truth", "inhand.edge.truth_agent", "the truth agent: an overhead camera's marker -> the object's pose"),
    Command("autotune", "inhand.edge.autotune", "search detection settings on rest frames of known pin count"),
]


def main(argv: Sequence[str] | None = None) -> int:
    return run("inhand-edge", __doc__ or "", COMMANDS, argv)


if __name__ == "__main__":
    raise SystemExit(main())
