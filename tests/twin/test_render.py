"""The synthetic TacTip camera: frames that look like a real sensor's, with exact ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from inhand.twin.config import SensorSection, build_sensor
from inhand.twin.render import (
    TACTHUMB_640,
    TACTIP331_640,
    TACTIP_640,
    FrameRenderer,
    RenderParams,
    window_geometry,
)

QUIET = dict(noise_sigma=0.0, jitter_px=0.0, micro_move_px=0.0)


def _tip_pins(count: int = 127) -> tuple[np.ndarray, RenderParams]:
    model, params = build_sensor("left", SensorSection(kind="tactip", side="left", pins=count))
    return model.rest_pins_px().astype(np.float64), params


def _scattered(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` pins at random sub-pixel positions, 20 px apart, well inside the window."""
    grid = np.array([(x, y) for y in range(180, 300, 20) for x in range(230, 410, 20)], float)
    pick = grid[rng.choice(len(grid), n, replace=False)]
    return pick + rng.uniform(-3, 3, pick.shape)


def _reference_layer(pins: np.ndarray, p: RenderParams) -> np.ndarray:
    """Light the pins add, pixel by pixel over each pin's neighbourhood (no noise or motion)."""
    h, w = p.height, p.width
    cx, cy, _, _ = window_geometry(p)
    corner = math.hypot(max(cx, w - 1 - cx), max(cy, h - 1 - cy))
    s = math.hypot(p.blur_sigma, 0.5)
    out = np.zeros((h, w))
    reach = int(p.pin_radius + 4 * s) + 2
    for x, y in pins:
        ix, iy = int(math.floor(x)), int(math.floor(y))
        vig = 1.0 - p.vignetting * (math.hypot(ix - cx, iy - cy) / corner) ** 2
        amp = (p.pin_level - p.background_level) * p.exposure * vig
        for row in range(max(0, iy - reach), min(h, iy + reach + 1)):
            for col in range(max(0, ix - reach), min(w, ix + reach + 1)):
                d = math.hypot(col - x, row - y)
                out[row, col] += amp * 0.5 * math.erfc((d - p.pin_radius) / (math.sqrt(2) * s))
    return out


def test_pin_layer_matches_a_naive_per_pixel_reference(rng: np.random.Generator) -> None:
    p = TACTIP_640.replace(**QUIET)
    pins = _scattered(rng, 30)
    pins[:2] = [[300.0, 163.0], [311.0, 163.5]]  # two pins close enough to add their light
    r = FrameRenderer(p, seed=0)
    empty = r.render(np.zeros((0, 2))).image.astype(float)
    frame = r.render(pins)
    diff = frame.image.astype(float) - empty
    ref = _reference_layer(pins, p)
    # the frames are rounded to grey levels, hence 1 level of slack (plus the erf approximation)
    assert np.abs(diff - ref).max() <= 1.01
    np.testing.assert_array_equal(frame.truth, pins.astype(np.float32))


def test_pins_are_positioned_to_a_fraction_of_a_pixel(rng: np.random.Generator) -> None:
    p = TACTIP_640.replace(**QUIET, vignetting=0.0)
    r = FrameRenderer(p)
    empty = r.render(np.zeros((0, 2))).image.astype(float)
    pins = _scattered(rng, 10)
    layer = r.render(pins).image.astype(float) - empty
    for x, y in pins:
        x0, y0 = int(x) - 8, int(y) - 8
        patch = layer[y0:y0 + 17, x0:x0 + 17]
        yy, xx = np.mgrid[0:17, 0:17]
        mx = (patch * xx).sum() / patch.sum() + x0
        my = (patch * yy).sum() / patch.sum() + y0
        assert abs(mx - x) < 0.05 and abs(my - y) < 0.05


@pytest.mark.parametrize("count", [127, 331])
def test_ground_truth_lies_inside_the_image_and_the_window(count: int) -> None:
    pins, params = _tip_pins(count)
    frame = FrameRenderer(params, seed=3).render(pins)
    assert frame.image.shape == (480, 640) and frame.image.dtype == np.uint8
    assert frame.truth.shape == (count, 2) and frame.truth.dtype == np.float32
    cx, cy, r, _ = window_geometry(params)
    assert (frame.truth[:, 0] >= 0).all() and (frame.truth[:, 0] <= 639).all()
    assert (frame.truth[:, 1] >= 0).all() and (frame.truth[:, 1] <= 479).all()
    assert (np.hypot(frame.truth[:, 0] - cx, frame.truth[:, 1] - cy) < r).all()


def test_every_pin_is_visible_as_a_bright_local_maximum() -> None:
    pins, params = _tip_pins(331)
    frame = FrameRenderer(params.replace(noise_sigma=3.0), seed=4).render(pins)
    img = frame.image.astype(float)
    background = np.median(img[200:280, 280:360])  # mostly dark between pins
    k = int(params.pin_radius)
    for x, y in frame.truth:
        ix, iy = int(round(x)), int(round(y))
        patch = img[iy - k:iy + k + 1, ix - k:ix + k + 1]
        j, i = np.unravel_index(np.argmax(patch), patch.shape)
        assert math.hypot(i - k, j - k) <= 1.5  # the peak sits on the truth centre
        assert patch.max() - background > 100  # and stands out
        # a local maximum: brighter than a ring two pin radii out
        ring = img[iy - 2 * k - 2:iy + 2 * k + 3, ix - 2 * k - 2:ix + 2 * k + 3].copy()
        ring[2:-2, 2:-2] = 0
        assert patch.max() > ring.max() + 50


