"""Pin detection + tracking time per frame and accuracy, beside the papers' pipeline.

Frames: the twin's TacTip (fisheye dome, ``inhand.twin.optics``) rendered by
``inhand.twin.render.FrameRenderer`` through a training-run-like sequence (rest, a press ramped in,
then the contact rolled across 40 locations, 3 frames each), at 640x480 with 127 and with
331 pins and at 320x240 with 127 pins, bright surround and LED glints on. Rendering is not
timed. Each pipeline runs on the same frames, one thread (``cv2.setNumThreads(1)``), its
repeats interleaved with the other's so both see the same machine load; a figure is the
best of the repeats of the mean per-frame time (clock: ``time.perf_counter``, this process).
What a camera needs once (our window search, masks, the tracker's smoothing matrix) is
built before the timed frames and reported apart as ``ours_setup_ms``.

- ours: ``inhand.edge.detect.PinDetector`` (defaults) + ``inhand.edge.track.PinTracker`` against the
  reference taken by ``reference_from_frames`` on 5 rest frames;
- baseline: ``inhand.experiments.baseline_detector`` (Gaussian blur, one global threshold, contours, moment
  centres, nearest-neighbour matching to the previous frame within 20 px, not one-to-one);
  its threshold is the best on the first rest frame, chosen against the ground truth (as
  generous to it as can be), and its reference is its own detection of that frame. Timed
  also with the frame cropped to the window's bounding box first (``baseline_cropped``),
  as the public TacTip code's fixed ``crop`` does (same detections inside the window).

Accuracy, against the renderer's ground truth: detection recall, precision and centre error
(median, 95th percentile; blobs matched one-to-one within 1.5 px), and tracking: the share of
pin-frames reported at their true pin (within 0.5 px: "right"), at another pin's or a
wrong blob ("wrong": identity lost), or not seen.

Then the unkind table (``bench.edge_unkind``): the same detector on seeded camera variations
it was not tuned on (``inhand.twin.render_vary``: pin size and shape, defocus, vignetting and
exposure, bright surround and glints, sensor noise, JPEG, small pins, a square layout, all at
once), per row recall, precision, median and p95 centre error and the time ratio ours /
papers'; held-out seeds unless ``--dev`` (the seeds to tune on). ``--quick``: fewer draws.

    .venv/bin/python -m bench.edge [--repeats 5] [--quick] [--dev] [--only kind|unkind] [--detect K=V,...]

Prints the tables, then one JSON object on the last line.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from bench import edge_unkind
from inhand.common.config import from_dict
from inhand.edge.detect import DetectParams, PinDetector
from inhand.edge.track import PinTracker, reference_from_frames
from inhand.experiments.baseline_detector import BaselineDetector, BaselineParams, BaselineTracker
from inhand.twin.contact import ContactState
from inhand.twin.layouts import tactip_layout
from inhand.twin.optics import tactip_model
from inhand.twin.render import TACTIP331_640, TACTIP_640, FrameRenderer, RenderParams

REPO = Path(__file__).resolve().parents[1]
#: The detector's settings for "ours" (``--detect``: defaults changed, e.g. to compare).
DETECT = [DetectParams()]

SCENES = {
    "640x480, 127 pins": (127, 640, 480, TACTIP_640),
    "640x480, 331 pins": (331, 640, 480, TACTIP331_640),
    "320x240, 127 pins": (127, 320, 240, TACTIP_640.replace(pin_radius=1.8, blur_sigma=0.5)),
}


def sequence(pins: int, width: int, height: int, preset: RenderParams) -> tuple[list, list, np.ndarray]:
    """(images, truths (N, 2) px in layout order, rest frames' images) of one scene."""
    model = tactip_model(layout=tactip_layout(pins), width=width, height=height)
    renderer = FrameRenderer(model.render_params(preset), seed=1)
    rest = [renderer.render(model.rest_pins_px()) for _ in range(5)]
    states: list[ContactState | None] = [None] * 3
    states += [ContactState((-8.0, 1.0), d, (6.0, 6.0), shear_mm=0.3 * d) for d in np.linspace(0.4, 2.5, 6)]
    states += [ContactState((x, 1.0), 2.5, (6.0, 6.0), shear_mm=0.75) for x in np.linspace(-8, 8, 40) for _ in range(3)]
    frames = [renderer.render(model.pins_px(s)) for s in states]
    return [f.image for f in frames], [f.truth for f in frames], np.asarray([f.image for f in rest])


def detection_accuracy(truth: np.ndarray, found: np.ndarray) -> tuple[int, int, np.ndarray]:
    """(true pins matched, blobs found, errors px): one-to-one within 1.5 px."""
    if len(found) == 0:
        return 0, 0, np.zeros(0)
    d = np.linalg.norm(truth[:, None] - found[None], axis=2)
    r, c = linear_sum_assignment(np.where(d < 1.5, d, 1e6))
    ok = d[r, c] < 1.5
    return int(ok.sum()), len(found), d[r[ok], c[ok]]


def summarise(truths: list, blobs: list, tracked: list, order: np.ndarray) -> dict:
    """Detection and tracking accuracy of one pipeline over a sequence."""
    matched = found = total = 0
    errors, right, wrong, unseen, pin_frames = [], 0, 0, 0, 0
    for truth, centres, (pins, seen) in zip(truths, blobs, tracked, strict=True):
        m, f, e = detection_accuracy(truth, centres)
        matched, found, total = matched + m, found + f, total + len(truth)
        errors.append(e)
        t = truth[order]
        err = np.linalg.norm(pins - t, axis=1)
        right += int((seen & (err < 0.5)).sum())
        wrong += int((seen & (err >= 0.5)).sum())
        unseen += int((~seen).sum())
        pin_frames += len(t)
    e = np.concatenate(errors)
    return {
        "recall": matched / total, "precision": matched / max(found, 1),
        "median_err_px": float(np.median(e)), "p95_err_px": float(np.percentile(e, 95)),
        "tracked_right": right / pin_frames, "tracked_wrong": wrong / pin_frames,
        "unseen": unseen / pin_frames,
    }


def best_level(image: np.ndarray, truth: np.ndarray, params: BaselineParams) -> int:
    """The baseline's global threshold with the most pins found right on this frame."""
    scores = []
    for level in range(20, 250, 5):
        found = BaselineDetector(BaselineParams(params.blur, level, params.min_area, params.max_area)).detect(image)
        m, f, _ = detection_accuracy(truth, found)
        scores.append((m - (f - m), level))
    return max(scores)[1]


def timed(fn: Callable[[], object], frames: int) -> float:
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) / frames * 1e3


