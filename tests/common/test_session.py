"""Zenoh session helpers: option precedence, env var, bounded close, SIGTERM."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from inhand.common.config import ZenohSection
from inhand.common.errors import ConfigError
from inhand.common.session import ZenohOptions, make_config, open_session

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast


def _get(conf, key):
    return json.loads(conf.get_json(key))


def test_section_and_options(tmp_path: Path) -> None:
    conf = make_config(ZenohSection(mode="client", connect=("tcp/127.0.0.1:1",)), env={})
    assert _get(conf, "mode") == "client"
    assert _get(conf, "connect/endpoints") == ["tcp/127.0.0.1:1"]
    assert _get(conf, "scouting/multicast/enabled") is False
    conf = make_config(
        ZenohSection(mode="client", connect=("tcp/127.0.0.1:1",)),
        ZenohOptions(mode="peer", connect=("tcp/127.0.0.1:2",), listen=("tcp/127.0.0.1:3",)),
        env={},
    )
    assert _get(conf, "mode") == "peer"
    assert _get(conf, "connect/endpoints") == ["tcp/127.0.0.1:2"]
    assert _get(conf, "listen/endpoints") == ["tcp/127.0.0.1:3"]


def test_zenoh_config_env_and_file(tmp_path: Path) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:9"] } }')
    conf = make_config(env={"ZENOH_CONFIG": str(f)})
    assert _get(conf, "mode") == "client"
    assert _get(conf, "connect/endpoints") == ["tcp/127.0.0.1:9"]
    # command-line beats the file
    conf = make_config(options=ZenohOptions(mode="peer"), env={"ZENOH_CONFIG": str(f)})
    assert _get(conf, "mode") == "peer"
    with pytest.raises(ConfigError, match="zenoh config file not found"):
        make_config(env={"ZENOH_CONFIG": str(tmp_path / "missing.json5")})
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(ConfigError, match="invalid zenoh config"):
        make_config(options=ZenohOptions(config_file=str(bad)), env={})


def test_open_session_closes(port: int) -> None:
    conf = make_config(ZenohSection(listen=(f"tcp/127.0.0.1:{port}",)), env={})
    with open_session(conf) as s:
        assert not s.is_closed()
    assert s.is_closed()


def test_sigterm_closes_session_and_exits(port: int, tmp_path: Path) -> None:
    """A process with a callback subscriber exits promptly on SIGTERM (it would hang otherwise)."""
    script = tmp_path / "victim.py"
    script.write_text(textwrap.dedent(f"""
        import sys
        from inhand.common.config import ZenohSection
        from inhand.common.session import StopFlag, make_config, open_session
        conf = make_config(ZenohSection(listen=("tcp/127.0.0.1:{port}",)), env={{}})
        with StopFlag() as stop, open_session(conf) as s:
            sub = s.declare_subscriber("inhand/x/**", lambda sample: None)
            print("ready", flush=True)
            while not stop.wait(0.1):
                pass
        print("closed", flush=True)
    """))
    p = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True,
                         cwd=Path(__file__).resolve().parents[2])
    assert p.stdout is not None
    assert p.stdout.readline().strip() == "ready"
    t0 = time.monotonic()
    p.send_signal(signal.SIGTERM)
    out, _ = p.communicate(timeout=15)
    assert p.returncode == 0
    assert "closed" in out
    assert time.monotonic() - t0 < 10


def test_shipped_zenoh_configs_load() -> None:
    root = Path(__file__).resolve().parents[2] / "deploy" / "zenoh"
    files = sorted(root.glob("*.json5"))
    assert len(files) >= 3
    for f in files:
        conf = make_config(options=ZenohOptions(config_file=str(f)), env={})
        assert _get(conf, "mode") in ("router", "client", "peer")
        assert _get(conf, "transport/link/tx/lease") == 2000


def test_client_of_a_listening_section_connects_to_it_on_loopback() -> None:
    from inhand.common.config import ZenohSection
    from inhand.common.session import client_of

    router = ZenohSection(mode="router", listen=("tcp/0.0.0.0:7447", "tls/[::]:7448", "tcp/10.0.0.2:7449"),
                          lease_ms=3000)
    c = client_of(router)
    assert (c.mode, c.listen, c.lease_ms) == ("client", (), 3000)
    assert c.connect == ("tcp/127.0.0.1:7447", "tls/[::1]:7448", "tcp/10.0.0.2:7449")
    peer = ZenohSection(mode="peer", connect=("tcp/127.0.0.1:7447",))
    assert client_of(peer) is peer