def test_same_seed_same_frames_other_seed_other_frames() -> None:
    pins, params = _tip_pins()
    a, b, c = (FrameRenderer(params, seed=s) for s in (7, 7, 8))
    for _ in range(3):
        fa, fb, fc = a.render(pins), b.render(pins), c.render(pins)
        np.testing.assert_array_equal(fa.image, fb.image)
        np.testing.assert_array_equal(fa.truth, fb.truth)
        assert not np.array_equal(fa.image, fc.image)
        assert not np.array_equal(fa.truth, fc.truth)


def test_jitter_and_micro_movement_have_the_configured_size() -> None:
    pins, params = _tip_pins(331)
    r = FrameRenderer(params.replace(jitter_px=0.5, micro_move_px=0.0), seed=1)
    dev = np.concatenate([r.render(pins).truth - pins for _ in range(10)])
    assert dev.std() == pytest.approx(0.5, rel=0.05)
    r = FrameRenderer(params.replace(jitter_px=0.0, micro_move_px=1.0), seed=1)
    shifts = []
    for _ in range(200):
        d = r.render(pins).truth - pins
        assert np.ptp(d, axis=0).max() < 1e-3  # one common shift for all pins
        shifts.append(d[0])
    assert np.std(shifts) == pytest.approx(1.0, rel=0.15)


def test_bright_surround_and_glints_lie_outside_the_dark_window() -> None:
    p = TACTIP_640.replace(noise_sigma=0.0)
    img = FrameRenderer(p).render(np.zeros((0, 2))).image.astype(float)
    cx, cy, r, _ = window_geometry(p)
    yy, xx = np.mgrid[0:480, 0:640]
    rho = np.hypot(xx - cx, yy - cy)
    inside = img[rho < r - 15].mean()
    outside = img[(rho > r + 8) & (rho < r + 14)].mean()
    assert inside < 40 and outside > 3 * inside
    # glints: the brightest pixels of the frame, all within a few px of the rim
    top = rho[img >= img.max() - 5]
    assert np.abs(top - r).max() < 8
    assert img.max() > outside + 20
    # no surround: dark outside too
    dark = FrameRenderer(p.replace(surround=False, glints=0)).render(np.zeros((0, 2))).image
    assert dark.max() < 40


def test_rect_window_for_the_tacthumb() -> None:
    model, params = build_sensor("thumb", SensorSection(kind="tacthumb"))
    frame = FrameRenderer(params.replace(noise_sigma=0.0), seed=2).render(model.rest_pins_px())
    cx, cy, hw, hh = window_geometry(params)
    img = frame.image.astype(float)
    assert img[int(cy), int(cx - hw) - 6] > 100  # surround left of the pad view
    assert img[int(cy - hh) + 20, int(cx)] < 40  # dark inside, away from the pins
    for x, y in frame.truth:
        assert img[int(round(y)), int(round(x))] > 150


def test_binarised_frames_are_black_and_white_with_white_pins() -> None:
    pins, params = _tip_pins()
    frame = FrameRenderer(params.replace(binarise=True), seed=5).render(pins)
    assert set(np.unique(frame.image)) <= {0, 255}
    for x, y in frame.truth:
        assert frame.image[int(round(y)), int(round(x))] == 255
    cx, cy, r, _ = window_geometry(params)
    yy, xx = np.mgrid[0:480, 0:640]
    inside = np.hypot(xx - cx, yy - cy) < r - 10
    assert (frame.image[inside] == 255).mean() < 0.15  # mostly black, like published datasets


def test_exposure_saturates_and_darkens() -> None:
    pins, params = _tip_pins()
    bright = FrameRenderer(params.replace(exposure=3.0, **QUIET)).render(pins).image
    dim = FrameRenderer(params.replace(exposure=0.5, **QUIET)).render(pins).image
    assert bright.max() == 255 and dim.max() < 150


