"""ArUco markers in an image: each one's centre and the direction of its x axis, to a few
hundredths of a degree (the ground truth of an overhead camera, as seed 001 measured its
classes' orientations by video).

:func:`find_markers` detects the markers with OpenCV's ArUco detector, refines the four corners
to sub-pixel accuracy (each corner where two of the outline's four edges cross, each edge a
line fitted to its sub-pixel edge points) and derives the pose
from all four with :func:`pose_from_corners`: the centre where the diagonals cross (exact under
perspective), the x axis from all four edges (the top and bottom edges, and the left and right
ones turned by 90 degrees), so one corner's error is averaged with three others'.

Conventions (image pixels, x right, y down, pixel centres at integers as in OpenCV):

- corners: ``(4, 2)`` float px, in ArUco's order: top-left, top-right, bottom-right,
  bottom-left of the marker as printed;
- ``angle_deg``: the direction of the marker's x axis (parallel to its top edge, from the
  top-left toward the top-right corner), counter-clockwise on screen from the image's x axis,
  in (-180, 180].
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["DICTIONARIES", "MarkerDetection", "find_markers", "pose_from_corners", "top_edge_angle"]

#: The ArUco dictionaries by their names in OpenCV, without the ``DICT_`` prefix.
DICTIONARIES = tuple(sorted({n[5:].upper() for n in dir(cv2.aruco) if n.startswith("DICT_")}))


@dataclass(frozen=True)
class MarkerDetection:
    """One marker: its ``id``, ``centre_px`` (x, y), ``angle_deg`` (see the module docstring),
    ``side_px`` (mean edge length) and the refined ``corners`` ((4, 2) px)."""

    id: int
    centre_px: tuple[float, float]
    angle_deg: float
    side_px: float
    corners: np.ndarray

    def as_dict(self) -> dict[str, object]:
        return {"id": self.id, "centre_px": [round(self.centre_px[0], 4), round(self.centre_px[1], 4)],
                "angle_deg": round(self.angle_deg, 4)}


def dictionary(name: str) -> cv2.aruco.Dictionary:
    """The ArUco dictionary called ``name`` (e.g. ``4X4_50``); ValueError naming the choices."""
    key = f"DICT_{name.upper()}"
    if not hasattr(cv2.aruco, key):
        raise ValueError(f"unknown ArUco dictionary {name!r}; one of {', '.join(DICTIONARIES)}")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, key))


def _wrap(angle: float) -> float:
    """Degrees into (-180, 180]."""
    a = math.fmod(angle, 360.0)
    if a <= -180.0:
        a += 360.0
    elif a > 180.0:
        a -= 360.0
    return a


def pose_from_corners(corners: np.ndarray) -> tuple[tuple[float, float], float, float]:
    """Centre (px), x-axis angle (deg, counter-clockwise on screen) and mean side (px) of a
    marker from its four corners ((4, 2) px, ArUco's order)."""
    c = np.asarray(corners, dtype=np.float64).reshape(4, 2)
    # the diagonals c0-c2 and c1-c3 cross at the centre, also in perspective
    d1, d2 = c[2] - c[0], c[3] - c[1]
    den = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(den) < 1e-12:
        centre = c.mean(axis=0)
    else:
        r = c[1] - c[0]
        t = (r[0] * d2[1] - r[1] * d2[0]) / den
        centre = c[0] + t * d1
    # x axis: top (c0->c1) and bottom (c3->c2) edges, plus the left (c0->c3) and right (c1->c2)
    # edges turned by 90 degrees: in image coordinates (y down) the marker's y axis (a, b)
    # turned onto its x axis is (b, -a)
    left, right = c[3] - c[0], c[2] - c[1]
    u = (c[1] - c[0]) + (c[2] - c[3]) + np.array([left[1], -left[0]]) + np.array([right[1], -right[0]])
    angle = _wrap(math.degrees(math.atan2(-u[1], u[0])))
    side = float(np.mean(np.linalg.norm(np.diff(np.vstack([c, c[:1]]), axis=0), axis=1)))
    return (float(centre[0]), float(centre[1])), angle, side


def top_edge_angle(corners: np.ndarray) -> float:
    """The x axis from the top edge alone (the naive estimate the bench compares against)."""
    c = np.asarray(corners, dtype=np.float64).reshape(4, 2)
    u = c[1] - c[0]
    return _wrap(math.degrees(math.atan2(-u[1], u[0])))


@functools.lru_cache(maxsize=16)
def _detector(name: str, refine: bool) -> cv2.aruco.ArucoDetector:
    """The detector of a dictionary (made once: the truth agent calls it every frame)."""
    params = cv2.aruco.DetectorParameters()
    # OpenCV's own sub-pixel refinement first; find_markers refines again on the outline.
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX if refine else cv2.aruco.CORNER_REFINE_NONE
    params.cornerRefinementWinSize = 5
    params.cornerRefinementMaxIterations = 50
    params.cornerRefinementMinAccuracy = 0.001
    return cv2.aruco.ArucoDetector(dictionary(name), params)


def _edge_line(img: np.ndarray, a: np.ndarray, b: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The marker's outline between corners ``a`` and ``b`` as a line (a point, a unit
    direction), from the sub-pixel edge position along each normal, between the black border
    (inside) and the white face (outside). The ends
    (a fifth of the edge at each corner) are left out: corners are where edges bend."""
    d = b - a
    length = float(np.hypot(*d))
    if length < 8:
        return None
    d = d / length
    n = np.array([d[1], -d[0]])  # outward: the corners go clockwise on screen (y down)
    s = np.arange(0.2 * length, 0.8 * length, 0.5)
    offsets = np.linspace(-reach, reach, int(2 * reach / 0.25) + 1)
    pts = a[None, None, :] + s[:, None, None] * d + offsets[None, :, None] * n  # (S, O, 2)
    prof = cv2.remap(img, pts[..., 0].astype(np.float32), pts[..., 1].astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
    q = max(1, len(offsets) // 4)
    inner, outer = np.median(prof[:, :q], axis=1), np.median(prof[:, -q:], axis=1)
    keep = outer - inner > 20.0  # a real edge: enough contrast
    if keep.sum() < 4:
        return None
    rows = np.nonzero(keep)[0]
    # The edge is where the dark side's area ends: the integral of (1 - g) over the window, g the
    # profile scaled 0 (black) .. 1 (white). For an area-sampled step under any symmetric blur
    # this is exact (a halfway crossing interpolated between pixels is biased by up to ~0.1 px
    # on a sharp edge along the pixel grid).
    g = (prof[rows] - inner[rows, None]) / (outer[rows] - inner[rows])[:, None]
    h = offsets[1] - offsets[0]
    off = offsets[0] + h * (np.sum(1.0 - g, axis=1) - 0.5 * ((1.0 - g[:, 0]) + (1.0 - g[:, -1])))
    edge = a + s[rows, None] * d + off[:, None] * n
    centre = edge.mean(axis=0)
    _, _, vt = np.linalg.svd(edge - centre, full_matrices=False)
    direction = vt[0] if vt[0] @ d > 0 else -vt[0]
    return centre, direction


def _intersect(p: tuple[np.ndarray, np.ndarray], q: tuple[np.ndarray, np.ndarray]) -> np.ndarray | None:
    (a, u), (b, v) = p, q
    den = u[0] * v[1] - u[1] * v[0]
    if abs(den) < 1e-9:
        return None
    r = b - a
    return a + (r[0] * v[1] - r[1] * v[0]) / den * u


def _refine(gray: np.ndarray, corners: np.ndarray, cells: int) -> np.ndarray:
    """Corners as the intersections of the four outline edges, each fitted to its sub-pixel
    edge points (:func:`_edge_line`); the detector's corners where an edge cannot be fitted."""
    c = corners.reshape(4, 2).astype(np.float64)
    side = float(np.mean(np.linalg.norm(np.diff(np.vstack([c, c[:1]]), axis=0), axis=1)))
    reach = float(np.clip(0.45 * side / cells, 1.0, 6.0))  # inside the black border, a cell wide
    img = gray.astype(np.float32)
    lines = [_edge_line(img, c[i], c[(i + 1) % 4], reach) for i in range(4)]
    out = c.copy()
    for i in range(4):  # corner i lies on edges i-1 (into it) and i (out of it)
        p, q = lines[i - 1], lines[i]
        if p is not None and q is not None:
            hit = _intersect(p, q)
            if hit is not None and np.hypot(*(hit - c[i])) < 0.5 * reach + 2.0:
                out[i] = hit
    return out


def find_markers(image: np.ndarray, dictionary_name: str = "4X4_50", *, refine: bool = True) -> list[MarkerDetection]:
    """Every marker of ``dictionary_name`` in ``image`` (grey ``(H, W)`` or BGR ``(H, W, 3)``
    uint8), sorted by id. ``refine=False``: OpenCV's raw corners (for comparison only)."""
    if image.ndim == 3:
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    elif image.ndim == 2:
        gray = image
    else:
        raise ValueError(f"image must be (H, W) or (H, W, 3), got shape {image.shape}")
    if gray.dtype != np.uint8:
        raise ValueError(f"image must be uint8, got {gray.dtype}")
    det = _detector(dictionary_name, refine)
    found, ids, _ = det.detectMarkers(gray)
    cells = det.getDictionary().markerSize + 2  # the bits and the black border
    out: list[MarkerDetection] = []
    if ids is None or len(found) == 0:
        return out
    for quad, mid in zip(found, ids.ravel(), strict=True):
        corners = quad.reshape(4, 2).astype(np.float64)
        if refine:
            corners = _refine(gray, corners, cells)
        centre, angle, side = pose_from_corners(corners)
        out.append(MarkerDetection(int(mid), centre, angle, side, corners))
    return sorted(out, key=lambda m: (m.id, m.centre_px))
