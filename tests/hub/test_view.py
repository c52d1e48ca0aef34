"""``inhand-hub view`` without a browser: its bounded viewer queues, its read-only HTTP side, its
command line, and the view on real Zenoh under full sensor load, a stalled viewer and a flood.

The browser itself is tests/hub/test_view_browser.py. Zenoh tests run on 127.0.0.1; every wait
is bounded; the command-line program runs as a separate process started before this process
opens any session.
"""

from __future__ import annotations

import base64
import contextlib
import http.client
import json
import logging
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from bench import flood
from inhand.common import keys, wire
from inhand.common.session import free_loopback_port, loopback_config, open_session
from inhand.edge.fake import run_fake
from inhand.hub import cli
from inhand.hub.view.clients import ClientQueue, TooManyViewers, Viewers, sse
from inhand.hub.view.pump import Pump
from inhand.hub.view.server import ViewServer
from inhand.hub.view.state import ViewState
from inhand.hub.view.view_cmd import parse_http
from tests.gripper_rig import wait_for

REPO = Path(__file__).resolve().parents[2]
ENV = {"PATH": "/usr/bin:/bin", "ZENOH_CONFIG": "", "INHAND_LOG": "INFO", "PYTHONUNBUFFERED": "1"}
RIG = "gr2"


# ----------------------------------------------------------------------------- viewer queues (unit)
def test_a_queue_keeps_the_newest_event_per_topic_and_drops_the_oldest_past_its_bounds() -> None:
    q = ClientQueue(max_topics=3, max_bytes=1000)
    for i in range(100):  # a viewer that never reads: one pending frame per sensor, the newest
        q.put("frame:left", b"L%d" % i)
        q.put("frame:right", b"R%d" % i)
    assert len(q) == 2 and q.replaced == 198 and q.dropped == 0
    assert q.get(0) == b"L99" and q.get(0) == b"R99" and q.get(0.01) is None
    for t in ("a", "b", "c", "d"):  # past max_topics: the oldest pending event goes
        q.put(t, b"x")
    assert len(q) == 3 and q.dropped == 1 and q.get(0) == b"x"
    big = ClientQueue(max_topics=64, max_bytes=1000)
    for i in range(50):
        big.put(f"t{i}", b"y" * 300)
    assert big.pending_bytes <= 1000 and len(big) == 3 and big.dropped == 47


def test_put_never_blocks_and_close_wakes_a_waiting_reader() -> None:
    q = ClientQueue()
    got: list[bytes | None] = []
    reader = threading.Thread(target=lambda: got.append(q.get(30.0)))
    reader.start()
    time.sleep(0.05)
    t0 = time.perf_counter()
    for i in range(10_000):
        q.put(f"t{i % 8}", b"z" * 100)
    assert time.perf_counter() - t0 < 2.0
    q.close()
    reader.join(5)
    assert not reader.is_alive() and len(got) == 1
    q.put("late", b"ignored")  # a closed queue takes nothing
    assert len(q) == 0


def test_viewers_prime_a_new_viewer_and_refuse_past_their_maximum() -> None:
    v = Viewers(max_viewers=2)
    v.publish("reference:left", sse("reference", '{"sensor":"left"}'))
    v.publish("sensors", sse("sensors", "{}"))
    a = v.add()
    assert a.get(0) == b'event: reference\ndata: {"sensor":"left"}\n\n' and a.get(0) == b"event: sensors\ndata: {}\n\n"
    v.add()
    with pytest.raises(TooManyViewers):
        v.add()
    v.remove(a)
    assert v.count() == 1 and a.closed
    with pytest.raises(ValueError):
        sse("frame", "two\nlines")


# ----------------------------------------------------------------------------- command line (unit)
@pytest.mark.parametrize("text, want", [("127.0.0.1:8080", ("127.0.0.1", 8080)), ("0.0.0.0:0", ("0.0.0.0", 0)),
                                        ("[::1]:9000", ("::1", 9000)), ("localhost:8081", ("localhost", 8081))])
