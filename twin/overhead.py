"""The twin's overhead truth camera: renders the ArUco marker on the cylinder's end face where
the twin world says the object is, for ``inhand-edge truth`` to measure (source kind
``overhead``), so that on the twin the ground truth can come through the same camera path as
on hardware.

The world publishes :class:`inhand.common.wire.WorldState` on ``keys.sim_world(rig)``; this
source keeps the newest (a ``RingChannel`` of one) and at ``fps`` draws the marker with
:func:`inhand.twin.marker_scene.render_marker`. Where the marker is, from the object's pose
(the scene's truth; the truth agent's ``[hand]`` section is its calibration of the same):

- ``measure = "angle"`` (a GR2 turning the cylinder about its axis): the marker at
  ``origin_px``, its x axis at ``zero_deg + sign * pose`` degrees;
- ``measure = "position"`` (an M2 rolling it along the thumb): the marker's centre at
  ``origin_px + sign * pose * px_per_mm`` along ``axis_deg``, turned by the roll
  (``sign * pose / radius``, radians), with ``px_per_mm = fx / distance_mm``.

The marker's side is ``marker_mm * fx / distance_mm`` px (a pinhole camera looking straight
down the cylinder's axis).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import zenoh

from inhand.common import keys
from inhand.common.config import from_dict, setting
from inhand.common.errors import WireError
from inhand.common.wire import WorldState, decode
from inhand.edge.sources.base import Frame
from inhand.twin.camera import WorldFedCamera
from inhand.twin.marker_scene import MarkerLook, MarkerView, render_marker

log = logging.getLogger(__name__)

__all__ = ["OverheadCamera", "OverheadSection", "marker_view"]



@dataclass(frozen=True)
class OverheadSection:
    """A truth config's ``[source.overhead]``: the overhead camera and where it looks (see the
    module docstring). Units: px, mm, degrees."""

    fps: float = setting(30.0, lo=0.1, hi=1000.0)
    seed: int = setting(0, lo=0, hi=2**63 - 1)
    fx: float = setting(800.0, lo=10.0, hi=100000.0)          # focal length, px
    distance_mm: float = setting(250.0, lo=10.0, hi=10000.0)  # camera to the end face
    marker_mm: float = setting(30.0, lo=1.0, hi=1000.0)       # the printed marker's side
    measure: Literal["angle", "position"] = "angle"
    origin_px: tuple[float, float] = (320.0, 240.0)
    axis_deg: float = setting(0.0, lo=-180.0, hi=180.0)
    zero_deg: float = setting(0.0, lo=-180.0, hi=180.0)
    sign: int = setting(1, lo=-1, hi=1)
    look: MarkerLook = field(default_factory=MarkerLook)

    def __post_init__(self) -> None:
        if self.sign not in (-1, 1):
            raise ValueError(f"sign must be 1 or -1, got {self.sign}")

    @property
    def px_per_mm(self) -> float:
        return self.fx / self.distance_mm


def marker_view(cfg: OverheadSection, pose: float, object_mm: float) -> MarkerView:
    """Where the marker is drawn for the object's ``pose`` (mm or degrees) and diameter."""
    side = cfg.marker_mm * cfg.px_per_mm
    ox, oy = cfg.origin_px
    if cfg.measure == "angle":
        return MarkerView((ox, oy), cfg.zero_deg + cfg.sign * pose, side, cfg.look)
    th = math.radians(cfg.axis_deg)
    d = cfg.sign * pose * cfg.px_per_mm
    roll = math.degrees(cfg.sign * pose / (object_mm / 2.0)) if object_mm > 0 else 0.0
    return MarkerView((ox + d * math.cos(th), oy - d * math.sin(th)), cfg.zero_deg + roll, side, cfg.look)


class OverheadCamera(WorldFedCamera):
    """Renders the marker at the pose of the ``WorldState`` messages of ``rig`` on ``session``."""

    kind = "overhead"

    def __init__(self, cfg: OverheadSection | Mapping[str, Any], session: zenoh.Session, rig: str,
                 name: str | None = None) -> None:
        self.cfg = cfg if isinstance(cfg, OverheadSection) else from_dict(
            OverheadSection, cfg, source="[source.overhead]", prefix="source.overhead.")
        super().__init__(session, keys.sim_world(rig), self.cfg.fps, name or "overhead")
        self.rig = rig
        self._rng = np.random.default_rng(self.cfg.seed)
        self.last_world: WorldState | None = None
        self.last_view: MarkerView | None = None  # the truth of the last frame

    def describe(self) -> str:
        lk = self.cfg.look
        return f"overhead {self.key} {lk.width}x{lk.height} @ {self.cfg.fps:g} fps ({self.cfg.measure})"

    def _newest(self) -> WorldState | None:
        assert self._sub is not None
        sample = self._sub.try_recv()
        if sample is None:
            return self.last_world
        try:
            msg = decode(sample.payload.to_bytes(), WorldState)
        except WireError as exc:
            self._bad("wire", "%s: dropped a bad world message: %s", self.name, exc)
            return self.last_world
        if msg.rig != self.rig:
            self._bad("name", "%s: dropped the world of rig %s", self.name, msg.rig)
            return self.last_world
        return msg

    def read(self, timeout: float = 1.0, max_age: float | None = None) -> Frame:
        world, capture_ns = self._next_scene(timeout, "WorldState")
        view = marker_view(self.cfg, world.pose, world.object_mm)
        image = render_marker(view, self._rng)
        self.last_world, self.last_view = world, view
        return self._frame(image, capture_ns, max_age)
