"""Render time of the twin's synthetic TacTip camera (inhand.twin.render.FrameRenderer), one core.

Baseline, measured in the same run: the naive renderer the patches replace, which evaluates
every pin's disc over the whole frame. Clock: time.perf_counter (wall, this process).

    .venv/bin/python -m bench.twin_render [--frames 300]

Prints per-case figures, then one JSON object on the last line.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from inhand.twin.config import SensorSection, build_sensor
from inhand.twin.render import TACTIP331_640, TACTIP_640, FrameRenderer, RenderParams

REPO = Path(__file__).resolve().parents[1]


def _time(fn, n: int) -> tuple[float, float]:
    fn()
    samples = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    ms = np.array(samples) * 1e3
    return float(np.median(ms)), float(np.percentile(ms, 99))


def _naive(pins: np.ndarray, p: RenderParams) -> np.ndarray:
    yy, xx = np.mgrid[0:p.height, 0:p.width].astype(np.float32)
    img = np.full((p.height, p.width), p.background_level, np.float32)
    s = math.hypot(p.blur_sigma, 0.5)
    for x, y in pins:
        d = np.hypot(xx - x, yy - y)
        img += (p.pin_level - p.background_level) * 0.5 * (1 - np.tanh((d - p.pin_radius) * 1.128 / (math.sqrt(2) * s)))
    return np.clip(img, 0, 255).astype(np.uint8)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=300)
    args = ap.parse_args()
    out: dict[str, float] = {}
    for count, preset in ((127, TACTIP_640), (331, TACTIP331_640)):
        model, params = build_sensor("tip", SensorSection(kind="tactip", pins=count, render=preset))
        pins = model.rest_pins_px()
        for label, prm in (("grey", params), ("binarised", params.replace(binarise=True))):
            r = FrameRenderer(prm, seed=1)
            med, p99 = _time(lambda r=r, pins=pins: r.render(pins), args.frames)
            print(f"{count} pins 640x480 {label}: median {med:.2f} ms, p99 {p99:.2f} ms")
            out[f"render_{count}_{label}_ms"] = round(med, 3)
            out[f"render_{count}_{label}_p99_ms"] = round(p99, 3)
    _, params = build_sensor("tip", SensorSection(kind="tactip", pins=331, render=TACTIP331_640))
    pins331 = build_sensor("tip", SensorSection(kind="tactip", pins=331))[0].rest_pins_px()
    med, _ = _time(lambda: _naive(pins331, params), 3)
    print(f"baseline (full frame per pin) 331 pins: median {med:.1f} ms")
    out["baseline_naive_331_ms"] = round(med, 1)
    out["speedup_331"] = round(med / out["render_331_grey_ms"], 1)
    out["clock"] = "perf_counter wall, one process"  # type: ignore[assignment]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