def test_http_values_parse(text: str, want: tuple[str, int]) -> None:
    assert parse_http(text) == want


@pytest.mark.parametrize("text, needle", [("8080", "expected HOST:PORT"), ("host:", "expected HOST:PORT"),
                                          (":8080", "expected HOST:PORT"), ("h:99999", "not 0..65535"),
                                          ("::1:80", "in brackets"), ("h:http", "expected HOST:PORT")])
def test_a_bad_http_value_is_one_line_and_exit_2(text: str, needle: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["view", "--rig", RIG, "--http", text]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and err[0].startswith("inhand-hub: error: --http"), err


def test_a_port_in_use_is_one_clear_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert cli.main(["view", "--rig", RIG, "--http", f"127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the port is in use" in err[0], err


# ----------------------------------------------------------------------------- the view on real Zenoh
class View:
    """A ViewState, its pump and its HTTP server in this process, on a session of its own."""

    def __init__(self, session, socket_timeout_s: float = 1.0, sinks=()) -> None:
        self.state = ViewState(session, RIG, poll_s=0.5)
        self.viewers = Viewers(max_viewers=4)
        self.pump = Pump(self.state, self.viewers, fps=20, sinks=sinks).start()
        self.server = ViewServer(("127.0.0.1", 0), self.viewers,
                                 lambda: {"sensors": self.state.sensors(), "hub": self.state.hub()},
                                 rig=RIG, heartbeat_s=0.5, socket_timeout_s=socket_timeout_s)
        self.port = self.server.server_address[1]
        self.thread = threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.server.stop()
        self.thread.join(5)
        self.pump.stop()
        self.state.close()

    def request(self, method: str, path: str, headers: dict[str, str] | None = None) -> tuple[int, bytes]:
        c = http.client.HTTPConnection("127.0.0.1", self.port, timeout=5)
        try:
            c.request(method, path, headers=headers or {})
            r = c.getresponse()
            return r.status, r.read()
        finally:
            c.close()


@contextlib.contextmanager
def fakes(port: int, n_pins: int = 331, rate: float = 120.0) -> Iterator[list[int]]:
    """Two fake edges (gr2 left and right) on their own session; yields, then the frames they sent."""
    stop = threading.Event()
    sent: list[int] = []
    with open_session(loopback_config(listen_port=port)) as edge:
        threads = [threading.Thread(target=lambda s=s, seed=seed: sent.append(run_fake(
            edge, RIG, s, n_pins, rate, duration_s=60.0, stop=stop, seed=seed)), daemon=True)
            for seed, s in enumerate(("left", "right"))]
        for t in threads:
            t.start()
        try:
            yield sent
        finally:
            stop.set()
            for t in threads:
                t.join(10)


class SseReader:
    """Reads /events on a thread, keeping the count and the last data of each event."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=10)
        self.sock.sendall(b"GET /events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        self.counts: dict[str, int] = {}
        self.last: dict[str, str] = {}
        self.closed = False
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        f = self.sock.makefile("rb")
        event = ""
        try:
            for raw in f:
                line = raw.decode().rstrip("\r\n")
                if line.startswith("event: "):
                    event = line[7:]
                elif line.startswith("data: ") and event:
                    self.counts[event] = self.counts.get(event, 0) + 1
                    self.last[event] = line[6:]
        except OSError:
            pass
        self.closed = True

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()


class SlowReader:
    """Reads /events at ``rate`` bytes/s, far below the stream's, keeping the frames' seqs."""

    def __init__(self, port: int, rate: int = 100_000) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=10)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 16384)
        self.sock.sendall(b"GET /events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        self.rate = rate
        self.seqs: list[int] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        buf = b""
        chunk = self.rate // 20
        while not self.stop.wait(0.05):
            try:
                data = self.sock.recv(chunk)
            except OSError:
                return
            if not data:
                return
            buf += data
            *events, buf = buf.split(b"\n\n")
            for ev in events:
                if ev.startswith(b"event: frame\ndata: "):
                    msg = json.loads(ev.split(b"data: ", 1)[1])
                    if msg["sensor"] == "left":
                        self.seqs.append(msg["seq"])

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)
        with contextlib.suppress(OSError):
            self.sock.close()


@pytest.mark.system
@pytest.mark.slow
@pytest.mark.timeout(120)
def test_full_load_and_a_stalled_viewer_neither_slow_the_view_nor_grow_its_memory() -> None:
    """2 sensors x 331 pins x 120 Hz: the view hears every frame, a reading viewer gets about
    the pump's 20 frames/s per sensor, a raw client that asks for the stream and never reads
    costs at most its queue's bound, is dropped after the socket timeout, and holds nobody up
    meanwhile; one that reads at under half the stream's rate stays, skipping to newer frames
    (the kernel wakes a blocked writer when a third of the send buffer is free: a reader must
    drain that within the socket timeout)."""
    port = free_loopback_port()
    with open_session(loopback_config(connect_ports=[port])) as session:
        view = View(session, socket_timeout_s=3.0)
        try:
            with fakes(port) as sent:
                assert wait_for(lambda: len(view.state.sensor_names()) == 2, 15), view.state.sensors()
                stalled = socket.create_connection(("127.0.0.1", view.port), timeout=5)
                stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # fill up fast
                stalled.sendall(b"GET /events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
                reader = SseReader(view.port)
                slow = SlowReader(view.port)
                assert wait_for(lambda: view.viewers.count() == 3, 5)
                frames0 = [view.state.frame_count(s) for s in ("left", "right")]
                got0 = reader.counts.get("frame", 0)
                peak = 0
                t0 = time.monotonic()
                while time.monotonic() - t0 < 3.0:
                    peak = max([peak] + [st["pending_bytes"] for st in view.viewers.stats()])
                    time.sleep(0.05)
                dt = time.monotonic() - t0
                rates = [(view.state.frame_count(s) - f0) / dt
                         for s, f0 in zip(("left", "right"), frames0, strict=True)]
                page_rate = (reader.counts.get("frame", 0) - got0) / dt / 2
                # the stalled viewer is dropped once its socket stayed full past the timeout
                assert wait_for(lambda: view.viewers.count() == 2, 10), view.viewers.stats()
                time.sleep(0.5)
                assert view.viewers.count() == 2, view.viewers.stats()  # the slow one stays
                slow_stats = max(view.viewers.stats(), key=lambda st: st["replaced"])
                assert not reader.closed and reader.counts["sensors"] > 2
                frame = json.loads(reader.last["frame"])
                assert len(frame["pins"]) == 2 * 331 and len(frame["seen"]) == 331
                rows = {r["sensor"]: r for r in view.state.sensors()["sensors"]}
            stalled.close()
            reader.close()
            slow.close()
        finally:
            view.close()
    assert all(r > 100 for r in rates), rates  # every frame heard: 120 Hz each
    assert 10 <= page_rate <= 21, page_rate  # thinned to the pump's 20 frames/s per sensor
    assert peak <= view.viewers.max_bytes, peak
    # the slow reader was thinned for (its queue replaced frames it had not taken), got frames in
    # order and never one twice; its lag is bounded by the socket buffers, not by a queue
    assert len(slow.seqs) > 5 and (np.diff(slow.seqs) > 0).all(), slow.seqs
    assert slow_stats["replaced"] > 0 and slow_stats["pending_bytes"] <= view.viewers.max_bytes, slow_stats
    assert all(r["status"] == "live" and r["bad"] == 0 and r["reference"] and r["health"] for r in rows.values()), rows
    assert sum(sent) > 0


@pytest.mark.system
@pytest.mark.timeout(60)
def test_the_http_side_is_read_only_loopback_and_serves_its_own_files() -> None:
    port = free_loopback_port()
    with open_session(loopback_config(listen_port=port)) as session:
        view = View(session)
        try:
            status, body = view.request("GET", "/")
            assert status == 200 and b'<script src="/view.js">' in body and b"http" not in body.split(b"<body>")[1]
            for path in ("/view.js", "/view.css"):
                assert view.request("GET", path)[0] == 200
            for method in ("POST", "PUT", "DELETE", "PATCH", "OPTIONS"):
                status, body = view.request(method, "/events")
                assert status == 405 and b"read-only" in body, method
            assert view.request("GET", "/../etc/passwd")[0] == 404
            assert view.request("GET", "/static/view.js")[0] == 404  # only the named files
            # DNS rebinding: a page elsewhere naming its own host is refused on a loopback view
            status, body = view.request("GET", "/snapshot.json", {"Host": "evil.example:8080"})
            assert status == 403 and b"loopback only" in body
            status, body = view.request("GET", "/snapshot.json", {"Host": f"localhost:{view.port}"})
            assert status == 200 and json.loads(body)["sensors"]["rig"] == RIG
        finally:
            view.close()


@pytest.mark.system
@pytest.mark.timeout(60)
def test_connections_and_event_streams_are_bounded_and_idle_ones_time_out() -> None:
    """A connection flood (sockets that never send a request) is bounded: past the server's
    maximum they are closed at once, the rest time out; event streams past the maximum get 503."""
    port = free_loopback_port()
    with open_session(loopback_config(listen_port=port)) as session:
        view = View(session, socket_timeout_s=1.0)
        socks: list[socket.socket] = []
        readers: list[SseReader] = []
        try:
            n = view.server.max_connections + 16
            socks = [socket.create_connection(("127.0.0.1", view.port), timeout=5) for _ in range(n)]
            assert wait_for(lambda: view.server.connections_refused >= 16, 5), view.server.connections_refused
            # the idle ones are dropped after the socket timeout; then the page is served again

            def served() -> bool:
                try:
                    return view.request("GET", "/")[0] == 200
                except (OSError, http.client.HTTPException):  # still refused: closed unanswered
                    return False

            assert wait_for(served, 10, every_s=0.2)
            readers = [SseReader(view.port) for _ in range(view.viewers.max_viewers)]
            assert wait_for(lambda: view.viewers.count() == view.viewers.max_viewers, 5)
            status, body = view.request("GET", "/events")
            assert status == 503 and b"close another tab" in body
        finally:
            for sk in socks:
                sk.close()
            for r in readers:
                r.close()
            view.close()


@pytest.mark.system
@pytest.mark.slow
@pytest.mark.timeout(120)
def test_the_view_survives_the_monitors_flood_counting_it_and_logging_each_kind_once(
        caplog: pytest.LogCaptureFixture) -> None:
    """bench/flood.py's bad messages of every kind on each key the view hears (pins, hub state,
    job status, servos) while a fake edge publishes valid frames: nothing escapes a callback,
    every frame-key refusal is counted, log lines stay bounded, the valid stream goes on."""
    caplog.set_level(logging.INFO)
    port = free_loopback_port()
    rng = np.random.default_rng(20261222)
    per_kind = 60
    pins = flood.grid_pins()
    templates = [
        (keys.pins(RIG, "left"), flood.pin_frame(RIG, "left", 0, 0, pins), wire.PinFrame),
        (keys.hub_state(RIG), wire.HubState(rig=RIG, time_ns=1, state="manipulating", epoch=3,
                                            posterior=np.full(40, 1 / 40, np.float32), estimate=1.0,
                                            target=2.0), wire.HubState),
        (keys.hub_job_status(RIG), wire.JobStatus(rig=RIG, time_ns=1, state="running", job_id="m-1",
                                                  kind="manipulate", progress=0.5), wire.JobStatus),
        (keys.hub_servos(RIG), wire.ServoStates(rig=RIG, time_ns=1, hand="gr2", roles=("left", "right"),
                                                position=np.array([1, 2], np.float32),
                                                norm=np.array([0.1, 0.2], np.float32),
                                                load=np.array([0.0, 0.1], np.float32),
                                                ok=np.array([1, 1], np.uint8), class_position=3.0,
                                                measured_class=2.9), wire.ServoStates),
    ]
    refused_expected = {}
    with open_session(loopback_config(connect_ports=[port])) as session:
        view = View(session)
        try:
            with fakes(port, n_pins=61, rate=60.0), open_session(loopback_config(connect_ports=[port])) as bad:
                assert wait_for(lambda: view.state.frame_count("right") > 10, 15)
                for key, template, cls in templates:
                    gen = flood.BadMessages(template, rng, neighbours=("right",),
                                            others=[m for m in flood.one_of_each_kind(RIG, pins)
                                                    if not isinstance(m, cls)])
                    pub = bad.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
                    n = 0
                    for kind in flood.KINDS:
                        for _ in range(per_kind):
                            payload = gen.make(kind)
                            n += not flood.oracle(payload, cls, RIG, "left" if cls is wire.PinFrame else None)
                            pub.put(payload)
                    pub.undeclare()
                    refused_expected[cls.KIND] = n
                before = view.state.frame_count("right")
                assert wait_for(lambda: view.state.frame_count("right") > before + 20, 10)
                hub_expected = sum(refused_expected[k] for k in ("hub_state", "job_status", "servos"))

                def left_bad() -> int:
                    return int(next(r["bad"] for r in view.state.sensors()["sensors"] if r["sensor"] == "left"))

                # BLOCK publishers: nothing is lost, so every refusal must be counted exactly
                wait_for(lambda: left_bad() == refused_expected["pins"] and view.state.hub_bad == hub_expected, 15)
                rows = {r["sensor"]: r for r in view.state.sensors()["sensors"]}
                hub_bad = view.state.hub_bad
                page = view.request("GET", "/snapshot.json")
        finally:
            view.close()
    callback_errors = [r.getMessage() for r in caplog.records if r.name.startswith("zenoh")]
    assert callback_errors == [], callback_errors
    # a bad frame on left's key is counted against left (wrong_name claims of "right" too)
    assert rows["left"]["bad"] == refused_expected["pins"] > 0.8 * per_kind * len(flood.KINDS), (rows, refused_expected)
    assert rows["right"]["bad"] == 0 and rows["right"]["status"] == "live"
    assert hub_bad == hub_expected, (hub_bad, refused_expected)
    warnings = [r for r in caplog.records if r.name == "inhand.hub.view.state" and r.levelno >= logging.WARNING]
    assert 0 < len(warnings) <= 40 and all("only counted" in r.getMessage() for r in warnings)
    assert page[0] == 200 and len(view.state.sensor_names()) <= 16


class FoxgloveClient:
    """A minimal client of the Foxglove WebSocket protocol on a raw socket (no library)."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=10)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                           "Sec-WebSocket-Protocol: foxglove.sdk.v1, foxglove.websocket.v1\r\n\r\n").encode())
        self.f = self.sock.makefile("rb")
        head = b""
        while not head.endswith(b"\r\n\r\n") and len(head) < 4096:
            head += self.f.read(1)
        assert head.startswith(b"HTTP/1.1 101"), head

    def recv(self) -> tuple[int, bytes]:
        b0, b1 = self.f.read(2)
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack(">H", self.f.read(2))[0]
        elif n == 127:
            n = struct.unpack(">Q", self.f.read(8))[0]
        return b0 & 0x0F, self.f.read(n)

    def send(self, obj: object) -> None:
        data, mask = json.dumps(obj).encode(), os.urandom(4)
        size = bytes([0x80 | len(data)]) if len(data) < 126 else bytes([0x80 | 126]) + struct.pack(">H", len(data))
        self.sock.sendall(b"\x81" + size + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()


@pytest.mark.system
@pytest.mark.timeout(60)
def test_foxglove_clients_get_the_same_thinned_channels_read_only() -> None:
    """``--foxglove``: a Foxglove WebSocket client is told of each sensor's pins and the hub's
    channel, no capability to publish or call anything, and gets the pins as JSON stamped with
    their capture time, at the view's rate, not the edges'."""
    pytest.importorskip("foxglove", reason="foxglove-sdk is not installed (pip install -e '.[dev]')")
    from inhand.hub.view.foxglove_live import FoxgloveLive

    port = free_loopback_port()
    fox = FoxgloveLive(RIG, "127.0.0.1", 0)
    client = None
    with open_session(loopback_config(connect_ports=[port])) as session:
        view = View(session, sinks=[fox.publish])
        try:
            with fakes(port):
                client = FoxgloveClient(fox.port)
                info: dict = {}
                channels: dict[str, int] = {}
                t_end = time.monotonic() + 15
                want = {f"/inhand/{RIG}/sensor/left/pins", f"/inhand/{RIG}/sensor/right/pins",
                        f"/inhand/{RIG}/sensor/left/reference", f"/inhand/{RIG}/hub", f"/inhand/{RIG}/sensors"}
                while not want <= set(channels) and time.monotonic() < t_end:
                    op, data = client.recv()
                    if op == 1:
                        msg = json.loads(data)
                        if msg["op"] == "serverInfo":
                            info = msg
                        elif msg["op"] == "advertise":
                            channels.update({c["topic"]: c["id"] for c in msg["channels"]})
                assert want <= set(channels), channels
                assert info.get("capabilities") == [], info  # nothing to publish, call or set
                client.send({"op": "subscribe", "subscriptions": [
                    {"id": 7, "channelId": channels[f"/inhand/{RIG}/sensor/left/pins"]}]})
                got: list[tuple[int, dict]] = []
                t0 = time.monotonic()
                while time.monotonic() - t0 < 2.0:
                    op, data = client.recv()
                    if op == 2 and data[0] == 1:  # messageData: subscription id, log time, payload
                        sub, log_time = struct.unpack("<IQ", data[1:13])
                        assert sub == 7
                        got.append((log_time, json.loads(data[13:])))
                rate = len(got) / (time.monotonic() - t0)
        finally:
            if client is not None:
                client.close()
            view.close()
            fox.close()
    assert got and all(m["sensor"] == "left" and len(m["pins"]) == 2 * 331 for _, m in got)
    assert all(t == m["capture_ns"] for t, m in got) and [t for t, _ in got] == sorted(t for t, _ in got)
    assert 5 <= rate <= 25, rate  # the view's 20 frames/s, never the edge's 120


@pytest.mark.system
@pytest.mark.slow
@pytest.mark.timeout(90)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_the_command_exits_0_on_a_signal_with_a_viewer_connected_and_closes_its_session(
        tmp_path: Path, sig: signal.Signals) -> None:
    zport = free_loopback_port()
    err = (tmp_path / "view.err").open("w")
    p = subprocess.Popen([sys.executable, "-m", "inhand.hub.cli", "view", "--rig", RIG, "--http", "127.0.0.1:0",
                          "--listen", f"tcp/127.0.0.1:{zport}"], cwd=REPO, env=ENV, text=True,
                         stdout=subprocess.PIPE, stderr=err)
    try:
        assert p.stdout is not None
        line = p.stdout.readline()  # "view of rig gr2 on http://127.0.0.1:PORT/"
        assert line.startswith("view of rig gr2 on http://127.0.0.1:"), (line, (tmp_path / "view.err").read_text())
        http_port = int(line.rsplit(":", 1)[1].strip(" /\n"))
        reader = SseReader(http_port)
        assert wait_for(lambda: reader.counts.get("hub", 0) >= 1, 10)
        t0 = time.monotonic()
        p.send_signal(sig)
        rc = p.wait(timeout=20)
        took = time.monotonic() - t0
        assert wait_for(lambda: reader.closed, 5)  # its stream was ended, not left hanging
        reader.close()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(5)
        err.close()
    text = (tmp_path / "view.err").read_text()
    assert rc == 0 and took < 10, (rc, took, text)
    assert "Traceback" not in text and "view stopped" in text, text