def run_scene(name: str, repeats: int) -> dict:
    pins, width, height, preset = SCENES[name]
    images, truths, rest = sequence(pins, width, height, preset)
    rest_truth = truths[0]

    # ours: built once per camera (window search, masks, smoothing matrix), timed apart
    ref = reference_from_frames([PinDetector(DETECT[0]).detect(im) for im in rest])
    ours_order = cKDTree(rest_truth).query(ref)[1]
    t0 = time.perf_counter()
    detector = PinDetector(DETECT[0])
    detector.detect(rest[0])
    tracker = PinTracker(ref)
    setup_ms = (time.perf_counter() - t0) * 1e3

    def ours() -> tuple[list, list]:
        tracker.reset()
        blobs, tracked = [], []
        for im in images:
            det = detector.detect(im)
            res = tracker.update(det)
            blobs.append(det.centres)
            tracked.append((res.pins, res.seen))
        return blobs, tracked

    # baseline: on the whole frame, and cropped to the window first (the public code's
    # fixed crop; the crop is the window's bounding box, given)
    level = best_level(rest[0], rest_truth, BaselineParams())
    bparams = BaselineParams(level=level)
    bref = BaselineDetector(bparams).detect(rest[0])
    base_order = cKDTree(rest_truth).query(bref)[1]
    win = detector.window(rest[0])
    assert win is not None
    box = (max(0, int(win.cx - win.r)), max(0, int(win.cy - win.r)),
           min(width, int(win.cx + win.r) + 1), min(height, int(win.cy + win.r) + 1))
    cparams = BaselineParams(level=level, crop=box)

    def run_baseline(params: BaselineParams) -> Callable[[], tuple[list, list]]:
        bdetector, btracker = BaselineDetector(params), BaselineTracker(bref, params)

        def go() -> tuple[list, list]:
            btracker.reset()
            blobs, tracked = [], []
            for im in images:
                centres = bdetector.detect(im)
                p, s = btracker.update(centres)
                blobs.append(centres)
                tracked.append((p, s))
            return blobs, tracked
        return go

    baseline, cropped = run_baseline(bparams), run_baseline(cparams)

    ours_ms, base_ms, crop_ms = [], [], []
    for _ in range(repeats):
        ours_ms.append(timed(ours, len(images)))
        base_ms.append(timed(baseline, len(images)))
        crop_ms.append(timed(cropped, len(images)))
    ob, ot = ours()
    bb, bt = baseline()
    o_acc = summarise(truths, ob, ot, ours_order)
    b_acc = summarise(truths, bb, bt, base_order)
    o, b, c = min(ours_ms), min(base_ms), min(crop_ms)
    return {
        "frames": len(images), "ours_ms": o, "baseline_ms": b, "ratio": o / b, "ours_fps": 1e3 / o,
        "baseline_fps": 1e3 / b, "baseline_cropped_ms": c, "ratio_cropped": o / c,
        "ours_setup_ms": setup_ms, "baseline_level": level, "ours": o_acc, "baseline": b_acc,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="2 sensors x 8 frames per variation (not 6 x 20), 2 repeats")
    ap.add_argument("--dev", action="store_true", help="the unkind rows on the dev seeds (to tune on)")
    ap.add_argument("--only", choices=("kind", "unkind"), help="run one of the two parts")
    ap.add_argument("--detect", default="", help="our detector's settings changed, e.g. "
                    "'centre=threshold,otsu_scale=1' (the detector before the unkind frames)")
    args = ap.parse_args()
    if args.detect:
        changes = dict(kv.split("=", 1) for kv in args.detect.split(","))
        DETECT[0] = from_dict(DetectParams, {k: _value(v) for k, v in changes.items()})
    cv2.setNumThreads(1)
    repeats = 2 if args.quick else args.repeats
    summary: dict = {"detect": args.detect or "defaults",
                     "clock": "time.perf_counter, one thread (cv2.setNumThreads(1)), best of "
                              f"{repeats} interleaved repeats"}
    if args.only != "unkind":
        summary |= kind_part(repeats)
    if args.only != "kind":
        draws, frames = (2, 8) if args.quick else (6, 20)
        rows = edge_unkind.run(draws, frames, min(repeats, 3), args.dev, DETECT[0])
        summary["unkind_seeds"] = "dev" if args.dev else "held-out"
        summary["unkind"] = {n: {k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()
                                 if k not in ("ours", "baseline")}
                             | {w: {k: round(v, 4) for k, v in r[w].items()} for w in ("ours", "baseline")}
                             for n, r in rows.items()}
        summary["unkind_goal"] = edge_unkind.print_table(rows)
    print(json.dumps(summary))


