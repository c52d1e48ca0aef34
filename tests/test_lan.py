"""The shipped LAN configs connect as shipped: the hub's deploy/rigs/<rig>/hub-lan.toml listens
where every Pi's edge-<sensor>-<camera>.toml connects, in plain TCP and with the TLS set.

The configs are the ones the provisioning scripts would install (``--stage``: the scripts' own
rewriting, with the hub's address given as 127.0.0.1). The one change the test makes is the
hub's wildcard listen address, 0.0.0.0, read as 127.0.0.1: tests here stay on loopback. The port
is the shipped one (7447).
"""

from __future__ import annotations

import re
import subprocess
import threading
import time
from pathlib import Path

import pytest
import zenoh

from inhand.common import keys
from inhand.common.session import ZenohOptions, client_of, close_bounded, make_config
from inhand.edge.config import load_edge_config
from inhand.hub.config import load_hub_config
from tests.common.test_security import make_certs
from tests.conftest import REPO

pytestmark = pytest.mark.system  # Zenoh sessions and the provisioning scripts

RIGS = {"m2": ("thumb",), "gr2": ("left", "right")}
CAMERAS = ("opencv", "picamera")


def stage_hub(out: Path, rig: str, *extra: str) -> Path:
    done = subprocess.run(["bash", str(REPO / "deploy/provision-hub.sh"), "--rig", rig, "--stage", str(out), *extra],
                          capture_output=True, text=True, timeout=30)
    assert done.returncode == 0, done.stderr
    return out


def stage_edge(out: Path, rig: str, sensor: str, camera: str) -> Path:
    args = ["--picamera"] if camera == "picamera" else []
    done = subprocess.run(["bash", str(REPO / "deploy/provision-pi.sh"), "--config",
                           str(REPO / f"deploy/rigs/{rig}/edge-{sensor}-{camera}.toml"), "--hub", "127.0.0.1",
                           "--stage", str(out), *args], capture_output=True, text=True, timeout=30)
    assert done.returncode == 0, done.stderr
    return out / "edge.toml"