def test_pins_outside_the_image_are_clipped_not_refused() -> None:
    r = FrameRenderer(TACTIP331_640)
    frame = r.render(np.array([[-3.0, 10.0], [638.5, 479.2], [5000.0, -400.0]]))
    assert frame.truth.shape == (3, 2)
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        r.render(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="NaN"):
        r.render(np.array([[np.nan, 1.0]]))


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"window": "oval"}, "circle"),
        ({"width": 8}, "16..8192"),
        ({"noise_sigma": -1.0}, "noise_sigma"),
        ({"vignetting": 1.5}, "vignetting"),
        ({"pin_level": 10.0}, "brighter"),
        ({"glints": -1}, "glints"),
        ({"window_center": (1.0, math.inf)}, "window_center"),
        ({"binarise": 1}, "binarise"),
    ],
)
def test_render_params_are_validated(change: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        RenderParams(**change)


def test_presets_are_valid_and_distinct() -> None:
    assert TACTIP_640.window == "circle" and TACTHUMB_640.window == "rect"
    assert TACTIP331_640.pin_radius < TACTIP_640.pin_radius


# ----------------------------------------------------------------------------- unkind cameras
UNKIND = dict(pin_radius_spread=0.12, pin_level_spread=0.15, pin_ellipticity=0.08, pin_foreshorten=0.3,
              pin_profile=-0.4, pin_profile_spread=0.3, blur_edge=1.0)


def _light_centres(r: FrameRenderer, pins: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(truth, centres of each pin's light) of one frame, the pin-free frame subtracted."""
    empty = r.render(np.zeros((0, 2))).image.astype(float)
    frame = r.render(pins)
    layer = frame.image.astype(float) - empty
    out = []
    for x, y in frame.truth:
        x0, y0 = int(x) - 9, int(y) - 9
        patch = layer[y0:y0 + 19, x0:x0 + 19]
        yy, xx = np.mgrid[0:19, 0:19]
        out.append(((patch * xx).sum() / patch.sum() + x0, (patch * yy).sum() / patch.sum() + y0))
    return frame.truth, np.array(out)


def test_pins_that_differ_keep_their_light_centred_on_the_truth(rng: np.random.Generator) -> None:
    # size, brightness, ellipse, profile, defocus over the field: all point-symmetric about
    # the true centre (the geometric centre of the projected disk)
    p = TACTIP_640.replace(**QUIET, vignetting=0.0, **UNKIND)
    assert p.pins_differ and not TACTIP_640.pins_differ
    truth, light = _light_centres(FrameRenderer(p, seed=2), _scattered(rng, 40))
    err = np.hypot(*(light - truth).T)
    assert np.median(err) < 0.02 and err.max() < 0.08


def test_shading_moves_the_light_off_the_true_centre(rng: np.random.Generator) -> None:
    p = TACTIP_640.replace(**QUIET, vignetting=0.0, pin_shading=0.2)
    truth, light = _light_centres(FrameRenderer(p, seed=2), _scattered(rng, 30))
    cx, cy, _, _ = window_geometry(p)
    radial = truth - [cx, cy]
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    shift = ((light - truth) * radial).sum(axis=1)  # towards the rim's LEDs
    assert np.median(shift) == pytest.approx(0.2 * 3.5 / 4, rel=0.5)


def test_pins_that_differ_differ_and_stay_fixed_from_frame_to_frame() -> None:
    pins, params = _tip_pins()
    r = FrameRenderer(params.replace(**QUIET, **UNKIND), seed=4)
    a, b = r.render(pins).image, r.render(pins).image
    np.testing.assert_array_equal(a, b)  # a pin keeps its looks
    peaks = [int(a[int(round(y)) - 1:int(round(y)) + 2, int(round(x)) - 1:int(round(x)) + 2].max()) for x, y in pins]
    assert np.std(peaks) > 10  # and the pins differ from one another


def test_shot_noise_grows_with_the_signal_and_jpeg_and_gamma_apply() -> None:
    base = TACTIP_640.replace(**QUIET, surround=False, glints=0, vignetting=0.0)
    noisy = FrameRenderer(base.replace(noise_sigma=1.0, shot_noise=0.5), seed=1)
    quiet = FrameRenderer(base, seed=1).render(np.zeros((0, 2))).image.astype(float)
    img = noisy.render(np.zeros((0, 2))).image.astype(float)
    # variance 1 + 0.5 * signal (+ 1/12 from rounding to grey levels) wherever the light is
    z = (img - quiet) / np.sqrt(1.0 + 0.5 * quiet + 1.0 / 12.0)
    assert z.std() == pytest.approx(1.0, rel=0.1)
    bright, dark = quiet > 18, quiet < 10
    assert (img - quiet)[bright].std() > 1.5 * (img - quiet)[dark].std()
    pins, params = _tip_pins()
    lin = FrameRenderer(params.replace(**QUIET), seed=1).render(pins).image
    gam = FrameRenderer(params.replace(**QUIET, gamma=0.5), seed=1).render(pins).image
    assert gam.mean() > lin.mean() + 20  # the tone curve lifts the dark window
    jpg = FrameRenderer(params.replace(**QUIET, jpeg_quality=60), seed=1).render(pins).image
    assert 0 < np.abs(jpg.astype(int) - lin).mean() < 3


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"pin_radius_spread": 0.8}, "pin_radius_spread"),
        ({"pin_profile": -1.0}, "pin_profile"),
        ({"gamma": 0.0}, "gamma"),
        ({"jpeg_quality": 3}, "jpeg_quality"),
        ({"jpeg_quality": 80.0}, "jpeg_quality"),
        ({"glint_phase": 1.5}, "glint_phase"),
    ],
)
def test_unkind_render_params_are_validated(change: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        RenderParams(**change)
