"""The simulated GR2 with two TacTips (seed 001): :class:`Gr2Plant`, its parameters
(``[plant.gr2]``) and the GR2's twin (:data:`TWIN`: its sensors, its plant, its class values); the
model is described in :mod:`inhand.twin.plant`."""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from inhand.common.config import setting
from inhand.twin.contact import (
    ContactParams,
    ContactState,
    gr2_contacts,
    grip_wave,
)
from inhand.twin.hand import TwinHand
from inhand.twin.optics import SensorModel
from inhand.twin.plant import PlantBase, ServoMap, SlipParams
from inhand.twin.sections import ObjectSection, SensorSection, describe_sensors

log = logging.getLogger(__name__)

__all__ = ["GR2_RANGES_DEG", "TWIN", "Gr2Params", "Gr2Plant", "Gr2Twin", "gr2_range_deg"]


#: Seed 001, Table I: orientation range (deg) per cylinder diameter (mm).
GR2_RANGES_DEG: dict[float, tuple[float, float]] = {
    20.0: (-34.4, 32.3),
    25.0: (-26.9, 26.0),
    30.0: (-23.9, 22.4),
    35.0: (-21.8, 20.6),
}


@dataclass(frozen=True)
class Gr2Params:
    """The Yale OpenHand GR2 with two TacTips (see the module docstring for the model)."""

    left: ServoMap = field(default_factory=lambda: ServoMap(id=1, lo=0.05, hi=0.7))
    right: ServoMap = field(default_factory=lambda: ServoMap(id=2, lo=0.05, hi=0.7, reversed=True))
    gap_open_mm: float = setting(60.0, lo=1.0, hi=500.0)
    closure_mm: float = setting(30.0, lo=0.1, hi=500.0)  # per finger per normalised unit
    roll_mm: float = setting(40.0, lo=0.1, hi=500.0)  # tangential tip travel per unit of d
    grip_n_per_mm: float = setting(2.0, lo=0.01, hi=100.0)
    hold_force_n: float = setting(3.0, lo=0.0, hi=100.0)
    wave_amplitude: float = setting(0.25, lo=0.0, hi=0.9)
    wave_cycles: float = setting(1.0, lo=0.0, hi=10.0)
    wave_peak: float = setting(0.6, lo=0.0, hi=1.0)
    placement_force_gain: float = setting(0.03, lo=-1.0, hi=1.0)  # relative force per mm
    nonlinearity: float = setting(0.03, lo=0.0, hi=0.2)
    backlash: float = setting(0.001, lo=0.0, hi=0.1)  # normalised d
    full_load_n: float = setting(15.0, lo=0.1, hi=1000.0)
    friction_travel: float = setting(2.0, lo=0.01, hi=100.0)  # deg
    slip: SlipParams = field(default_factory=lambda: SlipParams(0.1, 0.0, 0.05, 0.3))

    def __post_init__(self) -> None:
        if self.left.id == self.right.id:
            raise ValueError(f"left and right fingers share servo id {self.left.id}")


def gr2_range_deg(diameter_mm: float) -> tuple[float, float]:
    """Orientation range (deg) of a cylinder in the GR2: Table I, interpolated in between.

    The fingertips' travel is what limits the range, so the rolled arc ``r * theta`` is what
    is interpolated (linearly in diameter, clamped at the table's ends) and divided by r.
    """
    ds = sorted(GR2_RANGES_DEG)
    if diameter_mm in GR2_RANGES_DEG:
        return GR2_RANGES_DEG[diameter_mm]
    if not 10.0 <= diameter_mm <= 50.0:
        raise ValueError(f"a {diameter_mm} mm cylinder does not fit the GR2 model (10..50 mm)")
    arcs = np.array([[d / 2 * lo, d / 2 * hi] for d in ds for lo, hi in [GR2_RANGES_DEG[d]]])
    lo_arc = float(np.interp(diameter_mm, ds, arcs[:, 0]))
    hi_arc = float(np.interp(diameter_mm, ds, arcs[:, 1]))
    r = diameter_mm / 2
    return lo_arc / r, hi_arc / r




