"""``inhand-edge detect IMAGE... [--config FILE] [--json] [--sequence]``: find pins in images.

Runs the pin detector on each image, and tracks the pins against the reference (rest) pins
when the config names a ``reference_file``. Each image is taken on its own (its own window
search, tracking from the reference) unless ``--sequence`` says the images are consecutive
frames of one camera (tracked frame to frame, in the order given).

With ``--json`` it prints one JSON object, keyed by each path as given::

    {"frame1.png": {"pins": [[x, y], ...]}, ...}

in pixels (x right, y down, pixel centres at integers). Without a reference the pins are
the detected blobs in no particular order; with one they are in the reference's order and
each entry also has ``"seen": [true, ...]`` (false: not found, at its last position).
"""

from __future__ import annotations

import argparse
import json
import logging

import numpy as np

from inhand.edge.detect import PinDetector
from inhand.edge.detect_config import load_detection_config, read_image
from inhand.edge.track import PinTracker, load_reference

log = logging.getLogger(__name__)

__all__ = ["add_arguments", "detect_images", "main"]


def detect_images(
    paths: list[str], config_path: str | None = None, sequence: bool = False,
    counts: dict[str, int] | None = None,
) -> dict[str, dict]:
    """``{path: {"pins": [[x, y], ...], ...}}`` for image files ``paths`` (see the module doc).

    ``counts``, when given, receives the number of blobs detected in each image.
    """
    counts = {} if counts is None else counts
    cfg = load_detection_config(config_path)
    tracker = PinTracker(load_reference(cfg.reference_file), cfg.track) if cfg.reference_file else None
    detector = PinDetector(cfg.detect)
    out: dict[str, dict] = {}
    for path in paths:
        image = read_image(path)
        if not sequence:
            detector.reset()
        det = detector.detect(image)
        entry: dict[str, object] = {}
        if tracker is None:
            entry["pins"] = _rounded(det.centres)
        else:
            if not sequence:
                tracker.reset()
            res = tracker.update(det)
            entry["pins"] = _rounded(res.pins)
            entry["seen"] = [bool(s) for s in res.seen]
        out[path] = entry
        counts[path] = len(det)
        log.debug("%s: %d blobs, threshold %.1f, %d rejected", path, len(det),
                  det.stats.threshold, det.stats.rejected)
    return out


def _rounded(pins: np.ndarray) -> list[list[float]]:
    return [[round(float(x), 3), round(float(y), 3)] for x, y in np.asarray(pins, np.float64)]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("images", nargs="+", metavar="IMAGE", help="image files (PNG, JPEG, ...)")
    parser.add_argument("--config", metavar="FILE", default=None,
                        help="TOML with [detect], [track] and reference_file (or the agent's config)")
    parser.add_argument("--json", action="store_true", help="print one JSON object (see above)")
    parser.add_argument("--sequence", action="store_true",
                        help="the images are consecutive frames of one camera: track through them")


def main(args: argparse.Namespace) -> int:
    counts: dict[str, int] = {}
    result = detect_images(args.images, args.config, args.sequence, counts)
    if args.json:
        print(json.dumps(result))
        return 0
    for path, entry in result.items():
        if "seen" in entry:
            seen = sum(entry["seen"])
            print(f"{path}: {counts[path]} blobs, {seen}/{len(entry['seen'])} pins tracked")
        else:
            print(f"{path}: {counts[path]} pins")
    return 0
