"""The view's channels over the Foxglove WebSocket protocol, for labs that watch their robots in
Foxglove or Lichtblick (``inhand-hub view --foxglove HOST:PORT``; optional: ``pip install
'inhand[foxglove]'``, the ``foxglove-sdk`` package).

The same thinned events the page gets (:mod:`inhand.hub.view.pump`), as JSON messages on one
channel each, stamped with the time they were taken (a frame's capture time)::

    /inhand/<rig>/sensor/<sensor>/pins        the newest frame: pins (x0, y0, x1, ...), seen flags
    /inhand/<rig>/sensor/<sensor>/reference   the reference (rest) pins, when fetched
    /inhand/<rig>/sensors                     per sensor: status, rate, latency, drops, health
    /inhand/<rig>/hub                         state, posterior, target and estimate, job, servos

Channels are advertised as their first message is taken. The SDK's server keeps a bounded
backlog per client and drops the oldest when a client falls behind; nothing here waits for one.
Like the page, it is read-only (no client publishing, no services) and binds where told.
"""

from __future__ import annotations

import logging
import time
from typing import Any

from inhand.common.errors import UsageError

log = logging.getLogger(__name__)

BACKLOG = 256  # messages per client (about 2 s of two sensors at 20 frames/s, plus the rest)

_NUMBERS = {"type": "array", "items": {"type": "number"}}
SCHEMAS: dict[str, dict[str, Any]] = {
    "pins": {"type": "object", "title": "inhand.PinFrame", "properties": {
        "sensor": {"type": "string"}, "seq": {"type": "integer"}, "epoch": {"type": "integer"},
        "capture_ns": {"type": "integer"}, "width": {"type": "integer"}, "height": {"type": "integer"},
        "pins": _NUMBERS, "seen": _NUMBERS}},
    "reference": {"type": "object", "title": "inhand.Reference", "properties": {
        "sensor": {"type": "string"}, "width": {"type": "integer"}, "height": {"type": "integer"},
        "frames": {"type": "integer"}, "pins": _NUMBERS}},
    "sensors": {"type": "object", "title": "inhand.Sensors", "properties": {
        "rig": {"type": "string"}, "sensors": {"type": "array", "items": {"type": "object"}}}},
    "hub": {"type": "object", "title": "inhand.Hub", "properties": {
        "rig": {"type": "string"}, "alive": {"type": ["boolean", "null"]}, "state": {"type": ["object", "null"]},
        "job": {"type": ["object", "null"]}, "servos": {"type": ["object", "null"]}}},
}


class FoxgloveLive:
    """A Foxglove WebSocket server on ``host:port`` fed by :meth:`publish` (the pump's hook)."""

    def __init__(self, rig: str, host: str, port: int) -> None:
        try:
            import foxglove  # optional: only this command's option needs it
        except ImportError:
            raise UsageError("--foxglove needs the foxglove-sdk package: pip install 'inhand[foxglove]'") from None
        self._fg = foxglove
        self.rig = rig
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=f"inhand view {rig}", host=host, port=port, context=self.context,
                                                message_backlog_size=BACKLOG)
        except Exception as exc:  # the SDK raises its own error type for a port in use
            raise UsageError(f"--foxglove {host}:{port}: cannot serve there: {exc}") from None
        self.port = int(self.server.port)
        self._channels: dict[str, Any] = {}
        self.logged = 0

    def _channel(self, topic: str) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            kind = topic.partition(":")[0]
            name = self._topic_name(topic)
            ch = self._channels[topic] = self._fg.Channel(name, schema=SCHEMAS[kind], message_encoding="json",
                                                          context=self.context)
        return ch

    def _topic_name(self, topic: str) -> str:
        kind, _, sensor = topic.partition(":")
        if sensor:
            return f"/inhand/{self.rig}/sensor/{sensor}/{kind}"
        return f"/inhand/{self.rig}/{kind}"

    def publish(self, topic: str, obj: dict[str, Any]) -> None:
        """Log one of the pump's events (topic ``frame:left``, ``reference:left``, ``sensors``, ``hub``)."""
        kind = topic.partition(":")[0]
        if kind == "frame":
            topic = "pins:" + topic.partition(":")[2]
        if topic.partition(":")[0] not in SCHEMAS:
            return
        stamp = obj.get("capture_ns") if kind == "frame" else None
        self._channel(topic).log(obj, log_time=int(stamp) if isinstance(stamp, int) else time.time_ns())
        self.logged += 1

    def close(self) -> None:
        try:
            self.server.stop()
        except Exception as exc:  # stopping twice, or the runtime already gone at exit
            log.debug("foxglove server stop: %s", exc)
