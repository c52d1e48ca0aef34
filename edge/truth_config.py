"""A truth camera's TOML configuration, and the object's pose from the marker it sees.

Schema (``inhand-edge truth --config FILE``; every key optional unless marked)::

    rig = "gr2"                    # required
    camera = "overhead"            # this camera's name (the truth key's last chunk)
    frame_timeout_s = 2.0
    max_frame_age_s = 0.25

    [source]        as the edge agent's (inhand.edge.config.SourceSection); on the twin
                    kind = "overhead" with [source.overhead] (inhand.twin.overhead)
    [intrinsics]    the camera's own calibration: fx, fy, cx, cy (px), distortion =
                    [k1, k2, p1, p2, k3] (OpenCV's model; [] = none). Absent: no undistortion.
    [marker]        dictionary = "4X4_50", id = 7, size_mm (the printed black square's side)
    [hand]          the hand's frame in the image:
                    measure = "angle"     (GR2) pose = sign * (marker angle - zero_deg), deg
                    measure = "position"  (M2)  pose = sign * ((centre - origin_px) . axis) mm,
                                          the axis at axis_deg (counter-clockwise on screen),
                                          px to mm from the marker's known size
    [publish]       max_rate_hz (0: every frame)
    [zenoh]         inhand.common.config.ZenohSection

Angles are counter-clockwise on screen (:mod:`inhand.edge.marker`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from inhand.common.config import ZenohSection, load, setting
from inhand.common.errors import ConfigError
from inhand.common.keys import check_name
from inhand.edge.config import SourceSection, check_plugin_tables, resolve_source_paths
from inhand.edge.marker import DICTIONARIES, dictionary, pose_from_corners

__all__ = ["HandFrame", "Intrinsics", "MarkerSection", "TruthConfig", "load_truth_config", "pose_in_hand"]


@dataclass(frozen=True)
class Intrinsics:
    """The camera's pinhole calibration (px) and OpenCV distortion coefficients."""

    fx: float = setting(800.0, lo=1.0, hi=1e6)
    fy: float = setting(800.0, lo=1.0, hi=1e6)
    cx: float = setting(320.0, lo=-1e5, hi=1e5)
    cy: float = setting(240.0, lo=-1e5, hi=1e5)
    distortion: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if len(self.distortion) not in (0, 4, 5, 8, 12, 14):
            raise ValueError(f"distortion must have 0, 4, 5, 8, 12 or 14 coefficients, got {len(self.distortion)}")
        if not all(math.isfinite(v) for v in self.distortion):
            raise ValueError("distortion coefficients must be finite")

    def undistort(self, pts: np.ndarray) -> np.ndarray:
        """``(N, 2)`` px as a distortion-free pinhole camera of the same fx, fy, cx, cy sees them."""
        if not self.distortion:
            return np.asarray(pts, np.float64)
        k = np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], np.float64)
        out = cv2.undistortPoints(np.asarray(pts, np.float64).reshape(-1, 1, 2), k, np.array(self.distortion), P=k)
        return np.asarray(out, np.float64).reshape(-1, 2)


@dataclass(frozen=True)
class MarkerSection:
    dictionary: str = "4X4_50"
    id: int = setting(7, lo=0, hi=999)
    size_mm: float = setting(30.0, lo=0.1, hi=10000.0)

    def __post_init__(self) -> None:
        if self.dictionary.upper() not in DICTIONARIES:
            raise ValueError(f"unknown ArUco dictionary {self.dictionary!r}; one of {', '.join(DICTIONARIES)}")
        size = dictionary(self.dictionary).bytesList.shape[0]
        if self.id >= size:
            raise ValueError(f"id {self.id}: the {self.dictionary} dictionary has ids 0..{size - 1}")


@dataclass(frozen=True)
class HandFrame:
    """How the marker's pose in the image is the object's pose in the hand (module docstring)."""

    measure: Literal["angle", "position"] = "angle"
    zero_deg: float = setting(0.0, lo=-180.0, hi=180.0)
    origin_px: tuple[float, float] = (320.0, 240.0)
    axis_deg: float = setting(0.0, lo=-180.0, hi=180.0)
    sign: int = setting(1, lo=-1, hi=1)

    def __post_init__(self) -> None:
        if self.sign not in (-1, 1):
            raise ValueError(f"sign must be 1 or -1, got {self.sign}")

    @property
    def units(self) -> str:
        return "deg" if self.measure == "angle" else "mm"


@dataclass(frozen=True)
class PublishSection:
    max_rate_hz: float = setting(0.0, lo=0.0, hi=10000.0)


@dataclass(frozen=True)
class TruthConfig:
    rig: str
    camera: str = "overhead"
    frame_timeout_s: float = setting(2.0, lo=0.05, hi=600.0)
    max_frame_age_s: float = setting(0.25, lo=0.001, hi=60.0)
    source: SourceSection = field(default_factory=SourceSection)
    intrinsics: Intrinsics | None = None
    marker: MarkerSection = field(default_factory=MarkerSection)
    hand: HandFrame = field(default_factory=HandFrame)
    publish: PublishSection = field(default_factory=PublishSection)
    zenoh: ZenohSection = field(default_factory=ZenohSection)

    def __post_init__(self) -> None:
        check_name(self.rig, "rig")
        check_name(self.camera, "camera")


def _wrap(a: float) -> float:
    a = math.fmod(a, 360.0)
    return a + 360.0 if a <= -180.0 else a - 360.0 if a > 180.0 else a


def pose_in_hand(corners_px: np.ndarray, marker: MarkerSection, hand: HandFrame,
                 intrinsics: Intrinsics | None = None) -> tuple[float, tuple[float, float], float, float]:
    """The object's pose (deg or mm, :class:`HandFrame`) from the marker's four corners
    ((4, 2) px, ArUco's order), undistorted first; also the marker's centre (px), angle (deg)
    and side (px) as measured."""
    c = np.asarray(corners_px, np.float64).reshape(4, 2)
    if intrinsics is not None:
        c = intrinsics.undistort(c)
    centre, angle, side = pose_from_corners(c)
    if hand.measure == "angle":
        pose = hand.sign * _wrap(angle - hand.zero_deg)
    else:
        th = math.radians(hand.axis_deg)
        axis = np.array([math.cos(th), -math.sin(th)])  # counter-clockwise on screen, y down
        along = float((np.asarray(centre) - np.asarray(hand.origin_px)) @ axis)
        pose = hand.sign * along * marker.size_mm / side
    return float(pose), centre, angle, side


def load_truth_config(path: str | Path) -> TruthConfig:
    """Read a truth camera's TOML file; ConfigError naming file and key."""
    cfg = load(TruthConfig, path)
    check_plugin_tables(cfg.source, path)
    if cfg.source.kind == "synthetic":
        raise ConfigError(f"{path}: [source] kind = 'synthetic' renders a TacTip's pins; a truth camera on the "
                          "twin is kind = 'overhead'")
    base = Path(path).resolve().parent
    return dataclasses.replace(cfg, source=resolve_source_paths(cfg.source, base),
                               zenoh=dataclasses.replace(cfg.zenoh, config_file=_resolve(base, cfg.zenoh.config_file)))


def _resolve(base: Path, value: str) -> str:
    return value if not value or Path(value).is_absolute() else str((base / value).resolve())

