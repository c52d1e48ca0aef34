"""Pin tracking on the 331-pin TacTip's real taps: how many pins each way of tracking matches a
frame, by tap depth, and what the detector's blobs look like.

A seeded random sample of ``train/`` (``--frames``, seed ``--seed``); detection with
``[detect] min_area_ratio`` ``--min-area-ratio`` (default: the detector's own, 0.25); the
reference: the import's (:func:`inhand.edge.track_free.reference_from_taps` on the sample).
Each frame is tracked by

- ``reference``: :class:`inhand.edge.track.PinTracker` from the reference, each frame on its own;
- ``chain``: the import's ``--tracking chain`` (``inhand.hub.import_images.track_frames``);
- ``aligned``: the import's ``--tracking aligned`` (:mod:`inhand.edge.track_free`);
- ``auto``: the import's default ``--tracking auto`` (the chain, then the frames it did not see
  in full aligned and tracked from their parents);
- ``blobs``: not a tracking: the blobs found per frame over the pins (at most 1), the most any
  tracking could see.

"Seen" is a pin matched to some blob: whether it is the right pin is not known on real frames
(tests/edge/test_track_free.py checks identities on seeded lattices). Blobs: the count per
frame, and with the ratio off, the blobs smaller than 0.3 of their frame's median area and how
far they lie from the array's centre beside the outermost pins.

    .venv/bin/python -m bench.track_real [--frames 300] [--seed 3] [--min-area-ratio 0.25]

Prints a table, then one JSON object on the last line. Time per frame of each (clock:
``time.perf_counter``, this process).
"""

from __future__ import annotations

import argparse
import csv
import json
import time

import cv2
import numpy as np

from bench.real_data import _data
from inhand.edge.detect import DetectParams, PinDetector
from inhand.edge.track import PinTracker
from inhand.edge.track_free import reference_from_taps
from inhand.hub.import_images import track_frames

BANDS = ((0.5, 1.5), (1.5, 3.0), (3.0, 4.5), (4.5, 6.1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--min-area-ratio", type=float, default=DetectParams().min_area_ratio)
    args = ap.parse_args()
    split = _data() / "tactip-331-franka" / "train"
    with open(split / "targets.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    pick = np.random.default_rng(args.seed).choice(len(rows), args.frames, replace=False)
    images = [cv2.imread(str(split / "images" / rows[i]["sensor_image"]), cv2.IMREAD_UNCHANGED) for i in pick]
    depth = np.array([float(rows[i]["pose_z"]) for i in pick])
    raw = [PinDetector(DetectParams(min_area_ratio=0.0)).detect(im) for im in images]
    small_r, small_a, outer_r = [], [], []
    for d in raw:  # with the ratio off: blobs far smaller than their frame's pins
        c, a = np.asarray(d.centres, np.float64), np.asarray(d.areas, np.float64)
        r = np.hypot(*(c - np.median(c, axis=0)).T)
        small = a < 0.3 * np.median(a)
        small_r += list(r[small])
        small_a += list(a[small])
        outer_r.append(float(np.percentile(r[~small], 99.5)))
    det = PinDetector(DetectParams(min_area_ratio=args.min_area_ratio))
    blobs = [np.asarray(det.detect(im).centres, np.float64) for im in images]
    t0 = time.perf_counter()
    ref = reference_from_taps(blobs)
    ref_s = time.perf_counter() - t0
    seen: dict[str, np.ndarray] = {}
    ms: dict[str, float] = {}
    t0 = time.perf_counter()
    seen["reference"] = np.array([PinTracker(ref).update(c).seen.mean() for c in blobs])
    ms["reference"] = 1e3 * (time.perf_counter() - t0) / len(blobs)
    for mode in ("chain", "aligned", "auto"):
        t0 = time.perf_counter()
        seen[mode] = track_frames(blobs, ref, mode)[1].mean(axis=1)  # type: ignore[arg-type]
        ms[mode] = 1e3 * (time.perf_counter() - t0) / len(blobs)
    counts = np.array([len(b) for b in blobs])
    seen["blobs"] = np.minimum(counts, len(ref)) / len(ref)
    ms["blobs"] = 0.0
    raw_counts = np.array([len(d) for d in raw])
    print(f"{args.frames} frames; blobs a frame, ratio off: median {np.median(raw_counts):.0f} (max "
          f"{raw_counts.max()}); with min_area_ratio {args.min_area_ratio:g}: median {np.median(counts):.0f} "
          f"(max {counts.max()}); reference {len(ref)} pins ({ref_s:.1f} s)")
    if small_a:
        print(f"blobs under 0.3 of their frame's median area: {len(small_a)}, {np.min(small_a):.0f}-"
              f"{np.max(small_a):.0f} px2, {np.min(small_r):.0f}-{np.max(small_r):.0f} px from the centre; "
              f"the outermost pins at {np.median(outer_r):.0f} px")
    print(f"{'tracking':10s} {'all':>7s} " + " ".join(f"{lo:g}-{hi:g} mm".rjust(11) for lo, hi in BANDS) + "  ms/frame")
    for mode, s in seen.items():
        print(f"{mode:10s} {100 * s.mean():6.2f}% " + " ".join(
            f"{100 * s[(depth >= lo) & (depth < hi)].mean():10.2f}%" for lo, hi in BANDS) + f"  {ms[mode]:8.1f}")
    print(json.dumps({
        "frames": args.frames, "seed": args.seed, "min_area_ratio": args.min_area_ratio,
        "blobs_median_ratio_off": float(np.median(raw_counts)), "blobs_median": float(np.median(counts)),
        "reference_pins": int(len(ref)), "reference_s": round(ref_s, 2),
        "seen": {m: round(float(s.mean()), 4) for m, s in seen.items()},
        "seen_by_depth": {m: {f"{lo:g}-{hi:g}": round(float(s[(depth >= lo) & (depth < hi)].mean()), 4)
                              for lo, hi in BANDS} for m, s in seen.items()},
        "ms_per_frame": {m: round(v, 2) for m, v in ms.items()},
        "small_blobs_area_px2": [float(np.min(small_a)), float(np.max(small_a))] if small_a else None,
    }))


if __name__ == "__main__":
    main()
