"""``inhand-edge truth --config FILE``: the truth agent, an edge agent with a marker camera.

An overhead camera sees the ArUco marker on the cylinder's end face; for each frame the agent
finds the marker (:func:`inhand.edge.marker.find_markers`), turns its corners into the object's
pose in the hand (:func:`inhand.edge.truth_config.pose_in_hand`: the GR2's orientation, or
the M2's position along the thumb from the marker's known size) and publishes a
:class:`inhand.common.wire.TruthPose` stamped with the frame's capture time on
``keys.truth(rig, camera)``, where the hub reads it when its ``[truth] source = "camera"``.
Seed 001 measured its classes' orientations by video in the same way.

A frame without the marker publishes nothing (the hub then has no truth for that moment) and
is counted; the count is logged every ``health_period_s``. A camera that fails is reopened
with backoff, as the pin agent's. SIGTERM/SIGINT stop it; the session is closed within a
bound.

    inhand-edge truth --config deploy/rigs/gr2/truth-camera.toml
"""

from __future__ import annotations

import argparse
import logging
import threading
import time

import numpy as np
import zenoh

from inhand.common import keys
from inhand.common.session import StopFlag, ZenohOptions, add_zenoh_arguments, make_config, open_session
from inhand.common.wire import TruthPose, encode
from inhand.edge.marker import find_markers
from inhand.edge.sources import EndOfStream, FrameSource, FrameTimeout, SourceError, StaleFrameError, make_source
from inhand.edge.truth_config import TruthConfig, load_truth_config, pose_in_hand

log = logging.getLogger(__name__)

__all__ = ["TruthAgent", "add_arguments", "main"]

_BACKOFF_S = (0.5, 5.0)
_LOG_PERIOD_S = 10.0


class TruthAgent:
    """Frames in, :class:`TruthPose` messages out; ``run(stop)`` until ``stop`` is set or the
    source ends (a replay)."""

    def __init__(self, cfg: TruthConfig, session: zenoh.Session, source: FrameSource) -> None:
        self.cfg = cfg
        self.source = source
        self.key = keys.truth(cfg.rig, cfg.camera)
        self.pub = session.declare_publisher(self.key)
        self.seq = 0
        self.frames = 0
        self.unseen = 0
        self._last_pub = 0.0

    def measure(self, image: np.ndarray, capture_ns: int) -> TruthPose | None:
        """The pose in ``image`` (captured at ``capture_ns``), or None without exactly one marker
        of the configured id."""
        c = self.cfg
        found = [m for m in find_markers(image, c.marker.dictionary) if m.id == c.marker.id]
        if len(found) != 1:  # none, or two of the same id (a reflection?): no truth is better than a wrong one
            return None
        pose, centre, angle, side = pose_in_hand(found[0].corners, c.marker, c.hand, c.intrinsics)
        self.seq += 1
        return TruthPose(rig=c.rig, camera=c.camera, seq=self.seq, time_ns=capture_ns, pose=pose, units=c.hand.units,
                         marker_id=c.marker.id, centre_x_px=centre[0], centre_y_px=centre[1], angle_deg=angle,
                         side_px=side)

    def step(self) -> None:
        frame = self.source.read(timeout=self.cfg.frame_timeout_s, max_age=self.cfg.max_frame_age_s)
        self.frames += 1
        rate = self.cfg.publish.max_rate_hz
        now = time.monotonic()
        if rate and now - self._last_pub < 1.0 / rate:
            return
        msg = self.measure(frame.image, frame.capture_ns)
        if msg is None:
            self.unseen += 1
            return
        self.pub.put(encode(msg))
        self._last_pub = now

    def run(self, stop: StopFlag) -> None:
        backoff = _BACKOFF_S[0]
        next_log = time.monotonic() + _LOG_PERIOD_S
        while not stop.is_set():
            try:
                if not self.source.is_open:
                    self.source.open()
                    log.info("truth camera %s/%s: %s; publishing on %s", self.cfg.rig, self.cfg.camera,
                             self.source.describe(), self.key)
                    backoff = _BACKOFF_S[0]
                self.step()
            except EndOfStream:
                log.info("truth camera: the source ended after %d frames", self.frames)
                return
            except (FrameTimeout, StaleFrameError) as exc:
                log.debug("truth camera: %s", exc)
            except SourceError as exc:
                log.warning("truth camera: %s; reopening in %.1f s", exc, backoff)
                self.source.close()
                stop.wait(backoff)
                backoff = min(2 * backoff, _BACKOFF_S[1])
            if time.monotonic() >= next_log:
                log.info("truth camera: %d frames, %d without the marker (id %d), %d poses published",
                         self.frames, self.unseen, self.cfg.marker.id, self.seq)
                next_log = time.monotonic() + _LOG_PERIOD_S

    def close(self) -> None:
        self.source.close()
        self.pub.undeclare()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, metavar="FILE", help="the truth camera's TOML config")
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    add_zenoh_arguments(parser)


def main(args: argparse.Namespace) -> int:
    cfg = load_truth_config(args.config)
    conf = make_config(cfg.zenoh, ZenohOptions.from_args(args))
    with StopFlag() as stop, open_session(conf) as session:
        source = make_source(cfg.source, rig=cfg.rig, sensor=cfg.camera, session=session)
        agent = TruthAgent(cfg, session, source)
        timer = threading.Timer(args.duration, stop.set) if args.duration is not None else None
        if timer is not None:
            timer.daemon = True
            timer.start()
        try:
            agent.run(stop)
        finally:
            if timer is not None:
                timer.cancel()
            agent.close()
    log.info("truth camera stopped: %d frames, %d poses", agent.frames, agent.seq)
    return 0
