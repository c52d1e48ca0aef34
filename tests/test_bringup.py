"""docs/bringup.md runs as written, on the twin, so the runbook cannot rot.

Every ``<!-- runbook: NAME -->`` block of the doc runs in order, through bash, exactly as a lab
types it, on "machines" that stand in for the desktop and each Pi:

- each machine's ``/etc/inhand``, ``/var/lib/inhand`` and ``/opt/inhand/venv/bin`` are folders
  of this test (the venv is this Python's), in the commands and in the configs they install;
- ``sudo`` drops ``-u USER``; it runs the provisioning scripts with ``--stage`` (the configs
  they would install, written by the scripts themselves, without root); ``systemctl start``
  runs the unit's own ``ExecStart`` (read from deploy/systemd/*.service) in the background;
- the twin stands in for the hardware: its pseudo-terminal is the servo port (in the staged
  gripper.toml), loopback is the LAN (the hub's 0.0.0.0 read as 127.0.0.1, ``HUB=127.0.0.1``)
  and each Pi's camera is the twin's synthetic camera of that sensor (the staged edge.toml's
  ``[source]`` and ``[detect]``, all else as installed).

The shipped port, 7447, is used.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import REPO

pytestmark = [pytest.mark.system, pytest.mark.slow, pytest.mark.timeout(420)]

DOC = REPO / "docs" / "bringup.md"
BLOCK = re.compile(r"<!-- runbook: (\S+) -->\s*```sh\n(.*?)```", re.S)
SENSORS = {"m2": ("thumb",), "gr2": ("left", "right")}
EXPECTED = ["hub-provision", "hub-servos", "hub-start", "pi-provision", "pi-reference", "pi-start", "first-run"]


def runbook() -> list[tuple[str, str]]:
    return [(m.group(1), m.group(2)) for m in BLOCK.finditer(DOC.read_text())]


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex(("127.0.0.1", port)) == 0


def wait_for_twin(rig: str, timeout: float = 30.0) -> None:
    """The twin (a peer retrying its connect) reaches the hub's router: its world is heard there.
    On hardware there is nothing to wait for: a Pi's camera does not come over the LAN."""
    from inhand.common import keys
    from inhand.common.config import ZenohSection
    from inhand.common.session import make_config, open_session

    conf = make_config(ZenohSection(mode="client", connect=("tcp/127.0.0.1:7447",)), env={})
    heard: list[int] = []
    with open_session(conf) as s:
        sub = s.declare_subscriber(keys.sim_world(rig), lambda _: heard.append(1))
        deadline = time.monotonic() + timeout
        while not heard:
            assert time.monotonic() < deadline, "the twin never reached the hub's router"
            time.sleep(0.1)
        sub.undeclare()


def unit_exec(name: str) -> tuple[str, dict[str, str]]:
    text = (REPO / "deploy" / "systemd" / f"{name}.service").read_text()
    exec_start = re.search(r"^ExecStart=(.+)$", text, re.M)
    assert exec_start, name
    env = dict(line.split("=", 1) for line in re.findall(r"^Environment=(\S+)$", text, re.M))
    return exec_start.group(1), env


class Machine:
    """One computer of the runbook: its folders, its shims, its background services."""

    def __init__(self, root: Path, name: str, env: dict[str, str]) -> None:
        self.name = name
        self.etc, self.var, self.bin = root / name / "etc", root / name / "var", root / name / "bin"
        for d in (self.etc, self.var, self.bin):
            d.mkdir(parents=True)
        self.env = env
        self.services: dict[str, subprocess.Popen[bytes]] = {}
        self.logs = root / name / "logs"
        self.logs.mkdir()
        self._shims()

    def local(self, text: str) -> str:
        venv_bin = str(Path(sys.executable).parent)
        return (text.replace("/opt/inhand/venv/bin", venv_bin).replace("/etc/inhand", str(self.etc))
                .replace("/var/lib/inhand", str(self.var)))

    def _shims(self) -> None:
        sudo = self.bin / "sudo"
        sudo.write_text(f"""#!/usr/bin/env bash
# sudo on the twin: the same user; provisioning writes its configs only (--stage)
if [ "$1" = -u ]; then shift 2; fi
case "$(basename "$1")" in
  provision-hub.sh|provision-pi.sh) exec bash "$@" --stage {self.etc} ;;
esac
exec "$@"
""")
        systemctl = self.bin / "systemctl"
        systemctl.write_text(f"""#!/usr/bin/env bash
# systemctl on the twin: start/stop a unit's ExecStart in the background (the test owns them)
case "$1" in
  start|stop|restart) echo "$1 $2" >> {self.logs}/systemctl ;;
  *) ;;
esac
""")
        for p in (sudo, systemctl):
            p.chmod(0o755)

    def run(self, name: str, script: str) -> str:
        env = {**self.env, "PATH": f"{self.bin}:{os.environ['PATH']}", "ZENOH_CONFIG": "", "PYTHONUNBUFFERED": "1"}
        before = self._requests()
        done = subprocess.run(["bash", "-euo", "pipefail", "-c", self.local(script)], cwd=REPO, env=env,
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, f"{self.name}: block {name} failed:\n{done.stdout}\n{done.stderr}\n{self.tails()}"
        for line in self._requests()[len(before):]:
            action, unit = line.split()
            assert action == "start", line
            self.start(unit)
        return done.stdout + done.stderr

    def _requests(self) -> list[str]:
        f = self.logs / "systemctl"
        return f.read_text().splitlines() if f.exists() else []

    def start(self, unit: str) -> None:
        cmd, unit_env = unit_exec(unit)
        log = (self.logs / f"{unit}.log").open("wb")
        self.services[unit] = subprocess.Popen(
            self.local(cmd).split(), cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
            env={**os.environ, **unit_env, "ZENOH_CONFIG": ""})
        if unit == "inhand-hub":  # up once the router listens (on a Pi, its camera does not need it)
            deadline = time.monotonic() + 60
            while not _listening(7447):
                assert self.services[unit].poll() is None, self.tails()
                assert time.monotonic() < deadline, f"the hub never listened on 7447\n{self.tails()}"
                time.sleep(0.2)

    def tails(self) -> str:
        out = []
        for f in sorted(self.logs.glob("*.log")):
            out.append(f"--- {self.name} {f.name}\n" + "\n".join(f.read_text(errors="replace").splitlines()[-15:]))
        return "\n".join(out)

    def stop(self) -> None:
        for p in self.services.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.services.values():
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)


