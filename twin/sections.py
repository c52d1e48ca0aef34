"""The twin config's sections of the things in the world: the object and the sensors.

Apart from :mod:`inhand.twin.config` so that a hand's twin (:mod:`inhand.twin.hand`) can say
which sensors it carries without importing the whole config.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

from inhand.common.config import setting
from inhand.twin.contact import ContactParams
from inhand.twin.render import RenderParams

__all__ = ["ObjectSection", "OpticsSection", "SensorSection", "describe_sensors"]


@dataclass(frozen=True)
class ObjectSection:
    """The grasped cylinder: diameter and its placement along the rolling/palm axis (mm)."""

    diameter_mm: float = setting(25.0, lo=10.0, hi=50.0)
    placement_mm: float = setting(0.0, lo=-10.0, hi=10.0)


@dataclass(frozen=True)
class OpticsSection:
    """A sensor's camera: image size (px); ``focal_px`` 0 = fit the skin to the window;
    ``distance_mm`` (TacThumb: lens to pad); ``camera_depth_mm`` (TacTip: lens below the rim)."""

    width: int = setting(640, lo=16, hi=8192)
    height: int = setting(480, lo=16, hi=8192)
    focal_px: float = setting(0.0, lo=0.0, hi=100000.0)
    distance_mm: float = setting(60.0, lo=1.0, hi=1000.0)
    camera_depth_mm: float = setting(4.0, lo=-10.0, hi=100.0)


@dataclass(frozen=True)
class SensorSection:
    """One simulated tactile sensor. ``pins`` 0 = the kind's default (26 / 127);
    ``pitch_mm`` 0 = the layout's default; ``first_row_mm`` (TacThumb) distance of the first
    pin row from the thumb's tip, 0 = the layout's default (14 mm); ``drift_mm``: rms of a
    slow random shift of the whole skin (correlation time ``drift_tau_s``)."""

    kind: Literal["tacthumb", "tactip"] = "tactip"
    side: Literal["", "left", "right"] = ""
    pins: int = setting(0, lo=0, hi=4096)
    pitch_mm: float = setting(0.0, lo=0.0, hi=50.0)
    first_row_mm: float = setting(0.0, lo=0.0, hi=500.0)
    tip_diameter_mm: float = setting(40.0, lo=5.0, hi=200.0)
    cap_height_mm: float = setting(20.0, lo=0.5, hi=100.0)
    coverage: float = setting(0.8, lo=0.05, hi=1.0)
    drift_mm: float = setting(0.0, lo=0.0, hi=5.0)
    drift_tau_s: float = setting(30.0, lo=0.01, hi=1e6)
    optics: OpticsSection = field(default_factory=OpticsSection)
    contact: ContactParams | None = None
    render: RenderParams | None = None

    def __post_init__(self) -> None:
        if self.kind == "tacthumb" and self.pins not in (0, 26) and self.pins % 2:
            raise ValueError(f"a TacThumb has 2 columns of pins, so pins must be even (got {self.pins})")


def describe_sensors(sensors: Mapping[str, SensorSection]) -> str:
    """``"thumb (tacthumb), left (tactip left)"``: for errors about a rig's sensors."""
    return ", ".join(f"{n} ({s.kind}{' ' + s.side if s.side else ''})" for n, s in sensors.items()) or "none"
