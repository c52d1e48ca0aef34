"""The detector on frames it was not tuned on: seeded camera variations of the twin's renderer
(``inhand.twin.render_vary``: pin size and shape, defocus, vignetting and exposure, a bright
surround with glints, sensor noise, JPEG, small pins, a square layout, all at once).

Held out: seeds no tuning saw (``HELD_OUT_SEED`` + 500 and up; ``bench.edge`` reports
``HELD_OUT_SEED`` + 1000 * row and up, the dev seeds are below ``HELD_OUT_SEED``). Issue 22's
goal is median <= 0.05 px, p95 <= 0.15 px, recall and precision >= 0.999; measured on this
sample (defaults): every single-variation row reaches it (recall and precision 1, median
<= 0.027 px, p95 <= 0.065 px); all variations at once do not (640x480: recall 0.993, median
0.050 px, p95 0.160 px; small pins: recall 0.998, p95 0.116 px: dim, tiny or blurred pins lost,
noise near its floor; see docs/twin.md). ``centre = "refine"`` halves most errors (0.041 /
0.132 px on all at once). The asserts keep a margin for other platforms, not a worse detector.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from inhand.edge.centre import refine_centres
from inhand.edge.detect import DetectParams, PinDetector
from inhand.twin.contact import ContactState
from inhand.twin.render import FrameRenderer
from inhand.twin.render_vary import HELD_OUT_SEED, VARIATIONS, draw

ROWS = [name for name, v in VARIATIONS.items() if v.goal]


def _match(truth: np.ndarray, found: np.ndarray) -> tuple[int, int, np.ndarray]:
    d = np.linalg.norm(truth[:, None] - found[None], axis=2)
    r, c = linear_sum_assignment(np.where(d < 1.5, d, 1e6))
    ok = d[r, c] < 1.5
    return int(ok.sum()), len(found), d[r[ok], c[ok]]


def _measure(name: str, params: DetectParams | None = None, sensors: int = 2, frames: int = 2) -> dict:
    matched = found = total = 0
    errors = []
    for k in range(sensors):
        seed = HELD_OUT_SEED + 500 + 1000 * list(VARIATIONS).index(name) + k
        model, rp = draw(VARIATIONS[name], seed)
        renderer = FrameRenderer(rp, seed=seed)
        detector = PinDetector(params)
        rng = np.random.default_rng(seed)
        for _ in range(frames):
            state = ContactState(tuple(rng.uniform(-8, 8, 2)), float(rng.uniform(0.5, 2.5)), (6.0, 6.0))
            frame = renderer.render(model.pins_px(state))
            m, f, e = _match(frame.truth, detector.detect(frame.image).centres)
            matched, found, total = matched + m, found + f, total + len(frame.truth)
            errors.append(e)
    e = np.concatenate(errors)
    return {"recall": matched / total, "precision": matched / max(found, 1),
            "median": float(np.median(e)), "p95": float(np.percentile(e, 95))}


# What each row holds (recall, precision, median px, p95 px) with the defaults: the goal where
# it is reached (measured: recall and precision 1, median <= 0.027 px, p95 <= 0.065 px), else
# the measured figure with a margin.
HOLDS = {name: (0.999, 0.999, 0.035, 0.08) for name in ROWS} | {
    "everything": (0.99, 0.999, 0.06, 0.18),  # measured 0.9934, 1, 0.050, 0.160
    "everything, small": (0.995, 0.999, 0.05, 0.13),  # measured 0.9977, 1, 0.042, 0.116
}


@pytest.mark.parametrize("name", ROWS)
def test_held_out_variations(name: str) -> None:
    recall, precision, median, p95 = HOLDS[name]
    r = _measure(name)
    assert r["recall"] >= recall and r["precision"] >= precision, f"{name}: {r}"
    assert r["median"] <= median, f"{name}: {r}"
    assert r["p95"] <= p95, f"{name}: {r}"


def test_the_refined_centre_beats_the_threshold_centroid() -> None:
    # what the refinement is for: small pins, where the threshold cuts a few sampled pixels
    before = _measure("small pins 320x240")
    after = _measure("small pins 320x240", DetectParams(centre="refine"))
    assert after["median"] < 0.6 * before["median"], (before, after)
    assert after["p95"] < 0.6 * before["p95"], (before, after)


def test_refinement_finds_the_centre_of_a_symmetric_pin_from_a_poor_start() -> None:
    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[0:40, 0:60]
    truth = np.array([[14.3, 20.8], [31.62, 19.15], [47.9, 21.4]])
    img = np.zeros((40, 60))
    for (x, y), prof in zip(truth, (0.6, 0.0, -0.5), strict=True):  # dome, flat top, ring-lit
        u2 = ((xx - x) ** 2 + (yy - y) ** 2) / 3.0**2
        inner = np.where(u2 < 1, 1 - prof * (u2 if prof > 0 else u2 - 1), 1)
        img += 200 * np.clip(3.0 - 3.0 * np.sqrt(u2), 0, 1) * inner
    flat = np.clip(img + rng.normal(0, 0.5, img.shape), 0, 255).astype(np.uint8)
    start = (truth + [[0.3, -0.25], [-0.2, 0.3], [0.25, 0.25]]).astype(np.float32)
    out = refine_centres(flat, start, np.full(3, 28), steps=1)
    assert np.abs(out - truth).max() < 0.03
    out = refine_centres(flat, start, np.full(3, 28), steps=3)
    assert np.abs(out - truth).max() < 0.02
    # no pins, no steps: the estimates back unchanged
    assert refine_centres(flat, start[:0], np.zeros(0)).shape == (0, 2)
    np.testing.assert_array_equal(refine_centres(flat, start, np.full(3, 28), steps=0), start)
