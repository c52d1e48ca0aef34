"""The page's viewers: one bounded queue per browser, fed by one producer, never waited on.

A browser that reads slowly, stalls or vanishes must cost the view a bounded amount of memory
and never hold up the producer (and through it the Zenoh callbacks). So each viewer gets a
:class:`ClientQueue` that keeps at most one pending event per *topic* (``frame:left``,
``sensors``, ``hub``, ...): a newer event of a topic replaces the one not yet sent (the page only
ever draws the newest), and past ``max_topics`` or ``max_bytes`` the oldest pending event is
dropped. ``put`` never blocks; only the viewer's own HTTP thread waits in ``get``.

:class:`Viewers` holds the queues and the newest event of each topic, so that a browser that
connects (or reconnects) is primed at once with everything, the reference pins included.
"""

from __future__ import annotations

import logging
import threading
from collections import OrderedDict

log = logging.getLogger(__name__)

MAX_TOPICS = 64
MAX_BYTES = 2 << 20  # per viewer: a handful of frames of 4096 pins; a 331-pin frame is ~6 KB


class TooManyViewers(Exception):
    """The view already serves its maximum number of event streams."""


def sse(event: str, data: str) -> bytes:
    """One Server-Sent Event; ``data`` must be one line (``json.dumps`` output is)."""
    if "\n" in data or "\r" in data or "\n" in event:
        raise ValueError("an SSE event and its data must be single lines")
    return f"event: {event}\ndata: {data}\n\n".encode()


class ClientQueue:
    """One viewer's pending events, newest per topic, bounded (see the module docstring)."""

    def __init__(self, max_topics: int = MAX_TOPICS, max_bytes: int = MAX_BYTES) -> None:
        self.max_topics = max_topics
        self.max_bytes = max_bytes
        self._items: OrderedDict[str, bytes] = OrderedDict()
        self._bytes = 0
        self._cond = threading.Condition()
        self.closed = False
        self.sent = 0
        self.replaced = 0  # events superseded before this viewer read them (thinned for it)
        self.dropped = 0  # events dropped to keep within the bounds

    def put(self, topic: str, data: bytes) -> None:
        with self._cond:
            if self.closed:
                return
            old = self._items.pop(topic, None)
            if old is not None:
                self._bytes -= len(old)
                self.replaced += 1
            self._items[topic] = data
            self._bytes += len(data)
            while len(self._items) > 1 and (len(self._items) > self.max_topics or self._bytes > self.max_bytes):
                _, gone = self._items.popitem(last=False)
                self._bytes -= len(gone)
                self.dropped += 1
            self._cond.notify()

    def get(self, timeout: float) -> bytes | None:
        """The oldest pending event, waiting up to ``timeout`` s; None on timeout or when closed."""
        with self._cond:
            if not self._items and not self.closed:
                self._cond.wait(timeout)
            if self.closed or not self._items:
                return None
            _, data = self._items.popitem(last=False)
            self._bytes -= len(data)
            self.sent += 1
            return data

    @property
    def pending_bytes(self) -> int:
        with self._cond:
            return self._bytes

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._items.clear()
            self._bytes = 0
            self._cond.notify_all()


class Viewers:
    """The connected viewers and the newest event of every topic."""

    def __init__(self, max_viewers: int = 16, *, max_topics: int = MAX_TOPICS, max_bytes: int = MAX_BYTES) -> None:
        self.max_viewers = max_viewers
        self.max_topics = max_topics
        self.max_bytes = max_bytes
        self._lock = threading.Lock()
        self._queues: list[ClientQueue] = []
        self._latest: OrderedDict[str, bytes] = OrderedDict()
        self.published = 0
        self.refused = 0

    def add(self) -> ClientQueue:
        """A new viewer's queue, primed with the newest event of each topic."""
        q = ClientQueue(self.max_topics, self.max_bytes)
        with self._lock:
            if len(self._queues) >= self.max_viewers:
                self.refused += 1
                raise TooManyViewers(f"the view already serves {self.max_viewers} viewers")
            for topic, data in self._latest.items():
                q.put(topic, data)
            self._queues.append(q)
        return q

    def remove(self, q: ClientQueue) -> None:
        q.close()
        with self._lock:
            if q in self._queues:
                self._queues.remove(q)

    def publish(self, topic: str, data: bytes) -> None:
        """Hand an event to every viewer; never blocks on a viewer."""
        with self._lock:
            self._latest.pop(topic, None)
            self._latest[topic] = data
            while len(self._latest) > self.max_topics:
                self._latest.popitem(last=False)
            queues = list(self._queues)
            self.published += 1
        for q in queues:
            q.put(topic, data)

    def count(self) -> int:
        with self._lock:
            return len(self._queues)

    def stats(self) -> list[dict[str, int]]:
        with self._lock:
            queues = list(self._queues)
        return [{"pending": len(q), "pending_bytes": q.pending_bytes, "sent": q.sent, "replaced": q.replaced,
                 "dropped": q.dropped} for q in queues]

    def close(self) -> None:
        with self._lock:
            queues, self._queues = self._queues, []
        for q in queues:
            q.close()