class Heard:
    """What the hub's session receives under inhand/**."""

    def __init__(self, session: zenoh.Session) -> None:
        self.keys: set[str] = set()
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber("inhand/**", self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.keys.add(str(sample.key_expr))

    def wait(self, session: zenoh.Session, key: str, timeout: float = 10.0) -> None:
        """Put ``key`` from ``session`` until the hub hears it (the link may take a moment)."""
        deadline = time.monotonic() + timeout
        while True:
            session.put(key, b"x")
            with self._lock:
                if key in self.keys:
                    return
            assert time.monotonic() < deadline, f"the hub never heard {key}"
            time.sleep(0.05)

    def close(self) -> None:
        self._sub.undeclare()


def loopback(conf_text: str) -> str:
    return conf_text.replace("/0.0.0.0:7447", "/127.0.0.1:7447")


def check_connect(hub_conf: zenoh.Config, clients: dict[str, zenoh.Config]) -> None:
    """Each client (name: ``sensor-camera`` or ``job``) reaches the hub, under a key its
    access control allows (with TLS): a sensor's own keys, the hub's job key."""
    hub = zenoh.open(hub_conf)
    opened: list[zenoh.Session] = []
    heard = Heard(hub)
    try:
        for name, conf in clients.items():
            rig, _, who = name.partition(":")
            sensor = who.split("-")[0]
            key = f"{keys.hub_jobs(rig)}/test" if who == "job" else f"{keys.health(rig, sensor)}/test/{who}"
            s = zenoh.open(conf)
            opened.append(s)
            heard.wait(s, key)
    finally:
        heard.close()
        for s in opened:
            close_bounded(s)
        close_bounded(hub)


@pytest.mark.parametrize("rig", sorted(RIGS))
def test_shipped_lan_configs_connect_as_shipped(rig: str, tmp_path: Path) -> None:
    hub_toml = stage_hub(tmp_path / "hub", rig) / "hub.toml"
    hub_toml.write_text(loopback(hub_toml.read_text()))
    hub_cfg = load_hub_config(hub_toml)
    assert hub_cfg.zenoh.mode == "router" and hub_cfg.zenoh.listen == ("tcp/127.0.0.1:7447",)
    clients: dict[str, zenoh.Config] = {}
    for sensor in RIGS[rig]:
        for camera in CAMERAS:
            edge = load_edge_config(stage_edge(tmp_path / f"{sensor}-{camera}", rig, sensor, camera))
            assert (edge.rig, edge.sensor, edge.source.kind) == (rig, sensor, camera)
            assert edge.zenoh.mode == "client" and edge.zenoh.connect == ("tcp/127.0.0.1:7447",)
            clients[f"{rig}:{sensor}-{camera}"] = make_config(edge.zenoh, env={})
    # inhand-hub job --config hub.toml on the hub's machine: a client of the daemon, not a second router
    clients[f"{rig}:job"] = make_config(client_of(load_hub_config(hub_toml).zenoh), env={})
    check_connect(make_config(hub_cfg.zenoh, env={}), clients)


def test_shipped_lan_configs_connect_with_the_tls_set(tmp_path: Path) -> None:
    """The hub staged with --certs (its TOML names the router's TLS file), each Pi's TOML as
    deploy/zenoh/tls/README.md says (no connect, config_file = its edge-client.json5)."""
    certs = tmp_path / "certs"
    made = make_certs(certs, "--san", "IP:127.0.0.1", "hub", "gr2/left", "gr2/right")
    assert made.returncode == 0, made.stderr
    stage = stage_hub(tmp_path / "hub", "gr2", "--certs", str(certs))
    etc = "/etc/inhand/"

    def local(text: str) -> str:  # the installed paths, here
        return loopback(text.replace(etc + "tls/", f"{certs}/").replace(etc + "zenoh/", f"{stage}/zenoh/"))

    for f in (stage / "hub.toml", stage / "zenoh/hub-router.json5", stage / "zenoh/hub-client.json5"):
        f.write_text(local(f.read_text()))
    hub_cfg = load_hub_config(stage / "hub.toml")
    assert hub_cfg.zenoh.mode is None and not hub_cfg.zenoh.listen  # the file's: tls, router
    assert hub_cfg.zenoh.config_file == f"{stage}/zenoh/hub-router.json5"
    clients: dict[str, zenoh.Config] = {}
    for sensor in RIGS["gr2"]:
        toml = stage_edge(tmp_path / sensor, "gr2", sensor, "opencv")
        json5 = (REPO / "deploy/zenoh/tls/edge-client.json5").read_text()
        json5 = json5.replace("tls/192.168.1.10:7447", "tls/127.0.0.1:7447")
        json5 = json5.replace("/etc/inhand/tls/edge.pem", f"{certs}/edge-gr2-{sensor}.pem")
        json5 = json5.replace("/etc/inhand/tls/edge.key", f"{certs}/edge-gr2-{sensor}.key")
        json5 = local(json5).replace("edge-gr2-left", f"edge-gr2-{sensor}")
        password = (certs / f"edge-gr2-{sensor}.password").read_text().strip()
        json5 = re.sub(r'password: "[^"]*"', f'password: "{password}"', json5)
        (tmp_path / sensor / "edge-client.json5").write_text(json5)
        text = re.sub(r"^connect = .*$", "", toml.read_text(), flags=re.M).replace("mode = \"client\"\n", "")
        text = text.replace("[zenoh]\n", f'[zenoh]\nconfig_file = "{tmp_path / sensor / "edge-client.json5"}"\n')
        toml.write_text(text)
        edge = load_edge_config(toml)
        clients[f"gr2:{sensor}-opencv"] = make_config(edge.zenoh, env={})
    # The hub's own tools log in with hub-client.json5, which provision-hub.sh filled in.
    # (inhand-hub job --config hub.toml --zenoh-config /etc/inhand/zenoh/hub-client.json5)
    clients["gr2:job"] = make_config(client_of(hub_cfg.zenoh),
                                     ZenohOptions(config_file=f"{stage}/zenoh/hub-client.json5"), env={})
    check_connect(make_config(hub_cfg.zenoh, env={}), clients)


def test_the_job_client_refuses_the_daemons_tls_router_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """With TLS the hub's TOML names the router's file: ``job --config hub.toml`` alone would
    open a second router on the daemon's port; it says to give the client's file instead."""
    from inhand.hub.cli import main as hub_main

    hub = (REPO / "deploy/rigs/gr2/hub-lan.toml").read_text()
    hub = re.sub(r"^listen = .*$", "", hub, flags=re.M).replace('mode = "router"\n', "")
    hub = hub.replace("[zenoh]\n", f'[zenoh]\nconfig_file = "{REPO / "deploy/zenoh/tls/hub-router.json5"}"\n')
    (tmp_path / "hub.toml").write_text(hub.replace('gripper = "gripper.toml"',
                                                   f'gripper = "{REPO / "deploy/rigs/gr2/gripper.toml"}"'))
    assert hub_main(["job", "status", "--config", str(tmp_path / "hub.toml")]) == 2
    assert "needs its own, e.g. --zenoh-config /etc/inhand/zenoh/hub-client.json5" in capsys.readouterr().err
