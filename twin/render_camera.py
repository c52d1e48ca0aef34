"""What a real TacTip camera does to the pins that :mod:`inhand.twin.render` draws.

Two parts, both called by :class:`inhand.twin.render.FrameRenderer`:

- :func:`pin_patches`: the light of each pin, one (P, P) patch per pin, when pins differ from
  one another (size, brightness, shape, profile, shading, defocus over the field). Each pin is
  an ellipse of the area of a disc of its radius, with a soft edge (lens blur + the pixel), a
  brightness profile inside (flat top, brighter middle like a Gaussian, or ring-lit: a darker
  middle) and optionally a brightness gradient towards the rim's LEDs.
- :func:`finish`: the sensor and the camera's processing on the linear light: shot noise
  (variance proportional to the signal) and read noise, clipping, a tone curve (gamma),
  quantisation to 8 bits and JPEG compression.

**The true centre** of a pin (the ``truth`` of a rendered frame) is the geometric centre of its
projected disk: the centre of symmetry of the ellipse drawn, whatever its brightness profile,
shading, blur or compression. Every effect here except ``shading`` is point-symmetric about
that centre, so the centre of the pin's light is the true centre up to sampling, noise and
JPEG. ``shading`` is not: it moves the centre of the light towards the brighter side by about
``shading * radius / 4`` px (a linear gradient across a flat disc), a bias no detector can
see in the image; it is there to measure that, and is off in the bench's figures unless named.

Only numpy and OpenCV (the twin's renderer also runs on the edge).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["PinLooks", "draw_pin_looks", "erf", "finish", "pin_patches"]


def erf(x: np.ndarray) -> np.ndarray:
    """erf(x) to ~4e-4 (tanh form); numpy has no erf and the edge does not need scipy."""
    return np.tanh(x * (1.1283792 + 0.0894 * x * x))


@dataclass(frozen=True, eq=False)
class PinLooks:
    """Per-pin appearance, fixed for a sensor (a pin keeps its size and paint from frame to
    frame): ``radius`` (N,) px, ``level`` (N,) relative brightness, ``e1``/``e2`` (N,) the
    pin's own ellipticity (as in weak lensing: e = (a - b) / (a + b) along angle
    ``atan2(e2, e1) / 2``), ``profile`` (N,) in -0.9..0.9 (see :func:`pin_patches`)."""

    radius: np.ndarray
    level: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    profile: np.ndarray


def draw_pin_looks(
    rng: np.random.Generator, n: int, radius: float, radius_spread: float, level_spread: float,
    ellipticity: float, profile: float, profile_spread: float,
) -> PinLooks:
    """Seeded per-pin looks for ``n`` pins: radius ``radius * (1 + N(0, radius_spread))``,
    brightness ``1 + N(0, level_spread)`` (both clipped to stay physical), ellipticity of
    standard deviation ``ellipticity`` in a random direction, profile ``profile +
    N(0, profile_spread)`` clipped to -0.9..0.9."""
    r = radius * np.clip(1.0 + rng.normal(0.0, radius_spread, n), 0.5, 1.6)
    lv = np.clip(1.0 + rng.normal(0.0, level_spread, n), 0.4, 1.6)
    e = np.clip(np.abs(rng.normal(0.0, ellipticity, n)), 0.0, 0.6)
    ang = rng.uniform(0.0, 2.0 * math.pi, n)
    prof = np.clip(profile + rng.normal(0.0, profile_spread, n), -0.9, 0.9)
    return PinLooks(np.maximum(r, 0.5), lv, e * np.cos(ang), e * np.sin(ang), prof)


def pin_patches(
    pts: np.ndarray, looks: PinLooks, offs: np.ndarray, centre: tuple[float, float], rim_px: float,
    blur_sigma: float, blur_edge: float, edge_px: float, foreshorten: float, shading: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The light of pins at ``pts`` (N, 2) px (their true centres), relative to each pin's
    peak level: ``(gx (N, P) columns, gy (N, P) rows, values (N, P, P) [pin, row, col])``.

    Per pin: radius ``looks.radius``; an ellipse of that radius's area whose ellipticity is the
    pin's own plus ``foreshorten * (rho / rim_px)**2`` along the direction to ``centre`` (the
    fisheye's foreshortening of a pin tilted towards the rim; rho = distance from ``centre``);
    an edge blurred by ``hypot(blur_sigma + blur_edge * (rho / rim_px)**2, edge_px)`` px
    (defocus growing towards the rim); inside it, brightness ``1 - p * u**2`` for profile
    p > 0 (a brighter middle) or ``1 - |p| * (1 - u**2)`` for p < 0 (ring-lit, a darker
    middle), u = normalised elliptical radius (1 on the rim of the ellipse); and a gradient
    ``1 + shading * t / radius`` (t: px along the outward radial direction), the side facing
    the rim's LEDs brighter. Everything but ``shading`` is point-symmetric about ``pts``.
    """
    x, y = pts[:, 0], pts[:, 1]
    ix, iy = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    gx = ix[:, None] + offs[None, :]
    gy = iy[:, None] + offs[None, :]
    dx = (gx - x[:, None]).astype(np.float32)[:, None, :]  # (N, 1, P)
    dy = (gy - y[:, None]).astype(np.float32)[:, :, None]  # (N, P, 1)
    vx, vy = x - centre[0], y - centre[1]
    rho = np.hypot(vx, vy)
    rel2 = (rho / max(rim_px, 1.0)) ** 2
    ux = np.where(rho > 1e-9, vx / np.maximum(rho, 1e-9), 1.0)
    uy = np.where(rho > 1e-9, vy / np.maximum(rho, 1e-9), 0.0)
    # The radial foreshortening squeezes the pin along (ux, uy): e1 + i e2 = -e exp(2i phi).
    ef = foreshorten * np.minimum(rel2, 1.0)
    cos2, sin2 = ux * ux - uy * uy, 2.0 * ux * uy
    e1 = looks.e1 - ef * cos2
    e2 = looks.e2 - ef * sin2
    e = np.minimum(np.hypot(e1, e2), 0.6)
    q = (1.0 - e) / (1.0 + e)  # axis ratio b / a
    half = 0.5 * np.arctan2(e2, e1)
    ca, sa = np.cos(half), np.sin(half)
    r = looks.radius
    a, b = r / np.sqrt(q), r * np.sqrt(q)  # semi-axes, area pi r^2
    # u^2 = (major / a)^2 + (minor / b)^2 as a quadratic form in (dx, dy)
    qa = (ca * ca / a**2 + sa * sa / b**2).astype(np.float32)[:, None, None]
    qb = (ca * sa * (1.0 / a**2 - 1.0 / b**2)).astype(np.float32)[:, None, None]
    qc = (sa * sa / a**2 + ca * ca / b**2).astype(np.float32)[:, None, None]
    u = np.sqrt(qa * dx * dx + 2.0 * qb * dx * dy + qc * dy * dy)
    s = np.hypot(blur_sigma + blur_edge * np.minimum(rel2, 1.0), edge_px)
    k = (r / (math.sqrt(2.0) * s)).astype(np.float32)[:, None, None]
    vals = 0.5 - 0.5 * erf((u - 1.0) * k)
    p = looks.profile.astype(np.float32)[:, None, None]
    uu = np.minimum(u, 1.0) ** 2
    vals *= np.where(p >= 0, 1.0 - p * uu, 1.0 + p * (1.0 - uu))
    if shading:
        t = dx * ux.astype(np.float32)[:, None, None] + dy * uy.astype(np.float32)[:, None, None]
        vals *= np.maximum(1.0 + np.float32(shading) * t / r.astype(np.float32)[:, None, None], 0.0)
    vals *= looks.level.astype(np.float32)[:, None, None]
    return gx, gy, vals


