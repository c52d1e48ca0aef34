"""Pin layouts of the simulated sensors, in skin coordinates (mm).

Skin frame, the same for every sensor: ``x`` is the rolling direction (TacThumb: along the
thumb, from its tip towards the palm; GR2 TacTip: along the gripper's palm axis, away from the
palm), ``y`` is across it (along the cylinder's axis). A layout also says, per pin, how far it
is from the skin's clamped edge, because pins close to it move less (the skin is held there).

TacThumb (seed 000): 26 white pins at 4 mm pitch "in a regular rectangular layout" on a pad
about 100 mm long. 26 = 2 x 13 is the only rectangular arrangement that fits a thumb, so the
layout is **13 rows along the thumb x 2 columns across it**, rows at x = 14, 18, ..., 62 mm
from the tip, columns at y = -2 and +2 mm. Why there: the cylinder rolls from 15 mm to 35 mm
from the tip, so the rows cover that range with 1 pitch to spare on the tip side and ~6
pitches on the palm side; near the tip only a few rows lie inside the contact's reach, which
is what makes localisation worse there (the paper's Fig. 8). Rows are what the paper's Fig. 7
shows "moving in unison". The webcam sees this part of the pad only.

TacTip (seed 001 and the standard tip): centred-hexagonal rings, 1 + 3k(k+1) pins for k rings
(7, 19, 37, 61, 91, 127, 169, 217, 271, 331, ...): 127 pins = 6 rings, 331 pins = 10 rings,
as on real TacTips. The flat hexagonal grid (``x, y`` = arc length on the cap from its apex,
i.e. an azimuthal-equidistant unrolling of the dome) is wrapped on a spherical cap of the
given tip diameter (40 mm) and height (20 mm: a hemisphere). The outermost ring sits at
``coverage`` of the arc from apex to rim; by default the hexagon's corners point up and down
in the image, as on the real 127-pin frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "CapGeometry",
    "Layout",
    "hex_count",
    "hex_rings",
    "hexagonal_grid",
    "tacthumb_layout",
    "tactip_layout",
]


@dataclass(frozen=True, eq=False)
class CapGeometry:
    """A spherical cap: ``tip_diameter_mm`` across its rim, ``height_mm`` from rim plane to apex.

    ``sphere_radius_mm`` and ``rim_angle_rad`` (polar angle of the rim seen from the sphere's
    centre) follow. A hemisphere has height = diameter / 2.
    """

    tip_diameter_mm: float = 40.0
    height_mm: float = 20.0

    def __post_init__(self) -> None:
        r = self.tip_diameter_mm / 2.0
        if not (self.tip_diameter_mm > 0 and 0 < self.height_mm <= r):
            raise ValueError(
                f"cap of diameter {self.tip_diameter_mm} mm and height {self.height_mm} mm: "
                "need diameter > 0 and 0 < height <= diameter / 2 (at most a hemisphere)"
            )

    @property
    def sphere_radius_mm(self) -> float:
        r, h = self.tip_diameter_mm / 2.0, self.height_mm
        return (r * r + h * h) / (2.0 * h)

    @property
    def rim_angle_rad(self) -> float:
        return math.asin(min(1.0, self.tip_diameter_mm / 2.0 / self.sphere_radius_mm))

    @property
    def rim_arc_mm(self) -> float:
        """Arc length from the apex to the rim, mm."""
        return self.sphere_radius_mm * self.rim_angle_rad


@dataclass(frozen=True, eq=False)
class Layout:
    """Pins of one sensor in its skin frame.

    ``pins_mm``: (N, 2) float64 mm (x rolling direction, y across). ``edge_mm``: (N,) mm from
    each pin to the clamped edge of the skin. ``pitch_mm``: pin spacing. ``kind``:
    ``"tacthumb"`` (flat pad, x measured from the thumb's tip) or ``"tactip"`` (x, y are arc
    lengths from the cap's apex; ``cap`` gives the dome).
    """

    kind: str
    pins_mm: np.ndarray
    edge_mm: np.ndarray
    pitch_mm: float
    cap: CapGeometry | None = None

    def __post_init__(self) -> None:
        p = np.asarray(self.pins_mm, dtype=np.float64)
        e = np.asarray(self.edge_mm, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 2 or e.shape != (p.shape[0],):
            raise ValueError(f"layout needs pins (N, 2) and edge (N,), got {p.shape} and {e.shape}")
        p.setflags(write=False)
        e.setflags(write=False)
        object.__setattr__(self, "pins_mm", p)
        object.__setattr__(self, "edge_mm", e)

    @property
    def count(self) -> int:
        return int(self.pins_mm.shape[0])


# ----------------------------------------------------------------------------- TacThumb
def tacthumb_layout(
    rows: int = 13,
    cols: int = 2,
    pitch_mm: float = 4.0,
    first_row_mm: float = 14.0,
    pad_length_mm: float = 100.0,
) -> Layout:
    """The TacThumb's rectangular pin grid (see the module docstring for why 13 x 2 at 14 mm).

    Pins are ordered row by row from the tip, columns from -y to +y within a row.
    ``edge_mm``: distance along the thumb to the nearer end of the pad (the tip is at x = 0).
    Returns a :class:`Layout` with ``rows * cols`` pins (26 by default).
    """
    if rows < 1 or cols < 1 or pitch_mm <= 0:
        raise ValueError(f"tacthumb layout: need rows, cols >= 1 and pitch > 0 (got {rows}, {cols}, {pitch_mm})")
    last = first_row_mm + (rows - 1) * pitch_mm
    if first_row_mm < 0 or last > pad_length_mm:
        raise ValueError(
            f"tacthumb layout: rows from {first_row_mm} to {last} mm do not fit a "
            f"{pad_length_mm} mm pad"
        )
    x = first_row_mm + pitch_mm * np.arange(rows)
    y = pitch_mm * (np.arange(cols) - (cols - 1) / 2.0)
    xx, yy = np.meshgrid(x, y, indexing="ij")
    pins = np.stack([xx.ravel(), yy.ravel()], axis=1)
    edge = np.minimum(pins[:, 0], pad_length_mm - pins[:, 0])
    return Layout("tacthumb", pins, edge, float(pitch_mm))


# ----------------------------------------------------------------------------- TacTip
def hex_count(rings: int) -> int:
    """Pins in a centred hexagon of ``rings`` rings around one centre pin: 1 + 3k(k+1)."""
    return 1 + 3 * rings * (rings + 1)


def hex_rings(count: int) -> int:
    """The number of rings for ``count`` pins; ValueError unless it is a centred hexagonal number."""
    k = 0
    while hex_count(k) < count:
        k += 1
    if hex_count(k) != count:
        near = ", ".join(str(hex_count(i)) for i in range(max(0, k - 2), k + 3))
        raise ValueError(
            f"{count} pins do not make complete hexagonal rings; use a centred hexagonal "
            f"number such as {near} (127 and 331 are the real TacTips')"
        )
    return k


def hexagonal_grid(rings: int, pitch: float = 1.0, rotation_deg: float = 30.0) -> np.ndarray:
    """Points of a centred hexagonal grid, ring by ring from the centre: (1 + 3k(k+1), 2).

    Within a ring the points run anticlockwise (in a y-up frame) starting at a corner; the
    six corners of every ring lie at angles ``rotation_deg + 60 * j`` degrees (30: corners up
    and down, flat sides left and right). Nearest neighbours are ``pitch`` apart.
    """
    if rings < 0:
        raise ValueError(f"rings must be >= 0, got {rings}")
    corners = [
        np.array([math.cos(math.radians(rotation_deg + 60.0 * j)),
                  math.sin(math.radians(rotation_deg + 60.0 * j))])
        for j in range(7)
    ]
    pts = [np.zeros(2)]
    for k in range(1, rings + 1):
        for j in range(6):
            a, b = corners[j] * k, corners[j + 1] * k
            for i in range(k):  # k points per side, the side's first corner included
                pts.append(a + (b - a) * (i / k))
    return pitch * np.array(pts, dtype=np.float64)


def tactip_layout(
    count: int = 127,
    cap: CapGeometry | None = None,
    coverage: float = 0.8,
    pitch_mm: float | None = None,
    rotation_deg: float = 30.0,
) -> Layout:
    """A TacTip's hexagonal pin layout on its dome; ``count`` must complete its rings.

    ``pitch_mm`` (arc length between neighbours): if None, chosen so the outermost ring's
    corners lie at ``coverage`` (0..1) of the arc from apex to rim. ``pins_mm`` are arc-length
    coordinates from the apex; ``edge_mm`` is the arc distance from each pin to the rim.
    Order: centre pin, then ring by ring (see :func:`hexagonal_grid`).
    """
    cap = cap or CapGeometry()
    rings = hex_rings(count)
    if pitch_mm is None:
        if not 0.0 < coverage <= 1.0:
            raise ValueError(f"coverage must be in (0, 1], got {coverage}")
        pitch_mm = coverage * cap.rim_arc_mm / max(rings, 1)
    if pitch_mm <= 0:
        raise ValueError(f"pitch must be > 0 mm, got {pitch_mm}")
    pins = hexagonal_grid(rings, pitch_mm, rotation_deg)
    rho = np.hypot(pins[:, 0], pins[:, 1])
    if rho.max() > cap.rim_arc_mm:
        raise ValueError(
            f"{count} pins at {pitch_mm:.2f} mm pitch reach {rho.max():.1f} mm from the apex, "
            f"beyond the rim at {cap.rim_arc_mm:.1f} mm: use a smaller pitch"
        )
    return Layout("tactip", pins, cap.rim_arc_mm - rho, float(pitch_mm), cap)
