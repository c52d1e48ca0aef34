"""``inhand-edge marker IMAGE... [--dictionary 4X4_50] [--json]``: ArUco markers in images.

For each image: every marker of the dictionary, its centre and the direction of its x axis
(parallel to its top edge, from the top-left toward the top-right corner), counter-clockwise on
screen, in (-180, 180] degrees (:mod:`inhand.edge.marker`). With ``--json`` it prints one JSON
object, keyed by each path as given::

    {"end-face.png": [{"id": 7, "centre_px": [x, y], "angle_deg": 12.3456}], "empty.png": []}

in pixels (x right, y down, pixel centres at integers). An image with no marker gives an empty
list; one that cannot be read is named on stderr, left out, and the exit status is 2 once the
others are done.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

from inhand.common.errors import UsageError
from inhand.edge.detect_config import ImageError, read_image
from inhand.edge.marker import dictionary, find_markers

log = logging.getLogger(__name__)

__all__ = ["add_arguments", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("images", nargs="+", metavar="IMAGE", help="image files (PNG, JPEG, ...)")
    parser.add_argument("--dictionary", default="4X4_50", metavar="NAME",
                        help="ArUco dictionary (default 4X4_50; e.g. 5X5_100, 6X6_250, ARUCO_ORIGINAL)")
    parser.add_argument("--json", action="store_true", help="print one JSON object (see above)")


def main(args: argparse.Namespace) -> int:
    try:
        dictionary(args.dictionary)
    except ValueError as exc:
        raise UsageError(f"--dictionary: {exc}") from None
    out: dict[str, list[dict[str, object]]] = {}
    bad = 0
    for path in args.images:
        try:
            image = read_image(path)
        except ImageError as exc:
            print(f"inhand-edge marker: {exc}", file=sys.stderr)
            bad += 1
            continue
        found = find_markers(image, args.dictionary)
        out[path] = [m.as_dict() for m in found]
        if not args.json:
            if not found:
                print(f"{path}: no marker")
            for m in found:
                print(f"{path}: marker {m.id} at ({m.centre_px[0]:.3f}, {m.centre_px[1]:.3f}) px, "
                      f"angle {m.angle_deg:.4f} deg, side {m.side_px:.1f} px")
    if args.json:
        print(json.dumps(out))
    if bad:
        print(f"inhand-edge marker: {bad} of {len(args.images)} image(s) could not be read", file=sys.stderr)
        return 2
    return 0

