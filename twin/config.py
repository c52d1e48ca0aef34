"""The twin's configuration: one TOML file per rig (``deploy/rigs/<rig>/twin.toml``).

Sections (every key optional unless marked; ranges checked at load, errors name file and key)::

    seed = 0                      # one seed for the plant, the world's drift and the renderers
    [rig]        name, hand       # required: a hand with a twin ("m2", "gr2")
    [object]     diameter_mm, placement_mm
    [plant.<hand>]  the hand's plant (its twin's ``params``; held in ``TwinConfig.plant``):
                 m2: servo maps, steps, grasp, nonlinearity, backlash, grip; [plant.m2.slip]
                 gr2: servo maps, gap/closure/roll geometry, grip wave;      [plant.gr2.slip]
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

Without a ``[sensors]`` table a hand gets its paper's sensors (its twin's
``default_sensors``): the M2 one TacThumb "thumb", the GR2 two 127-pin TacTips "left" and
"right". Noise knobs for calibrating the twin against
the papers' accuracy: ``plant.*.slip.*``, ``plant.*.backlash*``, ``sensors.*.drift_mm`` and
``sensors.*.render.{jitter_px, micro_move_px, noise_sigma, blur_sigma}``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from inhand.common.config import ConfigError, RigSection, ZenohSection, chosen_table, from_dict, load, setting
from inhand.hub.gripper.hand import UnknownHandError
from inhand.twin.contact import ContactParams
from inhand.twin.hand import TwinError, twin_hand
from inhand.twin.layouts import CapGeometry, tacthumb_layout, tactip_layout
from inhand.twin.optics import SensorModel, tacthumb_model, tactip_model
from inhand.twin.render import TACTHUMB_640, TACTIP331_640, TACTIP_640, RenderParams
from inhand.twin.sections import ObjectSection, OpticsSection, SensorSection
from inhand.twin.servo_bus_config import EmulatorConfig

__all__ = [
    "ObjectSection",
    "OpticsSection",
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


def _plant_table(data: Mapping[str, Any], source: str, prefix: str) -> tuple[frozenset[str], Any]:
    """``[plant.<hand>]`` as the hand's twin parameters."""
    rig = data.get("rig")
    name = rig.get("hand") if isinstance(rig, Mapping) else None
    if not isinstance(name, str):
        return frozenset({"plant"}), None  # TwinConfig reports the missing or bad rig
    try:
        _, twin = twin_hand(name)
    except (UnknownHandError, TwinError) as exc:
        raise ConfigError(f"{source}: key {prefix + 'rig.hand'!r}: {exc}") from None
    plant = data.get("plant", {})
    if not isinstance(plant, Mapping):
        raise ConfigError(f"{source}: [{prefix}plant] must be a table, got {type(plant).__name__}")
    others = sorted(set(plant) - {name})
    if others:
        raise ConfigError(f"{source}: [{prefix}plant.{others[0]}] is not this rig's hand ({name}): "
                          f"the plant's table is [{prefix}plant.{name}]")
    if name not in plant:
        return frozenset({"plant"}), None
    return frozenset({"plant"}), from_dict(twin.params, plant[name], source=source, prefix=f"{prefix}plant.{name}.")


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
    # The hand's plant parameters ([plant.<hand>]): its twin's ``params`` class.
    plant: Any = chosen_table(_plant_table)
    sensors: dict[str, SensorSection] = field(default_factory=dict)
    world: WorldSection = field(default_factory=WorldSection)
    zenoh: ZenohSection = field(default_factory=ZenohSection)
    # The emulated servo bus; its IDs and power-on positions come from the plant's servo map.
    bus: EmulatorConfig = field(default_factory=EmulatorConfig)
    host: HostSection = field(default_factory=HostSection)
    seed: int = setting(0, lo=0, hi=2**63 - 1)

    def __post_init__(self) -> None:
        _, twin = twin_hand(self.rig.hand)
        plant = twin.params() if self.plant is None else self.plant
        if not isinstance(plant, twin.params):
            raise ValueError(f"plant: the {self.rig.hand}'s plant takes a {twin.params.__name__}, "
                             f"got {type(plant).__name__}")
        object.__setattr__(self, "plant", plant)
        sensors = twin.check_sensors(dict(self.sensors) or twin.default_sensors(), self.object)
        object.__setattr__(self, "sensors", sensors)

    @property
    def sides(self) -> dict[str, str]:
        """Sensor name -> its side on the hand ("left"/"right"; "" where a hand has no sides)."""
        return {name: s.side for name, s in self.sensors.items()}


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
