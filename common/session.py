"""Zenoh session configuration and lifetime: one helper for options, one for closing.

Why a helper: a process with a callback subscriber never exits unless ``session.close()``
is called, and ``close()`` can hang for ~10 s when the peer is gone. :func:`open_session`
always closes, also when SIGTERM arrives, and bounds the wait.

Precedence when building a :class:`zenoh.Config`: command-line options, then the TOML
``[zenoh]`` section, then the json5 file named by ``--zenoh-config``/``config_file``/
``$ZENOH_CONFIG``, then Zenoh's defaults. (``--zenoh-config`` rather than the Zenoh examples'
``--config`` because every inhand command already takes ``--config`` for its TOML file.)
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import logging
import os
import signal
import socket
import threading
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass

import zenoh

from inhand.common.config import ZenohSection
from inhand.common.errors import ConfigError

log = logging.getLogger(__name__)

CLOSE_TIMEOUT_S = 3.0


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--mode/--connect/--listen/--zenoh-config`` to a command's parser."""
    g = parser.add_argument_group("zenoh network (override the config file's [zenoh] section)")
    g.add_argument("--mode", choices=("peer", "client", "router"), help="zenoh session mode")
    g.add_argument(
        "-e", "--connect", action="append", default=[], metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable)",
    )
    g.add_argument(
        "-l", "--listen", action="append", default=[], metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)",
    )
    g.add_argument(
        "--zenoh-config", metavar="FILE",
        help="zenoh json5 config file (TLS, access control); default $ZENOH_CONFIG",
    )


@dataclass(frozen=True)
class ZenohOptions:
    """The command-line overrides, all optional."""

    mode: str | None = None
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> ZenohOptions:
        return cls(
            mode=getattr(args, "mode", None),
            connect=tuple(getattr(args, "connect", ()) or ()),
            listen=tuple(getattr(args, "listen", ()) or ()),
            config_file=getattr(args, "zenoh_config", None),
        )


def make_config(
    section: ZenohSection | None = None,
    options: ZenohOptions | None = None,
    *,
    env: Mapping[str, str] | None = None,
) -> zenoh.Config:
    """Build a :class:`zenoh.Config` from a TOML section, CLI options and the environment."""
    section = section or ZenohSection()
    options = options or ZenohOptions()
    env = os.environ if env is None else env
    path = options.config_file or section.config_file or env.get("ZENOH_CONFIG", "")
    if path:
        if not os.path.isfile(path):
            raise ConfigError(f"{path}: zenoh config file not found")
        try:
            conf = zenoh.Config.from_file(path)
        except Exception as exc:  # zenoh raises ZError with the json5 parser's message
            raise ConfigError(f"{path}: invalid zenoh config: {exc}") from None
    else:
        conf = zenoh.Config()
    mode = options.mode or section.mode
    connect = options.connect or section.connect
    listen = options.listen or section.listen
    _insert(conf, "mode", mode)
    if connect:
        _insert(conf, "connect/endpoints", list(connect))
    if listen:
        _insert(conf, "listen/endpoints", list(listen))
    if not path:
        # Multicast scouting finds peers on a LAN; tests and pinned endpoints must not find
        # strangers, so it is off unless asked for.
        _insert(conf, "scouting/multicast/enabled", section.multicast_scouting)
        _insert(conf, "transport/link/tx/lease", section.lease_ms)
    return conf


def client_of(section: ZenohSection) -> ZenohSection:
    """How another program on the same machine reaches a process configured by ``section``:
    a section that listens (the hub as the LAN's router) becomes a client of those endpoints,
    a wildcard address (0.0.0.0, [::]) read as loopback; any other section is returned as it is.
    The daemon's ``hub.toml`` thus serves ``inhand-hub job --config hub.toml`` too, which must
    not try to listen on the daemon's port."""
    if not section.listen:
        return section
    wild = {"0.0.0.0": "127.0.0.1", "[::]": "[::1]"}
    connect = []
    for ep in section.listen:
        proto, _, addr = ep.partition("/")
        host, _, port = addr.rpartition(":")
        connect.append(f"{proto}/{wild.get(host, host)}:{port}")
    return dataclasses.replace(section, mode="client", listen=(), connect=tuple(connect))


def _insert(conf: zenoh.Config, key: str, value: object) -> None:
    if value is None:
        return
    try:
        conf.insert_json5(key, json.dumps(value))
    except Exception as exc:
        raise ConfigError(f"zenoh config: cannot set {key} = {value!r}: {exc}") from None


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now (for loopback tests, benches, the twin)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def loopback_config(listen_port: int | None = None, connect_ports: Sequence[int] = ()) -> zenoh.Config:
    """A peer config on 127.0.0.1 only, scouting off: what tests and benchmarks use."""
    section = ZenohSection(
        mode="peer",
        listen=(f"tcp/127.0.0.1:{listen_port}",) if listen_port else (),
        connect=tuple(f"tcp/127.0.0.1:{p}" for p in connect_ports),
    )
    return make_config(section, env={})


@contextlib.contextmanager
def open_session(conf: zenoh.Config, *, close_timeout: float = CLOSE_TIMEOUT_S) -> Iterator[zenoh.Session]:
    """Open a session and always close it, waiting at most ``close_timeout`` seconds."""
    try:
        session = zenoh.open(conf)
    except Exception as exc:
        raise ConnectionError(
            f"cannot open a zenoh session: {exc} (check --connect/--listen endpoints and that "
            "the port is free)"
        ) from None
    log.debug("zenoh session %s open", session.zid())
    try:
        yield session
    finally:
        close_bounded(session, close_timeout)


def close_bounded(session: zenoh.Session, timeout: float = CLOSE_TIMEOUT_S) -> bool:
    """Close ``session`` in a helper thread; return False if it did not finish in time."""
    if session.is_closed():
        return True
    t = threading.Thread(target=session.close, name="zenoh-close", daemon=True)
    t.start()
    t.join(timeout)
    if t.is_alive():
        log.warning("zenoh session close did not finish within %.1f s; continuing", timeout)
        return False
    return True


class StopFlag:
    """Turns SIGTERM and SIGINT into a flag that loops poll, so they wind down cleanly.

    A second signal raises :class:`KeyboardInterrupt` for an operator who insists. Install
    from the main thread only (Python delivers signals there).
    """

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal: int | None = None
        self._old: dict[int, object] = {}

    def install(self) -> StopFlag:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def restore(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)  # type: ignore[arg-type]
        self._old.clear()

    def _handle(self, signum: int, _frame: object) -> None:
        if self.event.is_set():
            raise KeyboardInterrupt
        self.signal = signum
        log.info("received %s, stopping", signal.Signals(signum).name)
        self.event.set()

    def set(self) -> None:
        self.event.set()

    def is_set(self) -> bool:
        return self.event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        return self.event.wait(timeout)

    def __enter__(self) -> StopFlag:
        return self.install()

    def __exit__(self, *exc: object) -> None:
        self.restore()
