"""``inhand-edge show IMAGE [--config FILE] [--out FILE]``: draw the pins found in an image.

Detected pins are drawn as green circles; with a reference in the config, every tracked pin
is drawn with a line from its reference (rest) position to where it is now (displacement,
magnified by ``--scale``), and pins not found in this image in red at their last position.
The window the detector searched is outlined in blue.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import cv2
import numpy as np

from inhand.edge.detect import PinDetector
from inhand.edge.detect_config import ImageError, load_detection_config, read_image
from inhand.edge.track import PinTracker, load_reference

log = logging.getLogger(__name__)

__all__ = ["add_arguments", "draw_pins", "main"]


def draw_pins(
    image: np.ndarray,
    pins: np.ndarray,
    *,
    seen: np.ndarray | None = None,
    reference: np.ndarray | None = None,
    scale: float = 1.0,
    roi: tuple[float, float, float] | None = None,
) -> np.ndarray:
    """A BGR copy of ``image`` with ``pins`` (N, 2) px drawn.

    ``seen`` (N,) bool: unseen pins in red; ``reference`` (N, 2) px: a line from each
    reference position along the displacement times ``scale``; ``roi`` (cx, cy, r) px.
    Sub-pixel positions are drawn with OpenCV's fixed-point shift.
    """
    out = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    sh = 4
    k = float(1 << sh)
    radius = max(2, int(round(min(out.shape[:2]) / 120)))
    if roi is not None:
        cx, cy, r = roi
        cv2.circle(out, (int(cx * k), int(cy * k)), int(r * k), (255, 128, 0), 1, cv2.LINE_AA, sh)
    pts = np.asarray(pins, np.float64).reshape(-1, 2)
    ok = np.ones(len(pts), bool) if seen is None else np.asarray(seen, bool)
    if reference is not None:
        ref = np.asarray(reference, np.float64).reshape(-1, 2)
        tips = ref + (pts - ref) * scale
        for (x0, y0), (x1, y1), s in zip(ref, tips, ok, strict=True):
            if s:
                cv2.line(out, (int(x0 * k), int(y0 * k)), (int(x1 * k), int(y1 * k)), (0, 255, 255), 1, cv2.LINE_AA, sh)
    for (x, y), s in zip(pts, ok, strict=True):
        colour = (0, 255, 0) if s else (0, 0, 255)
        cv2.circle(out, (int(x * k), int(y * k)), int(radius * k), colour, 1, cv2.LINE_AA, sh)
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("image", metavar="IMAGE", help="an image file (PNG, JPEG, ...)")
    parser.add_argument("--config", metavar="FILE", default=None,
                        help="TOML with [detect], [track] and reference_file (or the agent's config)")
    parser.add_argument("--out", metavar="FILE", default=None,
                        help="where to write the drawing (default: IMAGE's name + '_pins.png' here)")
    parser.add_argument("--scale", type=float, default=1.0, metavar="K",
                        help="magnify drawn displacements K times (default 1)")


def main(args: argparse.Namespace) -> int:
    cfg = load_detection_config(args.config)
    image = read_image(args.image)
    detector = PinDetector(cfg.detect)
    det = detector.detect(image)
    w = det.stats.window
    roi = None if w is None else (w.cx, w.cy, w.r)
    if cfg.reference_file:
        ref = load_reference(cfg.reference_file)
        res = PinTracker(ref, cfg.track).update(det)
        drawing = draw_pins(image, res.pins, seen=res.seen, reference=ref, scale=args.scale, roi=roi)
        summary = f"{res.matched}/{len(ref)} pins tracked, {len(det)} detected"
    else:
        drawing = draw_pins(image, det.centres, roi=roi)
        summary = f"{len(det)} pins detected"
    out = Path(args.out) if args.out else Path(Path(args.image).stem + "_pins.png")
    if not cv2.imwrite(str(out), drawing):
        raise ImageError(f"{out}: cannot write the drawing (does the folder exist? is the suffix an image type?)")
    print(f"{out}: {summary}")
    return 0
