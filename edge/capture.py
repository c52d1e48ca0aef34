"""Save raw frames from a sensor's live source: ``inhand-edge capture``.

The frames are what ``inhand-edge autotune``, ``show``, ``detect`` and ``calibrate`` (through an
``[source] kind = "images"`` config) read, taken from the same camera, settings and lighting the
agent will run with::

    inhand-edge capture --config /etc/inhand/edge.toml --frames 30 --out ~/rest-frames

Run it with the agent stopped (one owner per camera). ``DIR`` gets ``frame_0001.png`` ... (the
camera's grey or colour image, lossless) and ``capture.json``: the rig, sensor, source, each
frame's capture time and file. The frames go to a hidden folder beside ``DIR`` that is renamed to
``DIR`` once complete, so an error never leaves a half-written folder; SIGINT/SIGTERM stop early
and keep the frames taken so far (``capture.json`` says ``"interrupted": true``).
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import time
from pathlib import Path

import cv2

from inhand.common.atomic import write_text_atomic
from inhand.common.errors import InhandError, UsageError
from inhand.common.progress import Progress
from inhand.common.session import StopFlag, ZenohOptions, add_zenoh_arguments, make_config, open_session
from inhand.edge.config import EdgeConfig, load_edge_config
from inhand.edge.sources import EndOfStream, FrameSource, FrameTimeout, StaleFrameError, make_source

log = logging.getLogger(__name__)

__all__ = ["CaptureError", "capture_frames", "check_out", "main"]

MANIFEST = "capture.json"
FORMAT = "inhand-capture"


class CaptureError(InhandError):
    """The frames could not be taken or written (the message names the folder or the camera)."""


def check_out(out: Path) -> None:
    """``out`` must be new or an empty folder (checked before the camera opens, and again)."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise CaptureError(f"{out} exists and is not an empty folder: choose another --out")


def capture_frames(source: FrameSource, frames: int, out: Path, *, cfg: EdgeConfig,
                   interval_s: float = 0.0, stop: StopFlag | None = None) -> dict[str, object]:
    """Read ``frames`` frames (at least ``interval_s`` apart) from the open ``source`` into a new
    folder ``out``; returns the manifest written there."""
    check_out(out)
    partial = out.parent / f".{out.name}.partial"
    shutil.rmtree(partial, ignore_errors=True)
    try:
        partial.mkdir(parents=True)
    except OSError as exc:
        raise CaptureError(f"{out}: cannot create the folder: {exc.strerror}") from None
    rows: list[dict[str, object]] = []
    progress = Progress(frames, f"capture {cfg.rig}/{cfg.sensor}")
    last_saved = -float("inf")
    waited = time.monotonic()
    try:
        while len(rows) < frames and not (stop is not None and stop.is_set()):
            try:
                frame = source.read(timeout=min(0.25, cfg.frame_timeout_s), max_age=cfg.max_frame_age_s)
            except EndOfStream:
                break  # a replayed folder or video ran out: keep what was taken
            except StaleFrameError:
                continue
            except FrameTimeout:
                if time.monotonic() - waited > cfg.frame_timeout_s:
                    raise CaptureError(f"{cfg.rig}/{cfg.sensor}: no frame for {cfg.frame_timeout_s:g} s "
                                       "from the camera (is the agent running and holding it?)") from None
                continue
            waited = time.monotonic()
            if waited - last_saved < interval_s:
                continue
            last_saved = waited
            name = f"frame_{len(rows) + 1:04d}.png"
            tmp = partial / f".{name}.tmp.png"
            if not cv2.imwrite(str(tmp), frame.image):
                raise CaptureError(f"{out}: cannot write {name} (disk full or not writable?)")
            tmp.rename(partial / name)
            h, w = frame.image.shape[:2]
            rows.append({"file": name, "capture_ns": int(frame.capture_ns), "width": int(w), "height": int(h)})
            progress.advance()
        manifest: dict[str, object] = {
            "format": FORMAT, "version": 1, "rig": cfg.rig, "sensor": cfg.sensor,
            "source": cfg.source.kind, "frames": len(rows), "asked": frames,
            "interrupted": len(rows) < frames, "time_ns": time.time_ns(), "files": rows,
        }
        write_text_atomic(partial / MANIFEST, json.dumps(manifest, indent=1) + "\n")
        if out.exists():
            out.rmdir()  # empty, checked above
        partial.rename(out)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    return manifest


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, metavar="FILE", help="the agent's TOML config")
    parser.add_argument("--frames", type=int, required=True, metavar="N", help="frames to save")
    parser.add_argument("--out", required=True, metavar="DIR", help="a new (or empty) folder for the frames")
    parser.add_argument("--interval-s", type=float, default=0.0, metavar="S",
                        help="at least this long between saved frames (default 0: every frame)")
    add_zenoh_arguments(parser)


def load_capture_config(path: str | Path) -> EdgeConfig:
    """A pin agent's config, or a truth camera's (``inhand-edge truth``: its source, rig and
    camera name stand in for the sensor's), so that either camera's raw frames can be saved."""
    from inhand.common.config import read_toml

    data = read_toml(path)
    if "sensor" in data or not ({"camera", "marker", "hand"} & set(data)):
        return load_edge_config(path)
    from inhand.edge.truth_config import load_truth_config

    tc = load_truth_config(path)
    return EdgeConfig(rig=tc.rig, sensor=tc.camera, frame_timeout_s=tc.frame_timeout_s,
                      max_frame_age_s=tc.max_frame_age_s, source=tc.source, zenoh=tc.zenoh)


def main(args: argparse.Namespace) -> int:
    if args.frames < 1:
        raise UsageError(f"--frames must be at least 1, got {args.frames}")
    if not args.interval_s >= 0:
        raise UsageError(f"--interval-s must be >= 0, got {args.interval_s}")
    cfg = load_capture_config(args.config)
    out = Path(args.out).expanduser()
    check_out(out)
    with StopFlag() as stop:
        if cfg.source.needs_session:
            with open_session(make_config(cfg.zenoh, ZenohOptions.from_args(args))) as session:
                source = make_source(cfg.source, rig=cfg.rig, sensor=cfg.sensor, session=session)
                with source:
                    manifest = capture_frames(source, args.frames, out, cfg=cfg, interval_s=args.interval_s, stop=stop)
        else:
            with make_source(cfg.source, rig=cfg.rig, sensor=cfg.sensor) as source:
                manifest = capture_frames(source, args.frames, out, cfg=cfg, interval_s=args.interval_s, stop=stop)
    note = " (interrupted)" if manifest["interrupted"] else ""
    print(f"{out}: {manifest['frames']} frames of {cfg.rig}/{cfg.sensor}{note}; {MANIFEST} lists them")
    return 0
