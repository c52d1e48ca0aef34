"""The twin's configuration: one TOML file per rig (``deploy/rigs/<rig>/twin.toml``).

Sections (every key optional unless marked; ranges checked at load, errors name file and key)::

    seed = 0                      # one seed for the plant, the world's drift and the renderers
    [rig]        name, hand       # required: "m2" or "gr2"
    [object]     diameter_mm, placement_mm
    [plant.m2]   servo maps, steps, grasp, nonlinearity, backlash, grip; [plant.m2.slip]
    [plant.gr2]  servo maps, gap/closure/roll geometry, grip wave;      [plant.gr2.slip]
    [sensors.<name>]  kind = "tacthumb" | "tactip", side (gr2: "left"/"right"), pins, dome,
                      drift; [sensors.<name>.optics], [sensors.<name>.contact],
                      [sensors.<name>.render] (inhand.twin.render.RenderParams; the window is
                      always taken from the optics)
    [world]      publish_hz, poll_hz, history, truth_csv
    [zenoh]      inhand.common.config.ZenohSection
    [bus]        inhand.twin.servo_emulator.EmulatorConfig (protocol, baudrate, timing, faults);
                 ids and power-on positions are taken from the plant
    [host]       timeout_ms, retries, call_timeout_s: what a driver on this emulated bus must
                 allow (:class:`HostSection`)

Without a ``[sensors]`` table a hand gets its paper's sensors: the M2 one TacThumb "thumb",
the GR2 two 127-pin TacTips "left" and "right". Noise knobs for calibrating the twin against
the papers' accuracy: ``plant.*.slip.*``, ``plant.*.backlash*``, ``sensors.*.drift_mm`` and
``sensors.*.render.{jitter_px, micro_move_px, noise_sigma, blur_sigma}``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

from inhand.common.config import RigSection, ZenohSection, load, setting
from inhand.twin.contact import ContactParams
from inhand.twin.gr2_plant import Gr2Params, gr2_range_deg
from inhand.twin.layouts import CapGeometry, tacthumb_layout, tactip_layout
from inhand.twin.m2_plant import M2Params
from inhand.twin.optics import SensorModel, tacthumb_model, tactip_model
from inhand.twin.render import TACTHUMB_640, TACTIP331_640, TACTIP_640, RenderParams
from inhand.twin.servo_bus_config import EmulatorConfig

__all__ = [
    "ObjectSection",
    "OpticsSection",
    "PlantSection",
    "SensorSection",
    "TwinConfig",
    "WorldSection",
    "build_sensor",
    "contact_defaults",
    "load_twin_config",
]

#: The contact model's defaults per sensor kind. The TacThumb pad is stiff towards its tip
#: (it curves and is clamped there), so pins near the tip move less (seed 000, Fig. 8).
_CONTACT_DEFAULTS = {
    "tacthumb": ContactParams(lever_mm=4.0, edge_fade_mm=12.0, axis_width_mm=40.0, normal_gain=0.3),
    "tactip": ContactParams(lever_mm=5.0, edge_fade_mm=4.0, normal_gain=0.3),
}


def contact_defaults(kind: str) -> ContactParams:
    """The contact model's default constants for a sensor kind ("tacthumb" or "tactip")."""
    return _CONTACT_DEFAULTS[kind]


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


@dataclass(frozen=True)
class PlantSection:
    m2: M2Params = field(default_factory=M2Params)
    gr2: Gr2Params = field(default_factory=Gr2Params)


@dataclass(frozen=True)
class WorldSection:
    """``publish_hz``: heartbeat rate of world/contact messages (they are also sent at once
    when the pose changes); ``poll_hz``: how often the publisher reads the servo positions;
    ``history``: ground-truth records kept in memory; ``truth_csv``: also append them there."""

    publish_hz: float = setting(20.0, lo=0.1, hi=1000.0)
    poll_hz: float = setting(200.0, lo=1.0, hi=5000.0)
    history: int = setting(100000, lo=1, hi=10_000_000)
    truth_csv: str = ""


