"""The simulated M2 with a TacThumb (seed 000): :class:`M2Plant`, its parameters
(``[plant.m2]``) and the M2's twin (:data:`TWIN`: its sensor, its plant, its class values);
the model is described in :mod:`inhand.twin.plant`."""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from inhand.common.config import setting
from inhand.twin.contact import (
    ContactParams,
    ContactState,
    thumb_contact,
)
from inhand.twin.hand import TwinHand
from inhand.twin.optics import SensorModel
from inhand.twin.plant import PlantBase, ServoMap, SlipParams
from inhand.twin.sections import ObjectSection, SensorSection, describe_sensors

log = logging.getLogger(__name__)

__all__ = ["TWIN", "M2Params", "M2Plant", "M2Twin"]


@dataclass(frozen=True)
class M2Params:
    """The Yale OpenHand M2 with a TacThumb (see the module docstring for the model)."""

    antagonist: ServoMap = field(default_factory=lambda: ServoMap(id=1, lo=0.05, hi=0.6))
    agonist: ServoMap = field(default_factory=lambda: ServoMap(id=2, lo=0.05, hi=0.6))
    # The paper's 0.05/0.025 per step cannot make 40 steps inside one servo range (40 x 0.05
    # = 2.0); the ratio is kept and the size scaled to fit. Must equal the driver's steps.
    step_antagonist: float = setting(0.01, lo=1e-4, hi=0.5)
    step_agonist: float = setting(0.005, lo=1e-4, hi=0.5)
    grasp_antagonist: float = setting(0.7, lo=0.0, hi=1.0)  # normalised, at pose 0
    grasp_agonist: float = setting(0.3, lo=0.0, hi=1.0)
    mm_per_step: float = setting(0.5, lo=0.01, hi=10.0)
    range_mm: float = setting(20.0, lo=1.0, hi=100.0)
    nonlinearity_mm: float = setting(0.3, lo=0.0, hi=5.0)
    backlash_steps: float = setting(0.2, lo=0.0, hi=10.0)
    pose_limits_mm: tuple[float, float] = (-10.0, 30.0)
    hold_force_n: float = setting(3.0, lo=0.0, hi=100.0)
    grip_n_per_step: float = setting(1.0, lo=0.01, hi=100.0)
    grip_variation: float = setting(0.05, lo=0.0, hi=0.9)  # relative, over the range
    full_load_n: float = setting(15.0, lo=0.1, hi=1000.0)
    friction_travel: float = setting(1.0, lo=0.01, hi=100.0)  # mm
    start_mm: float = setting(15.0, lo=0.0, hi=100.0)  # grasp position from the thumb's tip
    slip: SlipParams = field(default_factory=lambda: SlipParams(0.03, 0.0, 0.05, 0.1))

    def __post_init__(self) -> None:
        if self.nonlinearity_mm * math.pi >= self.range_mm:
            raise ValueError(
                f"nonlinearity_mm {self.nonlinearity_mm} makes the pose non-monotonic; "
                f"keep it below range_mm / pi = {self.range_mm / math.pi:.2f}"
            )
        if self.antagonist.id == self.agonist.id:
            raise ValueError(f"antagonist and agonist share servo id {self.agonist.id}")
        lo, hi = self.pose_limits_mm
        if not lo < 0.0 < hi:
            raise ValueError(f"pose_limits_mm {self.pose_limits_mm} must contain 0 (the grasp)")