def _value(text: str) -> object:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def kind_part(repeats: int) -> dict:
    """The twin's own frames: the time and accuracy table; its summary."""
    results = {name: run_scene(name, repeats) for name in SCENES}
    print(f"{'scene':20s} {'pipeline':9s} {'ms/frame':>9s} {'fps':>7s} {'recall':>7s} {'prec':>7s} "
          f"{'med px':>7s} {'p95 px':>7s} {'right':>7s} {'wrong':>7s} {'unseen':>7s}")
    for name, r in results.items():
        for who, ms in (("ours", r["ours_ms"]), ("baseline", r["baseline_ms"])):
            a = r[who]
            print(f"{name:20s} {who:9s} {ms:9.3f} {1e3 / ms:7.0f} {a['recall']:7.4f} {a['precision']:7.4f} "
                  f"{a['median_err_px']:7.3f} {a['p95_err_px']:7.3f} {a['tracked_right']:7.4f} "
                  f"{a['tracked_wrong']:7.4f} {a['unseen']:7.4f}")
        print(f"{'':20s} ours / baseline time: {r['ratio']:.2f}; baseline cropped to the window "
              f"first: {r['baseline_cropped_ms']:.3f} ms/frame, ours / that: {r['ratio_cropped']:.2f}")
    big = [r for n, r in results.items() if n.startswith("640x480")]
    return {
        "scenes": {n: {k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()
                       if k not in ("ours", "baseline")}
                   | {"ours": {k: round(v, 4) for k, v in r["ours"].items()},
                      "baseline": {k: round(v, 4) for k, v in r["baseline"].items()}}
                   for n, r in results.items()},
        "goal_half_baseline_time": all(r["ratio"] <= 0.5 for r in results.values()),
        "goal_300_fps_640x480": all(r["ours_fps"] >= 300 for r in big),
        "goal_better_accuracy": all(
            r["ours"]["tracked_right"] >= r["baseline"]["tracked_right"]
            and r["ours"]["median_err_px"] <= r["baseline"]["median_err_px"] for r in results.values()
        ),
    }


if __name__ == "__main__":
    main()