def twin_hub(m: Machine, port: str) -> None:
    """The desktop's hardware as the twin: the servo port is the twin's pty, loopback the LAN."""
    hub = m.etc / "hub.toml"
    hub.write_text(m.local(hub.read_text()).replace("tcp/0.0.0.0:7447", "tcp/127.0.0.1:7447"))
    grip = m.etc / "gripper.toml"
    text = m.local(grip.read_text())
    assert 'port = "/dev/inhand-servo"' in text
    grip.write_text(text.replace('port = "/dev/inhand-servo"', f'port = "{port}"'))


def twin_camera(m: Machine, rig: str, sensor: str) -> None:
    """The Pi's camera as the twin's synthetic camera of this sensor: the twin's [source] and
    [detect] in place of the installed ones, everything else (reference file, Zenoh) kept."""
    edge = m.etc / "edge.toml"
    installed = m.local(edge.read_text())
    twin = (REPO / f"deploy/rigs/{rig}/edge-{sensor}.toml").read_text()

    def sections(text: str, names: tuple[str, ...]) -> str:
        parts = re.split(r"(?m)^(?=\[)", text)
        return "".join(p for p in parts if re.match(r"\[(" + "|".join(names) + r")[\].]", p))

    keep = re.split(r"(?m)^(?=\[)", installed)
    head = keep[0]
    rest = "".join(p for p in keep[1:] if not re.match(r"\[(source|detect)[\].]", p))
    edge.write_text(head + sections(twin, ("source", "detect")) + rest)


@pytest.mark.parametrize("rig", ["m2", "gr2"])
def test_the_bringup_runbook_runs_on_the_twin(rig: str, tmp_path: Path) -> None:
    blocks = runbook()
    assert [name for name, _ in blocks] == EXPECTED
    env = {"RIG": rig, "CAMERA": "opencv", "HUB": "127.0.0.1", "HOME": str(tmp_path)}
    desktop = Machine(tmp_path, "desktop", {**env, "SENSOR": SENSORS[rig][0]})
    pis = {s: Machine(tmp_path, f"pi-{s}", {**env, "SENSOR": s}) for s in SENSORS[rig]}
    port_file = tmp_path / "servo-port"
    twin_log = (tmp_path / "twin.log").open("wb")
    twin = subprocess.Popen(
        [sys.executable, "-m", "inhand.hub.cli", "twin", "--config", str(REPO / f"deploy/rigs/{rig}/twin.toml"),
         "--mode", "peer", "--connect", "tcp/127.0.0.1:7447", "--port-file", str(port_file)],
        cwd=REPO, stdout=twin_log, stderr=subprocess.STDOUT, env={**os.environ, "ZENOH_CONFIG": ""})
    out: dict[str, str] = {}
    try:
        deadline = time.monotonic() + 30
        while not port_file.exists():
            assert twin.poll() is None and time.monotonic() < deadline, (tmp_path / "twin.log").read_text()
            time.sleep(0.1)
        for name, script in blocks:
            if name.startswith("hub-"):
                out[name] = desktop.run(name, script)
                if name == "hub-start":
                    wait_for_twin(rig)
                if name == "hub-provision":
                    twin_hub(desktop, port_file.read_text().strip())
            elif name.startswith("pi-"):
                for sensor, pi in pis.items():
                    out[f"{name}-{sensor}"] = pi.run(name, script)
                    if name == "pi-provision":
                        twin_camera(pi, rig, sensor)
            else:
                out[name] = desktop.run(name, script)
        # what a lab would check at the end
        calibration = desktop.var / f"gripper-{rig}.calibration.toml"
        assert 'source = "bus"' in calibration.read_text()
        for sensor, pi in pis.items():
            ref = json.loads((pi.var / "reference.json").read_text())
            assert (ref["rig"], ref["sensor"], ref["frames"]) == (rig, sensor, 30)
            assert len(list((pi.var / "frames-rest").glob("*.png"))) == 10
            assert sensor in out["first-run"]  # the monitor's table names it
        data = desktop.var / "hub"
        for name in ("first-train", "first-test"):
            assert list((data / name).glob("set_*.npz")), name
        results = list(data.rglob("results.json"))
        online = [json.loads(p.read_text()) for p in results]
        online = [r for r in online if r.get("mode") == "online"]
        assert len(online) == 1, [str(p) for p in results]
        run = online[0]
        assert run["moves"] == 10 and all(len(run[k]) == 10 for k in ("targets", "estimates", "commands"))
        report = next(p for p in results if json.loads(p.read_text()).get("mode") == "online").parent / "report.md"
        assert "trajectory" in report.read_text()
    except BaseException:
        print(desktop.tails(), *(pi.tails() for pi in pis.values()), sep="\n")
        raise
    finally:
        for pi in pis.values():
            pi.stop()
        desktop.stop()
        twin.send_signal(signal.SIGTERM)
        try:
            twin.wait(timeout=20)
        except subprocess.TimeoutExpired:
            twin.kill()
