"""Pin detection against ground truth: rendered twin frames (real OpenCV on them) and the
real binarised TacTip frames.

Acceptance (issue 5): on rendered frames of several layouts and noise levels, with and
without a bright surround and glints, recall and precision >= 99.5 %, median centre error
<= 0.1 px and 95th percentile <= 0.3 px.
"""

from __future__ import annotations

import csv
import dataclasses
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from inhand.common.config import from_dict
from inhand.common.errors import ConfigError
from inhand.edge.detect import DetectParams, PinDetector, Window, find_window, to_grey
from inhand.edge.detect_config import read_image
from inhand.twin.render import (
    TACTHUMB_640,
    TACTIP331_640,
    TACTIP_640,
    FrameRenderer,
    RenderParams,
    window_geometry,
)


# ----------------------------------------------------------------------------- helpers
def hex_pins(rings: int, centre: tuple[float, float], outer: float) -> np.ndarray:
    """A centred hexagonal layout (1 + 3k(k+1) pins), corners up and down, outer ring at
    ``outer`` px from ``centre``: (N, 2) px."""
    pts = [(q + r / 2.0, r * np.sqrt(3) / 2.0)
           for q in range(-rings, rings + 1) for r in range(-rings, rings + 1)
           if max(abs(q), abs(r), abs(q + r)) <= rings]
    p = np.asarray(pts) * (outer / rings)
    a = np.deg2rad(30.0)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return p @ rot.T + np.asarray(centre)


def layout_for(params: RenderParams, pins: int) -> np.ndarray:
    """Pins (N, 2) px filling a rendered sensor's window as a real one does."""
    cx, cy, hw, hh = window_geometry(params)
    if pins == 26:  # the TacThumb: 13 rows along the thumb x 2 columns
        xs, ys = np.linspace(-0.85 * hw, 0.85 * hw, 13), np.array([-0.15 * hh, 0.15 * hh])
        return np.array([(cx + x, cy + y) for x in xs for y in ys])
    rings = {127: 6, 331: 10}[pins]
    return hex_pins(rings, (cx, cy), 0.87 * hw)


def bulge(pins: np.ndarray, centre: np.ndarray, depth_px: float, width_px: float) -> np.ndarray:
    """Pins (N, 2) px pushed radially away from ``centre`` by a Gaussian bump (a press);
    the outermost ring, clamped at the skin's rim, moves at most a third as much."""
    v = pins - centre
    r = np.linalg.norm(v, axis=1, keepdims=True)
    rho = np.linalg.norm(pins - pins.mean(axis=0), axis=1, keepdims=True)
    fade = np.clip(1.0 - 0.67 * (rho / rho.max()) ** 4, 0.0, 1.0)
    return pins + fade * depth_px * np.exp(-0.5 * (r / width_px) ** 2) * v / width_px


def match_truth(truth: np.ndarray, found: np.ndarray, tol: float = 1.5) -> tuple[float, float, np.ndarray]:
    """(recall, precision, errors px of the matched pairs): one-to-one within ``tol`` px."""
    if len(found) == 0:
        return 0.0, 0.0, np.zeros(0)
    d = np.linalg.norm(truth[:, None, :] - found[None, :, :], axis=2)
    cost = np.where(d < tol, d, 1e6)
    r, c = linear_sum_assignment(cost)
    ok = cost[r, c] < tol
    return ok.sum() / len(truth), ok.sum() / len(found), d[r[ok], c[ok]]


SCENES = {
    "127, surround + glints": (TACTIP_640, 127),
    "127, noise 6": (TACTIP_640.replace(noise_sigma=6.0), 127),
    "127, no surround, no glints": (TACTIP_640.replace(surround=False, glints=0), 127),
    "127, dim and noisy": (TACTIP_640.replace(exposure=0.6, noise_sigma=8.0), 127),
    "331, surround + glints": (TACTIP331_640, 331),
    "331, noise 6": (TACTIP331_640.replace(noise_sigma=6.0), 331),
    "331, glints, no surround": (TACTIP331_640.replace(surround=False), 331),
    "331, strong vignetting": (TACTIP331_640.replace(vignetting=0.6, blur_sigma=1.0), 331),
    "TacThumb rectangle": (TACTHUMB_640, 26),
    "TacThumb, noise 6": (TACTHUMB_640.replace(noise_sigma=6.0), 26),
    "127 at 320x240": (TACTIP_640.replace(width=320, height=240, pin_radius=1.8, blur_sigma=0.5), 127),
    "331 at 320x240": (TACTIP331_640.replace(width=320, height=240, pin_radius=1.3, blur_sigma=0.4), 331),
}


