"""The view's HTTP side: the page's files, its event stream, a JSON snapshot; GET only.

Standard library only (:class:`http.server.ThreadingHTTPServer`), so the page needs nothing
installed and nothing from the Internet: ``/`` and its script and style are files shipped in
the package (``static/``); ``/events`` is a Server-Sent Events stream fed from the viewer's
bounded queue (:mod:`inhand.hub.view.clients`); ``/snapshot.json`` is the state as JSON.

Read-only: every other method is refused (405) and no endpoint changes anything. Bounded:
at most :attr:`ViewServer.max_connections` connections at once (more are closed unanswered),
at most ``Viewers.max_viewers`` event streams (more get 503), and a socket timeout, so a
browser that stops reading is dropped once its socket stays full for that long. When bound to
loopback, requests must name a loopback host (``Host:`` header): a web page elsewhere cannot
read the view through DNS rebinding.
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import logging
import socket
import threading
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any

from inhand.hub.view.clients import TooManyViewers, Viewers

log = logging.getLogger(__name__)

HEARTBEAT_S = 5.0  # an SSE comment this often: a vanished browser is noticed by the failed write
SOCKET_TIMEOUT_S = 10.0
# An event stream's kernel send buffer (Linux doubles it): about a second of two 331-pin sensors
# at 20 frames/s. Fixed, not autotuned (which grows to megabytes), so a browser that stops
# reading fills it soon, its write times out and it is dropped, and the kernel holds little for it.
STREAM_SNDBUF = 128 * 1024
STATIC = {  # path -> (file in static/, content type)
    "/": ("index.html", "text/html; charset=utf-8"),
    "/index.html": ("index.html", "text/html; charset=utf-8"),
    "/view.js": ("view.js", "text/javascript; charset=utf-8"),
    "/view.css": ("view.css", "text/css; charset=utf-8"),
}
SECURITY_HEADERS = {
    # the page loads only its own files; nothing may frame it
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data:; frame-ancestors 'none'",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-store",
}
LOOPBACK_NAMES = {"localhost", "127.0.0.1", "::1", "[::1]"}


def load_static() -> dict[str, bytes]:
    """The page's files, read once from the installed package."""
    root = resources.files("inhand.hub.view") / "static"
    return {name: (root / name).read_bytes() for name, _ in set(STATIC.values())}


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return host == "localhost"


class ViewServer(ThreadingHTTPServer):
    """The HTTP server of one view (see the module docstring)."""

    daemon_threads = True
    max_connections = 64
    request_queue_size = 128  # the listen backlog (socketserver's 5 would make a burst of tabs wait)

    def __init__(self, address: tuple[str, int], viewers: Viewers, snapshot: Callable[[], dict[str, Any]],
                 *, rig: str = "", heartbeat_s: float = HEARTBEAT_S,
                 socket_timeout_s: float = SOCKET_TIMEOUT_S) -> None:
        host = address[0]
        self.address_family = socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET
        self.viewers = viewers
        self.snapshot = snapshot
        self.rig = rig
        self.heartbeat_s = heartbeat_s
        self.socket_timeout_s = socket_timeout_s
        self.files = load_static()
        self.loopback_only = is_loopback(host)
        self.stopping = threading.Event()
        self._active = threading.BoundedSemaphore(self.max_connections)
        self._streams: set[socket.socket] = set()
        self._streams_lock = threading.Lock()
        self.connections_refused = 0
        super().__init__((host.strip("[]"), address[1]), ViewHandler)

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        host = str(host)
        return f"http://[{host}]:{port}/" if ":" in host else f"http://{host}:{port}/"

    def process_request(self, request: Any, client_address: Any) -> None:
        # bounded threads: a flood of connections is closed at once instead of piling up
        if not self._active.acquire(blocking=False):
            self.connections_refused += 1
            self.shutdown_request(request)
            return
        try:
            super().process_request(request, client_address)
        except Exception:
            self._active.release()
            raise

    def process_request_thread(self, request: Any, client_address: Any) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self._active.release()

    def stream_started(self, sock: socket.socket) -> None:
        with self._streams_lock:
            self._streams.add(sock)

    def stream_ended(self, sock: socket.socket) -> None:
        with self._streams_lock:
            self._streams.discard(sock)

    def stop(self) -> None:
        """Stop serving: end every event stream (also one blocked writing to a stalled browser),
        stop accepting, close the socket."""
        self.stopping.set()
        self.viewers.close()
        with self._streams_lock:
            streams = list(self._streams)
        for sock in streams:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
        self.shutdown()
        self.server_close()


