"""The config file of ``inhand-edge detect``, ``show`` and ``autotune``: detection and tracking.

Schema (every key optional)::

    reference_file = "ref.json"   # rest pins (inhand-edge calibrate); "" = no tracking
    [detect]                      # inhand.edge.detect.DetectParams
    [track]                       # inhand.edge.track.TrackParams

This is the part of the agent's config (:class:`inhand.edge.config.EdgeConfig`) that detection and
tracking read, so either file works: a file that also holds the agent's keys (``rig``,
``sensor``, ``[source]``, ...) is loaded and validated as a whole agent config. Unknown keys
are errors either way. A relative ``reference_file`` is relative to the config's folder.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from inhand.common.config import load
from inhand.common.errors import InhandError
from inhand.edge.detect import DetectParams
from inhand.edge.track import TrackParams

log = logging.getLogger(__name__)

__all__ = ["DetectionConfig", "ImageError", "load_detection_config", "params_toml", "read_image"]

_OWN_KEYS = {"reference_file", "detect", "track"}


class ImageError(InhandError, ValueError):
    """An image file cannot be read."""


@dataclass(frozen=True)
class DetectionConfig:
    """Detection and tracking settings (see the module docstring)."""

    reference_file: str = ""
    detect: DetectParams = field(default_factory=DetectParams)
    track: TrackParams = field(default_factory=TrackParams)


def load_detection_config(path: str | Path | None) -> DetectionConfig:
    """Read ``path`` (a detection or a whole agent config); None gives the defaults.

    Raises :class:`inhand.common.errors.ConfigError` naming the file and the key.
    """
    if path is None:
        return DetectionConfig()
    path = Path(path)
    try:
        keys = set(tomllib.loads(path.read_text(encoding="utf-8")))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        keys = set()  # let inhand.common.config.load say what is wrong with the file
    if keys - _OWN_KEYS:
        from inhand.edge.config import load_edge_config  # an agent config: validate all of it

        edge = load_edge_config(path)
        return DetectionConfig(edge.reference_file, edge.detect, edge.track)
    cfg = load(DetectionConfig, path)
    ref = cfg.reference_file
    if ref and not os.path.isabs(ref):
        ref = str((path.resolve().parent / ref).resolve())
    return DetectionConfig(ref, cfg.detect, cfg.track)


def read_image(path: str | Path) -> np.ndarray:
    """An image file as (H, W) grey or (H, W, 3) BGR uint8 (16-bit images are scaled)."""
    if not Path(path).is_file():  # before OpenCV, which would warn on stderr as well
        raise ImageError(f"{path}: image file not found")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ImageError(f"{path}: not an image OpenCV can read")
    if image.dtype == np.uint16:
        image = (image // 256).astype(np.uint8)
    if image.dtype != np.uint8:
        raise ImageError(f"{path}: {image.dtype} images are not supported (need 8 or 16 bit)")
    if image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return image


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(round(value, 6))
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def params_toml(section: str, params: object, comment: str = "") -> str:
    """A TOML ``[section]`` holding every field of dataclass ``params``."""
    lines = [f"# {line}" for line in comment.splitlines()]
    lines.append(f"[{section}]")
    for f in dataclasses.fields(params):  # type: ignore[arg-type]
        lines.append(f"{f.name} = {_toml_value(getattr(params, f.name))}")
    return "\n".join(lines) + "\n"