def finish(
    img: np.ndarray, rng: np.random.Generator, noise_sigma: float, shot_noise: float, gamma: float,
    jpeg_quality: int,
) -> np.ndarray:
    """Linear light ``img`` (H, W) float32 grey levels -> the camera's (H, W) uint8 frame.

    Noise per pixel and frame: Gaussian, variance ``noise_sigma**2 + shot_noise * signal``
    (read noise and photon shot noise; ``shot_noise`` = grey levels per photo-electron, e.g.
    0.05 for a sensor whose 255 levels hold ~5000 e-, more with analogue gain). Then clipping
    to 0..255, the tone curve ``255 * (v / 255) ** gamma`` (1: linear), rounding and, with
    ``jpeg_quality`` > 0, a JPEG round trip at that quality (OpenCV's encoder). ``img`` is
    overwritten.
    """
    if noise_sigma > 0 or shot_noise > 0:
        # OpenCV's generator is ~4x faster than numpy's normal here and thread-local,
        # so seeding it from our generator keeps frames deterministic per seed.
        noise = np.empty_like(img)
        cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
        if shot_noise > 0:
            cv2.randn(noise, np.zeros(1), np.ones(1))
            noise *= np.sqrt(noise_sigma * noise_sigma + shot_noise * np.maximum(img, 0.0))
        else:
            cv2.randn(noise, np.zeros(1), np.full(1, noise_sigma))
        img += noise
    np.clip(img, 0.0, 255.0, out=img)
    if gamma != 1.0:
        img = 255.0 * (img * np.float32(1.0 / 255.0)) ** np.float32(gamma)
    image: np.ndarray = (img + 0.5).astype(np.uint8)
    if jpeg_quality > 0:
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        decoded = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE) if ok else None
        if decoded is None:  # pragma: no cover - OpenCV always encodes a grey uint8 image
            raise RuntimeError("JPEG encoding failed")
        image = decoded
    return image