class Gr2Plant(PlantBase):
    """The GR2: two finger servos -> the cylinder's orientation (deg) and grip force."""

    hand = "gr2"
    units = "deg"

    def __init__(self, params: Gr2Params | None = None, diameter_mm: float = 20.0,
                 placement_mm: float = 0.0, sensors: Mapping[str, ContactParams] | None = None,
                 sides: Mapping[str, str] | None = None, skin_radius_mm: float = 20.0,
                 seed: int = 0) -> None:
        self.p = params or Gr2Params()
        super().__init__(diameter_mm, placement_mm, self.p.slip, self.p.friction_travel, seed)
        self.servo_ids = (self.p.left.id, self.p.right.id)
        self.range_deg = gr2_range_deg(diameter_mm)
        self.sensors = dict(sensors) if sensors is not None else {
            "left": ContactParams(), "right": ContactParams()}
        self.sides = dict(sides) if sides is not None else {n: n for n in self.sensors}
        if sorted(self.sides.values()) != ["left", "right"] or set(self.sides) != set(self.sensors):
            raise ValueError(f"the GR2 needs one sensor on each side, got sides {self.sides}")
        self.skin_radius_mm = skin_radius_mm
        r = self.diameter_mm / 2.0
        lo, hi = self.range_deg
        # Motor-space ends of the range, in d = (a_left - a_right) / 2 (rolling: theta = roll d / r).
        self.d_range = (math.radians(lo) * r / self.p.roll_mm, math.radians(hi) * r / self.p.roll_mm)
        self._step = (self.d_range[1] - self.d_range[0]) / 39.0  # 40 locations, 39 increments
        self.grasp_sum = (self.p.gap_open_mm - self.diameter_mm
                          + self.p.hold_force_n / self.p.grip_n_per_mm) / self.p.closure_mm
        for d in self.d_range:
            for a in ((self.grasp_sum / 2 + d), (self.grasp_sum / 2 - d)):
                if not 0.0 <= a <= 1.0:
                    raise ValueError(
                        f"gr2 plant: a {diameter_mm} mm cylinder needs finger positions outside "
                        f"0..1 ({a:.2f}); adjust gap_open_mm / closure_mm / roll_mm")

    def _norm(self, pos: Mapping[int, float]) -> tuple[float, float]:
        return self.p.left.to_norm(pos[self.p.left.id]), self.p.right.to_norm(pos[self.p.right.id])

    def _coordinate(self, pos: Mapping[int, float]) -> float:
        a_l, a_r = self._norm(pos)
        return (a_l - a_r) / 2.0

    def _backlash(self) -> float:
        return self.p.backlash

    def _u(self, d: float) -> float:
        lo, hi = self.d_range
        return (d - lo) / (hi - lo)

    def _nominal_pose(self, coord: float) -> float:
        lo, hi = self.range_deg
        u = min(max(self._u(coord), 0.0), 1.0)
        u0 = -lo / (hi - lo)
        theta = lo + (hi - lo) * u
        return theta + self.p.nonlinearity * (hi - lo) * 4.0 * u * (1.0 - u) * (u - u0)

    def _clip_pose(self, pose: float) -> float:
        lo, hi = self.range_deg
        return min(max(pose, lo), hi)

    def _progress(self, pose: float) -> float:
        lo, hi = self.range_deg
        return min(max((pose - lo) / (hi - lo), 0.0), 1.0)

    def _overlap(self, pos: Mapping[int, float]) -> float:
        a_l, a_r = self._norm(pos)
        gap = self.p.gap_open_mm - self.p.closure_mm * (a_l + a_r)
        return self.diameter_mm - gap

    def _force(self, pos: Mapping[int, float], coord: float) -> float:
        overlap = self._overlap(pos)
        if overlap <= 0.0:
            return 0.0
        p = self.p
        u = min(max(self._u(coord), 0.0), 1.0)
        wave = grip_wave(u, p.wave_amplitude, p.wave_cycles, p.wave_peak)
        return p.grip_n_per_mm * overlap * wave * (1.0 + p.placement_force_gain * self.placement_now)

    def _contacts(self, pose: float, force: float, friction: float) -> dict[str, ContactState]:
        return {
            name: gr2_contacts(pose, self.diameter_mm, force, friction, self.placement_now,
                               params, self.skin_radius_mm)[self.sides[name]]
            for name, params in self.sensors.items()
        }

    def _servo_map(self, servo_id: int) -> ServoMap:
        for m in (self.p.left, self.p.right):
            if m.id == servo_id:
                return m
        raise ValueError(f"gr2 plant has no servo id {servo_id}")

    def _load(self, servo_id: int, pos: Mapping[int, float]) -> float:
        # Load is the finger's torque: force times a lever arm that varies as the wave does,
        # so a torque-limited finger stops where overlap * grip_n_per_mm = limit * full_load.
        overlap = self._overlap(pos)
        if overlap <= 0.0:
            return 0.0
        f = self.p.grip_n_per_mm * overlap
        return math.copysign(f / self.p.full_load_n, self._servo_map(servo_id).ticks_per_unit)

    def positions_at(self, d: float, total: float | None = None) -> dict[int, int]:
        """Servo ticks for motor-space coordinate ``d`` at closure sum ``total`` (default: the
        grasp's, i.e. holding force at the centre)."""
        s = self.grasp_sum if total is None else total
        return {self.p.left.id: self.p.left.to_ticks(s / 2 + d),
                self.p.right.id: self.p.right.to_ticks(s / 2 - d)}

    def grasp_positions(self) -> dict[int, int]:
        """Servo ticks of the central grasp (orientation 0) with the holding force."""
        return self.positions_at(0.0)

    def open_positions(self) -> dict[int, int]:
        """Servo ticks with both fingers open (no contact)."""
        return {self.p.left.id: self.p.left.to_ticks(0.0), self.p.right.id: self.p.right.to_ticks(0.0)}

    def range_positions(self, count: int = 40) -> list[dict[int, int]]:
        """The training run: ``count`` equal increments in motor space from the most negative
        orientation to the most positive (Table I), both fingers position-controlled."""
        lo, hi = self.d_range
        return [self.positions_at(lo + (hi - lo) * k / (count - 1)) for k in range(count)]


