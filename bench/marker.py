"""ArUco marker pose (the overhead truth camera): angle and centre error, and time, of
``inhand.edge.marker.find_markers`` beside OpenCV's own corners, on frames rendered for this run.

Frames: ``inhand.twin.marker_scene.render_marker`` (a 4X4_50 marker on its white end face,
supersampled and averaged down, so the true pose is exact) at random angles and positions,
over a grid of sizes (side 40..200 px), defocus (Gaussian sigma 0..2 px), sensor noise
(0..8 grey levels) and JPEG quality (none, 90, 70), with vignetting. The seed differs from
every seed the tests use. Each frame is measured by:

- ``ours``: ``find_markers`` (OpenCV's detection, each corner where two outline edges cross,
  each edge a line fitted to its sub-pixel edge points, the pose from all four corners);
- ``raw_top``: OpenCV's raw corners (``CORNER_REFINE_NONE``) and the top edge alone, the
  naive reading: the baseline;
- ``subpix_top`` / ``subpix_all``: OpenCV's ``CORNER_REFINE_SUBPIX`` corners, top edge alone /
  all four corners through ``pose_from_corners``.

Times: the mean per frame over all frames, one thread (``cv2.setNumThreads(1)``), the methods
interleaved frame by frame (clock: ``time.perf_counter``, this process).

    .venv/bin/python -m bench.marker [--per-condition 12] [--seed 7]

Prints a table per condition, then one JSON object on the last line.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import time

import cv2
import numpy as np

from inhand.edge.marker import _detector, find_markers, pose_from_corners, top_edge_angle
from inhand.twin.marker_scene import MarkerLook, MarkerView, render_marker

METHODS = ("ours", "subpix_all", "subpix_top", "raw_top")


def _angle_error(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def _opencv(img: np.ndarray, refine: bool) -> np.ndarray | None:
    corners, ids, _ = _detector("4X4_50", refine).detectMarkers(img)
    return None if ids is None or len(corners) == 0 else corners[0].reshape(4, 2).astype(np.float64)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--per-condition", type=int, default=12, help="frames per condition (default 12)")
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    rng = np.random.default_rng(args.seed)
    sizes, blurs, noises, jpegs = (40.0, 60.0, 100.0, 200.0), (0.0, 0.8, 2.0), (0.0, 3.0, 8.0), (0, 90, 70)
    conditions = list(itertools.product(sizes, blurs, noises, jpegs))
    errs: dict[tuple, dict[str, list[float]]] = {}
    cerr: dict[tuple, list[float]] = {}
    missed = {m: 0 for m in METHODS}
    times = {m: 0.0 for m in METHODS}
    frames = 0
    for cond in conditions:
        side, blur, noise, jpeg = cond
        look = MarkerLook(blur_sigma=blur, noise_sigma=noise, jpeg_quality=jpeg, vignetting=0.3)
        errs[cond] = {m: [] for m in METHODS}
        cerr[cond] = []
        for _ in range(args.per_condition):
            a = float(rng.uniform(-180, 180))
            c = (float(rng.uniform(150, 490)), float(rng.uniform(130, 350)))
            img = render_marker(MarkerView(c, a, side, look), rng)
            frames += 1
            t0 = time.perf_counter()
            ours = find_markers(img)
            t1 = time.perf_counter()
            raw = _opencv(img, False)
            t2 = time.perf_counter()
            sub = _opencv(img, True)
            t3 = time.perf_counter()
            times["ours"] += t1 - t0
            times["raw_top"] += t2 - t1
            times["subpix_top"] += t3 - t2
            times["subpix_all"] += t3 - t2
            got = {"ours": ours[0].angle_deg if ours else None,
                   "raw_top": top_edge_angle(raw) if raw is not None else None,
                   "subpix_top": top_edge_angle(sub) if sub is not None else None,
                   "subpix_all": pose_from_corners(sub)[1] if sub is not None else None}
            for m, v in got.items():
                if v is None:
                    missed[m] += 1
                else:
                    errs[cond][m].append(_angle_error(v, a))
            if ours:
                cerr[cond].append(math.dist(ours[0].centre_px, c))

    def stats(values: list[float]) -> dict[str, float]:
        v = np.asarray(values)
        return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "max": float(v.max())}

    print(f"{'side px':>7s} {'blur':>5s} {'noise':>5s} {'jpeg':>4s} | angle error, deg: median (max) per method"
          f" | centre px, ours")
    print(f"{'':25s} " + "  ".join(f"{m:>16s}" for m in METHODS))
    for cond in conditions:
        s = {m: stats(errs[cond][m]) for m in METHODS if errs[cond][m]}
        row = "  ".join(f"{s[m]['median']:8.4f} ({s[m]['max']:6.3f})" if m in s else f"{'-':>16s}" for m in METHODS)
        print(f"{cond[0]:7.0f} {cond[1]:5.1f} {cond[2]:5.1f} {cond[3]:4d}   {row}   {np.median(cerr[cond]):.4f}")
    overall = {m: stats([e for c in conditions for e in errs[c][m]]) for m in METHODS}
    sharp100 = [c for c in conditions if c[0] == 100.0 and c[1] == 0.0 and c[2] == 0.0 and c[3] == 0]
    webcam100 = [c for c in conditions if c[0] == 100.0 and c[1] <= 0.8 and c[2] <= 3.0 and c[3] in (0, 90)]
    ms = {m: 1e3 * times[m] / frames for m in ("ours", "raw_top", "subpix_top")}
    print()
    for m in METHODS:
        o = overall[m]
        print(f"{m:10s} all frames: median {o['median']:.4f} deg, p95 {o['p95']:.4f}, max {o['max']:.3f}; "
              f"missed {missed[m]} of {frames}; median / raw_top's: {o['median'] / overall['raw_top']['median']:.3f}")
    print(f"time per frame: ours {ms['ours']:.2f} ms, OpenCV raw {ms['raw_top']:.2f} ms, "
          f"subpix {ms['subpix_top']:.2f} ms; ours / raw {ms['ours'] / ms['raw_top']:.2f}")
    s100 = stats([e for c in sharp100 for e in errs[c]["ours"]])
    w100 = stats([e for c in webcam100 for e in errs[c]["ours"]])
    print(f"sharp 100 px marker, ours: median {s100['median']:.4f} deg, max {s100['max']:.4f} deg; "
          f"webcam-like 100 px (blur <= 0.8, noise <= 3, JPEG 90 or none): max {w100['max']:.4f} deg")
    summary = {
        "frames": frames, "per_condition": args.per_condition, "seed": args.seed,
        "angle_deg": {m: {k: round(v, 5) for k, v in overall[m].items()} for m in METHODS},
        "missed": missed,
        "ratio_median_to_raw_top": {m: round(overall[m]["median"] / overall["raw_top"]["median"], 4) for m in METHODS},
        "sharp_100px_ours_deg": {k: round(v, 5) for k, v in s100.items()},
        "webcam_100px_ours_deg": {k: round(v, 5) for k, v in w100.items()},
        "centre_px_ours_median": round(float(np.median([e for c in conditions for e in cerr[c]])), 5),
        "ms_per_frame": {k: round(v, 3) for k, v in ms.items()},
        "goal_sharp_100px_under_0.1deg": s100["max"] < 0.1,
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
