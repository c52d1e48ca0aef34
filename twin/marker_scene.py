"""The twin's overhead camera: an ArUco marker on the cylinder's end face, rendered as a webcam
would see it (lit unevenly, defocused, noisy, JPEG-compressed), at an exactly known pose.

The marker is drawn on a supersampled canvas (``supersample`` x the output resolution) by an
exact affine map and averaged down (``cv2.INTER_AREA``), so its edges are anti-aliased and its
true centre and angle are known to far below what any detector resolves. Conventions are those
of :mod:`inhand.edge.marker`: pixel centres at integers, the angle of the marker's x axis
counter-clockwise on screen.

:func:`render_marker` is a pure function of its :class:`MarkerView`; the overhead camera source
(:mod:`inhand.twin.overhead`) calls it with the pose it reads from the twin's world.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from inhand.common.config import setting

__all__ = ["MarkerLook", "MarkerView", "render_marker"]


@dataclass(frozen=True)
class MarkerLook:
    """How the camera sees (not where the marker is): image size, the end face around the
    marker, lighting, blur, noise, compression. Units: px, grey levels (0..255)."""

    width: int = setting(640, lo=32, hi=4096)
    height: int = setting(480, lo=32, hi=4096)
    dictionary: str = "4X4_50"
    marker_id: int = setting(7, lo=0, hi=999)
    face_margin: float = setting(0.5, lo=0.15, hi=3.0)     # white end face around the marker, in sides
    background: float = setting(70.0, lo=0.0, hi=255.0)    # the hand and the bench around the face
    black: float = setting(25.0, lo=0.0, hi=255.0)
    white: float = setting(215.0, lo=0.0, hi=255.0)
    vignetting: float = setting(0.25, lo=0.0, hi=0.9)      # light falling off toward the corners
    blur_sigma: float = setting(0.8, lo=0.0, hi=10.0)      # px, Gaussian defocus
    noise_sigma: float = setting(2.0, lo=0.0, hi=50.0)     # grey levels
    jpeg_quality: int = setting(90, lo=0, hi=100)          # 0: no compression
    supersample: int = setting(8, lo=1, hi=16)


@dataclass(frozen=True)
class MarkerView:
    """Where the marker is in the image: ``centre_px`` (x, y), ``angle_deg`` (its x axis,
    counter-clockwise on screen), ``side_px`` (edge length of its black square)."""

    centre_px: tuple[float, float] = (320.0, 240.0)
    angle_deg: float = 0.0
    side_px: float = setting(100.0, lo=8.0, hi=4000.0)
    look: MarkerLook = field(default_factory=MarkerLook)


@functools.lru_cache(maxsize=8)
def _bitmap(dictionary: str, marker_id: int, face_margin: float) -> tuple[np.ndarray, int]:
    """The marker (black square with its bits) on its white face, 0/1 floats, one cell per
    pixel, and the marker's side in cells (bits and black border). Made once per marker: the
    overhead camera draws it every frame (do not write to the array)."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, f"DICT_{dictionary.upper()}"))
    cells = d.markerSize + 2
    marker = cv2.aruco.generateImageMarker(d, marker_id, cells) > 127
    m = int(math.ceil(face_margin * cells))
    face = np.ones((cells + 2 * m, cells + 2 * m), np.float32)
    face[m:m + cells, m:m + cells] = marker
    return face, cells


def render_marker(view: MarkerView, rng: np.random.Generator | None = None) -> np.ndarray:
    """The overhead camera's grey frame ``(height, width)`` uint8 of ``view``; ``rng`` draws
    the noise (None: no noise)."""
    look = view.look
    k = look.supersample
    face, cells = _bitmap(look.dictionary, look.marker_id, look.face_margin)
    n = face.shape[0]
    scale = view.side_px * k / cells  # hi-res px per cell
    # Each cell as r x r bitmap pixels, so that the linear warp's ramp at an edge is at most
    # two hi-res px wide (it is symmetric about the edge: no bias, only anti-aliasing).
    r = max(1, int(math.ceil(scale / 2.0)))
    face = cv2.resize(face, (n * r, n * r), interpolation=cv2.INTER_NEAREST)
    centre_bm = (n * r - 1) / 2.0  # pixel centres at integers: the square's centre
    th = math.radians(view.angle_deg)
    # counter-clockwise on screen with y down: (x, y) -> (x cos + y sin, -x sin + y cos)
    rot = np.array([[math.cos(th), math.sin(th)], [-math.sin(th), math.cos(th)]]) * (scale / r)
    cx, cy = view.centre_px
    # Only the face's bounding box is drawn supersampled; the rest of the frame is background.
    half = (n * r - 1) / 2.0 + 1.0
    box = np.array([[x, y] for x in (-half, half) for y in (-half, half)]) @ rot.T / k  # low-res, about the centre
    x0 = int(max(0, math.floor(cx + box[:, 0].min()) - 2))
    y0 = int(max(0, math.floor(cy + box[:, 1].min()) - 2))
    x1 = int(min(look.width, math.ceil(cx + box[:, 0].max()) + 3))
    y1 = int(min(look.height, math.ceil(cy + box[:, 1].max()) + 3))
    out = np.full((look.height, look.width), look.background, np.float64)
    if x1 > x0 and y1 > y0:
        centre_hi = np.array([(cx - x0 + 0.5) * k - 0.5, (cy - y0 + 0.5) * k - 0.5])
        t = centre_hi - rot @ np.array([centre_bm, centre_bm])
        affine = np.hstack([rot, t[:, None]]).astype(np.float64)
        W, H = (x1 - x0) * k, (y1 - y0) * k
        # the face: white where the bitmap is 1, black where 0; outside it the background
        img = cv2.warpAffine(face, affine, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                             borderValue=0.0)
        inside = cv2.warpAffine(np.ones_like(face), affine, (W, H), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        grey = look.black + np.clip(img, 0.0, 1.0) * (look.white - look.black)
        grey = inside * grey + (1.0 - inside) * look.background
        out[y0:y1, x0:x1] = cv2.resize(grey.astype(np.float32), (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    if look.vignetting:
        yy, xx = np.mgrid[0:look.height, 0:look.width]
        hw, hh = look.width / 2, look.height / 2
        r2 = ((xx - hw) ** 2 + (yy - hh) ** 2) / (hw ** 2 + hh ** 2)
        out *= 1.0 - look.vignetting * r2
    if look.blur_sigma > 0:
        out = np.asarray(cv2.GaussianBlur(out, (0, 0), look.blur_sigma), np.float64)
    if rng is not None and look.noise_sigma > 0:
        out = out + rng.normal(0.0, look.noise_sigma, out.shape)
    frame = np.clip(np.rint(out), 0, 255).astype(np.uint8)
    if look.jpeg_quality:
        ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, look.jpeg_quality])
        assert ok
        decoded = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
        assert decoded is not None
        frame = np.asarray(decoded, np.uint8)
    return frame