@pytest.mark.parametrize("name", list(SCENES))
def test_rendered_frames_meet_the_accuracy_figures(name: str) -> None:
    params, n = SCENES[name]
    rng = np.random.default_rng(7)
    rest = layout_for(params, n)
    pitch = float(np.median(cKDTree(rest).query(rest, k=2)[0][:, 1]))
    renderer = FrameRenderer(params, seed=11)
    detector = PinDetector()
    errors, recalls, precisions = [], [], []
    for k in range(4):
        pins = rest if k == 0 else bulge(rest, rest.mean(axis=0) + rng.normal(0, 2 * pitch, 2),
                                          0.4 * pitch * k, 3 * pitch)
        frame = renderer.render(pins)
        det = detector.detect(frame.image)
        recall, precision, err = match_truth(frame.truth, det.centres)
        recalls.append(recall)
        precisions.append(precision)
        errors.append(err)
    err = np.concatenate(errors)
    assert min(recalls) >= 0.995, f"{name}: recall {recalls}"
    assert min(precisions) >= 0.995, f"{name}: precision {precisions}"
    assert np.median(err) <= 0.1, f"{name}: median error {np.median(err):.3f} px"
    assert np.percentile(err, 95) <= 0.3, f"{name}: 95th percentile {np.percentile(err, 95):.3f} px"


@pytest.mark.parametrize("pins", [127, 331])
def test_binarised_twin_frames(pins: int) -> None:
    # Binarising throws the sub-pixel grey levels away: centres are only as good as the
    # blob's outline, so this checks finding every pin, at a looser accuracy.
    params = (TACTIP_640 if pins == 127 else TACTIP331_640).replace(binarise=True)
    frame = FrameRenderer(params, seed=3).render(layout_for(params, pins))
    det = PinDetector(DetectParams(flatten="none")).detect(frame.image)
    recall, precision, err = match_truth(frame.truth, det.centres)
    assert recall >= 0.995 and precision >= 0.995
    assert np.median(err) <= 0.15
    assert np.percentile(err, 95) <= 0.4


def test_bgr_frames_give_the_grey_result() -> None:
    params = TACTIP_640.replace(noise_sigma=4.0)
    frame = FrameRenderer(params, seed=5).render(layout_for(params, 127))
    bgr = cv2.cvtColor(frame.image, cv2.COLOR_GRAY2BGR)
    a = PinDetector().detect(frame.image)
    b = PinDetector().detect(bgr)
    np.testing.assert_allclose(a.centres, b.centres, atol=1e-5)
    np.testing.assert_array_equal(a.areas, b.areas)


def test_centres_equal_a_naive_per_blob_loop(rng: np.random.Generator) -> None:
    params = TACTIP_640.replace(noise_sigma=5.0)
    pins = layout_for(params, 127) + rng.normal(0, 1.0, (127, 2))
    frame = FrameRenderer(params, seed=2).render(pins)
    p = DetectParams(flatten="blur", threshold="fixed", level=40.0, min_fill=0.0, min_inertia=0.0,
                     centre="threshold")
    det = PinDetector(p).detect(frame.image)
    # The same pipeline written plainly: one blob at a time.
    grey = frame.image.astype(np.int32)
    flat = np.clip(grey - cv2.blur(frame.image, (p.flatten_size, p.flatten_size)).astype(np.int32), 0, 255)
    window = find_window(frame.image, p.max_area, p.roi_margin)
    assert window is not None
    flat[~window.mask] = 0
    n, labels = cv2.connectedComponents((flat > p.level).astype(np.uint8), connectivity=8)
    inner = cv2.erode(window.mask.astype(np.uint8), np.ones((3, 3), np.uint8), borderValue=0)
    found = []
    for k in range(1, n):
        ys, xs = np.nonzero(labels == k)
        if not p.min_area <= len(xs) <= p.max_area or not inner[ys, xs].all():
            continue
        w = flat[ys, xs] - p.level + 0.5
        found.append((np.sum(w * xs) / np.sum(w), np.sum(w * ys) / np.sum(w)))
    expected = np.array(found)
    assert len(expected) == len(det) == 127
    d, _ = cKDTree(expected).query(det.centres)
    assert d.max() < 1e-4


def test_window_is_found_in_camera_like_frames() -> None:
    frame = FrameRenderer(TACTIP_640, seed=0).render(layout_for(TACTIP_640, 127))
    cx, cy, r, _ = window_geometry(TACTIP_640)
    fit = find_window(frame.image)
    assert fit is not None and fit.closed
    assert abs(fit.disc.cx - cx) <= 1.5 and abs(fit.disc.cy - cy) <= 1.5
    assert r - 12 <= fit.disc.r <= r  # the glints on the rim eat into it
    # The TacThumb's rectangle: the mask covers it, not just the inscribed circle.
    frame = FrameRenderer(TACTHUMB_640, seed=0).render(layout_for(TACTHUMB_640, 26))
    fit = find_window(frame.image)
    cx, cy, hw, hh = window_geometry(TACTHUMB_640)
    assert fit is not None and fit.closed
    assert fit.mask[int(cy), int(cx - 0.95 * hw)] and fit.mask[int(cy), int(cx + 0.95 * hw)]
    assert not fit.mask[int(cy - hh - 5), int(cx)]


def test_no_window_without_surround_uses_the_whole_frame() -> None:
    params = TACTIP_640.replace(surround=False, glints=0)
    frame = FrameRenderer(params, seed=0).render(layout_for(params, 127))
    assert find_window(frame.image) is None
    assert PinDetector().window(frame.image) is None