class ViewHandler(BaseHTTPRequestHandler):
    server: ViewServer
    server_version = "inhand-view"
    sys_version = ""

    def setup(self) -> None:
        super().setup()
        self.connection.settimeout(self.server.socket_timeout_s)  # reads and writes: a stalled browser is dropped

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 (the base class's name)
        log.debug("%s %s", self.address_string(), format % args)

    # ------------------------------------------------------------------ refusals
    def _refuse(self, status: HTTPStatus, text: str, headers: dict[str, str] | None = None) -> None:
        body = (text + "\n").encode()
        self.send_response(status)
        for k, v in {**SECURITY_HEADERS, **(headers or {})}.items():
            self.send_header(k, v)
        self.send_header("Content-Type", "text/plain; charset=utf-8")
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Connection", "close")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _read_only(self) -> None:
        self._refuse(HTTPStatus.METHOD_NOT_ALLOWED, "the view is read-only: GET only", {"Allow": "GET, HEAD"})

    do_POST = do_PUT = do_DELETE = do_PATCH = do_OPTIONS = _read_only

    def _host_ok(self) -> bool:
        if not self.server.loopback_only:
            return True
        host = (self.headers.get("Host") or "").strip()
        name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
        return name.lower() in LOOPBACK_NAMES or is_loopback(name)

    # ------------------------------------------------------------------ GET
    def do_HEAD(self) -> None:
        self.do_GET()

    def do_GET(self) -> None:
        if not self._host_ok():
            self._refuse(HTTPStatus.FORBIDDEN, "this view serves loopback only: open it as http://127.0.0.1:PORT/")
            return
        path = self.path.split("?", 1)[0]
        if path in STATIC:
            name, ctype = STATIC[path]
            self._send(self.server.files[name], ctype)
        elif path == "/snapshot.json":
            body = json.dumps(self.server.snapshot(), separators=(",", ":"), allow_nan=False).encode()
            self._send(body, "application/json")
        elif path == "/events":
            if self.command == "HEAD":
                self._send(b"", "text/event-stream")
            else:
                self._events()
        else:
            self._refuse(HTTPStatus.NOT_FOUND, f"no such page {path[:100]!r}: the view is at /")

    def _send(self, body: bytes, ctype: str) -> None:
        self.send_response(HTTPStatus.OK)
        for k, v in SECURITY_HEADERS.items():
            self.send_header(k, v)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _events(self) -> None:
        try:
            q = self.server.viewers.add()
        except TooManyViewers as exc:
            self._refuse(HTTPStatus.SERVICE_UNAVAILABLE, f"{exc}: close another tab", {"Retry-After": "10"})
            return
        log.info("viewer %s connected (%d viewer(s))", self.address_string(), self.server.viewers.count())
        self.server.stream_started(self.connection)
        try:
            self.connection.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, STREAM_SNDBUF)
            self.send_response(HTTPStatus.OK)
            for k, v in SECURITY_HEADERS.items():
                self.send_header(k, v)
            self.send_header("Content-Type", "text/event-stream")
            self.send_header("Connection", "close")
            self.end_headers()
            self.wfile.write(b"retry: 2000\n\n")
            self.wfile.flush()
            while not self.server.stopping.is_set():
                data = q.get(self.server.heartbeat_s)
                if data is None:
                    if q.closed:
                        break
                    data = b": alive\n\n"
                self.wfile.write(data)
                self.wfile.flush()
        except (OSError, ValueError) as exc:  # gone, reset, or its socket stayed full past the timeout
            log.debug("viewer %s dropped: %s", self.address_string(), exc)
        finally:
            self.server.viewers.remove(q)
            self.server.stream_ended(self.connection)
            self.close_connection = True
            log.info("viewer %s left (sent %d, replaced %d, dropped %d)", self.address_string(), q.sent,
                     q.replaced, q.dropped)
            with contextlib.suppress(OSError):
                self.connection.shutdown(socket.SHUT_RDWR)
