"""The digital twin's camera: renders the twin world's true pins of one sensor into frames.

The twin world (``inhand.twin.world``) publishes, on ``keys.sim_contact(rig, sensor)``, a
:class:`inhand.common.wire.SensorContact` with the true (noise-free) pin image positions whenever the
contact changes and as a heartbeat. This source keeps only the newest one (a ``RingChannel``
of one: nothing runs in Zenoh's callback thread) and, at the configured camera rate, renders
it with :class:`inhand.twin.render.FrameRenderer`: the frames then go through the real detector and
tracker, exactly as a real camera's would. Only the physics is simulated.

A frame's ``capture_ns`` is the moment the scene was sampled (the newest contact taken),
before rendering, as a real camera's exposure precedes its readout. When the world stops,
the camera keeps seeing the last scene, as a real one would.

The ground truth of the last frame (``last_truth``: the pins as drawn, with the renderer's
jitter; ``last_contact``: the world's message) is kept for tests and recorders.
"""

from __future__ import annotations

import abc
import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from inhand.common import keys
from inhand.common.config import from_dict, setting
from inhand.common.errors import WireError
from inhand.common.logs import OncePerKind
from inhand.common.wire import SensorContact, decode
from inhand.edge.sources.base import Frame, FrameSource, FrameTimeout, SourceError, check_age
from inhand.twin.render import FrameRenderer, RenderParams

log = logging.getLogger(__name__)

__all__ = ["SyntheticCamera", "SyntheticSection", "WorldFedCamera"]

_POLL_S = 0.005  # while no contact has arrived yet


@dataclass(frozen=True)
class SyntheticSection:
    """An edge config's ``[source.synthetic]``: renders the twin world's true pins of this
    sensor at ``fps`` with :class:`inhand.twin.render.FrameRenderer` (``render`` must match the
    twin's ``[sensors.<name>.render]`` and optics: image size, window, pin size)."""

    fps: float = setting(60.0, lo=0.1, hi=2000.0)
    seed: int = setting(0, lo=0, hi=2**63 - 1)
    render: RenderParams = field(default_factory=RenderParams)


class WorldFedCamera(FrameSource):
    """A twin camera that renders, at ``fps``, the newest message the twin world puts on
    ``key`` (a ``RingChannel`` of one: nothing runs in Zenoh's callback thread). Subclasses
    decode with :meth:`_newest` and render in :meth:`read` after :meth:`_next_scene`."""

    def __init__(self, session: zenoh.Session, key: str, fps: float, name: str) -> None:
        super().__init__()
        self.session, self.key, self.name = session, key, name
        self._sub: zenoh.Subscriber | None = None
        self._period = 1.0 / fps
        self._next_t = 0.0
        self._index = 0
        self._bad = OncePerKind(log)

    @property
    def is_open(self) -> bool:
        return self._sub is not None

    @property
    def bad_messages(self) -> int:
        return self._bad.total

    def open(self) -> None:
        if self._sub is not None:
            return
        try:
            self._sub = self.session.declare_subscriber(self.key, zenoh.handlers.RingChannel(1))
        except Exception as exc:  # a closed session
            raise SourceError(f"{self.name}: cannot subscribe to {self.key}: {exc}") from None
        self._next_t = time.monotonic()
        self._index = 0

    @abc.abstractmethod
    def _newest(self) -> Any:
        """The newest message received (or the last one kept), None before any."""

    def _next_scene(self, timeout: float, waiting_for: str) -> tuple[Any, int]:
        """Wait for the next frame's slot and return the scene to draw and its capture time
        (ns: when the scene was sampled, before rendering, as an exposure precedes readout);
        :class:`FrameTimeout` when the slot or a first message is more than ``timeout`` away."""
        if self._sub is None:
            raise SourceError(f"{self.name}: read() before open()")
        start = time.monotonic()
        delay = self._next_t - start
        if delay > timeout:
            time.sleep(max(timeout, 0.0))
            raise FrameTimeout(f"{self.name}: next frame due in {delay:.3f} s")
        if delay > 0:
            time.sleep(delay)
        scene = self._newest()
        while scene is None:
            if time.monotonic() - start >= timeout:
                raise FrameTimeout(
                    f"{self.name}: no {waiting_for} received on {self.key} yet: is the twin "
                    "world running (inhand-hub twin --config ...) and on the same Zenoh network?"
                )
            time.sleep(_POLL_S)
            scene = self._newest()
        self._next_t = max(self._next_t + self._period, time.monotonic())
        return scene, time.time_ns()

    def _frame(self, image: np.ndarray, capture_ns: int, max_age: float | None) -> Frame:
        frame = Frame(image, capture_ns, self._index)
        self._index += 1
        check_age(frame, max_age, self.name)
        return frame

    def close(self) -> None:
        sub, self._sub = self._sub, None
        if sub is not None:
            try:
                sub.undeclare()
            except Exception as exc:  # the session may be closing already
                log.debug("%s: undeclare failed: %s", self.name, exc)


class SyntheticCamera(WorldFedCamera):
    """Renders ``SensorContact`` messages of ``rig``/``sensor`` received on ``session``."""

    kind = "synthetic"

    def __init__(self, cfg: SyntheticSection | Mapping[str, Any], session: zenoh.Session, rig: str,
                 sensor: str, name: str | None = None) -> None:
        # An edge config holds the table as read (inhand.edge.config.SourceSection.synthetic).
        self.cfg = cfg if isinstance(cfg, SyntheticSection) else from_dict(
            SyntheticSection, cfg, source="[source.synthetic]", prefix="source.synthetic.")
        super().__init__(session, keys.sim_contact(rig, sensor), self.cfg.fps, name or f"synthetic-{sensor}")
        self.rig, self.sensor = rig, sensor
        self._renderer: FrameRenderer | None = None
        self.last_contact: SensorContact | None = None
        self.last_truth: np.ndarray | None = None  # (N, 2) float32 px of the last frame

    def describe(self) -> str:
        r = self.cfg.render
        return f"synthetic {self.key} {r.width}x{r.height} @ {self.cfg.fps:g} fps"

    def open(self) -> None:
        if self._sub is None:
            self._renderer = FrameRenderer(self.cfg.render, self.cfg.seed)
        super().open()

    def _newest(self) -> SensorContact | None:
        assert self._sub is not None
        sample = self._sub.try_recv()
        if sample is None:
            return self.last_contact
        try:
            msg = decode(sample.payload.to_bytes(), SensorContact)
        except WireError as exc:
            self._bad("wire", "%s: dropped a bad contact message: %s", self.name, exc)
            return self.last_contact
        if msg.rig != self.rig or msg.sensor != self.sensor:
            self._bad("name", "%s: dropped a contact for %s/%s", self.name, msg.rig, msg.sensor)
            return self.last_contact
        r = self.cfg.render
        if (msg.width, msg.height) != (r.width, r.height):
            # A config mismatch (or someone else's message): say so once, keep the camera and
            # the last good contact rather than dropping the stream for one bad message.
            self._bad("size", "%s: dropped a contact of %dx%d px: [source.synthetic.render] renders "
                      "%dx%d; make the twin's optics and this config match", self.name, msg.width,
                      msg.height, r.width, r.height)
            return self.last_contact
        return msg

    def read(self, timeout: float = 1.0, max_age: float | None = None) -> Frame:
        contact, capture_ns = self._next_scene(timeout, "SensorContact")
        assert self._renderer is not None
        rendered = self._renderer.render(contact.pins)
        self.last_contact = contact
        self.last_truth = rendered.truth
        return self._frame(rendered.image, capture_ns, max_age)
