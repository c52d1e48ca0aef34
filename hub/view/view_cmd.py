"""Watch a rig live in a web browser: each sensor's pins, the hub's belief, job and servos.

Serves a page (nothing to install on the viewer's side, nothing fetched from the Internet)
that shows, per sensor, its pins with deflection arrows from its reference, its rate, latency
and health; and from the hub daemon the posterior over the classes, target against estimate
over the moves, the servos' positions and loads, and the job with its progress. Read-only:
it only listens on Zenoh and answers GET.

It binds to 127.0.0.1 unless told otherwise. To let others on the lab LAN watch, bind to an
address of this machine, e.g. ``--http 0.0.0.0:8080`` (anyone who reaches the port can read
the view; see docs/view.md).

Examples::

    inhand-hub view --rig gr2 --connect tcp/127.0.0.1:7447     # then open http://127.0.0.1:8080/
    inhand-hub view --rig gr2 --http 0.0.0.0:8080 --zenoh-config deploy/zenoh/tls/hub-client.json5
"""

from __future__ import annotations

import argparse
import errno
import logging
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from inhand.common import keys
from inhand.common.errors import UsageError
from inhand.common.session import (
    StopFlag,
    ZenohOptions,
    add_zenoh_arguments,
    make_config,
    open_session,
)
from inhand.hub.view.clients import Viewers
from inhand.hub.view.foxglove_live import FoxgloveLive
from inhand.hub.view.pump import Pump
from inhand.hub.view.server import ViewServer, is_loopback
from inhand.hub.view.state import ViewState

log = logging.getLogger(__name__)

DEFAULT_HTTP = "127.0.0.1:8080"


def parse_http(text: str, option: str = "--http") -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:8080`` for IPv6; port 0 = any free one) -> (host, port)."""
    host, sep, port_s = text.strip().rpartition(":")
    bad = UsageError(f"{option} {text!r}: expected HOST:PORT, e.g. 127.0.0.1:8080 (this machine only) "
                     "or 0.0.0.0:8080 (the LAN)")
    if not sep or not host or not port_s.isdigit():
        raise bad
    port = int(port_s)
    if port > 65535:
        raise UsageError(f"{option} {text!r}: port {port} is not 0..65535")
    if host.startswith("["):
        if not host.endswith("]"):
            raise bad
        host = host[1:-1]
    elif ":" in host:
        raise UsageError(f"{option} {text!r}: write an IPv6 address in brackets, e.g. [::1]:8080")
    return host, port


def make_server(host: str, port: int, viewers: Viewers, snapshot: Callable[[], dict[str, Any]],
                rig: str = "") -> ViewServer:
    """Bind the HTTP server (before the session opens, so that a port in use is told at once)."""
    try:
        return ViewServer((host, port), viewers, snapshot, rig=rig)
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise UsageError(f"--http {host}:{port}: the port is in use (another view or program); "
                             "choose another, e.g. --http 127.0.0.1:8081") from None
        why = exc.strerror or str(exc)
        raise UsageError(f"--http {host}:{port}: cannot serve there: {why} (use an address of this machine, "
                         "and a port above 1023 unless root)") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rig", required=True, help="the rig to watch, e.g. gr2")
    parser.add_argument("--http", default=DEFAULT_HTTP, metavar="HOST:PORT",
                        help=f"where to serve the page (default {DEFAULT_HTTP}: this machine only; "
                        "0.0.0.0:8080 for the LAN; port 0: any free port)")
    parser.add_argument("--fps", type=float, default=20.0,
                        help="frames per sensor and second sent to the page (1..60, default 20)")
    parser.add_argument("--foxglove", metavar="HOST:PORT", default=None,
                        help="also serve the view's channels over the Foxglove WebSocket protocol, for Foxglove or "
                        "Lichtblick, e.g. 127.0.0.1:8765 (needs: pip install 'inhand[foxglove]')")
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    add_zenoh_arguments(parser)


def main(args: argparse.Namespace) -> int:
    host, port = parse_http(args.http)
    fox_addr = None if args.foxglove is None else parse_http(args.foxglove, "--foxglove")
    rig = keys.check_name(args.rig, "rig")
    if not 1.0 <= args.fps <= 60.0:
        raise UsageError(f"--fps must be 1..60, got {args.fps}")
    if args.duration is not None and args.duration <= 0:
        raise UsageError(f"--duration must be positive, got {args.duration}")
    conf = make_config(options=ZenohOptions.from_args(args))
    viewers = Viewers()
    current: list[ViewState] = []  # the state once the session is open; empty before and after

    def snapshot() -> dict[str, Any]:
        for st in current[:1]:
            return {"rig": rig, "sensors": st.sensors(), "hub": st.hub(), "viewers": viewers.stats()}
        return {"rig": rig, "sensors": None, "hub": None, "viewers": viewers.stats()}

    server = make_server(host, port, viewers, snapshot, rig=rig)
    fox = None
    if fox_addr is not None:
        try:
            fox = FoxgloveLive(rig, *fox_addr)
        except BaseException:
            server.server_close()
            raise
    if not is_loopback(host):
        log.warning("serving on %s: anyone who can reach this port can read the view (read-only)", host)
    if fox_addr is not None and not is_loopback(fox_addr[0]):
        log.warning("foxglove websocket on %s: anyone who can reach this port can read every channel", fox_addr[0])
    t_end = None if args.duration is None else time.monotonic() + args.duration
    http_thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.2},
                                   name="view-http", daemon=True)
    try:
        with StopFlag() as stop, open_session(conf) as session:
            state = ViewState(session, rig)
            current.append(state)
            pump = Pump(state, viewers, fps=args.fps, sinks=[fox.publish] if fox else []).start()
            http_thread.start()
            print(f"view of rig {rig} on {server.url}", flush=True)
            if fox is not None and fox_addr is not None:
                print(f"foxglove websocket of rig {rig} on ws://{fox_addr[0]}:{fox.port}", flush=True)
            log.info("view of rig %s on %s (%s frames/s per sensor to the page)", rig, server.url, args.fps)
            try:
                while not stop.is_set():
                    wait = 0.5 if t_end is None else min(0.5, t_end - time.monotonic())
                    if wait <= 0:
                        break
                    stop.wait(wait)
            finally:
                current.clear()
                pump.stop()
                state.close()
    finally:
        if http_thread.is_alive():
            server.stop()  # ends the event streams, so the page shows "disconnected"
        else:
            server.server_close()
        if fox is not None:
            fox.close()
    log.info("view stopped")
    sys.stdout.flush()
    return 0
