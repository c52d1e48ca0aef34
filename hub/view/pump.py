"""The view's producer: thins the rig's state into page events at a fixed rate.

One thread wakes ``fps`` times a second and, for each sensor that has a new frame since the
last tick, encodes its newest frame once (``frame:<sensor>``); every other event is encoded when
what it shows changed, at most at that rate: ``reference:<sensor>`` (rest pins, when fetched),
``sensors`` (rate, latency, health, status; twice a second) and ``hub`` (state, posterior,
target and estimate, job, servos). Edges publish at up to 120 Hz; the page gets at most ``fps``
frames per sensor, and the Zenoh callbacks never wait for this thread or a browser.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from inhand.common.logs import OncePerKind
from inhand.hub.view.clients import Viewers, sse
from inhand.hub.view.state import ViewState

log = logging.getLogger(__name__)

SENSORS_PERIOD_S = 0.5


def _json(obj: Any) -> str:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False)


class Pump:
    """Feeds ``viewers`` from ``state`` on its own thread (:meth:`start` / :meth:`stop`)."""

    def __init__(self, state: ViewState, viewers: Viewers, fps: float = 20.0,
                 sinks: Sequence[Callable[[str, dict[str, Any]], None]] = ()) -> None:
        if not 1.0 <= fps <= 60.0:
            raise ValueError(f"fps must be 1..60, got {fps}")
        self.state = state
        self.viewers = viewers
        self.sinks = list(sinks)  # more receivers of every event, e.g. the Foxglove server
        self.problems = OncePerKind(log)
        self.period = 1.0 / fps
        self._sent_frames: dict[str, int] = {}
        self._sent_refs: dict[str, float] = {}
        self._hub_version = -1
        self._next_sensors = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="view-pump", daemon=True)
        self.ticks = 0
        self.frames_sent = 0
        self.busy_s = 0.0  # time spent encoding and handing out events

    def start(self) -> Pump:
        self._thread.start()
        return self

    def _emit(self, topic: str, event: str, obj: dict[str, Any]) -> None:
        self.viewers.publish(topic, sse(event, _json(obj)))
        for sink in self.sinks:
            try:
                sink(topic, obj)
            except Exception as exc:  # a failing extra receiver must not silence the page
                self.problems(type(exc).__name__, "view sink failed on %s: %s", topic, exc)

    def tick(self) -> None:
        """One round: new frames, changed references, the summaries when due."""
        t0 = time.perf_counter()
        st = self.state
        names = st.sensor_names()
        for name in names:
            n = st.frame_count(name)
            if n and n != self._sent_frames.get(name):
                frame = st.frame(name)
                if frame is not None:
                    self._sent_frames[name] = n
                    self._emit(f"frame:{name}", "frame", frame)
                    self.frames_sent += 1
            if st.reference_at(name) not in (0.0, self._sent_refs.get(name)):
                at, ref = st.reference(name)
                if ref is not None:
                    self._sent_refs[name] = at
                    self._emit(f"reference:{name}", "reference", ref)
        now = time.monotonic()
        if now >= self._next_sensors:
            self._next_sensors = now + SENSORS_PERIOD_S
            summary = st.sensors()
            summary["viewers"] = self.viewers.count()
            self._emit("sensors", "sensors", summary)
        if st.hub_version != self._hub_version:
            self._hub_version = st.hub_version
            self._emit("hub", "hub", st.hub())
        self.ticks += 1
        self.busy_s += time.perf_counter() - t0

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                self.tick()
            except Exception:  # a bug here must not silence the page for good: log, go on
                log.exception("view pump")
            next_t += self.period
            delay = next_t - time.monotonic()
            if delay < -self.period:  # fell behind (a suspended machine): do not race to catch up
                next_t = time.monotonic()
                delay = 0.0
            self._stop.wait(max(0.0, delay))

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
