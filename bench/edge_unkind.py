"""The unkind part of ``bench.edge``: the detector on camera variations it was not tuned on.

Each row of :data:`inhand.twin.render_vary.VARIATIONS` is a set of seeded sensors (``draws``
per row; seeds from ``HELD_OUT_SEED``, or from ``DEV_SEED`` with ``--dev``): per sensor a
fisheye dome of 127/331 pins (or a square grid) and camera parameters drawn from the row's
ranges, rendered at rest (3 frames: the tracker's reference) and then through ``frames``
frames of a press at a seeded place, depth and shear, ramped in over a quarter of them and
then rolled 10 mm in a seeded direction. On every frame, against the renderer's truth (the
geometric centres of the pins' projected disks): recall, precision and centre error (blobs
matched one-to-one within 1.5 px; median and 95th percentile over all pins of the row), for
``inhand.edge.detect.PinDetector`` with its defaults (a new one per sensor: a new camera) and
for the papers' pipeline (``inhand.experiments.baseline_detector``, its global threshold the
best on the sensor's first frame against the truth). Time: detection + tracking per frame,
ours and the papers' on the same frames, interleaved repeats, the best; one thread.
"""

from __future__ import annotations

import time

import numpy as np

from inhand.edge.detect import DetectParams, PinDetector
from inhand.edge.track import PinTracker, reference_from_frames
from inhand.experiments.baseline_detector import BaselineDetector, BaselineParams, BaselineTracker
from inhand.twin.contact import ContactState
from inhand.twin.render import FrameRenderer
from inhand.twin.render_vary import DEV_SEED, HELD_OUT_SEED, VARIATIONS, Variation, draw


def sensor_frames(variation: Variation, seed: int, frames: int) -> tuple[list, list, list]:
    """(rest images, images, truths (N, 2) px in layout order) of one seeded sensor."""
    model, params = draw(variation, seed)
    rng = np.random.default_rng(seed + 7)
    renderer = FrameRenderer(params, seed=seed)
    rest = [renderer.render(model.rest_pins_px()).image for _ in range(3)]
    images, truths = [], []
    # a press at a seeded place ramps in over a quarter of the frames, then rolls on
    start = rng.uniform(-8.0, 8.0, 2)
    heading = rng.uniform(0.0, 2.0 * np.pi)
    depth, shear = float(rng.uniform(1.0, 2.5)), float(rng.uniform(-0.8, 0.8))
    ramp = max(frames // 4, 1)
    for i in range(frames):
        travel = 10.0 * max(i - ramp, 0) / max(frames - ramp, 1)
        x, y = start + travel * np.array([np.cos(heading), np.sin(heading)])
        scale = min((i + 1) / ramp, 1.0)
        state = ContactState((float(x), float(y)), depth * scale, (6.0, 6.0), shear_mm=shear * scale)
        f = renderer.render(model.pins_px(state))
        images.append(f.image)
        truths.append(f.truth)
    return rest, images, truths


def run_row(name: str, draws: int, frames: int, repeats: int, dev: bool = False,
            params: DetectParams | None = None) -> dict:
    """Figures of one variation row (see the module docstring); ``params``: our detector's."""
    from bench.edge import best_level, detection_accuracy

    variation = VARIATIONS[name]
    first = (DEV_SEED if dev else HELD_OUT_SEED) + 1000 * list(VARIATIONS).index(name)
    res: dict[str, list] = {"ours": [0, 0, 0, []], "baseline": [0, 0, 0, []]}
    ours_ms = base_ms = 0.0
    for seed in range(first, first + draws):
        rest, images, truths = sensor_frames(variation, seed, frames)
        detector = PinDetector(params)
        ref = reference_from_frames([detector.detect(im) for im in rest])
        tracker = PinTracker(ref)
        level = best_level(images[0], truths[0], BaselineParams())
        bparams = BaselineParams(level=level)
        bdet = BaselineDetector(bparams)
        btrack = BaselineTracker(bdet.detect(rest[0]), bparams)

        def ours(detector: PinDetector = detector, tracker: PinTracker = tracker, images: list = images) -> list:
            tracker.reset()
            out = []
            for im in images:
                det = detector.detect(im)
                tracker.update(det)
                out.append(det.centres)
            return out

        def base(bdet: BaselineDetector = bdet, btrack: BaselineTracker = btrack, images: list = images) -> list:
            btrack.reset()
            out = []
            for im in images:
                c = bdet.detect(im)
                btrack.update(c)
                out.append(c)
            return out

        o_t, b_t = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            found_o = ours()
            o_t.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            found_b = base()
            b_t.append(time.perf_counter() - t0)
        ours_ms += min(o_t) * 1e3 / len(images)
        base_ms += min(b_t) * 1e3 / len(images)
        for who, found in (("ours", found_o), ("baseline", found_b)):
            r = res[who]
            for truth, centres in zip(truths, found, strict=True):
                m, f, e = detection_accuracy(truth, centres)
                r[0] += m
                r[1] += f
                r[2] += len(truth)
                r[3].append(e)
    out: dict = {"draws": draws, "frames": draws * frames, "goal_row": variation.goal,
                 "ours_ms": ours_ms / draws, "baseline_ms": base_ms / draws, "ratio": ours_ms / base_ms}
    for who, (m, f, n, errs) in res.items():
        e = np.concatenate(errs) if errs else np.zeros(0)
        out[who] = {"recall": m / max(n, 1), "precision": m / max(f, 1),
                    "median_err_px": float(np.median(e)) if e.size else float("nan"),
                    "p95_err_px": float(np.percentile(e, 95)) if e.size else float("nan")}
    return out


def run(draws: int, frames: int, repeats: int, dev: bool = False,
        params: DetectParams | None = None) -> dict[str, dict]:
    return {name: run_row(name, draws, frames, repeats, dev, params) for name in VARIATIONS}


GOAL = {"median_err_px": 0.05, "p95_err_px": 0.15, "recall": 0.999, "precision": 0.999, "ratio": 0.5}


def print_table(rows: dict[str, dict]) -> dict:
    """Print the unkind table; return the goal's verdicts."""
    print(f"\n{'variation (held out)':22s} {'pipeline':9s} {'recall':>7s} {'prec':>7s} {'med px':>7s} "
          f"{'p95 px':>7s} {'ms/frame':>9s} {'ratio':>6s}")
    for name, r in rows.items():
        for who in ("ours", "baseline"):
            a = r[who]
            ms = r["ours_ms"] if who == "ours" else r["baseline_ms"]
            ratio = f"{r['ratio']:6.2f}" if who == "ours" else ""
            print(f"{name:22s} {who:9s} {a['recall']:7.4f} {a['precision']:7.4f} {a['median_err_px']:7.3f} "
                  f"{a['p95_err_px']:7.3f} {ms:9.3f} {ratio}")
    goal_rows = [r for r in rows.values() if r["goal_row"]]
    return {
        "median": all(r["ours"]["median_err_px"] <= GOAL["median_err_px"] for r in goal_rows),
        "p95": all(r["ours"]["p95_err_px"] <= GOAL["p95_err_px"] for r in goal_rows),
        "recall": all(r["ours"]["recall"] >= GOAL["recall"] for r in goal_rows),
        "precision": all(r["ours"]["precision"] >= GOAL["precision"] for r in goal_rows),
        "time": all(r["ratio"] <= GOAL["ratio"] for r in goal_rows),
    }
