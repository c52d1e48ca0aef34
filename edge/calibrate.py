"""Take a sensor's reference (rest) pins: the per-pin median over N frames without contact.

The reference fixes every pin's identity (its row) and is what the hub subtracts to get
deflections, so it is taken with nothing touching the sensor. The file is JSON (readable,
~10 KB for 331 pins, and what :func:`inhand.edge.track.load_reference` reads)::

    {"format": "inhand-reference", "version": 1, "rig": "gr2", "sensor": "left",
     "time_ns": ..., "width": 640, "height": 480, "frames": 30, "pins": [[x, y], ...]}

It is written atomically (a temporary file in the same folder, fsync, rename), so a crash
or a full disk leaves the old file or none, never half of one. The agent loads it and
serves it on its reference queryable.

Example::

    inhand-edge calibrate --config /etc/inhand/edge.toml --frames 30 --out /var/lib/inhand/ref.json
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np

from inhand.common.atomic import write_text_atomic
from inhand.common.errors import InhandError
from inhand.common.session import ZenohOptions, add_zenoh_arguments, make_config, open_session
from inhand.common.wire import Reference
from inhand.edge.config import EdgeConfig, load_edge_config
from inhand.edge.detect import PinDetector
from inhand.edge.sources import FrameSource, FrameTimeout, make_source
from inhand.edge.track import ReferencePinsError, TrackParams, load_reference, reference_from_frames

log = logging.getLogger(__name__)

__all__ = [
    "ReferencePinsError",
    "collect_reference",
    "read_reference_file",
    "write_reference_file",
]

FORMAT = "inhand-reference"
VERSION = 1


def collect_reference(
    source: FrameSource,
    detector: PinDetector,
    frames: int,
    *,
    rig: str,
    sensor: str,
    track: TrackParams | None = None,
    frame_timeout_s: float = 2.0,
    max_age_s: float | None = None,
) -> Reference:
    """Read ``frames`` frames from the open ``source`` and return their per-pin median pins.

    Raises :class:`ReferencePinsError` when the frames do not agree on a layout and
    :class:`inhand.edge.sources.SourceError` when the camera fails.
    """
    dets: list[np.ndarray] = []
    size: tuple[int, int] | None = None
    last = time.monotonic()
    while len(dets) < frames:
        try:
            frame = source.read(timeout=min(0.25, frame_timeout_s), max_age=max_age_s)
        except FrameTimeout:
            if time.monotonic() - last > frame_timeout_s:
                raise
            continue
        last = time.monotonic()
        h, w = frame.image.shape[:2]
        if size is None:
            size = (w, h)
        elif size != (w, h):
            raise ReferencePinsError(f"frame size changed from {size[0]}x{size[1]} to {w}x{h} during calibration")
        # Centres only: a Detection also holds its frame's label image.
        dets.append(detector.detect(frame.image).centres)
    assert size is not None
    pins = reference_from_frames(dets, track)
    counts = [len(d) for d in dets]
    log.info("reference of %s/%s: %d pins from %d frames (%d..%d blobs per frame)",
             rig, sensor, len(pins), frames, min(counts), max(counts))
    return Reference(rig=rig, sensor=sensor, time_ns=time.time_ns(), width=size[0],
                     height=size[1], pins=pins, frames=frames)


def write_reference_file(path: str | Path, ref: Reference) -> None:
    """Write ``ref`` to ``path`` atomically (see the module docstring)."""
    path = Path(path)
    doc = {
        "format": FORMAT, "version": VERSION, "rig": ref.rig, "sensor": ref.sensor,
        "time_ns": ref.time_ns, "width": ref.width, "height": ref.height, "frames": ref.frames,
        "pins": [[round(float(x), 4), round(float(y), 4)] for x, y in np.asarray(ref.pins, np.float64)],
    }
    text = json.dumps(doc, indent=1) + "\n"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(path, text)
    except OSError as exc:
        raise ReferencePinsError(f"{path}: cannot write the reference file: {exc.strerror}") from None


def read_reference_file(path: str | Path, *, rig: str | None = None, sensor: str | None = None) -> Reference:
    """Load a reference file; with ``rig``/``sensor``, refuse one taken for another sensor."""
    path = Path(path)
    pins = load_reference(path)  # validates the pins, names the file
    doc = json.loads(path.read_text(encoding="utf-8"))
    if doc.get("format") != FORMAT:
        raise ReferencePinsError(f"{path}: not an inhand reference file (format {doc.get('format')!r})")
    version = doc.get("version")
    if not isinstance(version, int) or not 1 <= version <= VERSION:
        raise ReferencePinsError(f"{path}: reference file version {version!r} is not supported "
                                 f"(this software reads 1..{VERSION})")
    for key in ("rig", "sensor"):
        if not isinstance(doc.get(key), str):
            raise ReferencePinsError(f"{path}: missing {key!r}")
    for want, key in ((rig, "rig"), (sensor, "sensor")):
        if want is not None and doc[key] != want:
            raise ReferencePinsError(
                f"{path}: this reference was taken for {doc['rig']}/{doc['sensor']}, not "
                f"{rig}/{sensor}: calibrate this sensor (inhand-edge calibrate) or fix reference_file"
            )
    try:
        return Reference(rig=doc["rig"], sensor=doc["sensor"], time_ns=int(doc.get("time_ns", 0)),
                         width=doc["width"], height=doc["height"], pins=pins,
                         frames=int(doc.get("frames", 1)))
    except (KeyError, TypeError, ValueError, InhandError) as exc:
        raise ReferencePinsError(f"{path}: bad reference file: {exc}") from None


# ----------------------------------------------------------------------------- command
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, metavar="FILE", help="the agent's TOML config")
    parser.add_argument("--frames", type=int, default=None, metavar="N",
                        help="frames to take the median over (default: [calibrate] frames)")
    parser.add_argument("--out", metavar="FILE", default=None,
                        help="where to write the reference (default: the config's reference_file)")
    add_zenoh_arguments(parser)


def run_calibration(cfg: EdgeConfig, frames: int, out: str | Path,
                    options: ZenohOptions | None = None) -> Reference:
    """Open the config's source, take the reference and write it to ``out``."""
    if cfg.source.needs_session:
        with open_session(make_config(cfg.zenoh, options)) as session:
            return _calibrate_with(cfg, frames, out, make_source(
                cfg.source, rig=cfg.rig, sensor=cfg.sensor, session=session))
    return _calibrate_with(cfg, frames, out, make_source(cfg.source, rig=cfg.rig, sensor=cfg.sensor))


def _calibrate_with(cfg: EdgeConfig, frames: int, out: str | Path, source: FrameSource) -> Reference:
    with source:
        ref = collect_reference(source, PinDetector(cfg.detect), frames, rig=cfg.rig,
                                sensor=cfg.sensor, track=cfg.track,
                                frame_timeout_s=cfg.frame_timeout_s, max_age_s=cfg.max_frame_age_s)
    write_reference_file(out, ref)
    log.info("wrote %s", out)
    return ref


def main(args: argparse.Namespace) -> int:
    cfg = load_edge_config(args.config)
    frames = args.frames if args.frames is not None else cfg.calibrate.frames
    if frames < 1:
        raise ReferencePinsError(f"--frames must be at least 1, got {frames}")
    out = args.out or cfg.reference_file
    if not out:
        raise ReferencePinsError("give --out FILE or set reference_file in the config")
    ref = run_calibration(cfg, frames, out, ZenohOptions.from_args(args))
    print(f"{out}: {len(ref.pins)} reference pins of {cfg.rig}/{cfg.sensor} "
          f"({ref.width}x{ref.height} px, median of {ref.frames} frames)")
    return 0
