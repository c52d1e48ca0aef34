"""Write (and read back) a rendered frame sequence with its ground truth.

A recording is a folder::

    meta.json        {"format": "inhand-twin-recording", "version": 1, rig, hand, object_mm,
                      sensors: {name: {width, height, pins}}, frames, ...extra}
    frames.csv       frame, sensor, image, world_seq, time_ns, pose, units, grip_force_n,
                     placement_mm, in_contact
    pins.csv         frame, sensor, pin, x_px, y_px     (the centres actually drawn)
    reference.csv    sensor, pin, x_px, y_px            (rest pins, no contact)
    images/<sensor>_<frame:06d>.png

It is written into ``<folder>.tmp-<pid>`` and renamed to ``<folder>`` only when
:meth:`Recorder.close` succeeds, so a crashed run never leaves a half recording under the
final name (an interrupted one leaves the ``.tmp-*`` folder, which :meth:`Recorder.abort`
removes). Pixel coordinates: x right, y down, centre of the top-left pixel at (0, 0).
"""

from __future__ import annotations

import csv
import json
import logging
import os
import shutil
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from inhand.common.wire import WorldState
from inhand.twin.render import FrameRenderer, RenderedFrame

log = logging.getLogger(__name__)

FORMAT = "inhand-twin-recording"
VERSION = 1

__all__ = ["FORMAT", "RecordedFrame", "Recorder", "Recording", "read_recording", "record_sequence"]