def test_configured_circle_limits_the_search() -> None:
    params = TACTIP_640
    frame = FrameRenderer(params, seed=0).render(layout_for(params, 127))
    cx, cy, _, _ = window_geometry(params)
    det = PinDetector(DetectParams(roi="circle", roi_centre=(cx, cy), roi_radius=100.0)).detect(frame.image)
    assert det.stats.window == Window(cx, cy, 100.0)
    assert 0 < len(det) < 127
    assert (np.hypot(det.centres[:, 0] - cx, det.centres[:, 1] - cy) < 100).all()


def test_empty_and_border_cases() -> None:
    blank = np.zeros((240, 320), np.uint8)
    det = PinDetector(DetectParams(roi="none")).detect(blank)
    assert len(det) == 0 and det.centres.shape == (0, 2)
    # A pin cut by the frame's border is not reported (its centre would be biased).
    img = blank.copy()
    cv2.circle(img, (0, 120), 4, 200, -1)
    cv2.circle(img, (160, 120), 4, 200, -1)
    det = PinDetector(DetectParams(roi="none", flatten="none")).detect(img)
    np.testing.assert_allclose(det.centres, [[160.0, 120.0]], atol=1e-3)
    with pytest.raises(ValueError, match="uint8"):
        to_grey(np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError, match="shape"):
        to_grey(np.zeros((4, 4, 2), np.uint8))


def test_background_is_re_estimated_every_n_frames() -> None:
    params = TACTIP_640.replace(noise_sigma=1.0)
    renderer = FrameRenderer(params, seed=0)
    pins = layout_for(params, 127)
    det = PinDetector(DetectParams(background_every=2))
    det.detect(renderer.render(pins).image)
    dark = (renderer.render(pins).image * 0.5).astype(np.uint8)
    # Half the light: the cached background is too bright for this frame; the next
    # re-estimate (every 2nd frame) brings every pin back.
    det.detect(dark)
    assert len(det.detect(dark)) == 127


@pytest.mark.parametrize(
    ("section", "key"),
    [({"min_area": 50, "max_area": 10}, "max_area"), ({"flatten_size": 20}, "odd"),
     ({"roi": "circle"}, "roi_radius"), ({"threshold": "adaptive"}, "threshold"),
     ({"min_fill": 1.5}, "min_fill"), ({"bogus": 1}, "bogus")],
)
def test_bad_detect_settings_are_refused(section: dict, key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        from_dict(DetectParams, section, source="edge.toml", prefix="detect.")


# ----------------------------------------------------------------------------- real frames
def _real_frames(folder: Path, every: int = 1) -> list[Path]:
    with open(folder / "targets.csv", newline="") as f:
        names = [row["image_name"] for row in csv.DictReader(f)]
    return [folder / "frames_bw" / n for n in names[::every]]


def test_real_frames_127_pins_and_no_rim_blobs(real_data: Path) -> None:
    from inhand.edge.autotune import autotune

    paths = _real_frames(real_data)
    assert len(paths) == 1000
    tuning = [read_image(p) for p in paths[::80]]
    result = autotune(tuning, 127)
    assert set(result.counts) == {127}
    detector = PinDetector(result.params)
    counts: Counter[int] = Counter()
    to_rim = None
    for path in paths:
        image = read_image(path)
        det = detector.detect(image)
        counts[len(det)] += 1
        if to_rim is None:
            fit = find_window(image, result.params.max_area)
            assert fit is not None and not fit.closed  # a ring with gaps
            to_rim = cv2.distanceTransform((~fit.structure).astype(np.uint8), cv2.DIST_L2, 5)
        # No rim blob: nothing large, nothing on or against the ring.
        assert det.areas.max() <= 60
        xy = np.rint(det.centres).astype(int)
        assert to_rim[xy[:, 1], xy[:, 0]].min() >= 4.0
    assert counts[127] >= 970, counts
    assert set(counts) <= {126, 127, 128}, counts


def test_min_area_ratio_drops_blobs_far_smaller_than_the_frames_pins() -> None:
    """Glare fragments on a rim are far smaller than the pins of their own frame."""
    img = np.zeros((200, 200), np.uint8)
    pins = [(x, y) for x in range(30, 180, 30) for y in range(30, 180, 30)]
    for x, y in pins:
        cv2.circle(img, (x, y), 6, 255, -1)  # ~113 px2
    for x, y in ((12, 100), (100, 190), (190, 12)):
        cv2.circle(img, (x, y), 1, 255, -1)  # ~5 px2 fragments
    params = DetectParams(roi="none", flatten="none", threshold="fixed", level=100, reject_edge=False)
    assert params.min_area_ratio == 0.25  # on by default
    kept = PinDetector(params).detect(img)
    assert len(kept) == len(pins) and np.all(kept.areas > 50)
    assert len(PinDetector(dataclasses.replace(params, min_area_ratio=0.0)).detect(img)) == len(pins) + 3
