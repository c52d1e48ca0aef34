"""Synthetic TacTip camera frames: bright pins inside a dark window, as a real sensor shows them.

The digital twin's synthetic frame source calls this with the true pin image positions of a
:class:`inhand.common.wire.SensorContact`; the real pin detector then runs on the result. So the
frames must look like a real TacTip's (see ``notes/tactile-software.md``): white pin tips
(~1 mm, here anti-aliased discs with a soft edge, sub-pixel positioned) inside the sensor's
dark window, optionally a bright surround outside it and LED glints on its rim, lens blur,
vignetting, exposure, sensor noise, small per-pin jitter and common "hand micro-movements".

Only numpy and OpenCV: this runs on the edge. Everything that does not depend on the pins
(window, surround, glints, vignetting, blur of the static scene) is computed once in
:class:`FrameRenderer`'s constructor; a frame then costs one small patch per pin, one noise
field and a conversion to uint8 (a few ms for 331 pins at 640x480 on one core).

Pixel frame: x right, y down, the centre of the top-left pixel at (0, 0).

Example::

    renderer = FrameRenderer(TACTIP_640, seed=1)
    frame = renderer.render(contact.pins)      # (N, 2) float px
    frame.image                                # (480, 640) uint8
    frame.truth                                # (N, 2) float32 px, as drawn
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from inhand.twin.render_camera import PinLooks, draw_pin_looks, erf, finish, pin_patches

log = logging.getLogger(__name__)

__all__ = [
    "AUTO_WINDOW_FILL",
    "TACTHUMB_640",
    "TACTIP331_640",
    "TACTIP_640",
    "FrameRenderer",
    "RenderParams",
    "RenderedFrame",
    "window_geometry",
]

#: With ``window_radius = 0`` the window fills this fraction of the image (circle: of the
#: shorter side; rect: of both sides). The twin's optics fit the skin to the same window.
AUTO_WINDOW_FILL = 0.92

# Width (px) of the soft edge every drawn boundary has even with no blur, so that pins and
# the window rim are anti-aliased and sub-pixel positions change the image smoothly.
_EDGE_PX = 0.5


@dataclass(frozen=True)
class RenderParams:
    """How a synthetic TacTip camera renders pins; validated on creation.

    Geometry (px): ``window`` is the sensor's dark viewing area, a circle (TacTip) or a
    rectangle (TacThumb) centred at ``window_center`` (None: the image centre). Its size is
    ``window_radius``: the circle's radius, or the rectangle's half-height (its half-width is
    ``window_radius * width / height``); 0 means :data:`AUTO_WINDOW_FILL` of the image.
    ``pin_radius``: radius of a pin's white tip.

    Photometry (grey levels 0..255 before exposure): ``pin_level`` at a pin's centre,
    ``background_level`` inside the window; ``surround`` paints the outside of the window
    bright (lit plastic) instead of dark; ``glints``: number of LED reflections on the rim;
    ``blur_sigma`` (px) lens blur; ``vignetting`` 0..1: light lost at the image corners;
    ``exposure``: multiplies all light (values clip at 255); ``noise_sigma``: additive
    Gaussian sensor noise per pixel and frame.

    Motion (px, standard deviations, fresh each frame): ``jitter_px`` per pin and axis,
    ``micro_move_px`` one common shift of all pins per axis (hand micro-movements).

    ``binarise``: output an adaptive-threshold binary image (0/255) like the published
    TacTip datasets instead of the grey frame.

    What real cameras and real pins add (all off by default; see :mod:`inhand.twin.render_camera`,
    which also defines the true centre: the geometric centre of the pin's projected disk).
    Per pin, drawn once per sensor from the renderer's seed: ``pin_radius_spread`` and
    ``pin_level_spread``, relative standard deviations of radius and brightness;
    ``pin_ellipticity``, standard deviation of a pin's own ellipticity (a - b) / (a + b);
    ``pin_profile`` (-0.9..0.9) and ``pin_profile_spread``: 0 a flat top, > 0 a brighter
    middle (Gaussian-like), < 0 ring-lit (a darker middle). Over the field:
    ``pin_foreshorten``, the radial ellipticity at the window's rim (a tilted pin seen through
    the fisheye), ``blur_edge`` (px), extra defocus blur at the rim (growing as radius²);
    ``pin_shading``, a brightness gradient across each pin towards the rim's LEDs, fraction per
    pin radius (this one moves the light off the true centre, by ~ shading * radius / 4 px).
    Sensor and processing: ``shot_noise`` (grey levels per photo-electron: the noise variance
    grows by this times the signal), ``gamma`` (tone curve exponent, 1 linear), ``jpeg_quality``
    (0 off, else 5..100). Scene: ``glint_size`` (relative size of the glints), ``glint_phase``
    (where on the rim the first glint sits, fraction of a turn between two glints).
    """

    width: int = 640
    height: int = 480
    window: Literal["circle", "rect"] = "circle"
    window_center: tuple[float, float] | None = None
    window_radius: float = 0.0
    pin_radius: float = 3.5
    pin_level: float = 230.0
    background_level: float = 20.0
    surround: bool = True
    glints: int = 6
    blur_sigma: float = 0.7
    noise_sigma: float = 2.0
    vignetting: float = 0.3
    exposure: float = 1.0
    jitter_px: float = 0.08
    micro_move_px: float = 0.05
    binarise: bool = False
    pin_radius_spread: float = 0.0
    pin_level_spread: float = 0.0
    pin_ellipticity: float = 0.0
    pin_profile: float = 0.0
    pin_profile_spread: float = 0.0
    pin_foreshorten: float = 0.0
    pin_shading: float = 0.0
    blur_edge: float = 0.0
    shot_noise: float = 0.0
    gamma: float = 1.0
    jpeg_quality: int = 0
    glint_size: float = 1.0
    glint_phase: float = 0.0

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"RenderParams.{name} = {getattr(self, name)!r}: {why}")

        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 16 <= v <= 8192:
                raise bad(name, "must be an integer number of pixels in 16..8192")
        if self.window not in ("circle", "rect"):
            raise bad("window", "must be 'circle' or 'rect'")
        if self.window_center is not None:
            c = self.window_center
            if len(c) != 2 or not all(isinstance(v, int | float) and math.isfinite(v) for v in c):
                raise bad("window_center", "must be two finite numbers (x, y) in px, or None")
            object.__setattr__(self, "window_center", (float(c[0]), float(c[1])))
        floats = {
            "window_radius": (0.0, 16384.0),
            "pin_radius": (0.5, 64.0),
            "pin_level": (0.0, 255.0),
            "background_level": (0.0, 255.0),
            "blur_sigma": (0.0, 20.0),
            "noise_sigma": (0.0, 100.0),
            "vignetting": (0.0, 1.0),
            "exposure": (0.01, 20.0),
            "jitter_px": (0.0, 50.0),
            "micro_move_px": (0.0, 50.0),
            "pin_radius_spread": (0.0, 0.5),
            "pin_level_spread": (0.0, 0.5),
            "pin_ellipticity": (0.0, 0.5),
            "pin_profile": (-0.9, 0.9),
            "pin_profile_spread": (0.0, 0.9),
            "pin_foreshorten": (0.0, 0.6),
            "pin_shading": (0.0, 0.5),
            "blur_edge": (0.0, 10.0),
            "shot_noise": (0.0, 10.0),
            "gamma": (0.3, 3.0),
            "glint_size": (0.1, 5.0),
            "glint_phase": (0.0, 1.0),
        }
        for name, (lo, hi) in floats.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise bad(name, "must be a finite number")
            if not lo <= v <= hi:
                raise bad(name, f"must be in {lo}..{hi}")
            object.__setattr__(self, name, float(v))
        if isinstance(self.glints, bool) or not isinstance(self.glints, int) or not 0 <= self.glints <= 64:
            raise bad("glints", "must be an integer in 0..64")
        q = self.jpeg_quality
        if isinstance(q, bool) or not isinstance(q, int) or not (q == 0 or 5 <= q <= 100):
            raise bad("jpeg_quality", "must be 0 (no JPEG) or an integer quality in 5..100")
        for name in ("surround", "binarise"):
            if not isinstance(getattr(self, name), bool):
                raise bad(name, "must be true or false")
        if self.pin_level <= self.background_level:
            raise bad("pin_level", f"must be brighter than background_level {self.background_level}")

    def replace(self, **changes: object) -> RenderParams:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    @property
    def pins_differ(self) -> bool:
        """True when pins are drawn one by one with their own looks (any per-pin or
        over-the-field effect on), False for identical discs (the fast path)."""
        return any((self.pin_radius_spread, self.pin_level_spread, self.pin_ellipticity, self.pin_profile,
                    self.pin_profile_spread, self.pin_foreshorten, self.pin_shading, self.blur_edge))


def window_geometry(params: RenderParams) -> tuple[float, float, float, float]:
    """The window actually used: ``(cx, cy, half_width, half_height)`` in px.

    For a circle both halves equal the radius.
    """
    if params.window_center is None:
        cx, cy = (params.width - 1) / 2.0, (params.height - 1) / 2.0
    else:
        cx, cy = params.window_center
    if params.window == "circle":
        r = params.window_radius or AUTO_WINDOW_FILL * min(params.width, params.height) / 2.0
        return cx, cy, r, r
    hh = params.window_radius or AUTO_WINDOW_FILL * params.height / 2.0
    return cx, cy, hh * params.width / params.height, hh


@dataclass(frozen=True, eq=False)
class RenderedFrame:
    """One synthetic frame: ``image`` (H, W) uint8 and ``truth`` (N, 2) float32 px, the pin
    centres actually drawn (input pins plus this frame's jitter and micro-movement)."""

    image: np.ndarray
    truth: np.ndarray


class FrameRenderer:
    """Renders pin positions into camera frames; deterministic for a given seed and call order.

    ``render(pins_px)``: ``pins_px`` (N, 2) float px (x right, y down) -> :class:`RenderedFrame`.
    Pins partly or wholly outside the image are clipped, not refused.
    """

    def __init__(self, params: RenderParams, seed: int = 0) -> None:
        self.params = params
        self._rng = np.random.default_rng(seed)
        self._base, self._vig = self._static_scene(params)
        # A pin is a disc blurred by the lens and our minimum edge: the edge profile is
        # 0.5*erfc((d - r) / (sqrt(2) * s)) -- exact for r >> s, close enough below.
        self._s = math.hypot(params.blur_sigma, _EDGE_PX)
        self._half = int(math.ceil(params.pin_radius + 3.0 * self._s + 1.0))
        if params.pins_differ:
            # room for the largest, most elongated, most blurred pin
            # (radius up to 1.6x, ellipticity up to 0.6: semi-major axis up to 2x the radius)
            big_r = params.pin_radius * (1.6 if params.pin_radius_spread else 1.0)
            big_r *= 2.0 if params.pin_ellipticity or params.pin_foreshorten else 1.0
            big_s = math.hypot(params.blur_sigma + params.blur_edge, _EDGE_PX)
            self._half = int(math.ceil(big_r + 3.0 * big_s + 1.0))
        self._looks: PinLooks | None = None
        self._offs = np.arange(-self._half, self._half + 1, dtype=np.int64)
        inside = params.background_level
        self._amp = (params.pin_level - inside) * params.exposure
        self._bin_block = 2 * max(5, int(round(3.0 * params.pin_radius))) + 1
        self._bin_c = -0.12 * (params.pin_level - params.background_level) * params.exposure
        log.debug("renderer %dx%d window=%s patch=%d px", params.width, params.height,
                  params.window, 2 * self._half + 1)

    # ------------------------------------------------------------------ static scene
    @staticmethod
    def _static_scene(p: RenderParams) -> tuple[np.ndarray, np.ndarray]:
        """Background (H, W) float32 after blur, vignetting and exposure; vignette map (H, W)."""
        h, w = p.height, p.width
        cx, cy, hw, hh = window_geometry(p)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        dx, dy = xx - cx, yy - cy
        if p.window == "circle":
            rho = np.hypot(dx, dy)
            outside = rho - hw  # signed distance to the rim, px (> 0 outside)
            scale = hw
        else:
            outside = np.maximum(np.abs(dx) - hw, np.abs(dy) - hh)
            scale = hh
        inside_mask = np.clip(0.5 - outside / (2 * _EDGE_PX), 0.0, 1.0)
        # LEDs sit at the rim, so the inside is a little brighter towards it.
        rel = np.clip(1.0 + outside / scale, 0.0, 1.0)
        inner = p.background_level * (0.8 + 0.4 * rel**4)
        if p.surround:
            bright = max(0.8 * p.pin_level, p.background_level)
            out = bright * (0.7 + 0.3 * np.exp(-np.maximum(outside, 0.0) / (0.25 * scale)))
        else:
            out = np.full_like(xx, 0.4 * p.background_level)
        base = inside_mask * inner + (1.0 - inside_mask) * out
        for gx, gy, tx, ty in FrameRenderer._glint_sites(p):
            # tangential (t) and normal (n) coordinates of each pixel around the glint
            ox, oy = xx - gx, yy - gy
            t = ox * tx + oy * ty
            n = -ox * ty + oy * tx
            a, b = 0.07 * scale * p.glint_size, 0.025 * scale * p.glint_size
            base = np.maximum(base, 255.0 * np.exp(-0.5 * ((t / a) ** 2 + (n / b) ** 2)))
        if p.blur_sigma > 0:
            base = cv2.GaussianBlur(base.astype(np.float32), (0, 0), p.blur_sigma)
        corner = max(math.hypot(max(cx, w - 1 - cx), max(cy, h - 1 - cy)), 1.0)
        vig = (1.0 - p.vignetting * (np.hypot(dx, dy) / corner) ** 2).astype(np.float32)
        return (base * vig * p.exposure).astype(np.float32), vig

    @staticmethod
    def _glint_sites(p: RenderParams) -> list[tuple[float, float, float, float]]:
        """Glint centres on the rim with their unit tangent: [(x, y, tx, ty)] px."""
        cx, cy, hw, hh = window_geometry(p)
        sites = []
        for k in range(p.glints):
            frac = (k + 0.5 + p.glint_phase) / p.glints % 1.0
            if p.window == "circle":
                ang = 2.0 * math.pi * frac
                sites.append((cx + hw * math.cos(ang), cy + hw * math.sin(ang),
                              -math.sin(ang), math.cos(ang)))
                continue
            # rectangle: walk the perimeter from the top-left corner, clockwise
            s = frac * 4.0 * (hw + hh)
            for length, x0, y0, tx, ty in (
                (2 * hw, cx - hw, cy - hh, 1.0, 0.0),
                (2 * hh, cx + hw, cy - hh, 0.0, 1.0),
                (2 * hw, cx + hw, cy + hh, -1.0, 0.0),
                (2 * hh, cx - hw, cy + hh, 0.0, -1.0),
            ):
                if s <= length:
                    sites.append((x0 + tx * s, y0 + ty * s, tx, ty))
                    break
                s -= length
        return sites

    # ------------------------------------------------------------------ per frame
    def render(self, pins_px: np.ndarray) -> RenderedFrame:
        """Render one frame of pins at ``pins_px`` (N, 2) float px; see the class docstring."""
        p = self.params
        pins = np.asarray(pins_px, dtype=np.float64)
        if pins.ndim != 2 or pins.shape[1] != 2:
            raise ValueError(f"pins_px must have shape (N, 2), got {pins.shape}")
        if not np.isfinite(pins).all():
            raise ValueError("pins_px holds NaN or infinite coordinates")
        n = pins.shape[0]
        shift = self._rng.normal(0.0, p.micro_move_px, 2) if p.micro_move_px else np.zeros(2)
        jitter = self._rng.normal(0.0, p.jitter_px, (n, 2)) if p.jitter_px else 0.0
        truth = pins + shift + jitter
        img = self._base.copy()
        if n:
            img += self._pin_layer(truth)
        image = finish(img, self._rng, p.noise_sigma, p.shot_noise, p.gamma, p.jpeg_quality)
        if p.binarise:
            image = cv2.adaptiveThreshold(
                cv2.GaussianBlur(image, (3, 3), 0), 255, cv2.ADAPTIVE_THRESH_MEAN_C,
                cv2.THRESH_BINARY, self._bin_block, self._bin_c,
            )
        return RenderedFrame(image=image, truth=truth.astype(np.float32))

    def _pin_layer(self, pts: np.ndarray) -> np.ndarray:
        """Light added by the pins: (H, W) float32. One (P, P) patch per pin, summed."""
        p = self.params
        h, w = p.height, p.width
        x, y = pts[:, 0], pts[:, 1]
        keep = (x > -self._half) & (x < w + self._half) & (y > -self._half) & (y < h + self._half)
        x, y = x[keep], y[keep]
        if x.size == 0:
            return np.zeros((h, w), np.float32)
        ix = np.floor(x).astype(np.int64)
        iy = np.floor(y).astype(np.int64)
        vx = np.clip(ix, 0, w - 1)
        vy = np.clip(iy, 0, h - 1)
        if p.pins_differ:
            looks = self._pin_looks(keep)
            cx, cy, hw, _ = window_geometry(p)
            gx, gy, vals = pin_patches(np.stack([x, y], axis=1), looks, self._offs, (cx, cy), hw,
                                       p.blur_sigma, p.blur_edge, _EDGE_PX, p.pin_foreshorten, p.pin_shading)
            vals *= (self._amp * self._vig[vy, vx]).astype(np.float32)[:, None, None]
            return self._splat(gx, gy, vals)
        gx = ix[:, None] + self._offs[None, :]  # (N, P) pixel columns
        gy = iy[:, None] + self._offs[None, :]  # (N, P) pixel rows
        dx = (gx - x[:, None]).astype(np.float32)
        dy = (gy - y[:, None]).astype(np.float32)
        d = np.sqrt(dy[:, :, None] ** 2 + dx[:, None, :] ** 2)  # (N, P, P) [pin, row, col]
        k = np.float32(1.0 / (math.sqrt(2.0) * self._s))
        prof = 0.5 - 0.5 * erf((d - np.float32(p.pin_radius)) * k)
        # Vignetting at each pin's centre (pins are small against its scale).
        amp = (self._amp * self._vig[vy, vx]).astype(np.float32)
        vals = prof * amp[:, None, None]
        return self._splat(gx, gy, vals)

    def _pin_looks(self, keep: np.ndarray) -> PinLooks:
        """The looks of the pins kept (``keep``: (N,) bool over the input pins), drawn once per
        pin count from the renderer's generator."""
        p = self.params
        n = keep.size
        if self._looks is None or self._looks.radius.size != n:
            self._looks = draw_pin_looks(self._rng, n, p.pin_radius, p.pin_radius_spread, p.pin_level_spread,
                                         p.pin_ellipticity, p.pin_profile, p.pin_profile_spread)
        lk = self._looks
        return PinLooks(lk.radius[keep], lk.level[keep], lk.e1[keep], lk.e2[keep], lk.profile[keep])

    def _splat(self, gx: np.ndarray, gy: np.ndarray, vals: np.ndarray) -> np.ndarray:
        """Patches ``vals`` (N, P, P) at columns ``gx`` and rows ``gy`` (N, P) summed into an
        (H, W) float32 layer; pixels outside the image dropped."""
        h, w = self.params.height, self.params.width
        okx = (gx >= 0) & (gx < w)
        oky = (gy >= 0) & (gy < h)
        ok = oky[:, :, None] & okx[:, None, :]
        idx = gy[:, :, None] * w + gx[:, None, :]
        layer = np.bincount(idx[ok], weights=vals[ok], minlength=h * w)
        return layer.reshape(h, w).astype(np.float32)


#: A GR2-style 127-pin TacTip on a 640x480 camera.
TACTIP_640 = RenderParams(window="circle", pin_radius=3.5, glints=6)
#: A 331-pin TacTip on a 640x480 camera (smaller, denser pins).
TACTIP331_640 = RenderParams(window="circle", pin_radius=2.4, glints=6)
#: The TacThumb's webcam: a rectangular pad view, 12 LEDs.
TACTHUMB_640 = RenderParams(window="rect", pin_radius=4.5, glints=12, vignetting=0.4)
