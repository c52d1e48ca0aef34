"""Pin detection: find the pins of a TacTip-family sensor in one camera frame.

Pipeline per frame (everything that does not depend on the frame is computed once per camera):

1. region of interest: the sensor's window, found automatically on the first frame of each
   image size (:func:`find_window`; circle, rectangle or a rim ring with gaps), a configured
   circle, or the whole image;
2. flattening of uneven illumination, in saturating (never wrapping) uint8 arithmetic: the
   frame minus its morphological opening (the background with the pins removed; re-estimated
   every ``background_every`` frames, since a fixed camera's lighting changes slowly), or
   minus a box blur of every frame; outside the region of interest the background is 255, so
   the subtraction masks too;
3. a threshold on the flattened window (Otsu's level from a subsample, estimated with the
   background, or a fixed level);
4. connected components, kept when their area, their fill of the ellipse of their
   (intensity-weighted) second moments and the ratio of those moments look like a pin and
   they do not touch the edge of the region of interest (rim, glints) or of the frame;
5. sub-pixel centres: each blob's centroid weighted by its flattened intensity above the
   threshold (the weight falls to zero at the blob's edge, so pixels flickering in and out of
   the blob do not move it); optionally (``centre = "refine"``) refined on the flattened frame,
   skirt included, by a smooth window taken to its fixed point (:mod:`inhand.edge.centre`):
   the centre of symmetry of the pin's light, whatever the threshold, the pin's size and
   profile, at about half the error and 0.1-0.2 ms more per frame.

Coordinates are image pixels, x to the right (column) and y down (row), with the centre of
pixel (row i, column j) at (x, y) = (j, i), as in OpenCV.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from inhand.common.config import setting
from inhand.edge.centre import refine_centres

log = logging.getLogger(__name__)

__all__ = [
    "DetectParams", "DetectStats", "Detection", "PinDetector", "Window", "WindowFit",
    "circle_mask", "find_window", "to_grey",
]


@dataclass(frozen=True)
class DetectParams:
    """Settings of :class:`PinDetector` (the ``[detect]`` section of a config file).

    Region of interest. ``roi``: ``"auto"`` finds the sensor's window on the first frame of
    each image size; ``"circle"`` uses ``roi_centre`` (x, y px) and ``roi_radius`` (px);
    ``"none"`` the whole image. A found window keeps ``roi_margin`` px away from the bright
    structure around it (surround, rim ring and the glints on them; see :func:`find_window`).

    Flattening. ``flatten``: ``"open"`` subtracts the frame's opening by a ``flatten_size`` px
    square (larger than a pin), re-estimated every ``background_every`` frames; ``"blur"``
    subtracts a ``flatten_size`` px box blur of every frame; ``"none"`` (binarised frames).

    Threshold. ``threshold``: ``"otsu"`` (``otsu_scale`` times Otsu's level on the flattened
    window, never below ``min_level``; with ``"open"``, estimated with the background) or
    ``"fixed"`` at ``level`` grey levels above the background. Otsu's level splits the pins'
    light from the background about halfway up a typical pin, so pins much dimmer than the
    others (paint, a corner's vignetting, a dim exposure) and tiny pins fall below it or keep
    too few pixels: ``otsu_scale`` < 1 keeps them (0.8, from the dev seeds of ``bench.edge``'s
    unkind table; lower merges blurred neighbours). Binary frames are split the same at any
    level. ``noise_floor``: the level is never below the flattened window's median plus this
    many times its noise (interquartile range / 1.349), so a dim, noisy frame (whose Otsu level
    falls into the noise) does not join its pins through the background; 0: off.

    Shape. A blob is a pin when its area is ``min_area..max_area`` px², it fills at least
    ``min_fill`` of the ellipse of its (intensity-weighted) second moments (1 for an even
    ellipse, more for a pin brighter in its middle; arcs, crescents and merged pins fill
    less), the ratio of its minor to major second moment is at least ``min_inertia``, and
    (``reject_edge``) it does not touch the edge of the region of interest or of the frame.
    ``min_area_ratio``: a blob is a pin only if its area is at least this fraction of the
    median area of the frame's other pins (scale-free: the pins of one sensor are of a size,
    within a factor of 2-3 across its window; fragments of glare on a rim and crumbs split off
    a pin are far smaller: on the 331-pin TacTip's real frames pins are 0.6-2x their frame's
    median, its glare fragments 0.02-0.3x); 0: off.

    Centres. ``centre``: ``"threshold"`` (the threshold-weighted centroid) or ``"refine"``
    (that centroid refined by ``centre_steps`` steps of a windowed centroid on the flattened
    frame, window radius the frame's mean blob equivalent radius + ``centre_margin`` px; see
    :mod:`inhand.edge.centre`: about half the error, and 0.1-0.2 ms more per frame, which puts
    the 127-pin 640x480 pipeline just above half the papers' time, so it is not the default).
    """

    roi: Literal["auto", "circle", "none"] = "auto"
    roi_centre: tuple[float, float] = (0.0, 0.0)
    roi_radius: float = setting(0.0, lo=0.0, hi=1e5)
    roi_margin: float = setting(2.0, lo=0.0, hi=100.0)
    flatten: Literal["open", "blur", "none"] = "open"
    flatten_size: int = setting(21, lo=3, hi=255)
    background_every: int = setting(30, lo=1, hi=100000)
    threshold: Literal["otsu", "fixed"] = "otsu"
    level: float = setting(30.0, lo=0.0, hi=254.0)
    min_level: float = setting(8.0, lo=0.0, hi=254.0)
    otsu_scale: float = setting(0.8, lo=0.05, hi=2.0)
    noise_floor: float = setting(4.0, lo=0.0, hi=100.0)
    min_area: int = setting(5, lo=1, hi=100000)
    max_area: int = setting(600, lo=1, hi=1000000)
    min_fill: float = setting(0.6, lo=0.0, hi=1.0)
    min_inertia: float = setting(0.3, lo=0.0, hi=1.0)
    min_area_ratio: float = setting(0.25, lo=0.0, hi=1.0)
    reject_edge: bool = True
    centre: Literal["refine", "threshold"] = "threshold"
    centre_margin: float = setting(1.5, lo=0.0, hi=20.0)
    centre_steps: int = setting(1, lo=0, hi=20)

    def __post_init__(self) -> None:
        if self.min_area > self.max_area:
            raise ValueError(f"min_area ({self.min_area}) is above max_area ({self.max_area})")
        if self.roi == "circle" and self.roi_radius <= 0:
            raise ValueError("roi = 'circle' needs roi_radius > 0 (px) and roi_centre = [x, y]")
        if self.flatten_size % 2 == 0:
            raise ValueError(f"flatten_size must be odd, got {self.flatten_size}")


@dataclass(frozen=True)
class Window:
    """A circular region of interest: centre (cx, cy) px, radius r px."""

    cx: float
    cy: float
    r: float


@dataclass(frozen=True)
class DetectStats:
    """What the detector saw in one frame (for health reports and tuning)."""

    threshold: float  # grey levels above the flattened background
    components: int  # connected components above the threshold
    rejected: int  # components that did not look like pins
    window: Window | None  # the region of interest used, None for the whole image

    def as_dict(self) -> dict[str, float | int | None]:
        w = self.window
        return {
            "threshold": self.threshold,
            "components": self.components,
            "rejected": self.rejected,
            "roi_cx": None if w is None else w.cx,
            "roi_cy": None if w is None else w.cy,
            "roi_r": None if w is None else w.r,
        }


@dataclass(frozen=True, eq=False)
class Detection:
    """The pins found in one frame.

    ``centres``: (M, 2) float32 px (x, y), in no particular order; ``areas``: (M,) int32 px²;
    ``stats``: detector statistics. ``labels``: the connected-component label image of the
    region searched, (h, w) uint16 or int32, whose pixel (row i, column j) is the image's
    (x, y) = (j + origin[0], i + origin[1]); ``blob_of_label``: (labels' count,) int32, the
    row in ``centres`` of each label's blob, -1 for background and rejected components. Both
    None when the centres did not come from a label image (the tracker then finds blobs by
    their centres alone).
    """

    centres: np.ndarray
    areas: np.ndarray
    stats: DetectStats = field(default_factory=lambda: DetectStats(0.0, 0, 0, None))
    labels: np.ndarray | None = None
    blob_of_label: np.ndarray | None = None
    origin: tuple[int, int] = (0, 0)

    def __len__(self) -> int:
        return int(self.centres.shape[0])


def to_grey(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 as is, (H, W, 3) BGR or (H, W, 4) BGRA uint8 to grey (H, W) uint8."""
    if image.dtype != np.uint8:
        raise ValueError(f"frames must be uint8, got {image.dtype}")
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
    if image.ndim == 3 and image.shape[2] == 1:
        return image[:, :, 0]
    raise ValueError(f"frames must be (H, W) grey or (H, W, 3) BGR, got shape {image.shape}")


@dataclass(frozen=True, eq=False)
class WindowFit:
    """The sensor's window found in a frame.

    ``disc``: the largest disc free of bright structure (px); ``mask``: (H, W) bool, the
    pixels where pins may be (the free region around the disc, at ``margin`` px from any
    structure; any shape: circle, rectangle, ellipse); ``closed``: True when structure
    surrounds the window completely (a camera frame's surround), False when the region was
    cut at the inner edge of a rim ring with gaps (as in binarised frames); ``structure``:
    (H, W) bool, the bright structure itself.
    """

    disc: Window
    mask: np.ndarray
    closed: bool
    structure: np.ndarray


def find_window(
    image: np.ndarray, max_pin_area: int = 600, margin: float = 2.0, min_coverage: float = 0.4,
) -> WindowFit | None:
    """The sensor's window in a frame, or None when nothing bounds it.

    Bright *structure* is every bright connected component larger than ``max_pin_area`` px²:
    the bright surround of a camera frame, the rim ring of a binarised frame, glints merged
    into either. Smaller bright blobs (pins) are holes in it. The window is the free region
    (at least ``margin`` px from structure) around the largest disc free of structure.

    When that region leaks out to the image border (a rim ring with gaps, as binarised
    frames show it), it is cut at the rim's inner edge instead: per direction from the
    disc's centre, the nearest structure within 15 % beyond the disc, interpolated across
    the gaps, so that crumbs of rim inside a gap stay outside while a pin in front of the
    gap stays inside. When structure lies just beyond the disc in less than ``min_coverage``
    of the (visible) directions, nothing bounds the pins (a frame without surround or ring):
    None.

    ``image``: (H, W) grey or (H, W, 3) BGR uint8. Runs once per camera, not per frame.
    """
    grey = to_grey(image)
    blurred = cv2.GaussianBlur(grey, (5, 5), 0)
    _, bright = cv2.threshold(blurred, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(bright, connectivity=8)
    big = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] > max_pin_area) + 1
    if big.size == 0:
        return None
    structure = np.isin(labels, big)
    # The image border does not bound the disc: a window may reach past the frame.
    dist = cv2.distanceTransform((~structure).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    _, r, _, (x, y) = cv2.minMaxLoc(dist)
    disc = Window(float(x), float(y), float(r))
    k = 2 * int(np.ceil(margin)) + 1
    near = cv2.dilate(structure.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    _, regions = cv2.connectedComponents((near == 0).astype(np.uint8), connectivity=4)
    region = regions == regions[y, x]
    closed = not (region[0].any() or region[-1].any() or region[:, 0].any() or region[:, -1].any())
    if not closed:
        rim = _inner_rim(structure, disc, min_coverage)
        if rim is None:
            return None
        region &= rim
    log.debug("window: disc at (%.0f, %.0f) px radius %.1f px, %s, %d px",
              disc.cx, disc.cy, disc.r, "closed" if closed else "open", int(region.sum()))
    return WindowFit(disc, region, closed, structure)


def _inner_rim(structure: np.ndarray, disc: Window, min_coverage: float, bins: int = 180) -> np.ndarray | None:
    """(H, W) bool: the pixels inside the rim's inner edge (see :func:`find_window`), or None
    when structure lies just beyond the disc in less than ``min_coverage`` of directions."""
    h, w = structure.shape
    ys, xs = np.nonzero(structure)
    dx, dy = xs - disc.cx, ys - disc.cy
    rho = np.hypot(dx, dy)
    band = rho <= 1.15 * disc.r + 1.0
    b = ((np.arctan2(dy[band], dx[band]) + np.pi) / (2 * np.pi) * bins).astype(int) % bins
    edge = np.full(bins, np.inf)
    np.minimum.at(edge, b, rho[band])
    # Directions whose rim lies outside the image cannot be judged: not counted either way.
    angles = (np.arange(bins) + 0.5) / bins * 2 * np.pi - np.pi
    px = disc.cx + 1.05 * disc.r * np.cos(angles)
    py = disc.cy + 1.05 * disc.r * np.sin(angles)
    visible = (px >= 0) & (px <= w - 1) & (py >= 0) & (py <= h - 1)
    seen = np.isfinite(edge)
    if seen.sum() < max(3.0, min_coverage * max(int(visible.sum()), 1)):
        return None
    edge = np.interp(angles, angles[seen], edge[seen], period=2 * np.pi)
    yy, xx = np.mgrid[0:h, 0:w]
    theta = np.arctan2(yy - disc.cy, xx - disc.cx)
    inside: np.ndarray = np.hypot(xx - disc.cx, yy - disc.cy) < np.interp(theta, angles, edge, period=2 * np.pi)
    return inside


def circle_mask(shape: tuple[int, int], window: Window) -> np.ndarray:
    """(H, W) bool: the pixels whose centres lie in the disc ``window``."""
    h, w = shape
    yy, xx = np.ogrid[0:h, 0:w]
    return (xx - window.cx) ** 2 + (yy - window.cy) ** 2 <= window.r ** 2


class _Setup:
    """What one image size needs: crop, masks, kernels (fixed), the cached background and
    threshold (re-estimated every ``background_every`` frames)."""

    def __init__(self, params: DetectParams, shape: tuple[int, int], window: Window | None,
                 roi: np.ndarray | None):
        h, w = shape
        self.window = window
        if roi is None:
            self.y0, self.y1, self.x0, self.x1 = 0, h, 0, w
            self.mask = None
            inside = np.ones((h, w), bool)
        else:
            if not roi.any():
                raise ValueError(f"the region of interest holds no pixel of the {w}x{h} frame")
            rows, cols = np.flatnonzero(roi.any(axis=1)), np.flatnonzero(roi.any(axis=0))
            self.y0, self.y1 = int(rows[0]), int(rows[-1]) + 1
            self.x0, self.x1 = int(cols[0]), int(cols[-1]) + 1
            inside = roi[self.y0:self.y1, self.x0:self.x1]
            self.mask = inside.astype(np.uint8) * 255
        # The outermost pixels inside, and those on the image border: a blob touching them
        # was cut by the window's edge (rim, glints) or by the frame.
        inner = cv2.erode(inside.astype(np.uint8), np.ones((3, 3), np.uint8),
                          borderType=cv2.BORDER_CONSTANT, borderValue=0)
        self.edge = np.flatnonzero(inside & (inner == 0))
        ch, cw = self.y1 - self.y0, self.x1 - self.x0
        # Pixel coordinates as x + iy: one gather fetches both (the real and imaginary parts
        # are views), cheaper than two.
        self.xy = np.tile(np.arange(cw, dtype=np.float64), ch) + 1j * np.repeat(np.arange(ch, dtype=np.float64), cw)
        # 16-bit labels are cheaper; they cannot overflow when even one component every
        # other row and column (the most 8-connected components there can be) fits.
        self.label_type = cv2.CV_16U if -(-ch // 2) * -(-cw // 2) < 65535 else cv2.CV_32S
        k = params.flatten_size
        self.kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))
        # 255 outside the region of interest: OR-ed into a background, subtracting it masks.
        self.outside = None if self.mask is None else 255 - self.mask
        self.background: np.ndarray | None = None
        if params.flatten == "none":
            self.background = self._masked(np.zeros((ch, cw), np.uint8))
        self.frames = 0
        self.level: float | None = None

    def _masked(self, background: np.ndarray) -> np.ndarray:
        return background if self.outside is None else cv2.bitwise_or(background, self.outside)

    def flatten(self, params: DetectParams, crop: np.ndarray) -> tuple[np.ndarray, float]:
        """The crop (ch, cw) uint8 minus its background (0 outside the region of interest),
        and the threshold to apply to it."""
        if params.flatten == "blur":
            flat = cv2.subtract(crop, self._masked(cv2.blur(crop, (params.flatten_size,) * 2)))
            return flat, self._threshold(params, flat, self.mask)
        fresh = self.frames % params.background_every == 0
        self.frames += 1
        if self.background is None or (fresh and params.flatten == "open"):
            self.background = self._masked(cv2.morphologyEx(crop, cv2.MORPH_OPEN, self.kernel))
        flat = cv2.subtract(crop, self.background)
        if fresh or self.level is None:
            # A static background's threshold is as static: re-estimated with it.
            self.level = self._threshold(params, flat, self.mask)
        return flat, self.level

    @staticmethod
    def _threshold(params: DetectParams, flat: np.ndarray, mask: np.ndarray | None = None) -> float:
        if params.threshold == "fixed":
            return params.level
        # Otsu's level from 1/16 of the pixels: the histogram is as good, far cheaper.
        sub = flat[::4, ::4].copy()
        t, _ = cv2.threshold(sub, 0, 1, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
        level = max(float(t) * params.otsu_scale, params.min_level)
        if params.noise_floor > 0:
            # The flattened window is mostly background: its median and quartiles are the
            # background's level and noise (pins are the top few per cent).
            values = sub.ravel() if mask is None else sub[mask[::4, ::4] > 0]
            if values.size:
                cum = np.cumsum(np.bincount(values, minlength=256))
                q1, q2, q3 = np.searchsorted(cum, np.array([0.25, 0.5, 0.75]) * cum[-1])
                level = max(level, float(q2) + params.noise_floor * float(q3 - q1) / 1.349)
        return level


class PinDetector:
    """Finds pins in frames: ``detect(image) -> Detection``.

    One detector serves one camera (and one thread): the region of interest, masks and
    kernels are built on the first frame of each image size and reused, the background is
    cached between re-estimates; :meth:`reset` forgets all of it (a camera was moved or
    replaced, or the next frames come from elsewhere).
    """

    def __init__(self, params: DetectParams | None = None) -> None:
        self.params = params or DetectParams()
        self._setups: dict[tuple[int, int], _Setup] = {}

    def reset(self) -> None:
        self._setups.clear()

    def window(self, image: np.ndarray) -> Window | None:
        """The region of interest used for frames of this image's size (found if needed)."""
        return self._setup(image).window

    def _setup(self, image: np.ndarray) -> _Setup:
        shape = (int(image.shape[0]), int(image.shape[1]))
        s = self._setups.get(shape)
        if s is None:
            p = self.params
            win: Window | None = None
            roi: np.ndarray | None = None
            if p.roi == "circle":
                win = Window(p.roi_centre[0], p.roi_centre[1], p.roi_radius)
                roi = circle_mask(shape, win)
            elif p.roi == "auto":
                fit = find_window(image, p.max_area, p.roi_margin)
                if fit is None:
                    log.debug("no sensor window in the %dx%d frame: searching the whole image", *shape[::-1])
                else:
                    win, roi = fit.disc, fit.mask
                    log.debug("sensor window found: disc at (%.1f, %.1f) px, radius %.1f px (%s)",
                             win.cx, win.cy, win.r, "closed" if fit.closed else "rim with gaps")
            s = self._setups[shape] = _Setup(p, shape, win, roi)
        return s

    def detect(self, image: np.ndarray) -> Detection:
        """Pins in ``image`` ((H, W) grey or (H, W, 3) BGR uint8): centres (M, 2) float32 px."""
        p = self.params
        s = self._setup(image)
        crop = image[s.y0:s.y1, s.x0:s.x1]
        if crop.ndim == 3:
            crop = to_grey(crop)
        flat, t = s.flatten(p, crop)
        _, binary = cv2.threshold(flat, t, 1, cv2.THRESH_BINARY)
        n, labels = cv2.connectedComponentsWithAlgorithm(binary, 8, s.label_type, cv2.CCL_SPAGHETTI)
        centres, areas, keep = self._blobs(s, flat, binary, labels, n, float(t))
        if p.centre == "refine":
            centres = refine_centres(flat, centres, areas, p.centre_margin, p.centre_steps)
        det_stats = DetectStats(float(t), n - 1, n - 1 - len(areas), s.window)
        if s.x0 or s.y0:
            centres += np.array([s.x0, s.y0], np.float32)
        blob_of_label = np.full(max(n, 1), -1, np.int32)
        blob_of_label[keep] = np.arange(len(keep), dtype=np.int32)
        return Detection(centres, areas, det_stats, labels, blob_of_label, (s.x0, s.y0))

    def _blobs(
        self, s: _Setup, flat: np.ndarray, binary: np.ndarray, labels: np.ndarray, n: int, t: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centres (K, 2) float32 (crop px), areas (K,) and labels (K,) of the components
        that are pins."""
        p = self.params
        if n <= 1:
            return np.zeros((0, 2), np.float32), np.zeros(0, np.int32), np.zeros(0, np.intp)
        idx = np.flatnonzero(binary.view(bool))
        lab = labels.ravel()[idx].astype(np.intp)
        area = np.bincount(lab, minlength=n)
        ok = (area >= p.min_area) & (area <= p.max_area)
        ok[0] = False
        if p.reject_edge:
            ok[labels.ravel()[s.edge]] = False
        # Weights fall to 0 at the threshold: edge pixels that flicker in and out of a blob
        # move its centre by (almost) nothing. Moments are intensity-weighted throughout.
        w = flat.ravel()[idx] - (t - 0.5)
        xy = s.xy[idx]
        xs, ys = xy.real, xy.imag
        wx, wy = w * xs, w * ys
        sw = np.bincount(lab, w, n)
        sw[0] = 1.0
        mx = np.bincount(lab, wx, n) / sw
        my = np.bincount(lab, wy, n) / sw
        if p.min_fill > 0 or p.min_inertia > 0:
            # Shape from the second moments about the centre (pixels are unit squares: + 1/12).
            sxx = np.bincount(lab, wx * xs, n) / sw - mx * mx + 1 / 12
            syy = np.bincount(lab, wy * ys, n) / sw - my * my + 1 / 12
            sxy = np.bincount(lab, wx * ys, n) / sw - mx * my
            half_tr, det = (sxx + syy) / 2, np.maximum(sxx * syy - sxy * sxy, 1e-12)
            root = np.sqrt(np.maximum(half_tr * half_tr - det, 0.0))
            # An even blob fills exactly the ellipse of its second moments (area 4 pi
            # sqrt(det)), a pin brighter in its middle more; arcs of a rim, crescents and
            # merged pins fill less of theirs.
            ok &= area >= p.min_fill * 4 * np.pi * np.sqrt(det)
            ok &= (half_tr - root) >= p.min_inertia * (half_tr + root)
        if p.min_area_ratio > 0 and ok.any():
            ok &= area >= p.min_area_ratio * float(np.median(area[ok]))
        keep = np.flatnonzero(ok)
        centres = np.empty((keep.size, 2), np.float32)
        centres[:, 0] = mx[keep]
        centres[:, 1] = my[keep]
        return centres, area[keep].astype(np.int32), keep