class Recorder:
    """Collects frames and writes the recording on :meth:`close` (see the module docstring).

    ``overwrite``: replace an existing recording at ``folder`` (else FileExistsError).
    ``meta``: extra JSON-serialisable fields for meta.json. Use as a context manager: an
    exception inside the ``with`` aborts (removes the temporary folder).
    """

    def __init__(self, folder: str | Path, *, rig: str = "", hand: str = "", object_mm: float = 0.0,
                 overwrite: bool = False, meta: Mapping[str, Any] | None = None) -> None:
        self.folder = Path(folder)
        if self.folder.exists() and not overwrite:
            raise FileExistsError(f"{self.folder} exists; choose another folder or pass overwrite=True")
        self._overwrite = overwrite
        self._tmp = self.folder.with_name(f"{self.folder.name}.tmp-{os.getpid()}")
        if self._tmp.exists():
            shutil.rmtree(self._tmp)
        (self._tmp / "images").mkdir(parents=True)
        self._meta = {"rig": rig, "hand": hand, "object_mm": object_mm, **(meta or {})}
        self._frames: list[list[Any]] = []
        self._pins: list[list[Any]] = []
        self._refs: dict[str, np.ndarray] = {}
        self._sizes: dict[str, tuple[int, int, int]] = {}
        self._done = False

    def add_reference(self, sensor: str, pins_px: np.ndarray) -> None:
        """The sensor's rest pins, (N, 2) px."""
        self._refs[sensor] = np.asarray(pins_px, dtype=np.float32).copy()

    def add(self, sensor: str, frame: RenderedFrame, state: WorldState) -> int:
        """Store one frame of ``sensor`` with its world state; returns its frame index."""
        if self._done:
            raise RuntimeError("recorder already closed")
        index = len(self._frames)
        h, w = frame.image.shape[:2]
        known = self._sizes.setdefault(sensor, (w, h, frame.truth.shape[0]))
        if known != (w, h, frame.truth.shape[0]):
            raise ValueError(f"sensor {sensor!r}: frame {w}x{h} with {frame.truth.shape[0]} pins "
                             f"differs from its first frame {known}")
        name = f"images/{sensor}_{index:06d}.png"
        if not cv2.imwrite(str(self._tmp / name), frame.image):
            raise OSError(f"cannot write {self._tmp / name}")
        self._frames.append([index, sensor, name, state.seq, state.time_ns, f"{state.pose:.6f}",
                             state.units, f"{state.grip_force:.6f}", state.placement_mm,
                             int(state.in_contact)])
        for i, (x, y) in enumerate(frame.truth.tolist()):
            self._pins.append([index, sensor, i, f"{x:.4f}", f"{y:.4f}"])
        return index

    def close(self) -> Path:
        """Write the tables and move the recording into place; returns its folder."""
        if self._done:
            return self.folder
        self._write_csv("frames.csv", ["frame", "sensor", "image", "world_seq", "time_ns", "pose",
                                       "units", "grip_force_n", "placement_mm", "in_contact"], self._frames)
        self._write_csv("pins.csv", ["frame", "sensor", "pin", "x_px", "y_px"], self._pins)
        refs = [[s, i, f"{x:.4f}", f"{y:.4f}"] for s, p in self._refs.items() for i, (x, y) in enumerate(p.tolist())]
        self._write_csv("reference.csv", ["sensor", "pin", "x_px", "y_px"], refs)
        meta = {
            "format": FORMAT, "version": VERSION, **self._meta,
            "sensors": {s: {"width": w, "height": h, "pins": n} for s, (w, h, n) in self._sizes.items()},
            "frames": len(self._frames),
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        (self._tmp / "meta.json").write_text(json.dumps(meta, indent=1), encoding="utf-8")
        if self.folder.exists():
            if not self._overwrite:
                raise FileExistsError(f"{self.folder} appeared while recording; left the data in {self._tmp}")
            old = self.folder.with_name(f"{self.folder.name}.old-{os.getpid()}")
            os.replace(self.folder, old)
            os.replace(self._tmp, self.folder)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(self._tmp, self.folder)
        self._done = True
        log.info("recorded %d frames to %s", len(self._frames), self.folder)
        return self.folder

    def abort(self) -> None:
        """Drop everything recorded so far."""
        self._done = True
        shutil.rmtree(self._tmp, ignore_errors=True)

    def _write_csv(self, name: str, header: list[str], rows: list[list[Any]]) -> None:
        with (self._tmp / name).open("w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(header)
            w.writerows(rows)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


@dataclass(frozen=True, eq=False)
class RecordedFrame:
    """One frame read back: ``truth`` (N, 2) float32 px; ``image`` loaded on demand."""

    index: int
    sensor: str
    path: Path
    world_seq: int
    time_ns: int
    pose: float
    units: str
    grip_force_n: float
    placement_mm: float
    in_contact: bool
    truth: np.ndarray

    def image(self) -> np.ndarray:
        img = cv2.imread(str(self.path), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise FileNotFoundError(f"cannot read {self.path}")
        return img


@dataclass(frozen=True, eq=False)
class Recording:
    """A recording read back: ``meta`` (meta.json), ``frames`` in order, ``reference``
    {sensor: (N, 2) float32 px}."""

    folder: Path
    meta: dict[str, Any]
    frames: list[RecordedFrame]
    reference: dict[str, np.ndarray]


def read_recording(folder: str | Path) -> Recording:
    """Load a recording written by :class:`Recorder`; ValueError if it is not one."""
    folder = Path(folder)
    try:
        meta = json.loads((folder / "meta.json").read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"{folder}: no meta.json; is this a twin recording?") from None
    if meta.get("format") != FORMAT or not isinstance(meta.get("version"), int) or meta["version"] > VERSION:
        raise ValueError(f"{folder}: not a version <= {VERSION} {FORMAT} (meta.json says "
                         f"{meta.get('format')!r} v{meta.get('version')!r})")
    pins: dict[int, list[tuple[int, float, float]]] = {}
    with (folder / "pins.csv").open(newline="", encoding="utf-8") as f:
        for row in csv.DictReader(f):
            pins.setdefault(int(row["frame"]), []).append((int(row["pin"]), float(row["x_px"]), float(row["y_px"])))
    frames = []
    with (folder / "frames.csv").open(newline="", encoding="utf-8") as f:
        for row in csv.DictReader(f):
            i = int(row["frame"])
            pts = sorted(pins.get(i, []))
            truth = np.array([[x, y] for _, x, y in pts], np.float32).reshape(-1, 2)
            frames.append(RecordedFrame(
                index=i, sensor=row["sensor"], path=folder / row["image"], world_seq=int(row["world_seq"]),
                time_ns=int(row["time_ns"]), pose=float(row["pose"]), units=row["units"],
                grip_force_n=float(row["grip_force_n"]), placement_mm=float(row["placement_mm"]),
                in_contact=row["in_contact"] == "1", truth=truth))
    refs: dict[str, list[tuple[int, float, float]]] = {}
    with (folder / "reference.csv").open(newline="", encoding="utf-8") as f:
        for row in csv.DictReader(f):
            refs.setdefault(row["sensor"], []).append((int(row["pin"]), float(row["x_px"]), float(row["y_px"])))
    reference = {s: np.array([[x, y] for _, x, y in sorted(v)], np.float32) for s, v in refs.items()}
    return Recording(folder, meta, frames, reference)


def record_sequence(
    world: Any,
    positions: Iterable[Mapping[int, int]],
    folder: str | Path,
    *,
    frames_per_position: int = 1,
    seed: int = 0,
    overwrite: bool = False,
    meta: Mapping[str, Any] | None = None,
) -> Path:
    """Step ``world`` (a :class:`inhand.twin.world.World`) through ``positions`` and record
    ``frames_per_position`` rendered frames of every sensor at each; returns the folder.

    The renderers use ``world.render`` (the config's render parameters per sensor), seeded
    from ``seed`` and the sensor's order.
    """
    renderers = {name: FrameRenderer(world.render[name], seed=seed + k)
                 for k, name in enumerate(world.sensors)}
    with Recorder(folder, rig=world.rig, hand=world.hand, overwrite=overwrite,
                  object_mm=float(world.plant.diameter_mm), meta=meta) as rec:
        for name, ref in world.references().items():
            rec.add_reference(name, ref)
        for pos in positions:
            state, contacts = world.step(pos)
            for _ in range(frames_per_position):
                for name, c in contacts.items():
                    rec.add(name, renderers[name].render(c.pins), state)
    return Path(folder)
