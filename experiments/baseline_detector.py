"""The seed papers' pin pipeline, kept only as the baseline that ``bench.edge`` compares with.

What the papers describe (TacThumb: "filtered and thresholded in OpenCV ... contour detection";
GR2 TacTip: each pin "assigned an identity based on its closest pin" in the previous frame
within a 20 px radius, else its previous position): a Gaussian blur, one global threshold over
the whole frame, external contours, centres from each contour's moments, and nearest-neighbour
matching that is not one-to-one (two pins may take the same blob). Written the plain way a user
of OpenCV would, not slowed down on purpose (the matching even uses a k-d tree). Do not use it in
the agent: :mod:`inhand.edge.detect` and :mod:`inhand.edge.track` are the pipeline.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from inhand.edge.detect import to_grey

log = logging.getLogger(__name__)

__all__ = ["BaselineDetector", "BaselineParams", "BaselineTracker"]


@dataclass(frozen=True)
class BaselineParams:
    """``blur``: Gaussian kernel side, px (odd); ``level``: the global grey threshold;
    ``min_area``/``max_area``: contour area limits, px²; ``gate_px``: the search radius;
    ``crop``: (x0, y0, x1, y1) px, a fixed crop to the sensor taken first (as the public
    TacTip code's ``crop`` setting), or None for the whole frame."""

    blur: int = 5
    level: int = 100
    min_area: float = 4.0
    max_area: float = 600.0
    gate_px: float = 20.0
    crop: tuple[int, int, int, int] | None = None


class BaselineDetector:
    """Blur, global threshold, contours, moment centres: ``detect(image) -> (M, 2) float32 px``."""

    def __init__(self, params: BaselineParams | None = None) -> None:
        self.params = params or BaselineParams()

    def detect(self, image: np.ndarray) -> np.ndarray:
        p = self.params
        grey = to_grey(image)
        if p.crop is not None:
            x0, y0, x1, y1 = p.crop
            grey = grey[y0:y1, x0:x1]
        blurred = cv2.GaussianBlur(grey, (p.blur, p.blur), 0)
        _, binary = cv2.threshold(blurred, p.level, 255, cv2.THRESH_BINARY)
        contours, _ = cv2.findContours(binary, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
        centres = []
        for c in contours:
            m = cv2.moments(c)
            if p.min_area <= m["m00"] <= p.max_area:
                centres.append((m["m10"] / m["m00"], m["m01"] / m["m00"]))
        out = np.asarray(centres, np.float32).reshape(-1, 2)
        if p.crop is not None:
            out += np.array(p.crop[:2], np.float32)
        return out


class BaselineTracker:
    """Each pin takes the nearest blob to its previous position within the gate, else keeps it.

    ``update(centres (M, 2)) -> (pins (N, 2) float32, seen (N,) bool)``; identities are the rows
    of ``reference`` (N, 2) px.
    """

    def __init__(self, reference: np.ndarray, params: BaselineParams | None = None) -> None:
        self.params = params or BaselineParams()
        self.reference = np.asarray(reference, np.float32).reshape(-1, 2)
        self.pins = self.reference.copy()

    def reset(self) -> None:
        self.pins = self.reference.copy()

    def update(self, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = np.asarray(centres, np.float32).reshape(-1, 2)
        seen = np.zeros(len(self.pins), bool)
        if len(c):
            d, j = cKDTree(c).query(self.pins, distance_upper_bound=self.params.gate_px)
            seen = np.isfinite(d)
            self.pins[seen] = c[j[seen]]
        return self.pins.copy(), seen