class M2Plant(PlantBase):
    """The M2: antagonist/agonist tendons -> position along the TacThumb (mm)."""

    hand = "m2"
    units = "mm"

    def __init__(self, params: M2Params | None = None, diameter_mm: float = 25.0,
                 placement_mm: float = 0.0, sensors: Mapping[str, ContactParams] | None = None,
                 seed: int = 0) -> None:
        self.p = params or M2Params()
        super().__init__(diameter_mm, placement_mm, self.p.slip, self.p.friction_travel, seed)
        self.servo_ids = (self.p.antagonist.id, self.p.agonist.id)
        self.sensors = dict(sensors) if sensors is not None else {"thumb": ContactParams()}
        if len(self.sensors) != 1:
            raise ValueError(f"the M2 has one tactile sensor (the TacThumb), got {sorted(self.sensors)}")

    def _steps(self, pos: Mapping[int, float]) -> tuple[float, float]:
        p = self.p
        d_ant = (p.antagonist.to_norm(pos[p.antagonist.id]) - p.grasp_antagonist) / p.step_antagonist
        d_ago = (p.agonist.to_norm(pos[p.agonist.id]) - p.grasp_agonist) / p.step_agonist
        return (d_ago - d_ant) / 2.0, (d_ago + d_ant) / 2.0  # roll, squeeze

    def _coordinate(self, pos: Mapping[int, float]) -> float:
        return self._steps(pos)[0]

    def _backlash(self) -> float:
        return self.p.backlash_steps

    def _nominal_pose(self, coord: float) -> float:
        p = self.p
        y = p.mm_per_step * coord
        return y + p.nonlinearity_mm * math.sin(math.pi * y / p.range_mm)

    def _clip_pose(self, pose: float) -> float:
        lo, hi = self.p.pose_limits_mm
        return min(max(pose, lo), hi)

    def _progress(self, pose: float) -> float:
        return min(max(pose / self.p.range_mm, 0.0), 1.0)

    def _force(self, pos: Mapping[int, float], coord: float) -> float:
        p = self.p
        squeeze = self._steps(pos)[1]
        f = p.hold_force_n + p.grip_n_per_step * squeeze
        if f <= 0.0:
            return 0.0
        u = self._progress(self._nominal_pose(coord))
        return f * (1.0 + p.grip_variation * (u - 0.5))

    def _contacts(self, pose: float, force: float, friction: float) -> dict[str, ContactState]:
        (name, params), = self.sensors.items()
        return {name: thumb_contact(pose, self.diameter_mm, force, friction, self.placement_now,
                                    params, self.p.start_mm)}

    def _servo_map(self, servo_id: int) -> ServoMap:
        for m in (self.p.antagonist, self.p.agonist):
            if m.id == servo_id:
                return m
        raise ValueError(f"m2 plant has no servo id {servo_id}")

    def _load(self, servo_id: int, pos: Mapping[int, float]) -> float:
        # Both tendons carry the grip's tension; it resists each one's tightening.
        f = self._force(pos, self._coordinate(pos))
        m = self._servo_map(servo_id)
        return math.copysign(f / self.p.full_load_n, m.ticks_per_unit)

    def grasp_positions(self) -> dict[int, int]:
        """Servo ticks at pose 0 with the holding force (the start of a training run)."""
        p = self.p
        return {p.antagonist.id: p.antagonist.to_ticks(p.grasp_antagonist),
                p.agonist.id: p.agonist.to_ticks(p.grasp_agonist)}

    def open_positions(self) -> dict[int, int]:
        """Servo ticks with the finger open (no contact): agonist released by 10 steps."""
        p = self.p
        return {p.antagonist.id: p.antagonist.to_ticks(p.grasp_antagonist),
                p.agonist.id: p.agonist.to_ticks(max(0.0, p.grasp_agonist - 10 * p.step_agonist))}

    def step_positions(self, steps: float) -> dict[int, int]:
        """Servo ticks ``steps`` paper steps down (towards the palm) from the grasp."""
        p = self.p
        return {p.antagonist.id: p.antagonist.to_ticks(p.grasp_antagonist - steps * p.step_antagonist),
                p.agonist.id: p.agonist.to_ticks(p.grasp_agonist + steps * p.step_agonist)}

    def range_positions(self, count: int = 40) -> list[dict[int, int]]:
        """The training run: ``count`` positions one paper step apart from the grasp down."""
        return [self.step_positions(k) for k in range(count)]


class M2Twin(TwinHand):
    """The M2's twin: one TacThumb, position along the thumb in ``mm_per_step`` per class."""

    params = M2Params
    frames_per_class = 15  # seed 000 Sec. IV-A

    def default_sensors(self) -> dict[str, SensorSection]:
        return {"thumb": SensorSection(kind="tacthumb")}

    def check_sensors(self, sensors: Mapping[str, SensorSection], obj: ObjectSection) -> dict[str, SensorSection]:
        if len(sensors) != 1 or next(iter(sensors.values())).kind != "tacthumb":
            raise ValueError(f"an M2 rig has exactly one sensor of kind 'tacthumb', got {describe_sensors(sensors)}")
        return dict(sensors)

    def build_plant(self, params: Any, obj: ObjectSection, sensors: Mapping[str, SensorSection],
                    models: Mapping[str, SensorModel], seed: int) -> M2Plant:
        contacts = {name: m.contact for name, m in models.items()}
        return M2Plant(params, obj.diameter_mm, obj.placement_mm, contacts, seed)

    def class_values(self, params: Any, obj: ObjectSection, classes: int) -> np.ndarray:
        # seed 000 Fig. 6: 0.5 mm per class from the grasp
        return float(params.mm_per_step) * np.arange(classes, dtype=np.float64)


TWIN = M2Twin()
