"""The hub's configuration: one TOML file per rig (``deploy/rigs/<rig>/hub.toml``).

::

    gripper = "gripper.toml"        # the gripper's own file (relative to this one)
    sensors = ["left", "right"]     # the rig's edge agents, in feature order
    [rig]         name, hand
    [zenoh]       inhand.common.config.ZenohSection
    [object]      name, diameter_mm, label_lo, label_hi, units   # what the classes span
    [collect]     frames_per_class, settle_s, gather_timeout_s, online_timeout_s, ground_truth
    [truth]       source ("world": the twin's exact pose; "camera": a truth camera), camera, wait_s
    [perception]  method, bins
    [manipulate]  trajectory, hold, moves, fill, estimator, max_step, motion_kernel,
                  on_sensor_lost, sensor_return_timeout_s
    [record]      enabled, chunk_kib, flush_s, max_files, max_bytes   # MCAP recordings

Class ``k`` of ``C`` has the nominal location ``label_lo + k (label_hi - label_lo)/(C-1)``
in ``units``: the M2 classes are rolling steps of ~0.5 mm from the grasp (0..19.5 mm); the
GR2's span the cylinder's orientation range (seed 001 Table I).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from inhand.common.config import RigSection, ZenohSection, load, setting
from inhand.common.keys import check_name
from inhand.hub.gripper.base import GripperConfig, load_gripper_config
from inhand.hub.gripper.hand import get_hand


@dataclass(frozen=True)
class ObjectSection:
    """The grasped object and the location range its classes span."""

    name: str = "cylinder-25mm"
    diameter_mm: float = setting(25.0, lo=1.0, hi=200.0)
    label_lo: float = 0.0
    label_hi: float = 19.5
    units: Literal["mm", "deg"] = "mm"

    def __post_init__(self) -> None:
        if not self.label_hi > self.label_lo:
            raise ValueError(f"object: label_hi {self.label_hi} must exceed label_lo {self.label_lo}")


@dataclass(frozen=True)
class CollectSection:
    """A training run: K frames per sensor at each class, taken after the move settled."""

    frames_per_class: int = setting(15, lo=1, hi=200)
    settle_s: float = setting(0.05, lo=0.0, hi=10.0)
    gather_timeout_s: float = setting(3.0, lo=0.1, hi=60.0)
    online_timeout_s: float = setting(20.0, lo=0.5, hi=600.0)  # sensors up, references fetched
    ground_truth: bool = True  # record the twin's true pose when a world is publishing
    # "up": every set steps from class 0 up (the papers); "alternate": odd-numbered sets step
    # down from the last class, so training sees the rolling friction's shear of both
    # directions, as manipulation does (a model trained one way only misreads the other).
    direction: Literal["up", "alternate"] = "up"


@dataclass(frozen=True)
class TruthSection:
    """Where the ground truth comes from (evaluation only; ``collect.ground_truth`` turns it
    off): ``"world"``, the twin's exact pose; ``"camera"``, the truth camera ``camera``
    (``inhand-edge truth``: an overhead camera and a marker on the object), waiting up to
    ``wait_s`` after a move for a frame captured after it settled. With a camera on the twin
    the exact pose is recorded beside it, to score the camera."""

    source: Literal["world", "camera"] = "world"
    camera: str = "overhead"
    wait_s: float = setting(1.0, lo=0.05, hi=30.0)

    def __post_init__(self) -> None:
        check_name(self.camera, "camera")


@dataclass(frozen=True)
class PerceptionSection:
    method: str = "paper"
    bins: int = setting(100, lo=2, hi=10000)


@dataclass(frozen=True)
class ManipulateSection:
    """Active manipulation: the trajectory and the filter (the papers' by default)."""

    trajectory: Literal["stepped", "sinusoid"] = "stepped"
    hold: int = setting(10, lo=1, hi=1000)  # moves per level of the stepped trajectory
    moves: int = setting(200, lo=2, hi=100000)  # length of the sinusoid
    step_mm: float = setting(5.0, lo=0.0, hi=1000.0)  # stepped: size of each step, label units
    fill: Literal["uniform", "edge", "zero"] = "uniform"
    estimator: Literal["map", "mean", "local", "median"] = "map"
    # how a move's log likelihood enters Bayes rule: "mean" over its frames and features (the
    # papers' histogram method), "sum" (as the model gives it), "auto": "mean" for the papers'
    # model, "sum" for the calibrated ones (inhand.hub.manipulation.loop.evidence_for)
    evidence: Literal["auto", "mean", "sum"] = "auto"
    max_step: int = setting(5, lo=1, hi=40)
    # learn the motion-noise kernel from the training sets' true poses (what each step added to
    # the landing error); sets that hold only nominal class values give none (warned)
    motion_kernel: bool = False
    # after the hand reverses, its frames count as of unknown direction (the skin between the
    # looks it has rolling each way) until it has gone this many classes the new way; 0: at once
    turn_classes: int = setting(2, lo=0, hi=40)
    frames: int | None = None  # frames per decision; None = collect.frames_per_class
    # A sensor lost mid-run (its liveliness token gone): the hand is held at once, then
    # "abort" ends the run with an error naming the sensor; "resume" waits up to
    # sensor_return_timeout_s for it to come back, re-gathers and continues the same move
    # (and aborts if it does not return in time).
    on_sensor_lost: Literal["abort", "resume"] = "abort"
    sensor_return_timeout_s: float = setting(30.0, lo=0.5, hi=3600.0)


@dataclass(frozen=True)
class RecordSection:
    """MCAP recordings of runs (:mod:`inhand.hub.recording`, docs/recording.md).

    ``enabled``: every collect and manipulation records one file (the command line's
    ``--no-record`` skips it). ``chunk_kib``: the MCAP chunk size; ``flush_s``: the first
    message written this long after the last chunk closed closes one too. A recording cut off
    by a crash is readable up to its last complete chunk, so these bound what it loses. ``max_files``
    and ``max_bytes``: the daemon keeps at most this many recordings and bytes in its
    ``recordings/`` folder, deleting the oldest first (0: no bound).
    """

    enabled: bool = True
    chunk_kib: int = setting(256, lo=4, hi=65536)
    flush_s: float = setting(2.0, lo=0.1, hi=600.0)
    max_files: int = setting(100, lo=0, hi=1_000_000)
    max_bytes: int = setting(2 * 1024**3, lo=0, hi=2**50)


@dataclass(frozen=True)
class HubConfig:
    rig: RigSection
    sensors: tuple[str, ...]
    gripper: str = "gripper.toml"
    zenoh: ZenohSection = field(default_factory=ZenohSection)
    object: ObjectSection = field(default_factory=ObjectSection)
    collect: CollectSection = field(default_factory=CollectSection)
    truth: TruthSection = field(default_factory=TruthSection)
    perception: PerceptionSection = field(default_factory=PerceptionSection)
    manipulate: ManipulateSection = field(default_factory=ManipulateSection)
    record: RecordSection = field(default_factory=RecordSection)

    def __post_init__(self) -> None:
        get_hand(self.rig.hand)  # a hand the hub can drive (UnknownHandError lists them)
        if not self.sensors:
            raise ValueError("sensors: a rig needs at least one sensor")
        for s in self.sensors:
            check_name(s, "sensor")
        if len(set(self.sensors)) != len(self.sensors):
            raise ValueError(f"sensors: duplicate names in {list(self.sensors)}")

    def class_values(self, n_classes: int) -> np.ndarray:
        """(C,) nominal location of each class, in ``object.units``."""
        return np.linspace(self.object.label_lo, self.object.label_hi, n_classes)


def load_hub_config(path: str | Path) -> HubConfig:
    """Read a hub TOML file; ``gripper`` is made absolute relative to the file's folder."""
    path = Path(path)
    cfg = load(HubConfig, path)
    g = Path(cfg.gripper).expanduser()
    if not g.is_absolute():
        cfg = dataclasses.replace(cfg, gripper=str((path.parent / g).resolve()))
    return cfg


def load_rig_gripper(cfg: HubConfig) -> GripperConfig:
    """The gripper config the hub file points at; its hand must match the rig's."""
    g = load_gripper_config(cfg.gripper)
    if g.hand != cfg.rig.hand:
        from inhand.common.errors import ConfigError

        raise ConfigError(f"{cfg.gripper}: hand {g.hand!r} does not match rig hand {cfg.rig.hand!r} "
                          "of the hub config that names it: a gripper file of another rig?")
    return g
