"""Seeded camera variations for measuring a detector on frames it was not tuned on.

A :class:`Variation` names a sensor (pin count, layout, image size) and the ranges its
:class:`inhand.twin.render.RenderParams` are drawn from; :func:`draw` turns a seed into one
sensor: a :class:`inhand.twin.optics.SensorModel` (the fisheye dome) and the render parameters
of its camera. :data:`VARIATIONS` are the rows of ``bench.edge``'s unkind table: each varies
one thing a real camera varies (pin size and shape, defocus, vignetting and exposure, a bright
surround with glints, sensor noise, JPEG, small pins, a layout that is not hexagonal), and
``"everything"`` all of them at once. ``"shading"`` moves the pins' light off their true
centres (see :mod:`inhand.twin.render_camera`) and so measures a bias, not the detector.

Ranges are physically sensible for the TacTips' cameras (a Raspberry Pi or a webcam behind a
fisheye): pin radii within +-15 % of one another and ellipticity up to ~0.1 (moulding, paint),
foreshortening up to 0.35 at the rim, defocus 0.5..1.5 px plus up to 1.2 px at the rim, read
noise 1..6 grey levels and 0.05..0.6 grey levels per photo-electron (from a 5000 e- full well
to analogue gain 8), JPEG quality 50..95, tone curves from linear to sRGB-like (gamma 0.45).

Seeds: ``DEV_SEED`` and up for anything tuned, ``HELD_OUT_SEED`` and up for the figures.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from inhand.twin.layouts import CapGeometry, Layout, tactip_layout
from inhand.twin.optics import SensorModel, tactip_model
from inhand.twin.render import TACTIP331_640, TACTIP_640, RenderParams

__all__ = ["DEV_SEED", "HELD_OUT_SEED", "VARIATIONS", "Variation", "draw", "square_layout"]

#: First seed of the draws a detector may be tuned on.
DEV_SEED = 0
#: First seed of the held-out draws the figures are reported on (never tuned on).
HELD_OUT_SEED = 100_000

Ranges = dict[str, tuple[float, float]]


def square_layout(count: int = 221, cap: CapGeometry | None = None, coverage: float = 0.85) -> Layout:
    """A TacTip dome whose pins lie on a square grid (not the hexagonal one of real TacTips):
    the grid points within ``coverage`` of the arc from apex to rim, the ``count`` nearest
    the apex. Order: by distance from the apex."""
    cap = cap or CapGeometry()
    reach = coverage * cap.rim_arc_mm
    pitch = reach * math.sqrt(math.pi / count)  # count points of a square grid fill the disc
    k = int(math.ceil(reach / pitch)) + 1
    g = np.arange(-k, k + 1) * pitch
    pts = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    rho = np.hypot(pts[:, 0], pts[:, 1])
    order = np.argsort(rho, kind="stable")[:count]
    pins = pts[order]
    if np.hypot(pins[:, 0], pins[:, 1]).max() > cap.rim_arc_mm:
        raise ValueError(f"{count} square-grid pins do not fit within the dome's rim")
    return Layout("tactip", pins, cap.rim_arc_mm - np.hypot(pins[:, 0], pins[:, 1]), float(pitch), cap)


@dataclass(frozen=True)
class Variation:
    """One row: ``sensors`` the (pins, layout, width, height) drawn in turn (layout ``"hex"``
    or ``"square"``); ``ranges`` RenderParams fields drawn uniformly in (lo, hi) (integers for
    integer fields); ``fixed`` fields set as given; ``goal``: whether the row counts for the
    detector's goal (False for a bias the image cannot show)."""

    sensors: tuple[tuple[int, str, int, int], ...]
    ranges: Ranges = field(default_factory=dict)
    fixed: dict[str, object] = field(default_factory=dict)
    goal: bool = True


_SHAPE: Ranges = {"pin_radius_spread": (0.03, 0.15), "pin_level_spread": (0.05, 0.25),
                  "pin_ellipticity": (0.02, 0.10), "pin_foreshorten": (0.0, 0.35),
                  "pin_profile": (-0.6, 0.7), "pin_profile_spread": (0.0, 0.3)}
_BLUR: Ranges = {"blur_sigma": (0.5, 1.5), "blur_edge": (0.0, 1.2)}
_LIGHT: Ranges = {"vignetting": (0.1, 0.7), "exposure": (0.45, 1.4), "gamma": (0.45, 1.0)}
_GLINTS: Ranges = {"glints": (3, 16), "glint_size": (0.5, 2.5), "glint_phase": (0.0, 1.0)}
_NOISE: Ranges = {"noise_sigma": (1.0, 6.0), "shot_noise": (0.05, 0.6)}
_JPEG: Ranges = {"jpeg_quality": (50, 95), "noise_sigma": (1.0, 3.0)}
_SMALL: Ranges = {"pin_radius": (1.1, 1.6), "blur_sigma": (0.3, 0.7), "noise_sigma": (1.0, 4.0)}
_BOTH = ((127, "hex", 640, 480), (331, "hex", 640, 480))

VARIATIONS: dict[str, Variation] = {
    "size & shape": Variation(_BOTH, _SHAPE),
    "defocus": Variation(_BOTH, _BLUR),
    "vignetting, exposure": Variation(_BOTH, _LIGHT),
    "surround, glints": Variation(_BOTH, _GLINTS),
    "sensor noise": Variation(_BOTH, _NOISE),
    "JPEG": Variation(_BOTH, _JPEG),
    "small pins 320x240": Variation(((331, "hex", 320, 240), (127, "hex", 320, 240)), _SMALL),
    "square layout": Variation(((221, "square", 640, 480), (97, "square", 640, 480)), {"pin_radius": (2.4, 4.0)}),
    "everything": Variation(_BOTH, _SHAPE | _BLUR | _LIGHT | _GLINTS | _NOISE | {"jpeg_quality": (60, 95)}),
    "everything, small": Variation(
        ((331, "hex", 320, 240),),
        _SHAPE | _SMALL | {"blur_edge": (0.0, 0.5), "vignetting": (0.1, 0.6), "exposure": (0.6, 1.3),
                           "shot_noise": (0.05, 0.3), "jpeg_quality": (70, 95)}),
    "shading (bias)": Variation(_BOTH, {"pin_shading": (0.05, 0.2)}, goal=False),
}


def _layout(pins: int, kind: str) -> Layout:
    return square_layout(pins) if kind == "square" else tactip_layout(pins)


def draw(variation: Variation, seed: int) -> tuple[SensorModel, RenderParams]:
    """One seeded sensor of ``variation``: its model (fisheye dome, pins in layout order) and
    its camera's render parameters. Deterministic in ``seed``; seed k uses sensor k mod len."""
    rng = np.random.default_rng(seed)
    pins, kind, width, height = variation.sensors[seed % len(variation.sensors)]
    base = TACTIP_640 if pins <= 127 else TACTIP331_640
    if width != 640:  # the pins scale with the image
        base = base.replace(pin_radius=base.pin_radius * width / 640, blur_sigma=0.5)
    model = tactip_model(layout=_layout(pins, kind), width=width, height=height)
    changes: dict[str, object] = dict(variation.fixed)
    ints = {"glints", "jpeg_quality"}
    for name, (lo, hi) in variation.ranges.items():
        changes[name] = int(rng.integers(int(lo), int(hi) + 1)) if name in ints else float(rng.uniform(lo, hi))
    return model, model.render_params(base.replace(**changes))