class Gr2Twin(TwinHand):
    """The GR2's twin: a TacTip on each finger; the cylinder's orientation range (seed 001
    Table I) in equal increments."""

    params = Gr2Params
    frames_per_class = 10  # seed 001 Sec. III-B2

    def default_sensors(self) -> dict[str, SensorSection]:
        return {"left": SensorSection(side="left"), "right": SensorSection(side="right")}

    def check_sensors(self, sensors: Mapping[str, SensorSection], obj: ObjectSection) -> dict[str, SensorSection]:
        gr2_range_deg(obj.diameter_mm)  # raises for a cylinder the GR2 cannot hold
        fixed = {}
        for name, s in sensors.items():
            side: Literal["", "left", "right"] = s.side or (
                "left" if name == "left" else "right" if name == "right" else "")
            if s.kind != "tactip" or not side:
                raise ValueError(
                    f"sensors.{name}: a GR2 sensor must be kind = 'tactip' with side = 'left' "
                    "or 'right' (or be named left/right)")
            fixed[name] = replace(s, side=side)
        if sorted(s.side for s in fixed.values()) != ["left", "right"]:
            raise ValueError(f"a GR2 rig has one TacTip on each side, got {describe_sensors(fixed)}")
        return fixed

    def build_plant(self, params: Any, obj: ObjectSection, sensors: Mapping[str, SensorSection],
                    models: Mapping[str, SensorModel], seed: int) -> Gr2Plant:
        contacts = {name: m.contact for name, m in models.items()}
        radius = next(iter(models.values())).skin_radius_mm
        return Gr2Plant(params, obj.diameter_mm, obj.placement_mm, contacts,
                        {name: s.side for name, s in sensors.items()}, radius, seed)

    def class_values(self, params: Any, obj: ObjectSection, classes: int) -> np.ndarray:
        lo, hi = gr2_range_deg(obj.diameter_mm)
        return np.linspace(lo, hi, classes)


TWIN = Gr2Twin()