@dataclass(frozen=True)
class HostSection:
    """What a gripper driver on this emulated bus must allow (``[host]``).

    The emulated bus is a process on a shared machine, not servos with their own
    microcontrollers: on a busy machine its replies can come later than the SDK's 34 ms, so a
    driver talking to it waits ``timeout_ms`` per attempt, ``retries`` extra attempts, and
    ``call_timeout_s`` for its port's owner thread. :meth:`inhand.twin.rig.TwinRig.gripper_config`
    applies these to the hub's gripper config; the shipped gripper configs keep the values real
    hardware needs.
    """

    timeout_ms: float = setting(150.0, lo=1.0, hi=1000.0)
    retries: int = setting(3, lo=0, hi=10)
    call_timeout_s: float = setting(5.0, lo=0.05, hi=60.0)


@dataclass(frozen=True)
class TwinConfig:
    rig: RigSection
    object: ObjectSection = field(default_factory=ObjectSection)
    plant: PlantSection = field(default_factory=PlantSection)
    sensors: dict[str, SensorSection] = field(default_factory=dict)
    world: WorldSection = field(default_factory=WorldSection)
    zenoh: ZenohSection = field(default_factory=ZenohSection)
    # The emulated servo bus; its IDs and power-on positions come from the plant's servo map.
    bus: EmulatorConfig = field(default_factory=EmulatorConfig)
    host: HostSection = field(default_factory=HostSection)
    seed: int = setting(0, lo=0, hi=2**63 - 1)

    def __post_init__(self) -> None:
        sensors = dict(self.sensors)
        if not sensors:
            sensors = ({"thumb": SensorSection(kind="tacthumb")} if self.rig.hand == "m2" else
                       {"left": SensorSection(side="left"), "right": SensorSection(side="right")})
        if self.rig.hand == "m2":
            if len(sensors) != 1 or next(iter(sensors.values())).kind != "tacthumb":
                raise ValueError(f"an M2 rig has exactly one sensor of kind 'tacthumb', got {_kinds(sensors)}")
        else:
            gr2_range_deg(self.object.diameter_mm)  # raises for a cylinder the GR2 cannot hold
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
                raise ValueError(f"a GR2 rig has one TacTip on each side, got {_kinds(fixed)}")
            sensors = fixed
        object.__setattr__(self, "sensors", sensors)

    @property
    def sides(self) -> dict[str, str]:
        """GR2: sensor name -> "left"/"right"."""
        return {name: s.side for name, s in self.sensors.items()}


def _kinds(sensors: dict[str, SensorSection]) -> str:
    return ", ".join(f"{n} ({s.kind}{' ' + s.side if s.side else ''})" for n, s in sensors.items()) or "none"


def load_twin_config(path: str | Path) -> TwinConfig:
    """Read a twin TOML file; raises :class:`inhand.common.errors.ConfigError` naming file and key."""
    return load(TwinConfig, path)


def build_sensor(name: str, section: SensorSection) -> tuple[SensorModel, RenderParams]:
    """The sensor model of a config section and the render parameters that match its window."""
    contact = section.contact or contact_defaults(section.kind)
    o = section.optics
    if section.kind == "tacthumb":
        pins = section.pins or 26
        layout = tacthumb_layout(rows=pins // 2, cols=2, pitch_mm=section.pitch_mm or 4.0,
                                 first_row_mm=section.first_row_mm or 14.0)
        model = tacthumb_model(name, layout, contact, o.width, o.height, o.distance_mm, o.focal_px)
        base = section.render or TACTHUMB_640
    else:
        pins = section.pins or 127
        cap = CapGeometry(section.tip_diameter_mm, section.cap_height_mm)
        layout = tactip_layout(pins, cap, section.coverage, section.pitch_mm or None)
        model = tactip_model(name, layout, contact, o.width, o.height, o.camera_depth_mm, o.focal_px)
        base = section.render or (TACTIP_640 if pins <= 127 else TACTIP331_640)
    return model, model.render_params(base)
