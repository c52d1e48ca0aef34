"""The contact model: how a grasped cylinder moves the pins of a sensor's skin.

Geometry first (per hand), then one displacement law for every sensor.

Geometry: :func:`thumb_contact` (M2, TacThumb) and :func:`gr2_contacts` (GR2, two TacTips)
turn the object's pose, diameter, grip force, friction state and placement into a
:class:`ContactState` per sensor, in that sensor's skin frame (see :mod:`inhand.twin.layouts`):

- M2: the contact centre is at ``x = start_mm + pose + placement`` mm from the thumb's tip
  (the paper's 0 mm is 15 mm from the tip; +pose rolls towards the palm).
- GR2: the cylinder (radius r) rolls between the two tips, so its contact point moves by
  ``s = rolling_gain * r * theta`` (theta in rad) on each of them, in opposite directions:
  ``x_left = placement - s``, ``x_right = placement + s`` (+theta is clockwise seen from
  above, the paper's "positive" end of the range; placement moves both contacts away from
  the palm alike, which is why a misplaced object looks like a rotated one: seed 001, Table III).

Indentation ``depth = depth_mm_at_1n * force**depth_exponent``. The contact patch half-widths
follow the geometric (Hertz-like) law ``a = sqrt(2 * depth * R_eff)``, with R_eff combining
the object's and the skin's curvature, and the skin's own spread ``width_mm`` is added in
quadrature: a bigger object or a harder press deforms a wider area.

Displacement law (:func:`pin_displacements`): the skin is pressed in by
``z(p) = depth * G(q)``, ``G = exp(-q^2 / 2)``, ``q^2 = (dx / wx)^2 + (dy / wy)^2``. A pin
stands normal to the skin, so its tip tilts with the skin's slope and moves *away* from the
contact by ``lever_mm * |grad z|``: ``lever_mm * depth * G * (dx / wx^2, dy / wy^2)``. This
is zero under the contact centre, largest about one width out, and falls off beyond: smooth
everywhere, unlike a unit radial vector. Friction adds a shear ``shear * G`` along +x and
the tips move towards the camera by ``normal_gain * depth * G``. Pins near the skin's
clamped edge move less (factor ``1 - exp(-edge^2 / (2 fade^2))``).

Hysteresis: a Dahl-like friction state ``friction`` in -1..1 (+1 after the contact has
moved a while towards +x on that sensor, -1 towards -x; the plant integrates it over travel)
drags the skin along the motion (``shear = shear_mm_per_n * force * friction``) and makes
the deformation lag behind by ``hysteresis_mm * friction``. Rolling up and rolling down to the
same pose therefore give slightly different pins, with a sign that tests pin down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from inhand.common.config import setting

__all__ = [
    "ContactParams",
    "ContactState",
    "contact_depth",
    "contact_widths",
    "gr2_contacts",
    "grip_wave",
    "no_contact",
    "pin_displacements",
    "thumb_contact",
]


@dataclass(frozen=True)
class ContactParams:
    """Constants of the contact model of one sensor (mm, N); all tunable from config.

    ``lever_mm``: pin-tip motion per unit skin slope (effective pin length).
    ``width_mm``: the skin's own spread of a point press. ``axis_width_mm``: cap on the
    width along the cylinder's axis (a flat pad sees the whole cylinder).
    ``depth_mm_at_1n``, ``depth_exponent``: indentation vs grip force. ``max_depth_mm``:
    the skin bottoms out. ``normal_gain``: pin motion towards the camera per mm of
    indentation. ``shear_mm_per_n``: skin drag at full friction per N of grip.
    ``hysteresis_mm``: lag of the deformation behind the object's motion.
    ``edge_fade_mm``: pins this close to the clamped edge move ~40 % less.
    """

    lever_mm: float = setting(2.5, lo=0.0, hi=20.0)
    width_mm: float = setting(3.0, lo=0.1, hi=50.0)
    axis_width_mm: float = setting(40.0, lo=0.1, hi=500.0)
    depth_mm_at_1n: float = setting(0.8, lo=0.0, hi=10.0)
    depth_exponent: float = setting(0.67, lo=0.1, hi=2.0)
    max_depth_mm: float = setting(4.0, lo=0.0, hi=20.0)
    normal_gain: float = setting(1.0, lo=0.0, hi=2.0)
    shear_mm_per_n: float = setting(0.04, lo=0.0, hi=5.0)
    hysteresis_mm: float = setting(0.1, lo=0.0, hi=5.0)
    edge_fade_mm: float = setting(4.0, lo=0.0, hi=100.0)
    rolling_gain: float = setting(1.0, lo=0.0, hi=3.0)  # GR2 only: contact travel / (r * theta)


@dataclass(frozen=True)
class ContactState:
    """One sensor's contact, in its skin frame.

    ``center_mm`` (x, y) mm; ``depth_mm`` indentation; ``widths_mm`` (wx, wy) falloff widths;
    ``shear_mm`` skin drag along +x at the centre; ``lag_mm`` the deformation's offset along
    +x from ``center_mm`` (hysteresis); ``force_n`` grip force; ``in_contact``: False means no
    deformation at all (pins at rest).
    """

    center_mm: tuple[float, float]
    depth_mm: float
    widths_mm: tuple[float, float]
    shear_mm: float = 0.0
    lag_mm: float = 0.0
    force_n: float = 0.0
    in_contact: bool = True


def no_contact() -> ContactState:
    """The state of a sensor touching nothing: pins at rest."""
    return ContactState((0.0, 0.0), 0.0, (1.0, 1.0), in_contact=False)


def contact_depth(force_n: float, params: ContactParams) -> float:
    """Indentation (mm) under a grip force (N): ``depth_mm_at_1n * F**depth_exponent``, capped."""
    if force_n <= 0:
        return 0.0
    return min(params.depth_mm_at_1n * force_n**params.depth_exponent, params.max_depth_mm)


def contact_widths(
    depth_mm: float, object_radius_mm: float, skin_radius_x_mm: float, skin_radius_y_mm: float,
    params: ContactParams,
) -> tuple[float, float]:
    """Falloff widths (wx, wy) mm of a cylinder (axis along y) pressed ``depth_mm`` into skin
    of curvature radii ``skin_radius_*`` (``math.inf`` for flat)."""
    rx = 1.0 / (1.0 / object_radius_mm + (0.0 if math.isinf(skin_radius_x_mm) else 1.0 / skin_radius_x_mm))
    ax = math.sqrt(2.0 * depth_mm * rx)
    ay = math.inf if math.isinf(skin_radius_y_mm) else math.sqrt(2.0 * depth_mm * skin_radius_y_mm)
    wx = math.hypot(params.width_mm, ax)
    wy = min(math.hypot(params.width_mm, ay), params.axis_width_mm)
    return wx, wy


def pin_displacements(
    pins_mm: np.ndarray, edge_mm: np.ndarray, state: ContactState, params: ContactParams
) -> np.ndarray:
    """Displacement of every pin tip under ``state`` (see the module docstring for the law).

    ``pins_mm``: (N, 2) rest positions on the skin, mm; ``edge_mm``: (N,) distance to the
    clamped edge, mm. Returns (N, 3) float64 mm: (dx, dy) along the skin and dn towards the
    camera (into the sensor).
    """
    pins = np.asarray(pins_mm, dtype=np.float64)
    edge = np.asarray(edge_mm, dtype=np.float64)
    if pins.ndim != 2 or pins.shape[1] != 2 or edge.shape != (pins.shape[0],):
        raise ValueError(f"need pins (N, 2) and edge (N,), got {pins.shape} and {edge.shape}")
    out = np.zeros((pins.shape[0], 3))
    if not state.in_contact or (state.depth_mm <= 0 and state.shear_mm == 0):
        return out
    wx, wy = state.widths_mm
    dx = pins[:, 0] - (state.center_mm[0] + state.lag_mm)
    dy = pins[:, 1] - state.center_mm[1]
    g = np.exp(-0.5 * ((dx / wx) ** 2 + (dy / wy) ** 2))
    if params.edge_fade_mm > 0:
        g = g * (1.0 - np.exp(-0.5 * (edge / params.edge_fade_mm) ** 2))
    tilt = params.lever_mm * state.depth_mm * g
    out[:, 0] = tilt * dx / wx**2 + state.shear_mm * g
    out[:, 1] = tilt * dy / wy**2
    out[:, 2] = params.normal_gain * state.depth_mm * g
    return out


# ----------------------------------------------------------------------------- geometry
def _state(
    center_x: float, force_n: float, friction: float, object_radius_mm: float,
    skin_rx: float, skin_ry: float, params: ContactParams,
) -> ContactState:
    depth = contact_depth(force_n, params)
    if depth <= 0.0:
        return no_contact()
    friction = max(-1.0, min(1.0, friction))
    return ContactState(
        center_mm=(center_x, 0.0),
        depth_mm=depth,
        widths_mm=contact_widths(depth, object_radius_mm, skin_rx, skin_ry, params),
        shear_mm=params.shear_mm_per_n * force_n * friction,
        lag_mm=-params.hysteresis_mm * friction,
        force_n=force_n,
    )


def thumb_contact(
    pose_mm: float, diameter_mm: float, force_n: float, friction: float = 0.0,
    placement_mm: float = 0.0, params: ContactParams | None = None, start_mm: float = 15.0,
) -> ContactState:
    """The M2's cylinder on the TacThumb pad (flat): see the module docstring.

    ``pose_mm``: position along the thumb (0 = ``start_mm`` from the tip, + towards the palm);
    ``friction`` in -1..1: +1 after rolling towards the palm.
    """
    params = params or ContactParams()
    return _state(start_mm + pose_mm + placement_mm, force_n, friction, diameter_mm / 2.0,
                  math.inf, math.inf, params)


def gr2_contacts(
    orientation_deg: float, diameter_mm: float, force_n: float, friction: float = 0.0,
    placement_mm: float = 0.0, params: ContactParams | None = None, skin_radius_mm: float = 20.0,
) -> dict[str, ContactState]:
    """The GR2's cylinder between its two TacTips: ``{"left": ..., "right": ...}``.

    ``orientation_deg``: + clockwise seen from above; ``friction`` in -1..1 of the
    orientation's motion (+1 after turning towards +). ``skin_radius_mm``: the tips' dome.
    Each sensor's own friction follows its contact's motion, hence opposite signs.
    """
    params = params or ContactParams()
    r = diameter_mm / 2.0
    s = params.rolling_gain * r * math.radians(orientation_deg)
    return {
        "left": _state(placement_mm - s, force_n, -friction, r, skin_radius_mm, skin_radius_mm, params),
        "right": _state(placement_mm + s, force_n, friction, r, skin_radius_mm, skin_radius_mm, params),
    }


def grip_wave(u: float, amplitude: float = 0.25, cycles: float = 1.0, peak_u: float = 0.6) -> float:
    """Relative grip force along a GR2 range, ``1 + amplitude * cos(2 pi cycles (u - peak_u))``.

    ``u`` in 0..1 along the orientation range. The finger's lever arm changes as it turns,
    so a constant torque limit gives a force that rises and falls: the "wave-like shape" of
    seed 001's Fig. 6. Its flat top near ``peak_u`` (about -6..18 deg for the 20 mm cylinder)
    is where the paper found the pins least informative.
    """
    return 1.0 + amplitude * math.cos(2.0 * math.pi * cycles * (u - peak_u))
