"""`inhand-hub twin` as a separate process: the real SDK drives its servos, the world answers."""

from __future__ import annotations

import queue
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from inhand.common import keys, wire
from inhand.common.session import loopback_config, open_session
from inhand.hub.dynamixel.bus import BusConfig, ServoBus

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast


REPO = Path(__file__).resolve().parents[2]


def test_twin_process_moves_the_object_when_the_sdk_moves_servos(port: int) -> None:
    p = subprocess.Popen(
        [sys.executable, "-m", "inhand.hub.cli", "twin", "--config", "deploy/rigs/m2/twin.toml",
         "--listen", f"tcp/127.0.0.1:{port}"],
        cwd=REPO, stdout=subprocess.PIPE, text=True, env={"PATH": "/usr/bin:/bin", "ZENOH_CONFIG": ""},
    )
    try:
        assert p.stdout is not None
        line = p.stdout.readline()
        assert line.startswith("servo bus: /dev/pts/"), line
        pty = line.split(": ", 1)[1].strip()
        worlds: queue.Queue[wire.WorldState] = queue.Queue()
        contacts: queue.Queue[wire.SensorContact] = queue.Queue()
        with open_session(loopback_config(connect_ports=[port])) as s:
            s.declare_subscriber(keys.sim_world("m2"),
                                 lambda smp: worlds.put(wire.decode(smp.payload.to_bytes(), wire.WorldState)))
            s.declare_subscriber(keys.sim_contact("m2", "thumb"),
                                 lambda smp: contacts.put(wire.decode(smp.payload.to_bytes(), wire.SensorContact)))
            first = worlds.get(timeout=10)
            assert first.hand == "m2" and first.units == "mm"
            c = contacts.get(timeout=5)
            assert c.pins.shape == (26, 2) and c.width == 640
            with ServoBus(BusConfig(port=pty, protocol=2)) as bus:
                assert bus.ping(1) == 30 and bus.ping(2) == 30  # MX-28, Protocol 2.0 firmware
                before = bus.sync_read([1, 2], "Present Position")
                bus.torque([1, 2], True)
                goal = {1: before[1]["Present Position"] - 150, 2: before[2]["Present Position"] + 75}
                bus.sync_write("Goal Position", goal)
                t_end = time.monotonic() + 5
                while time.monotonic() < t_end:
                    now = bus.sync_read([1, 2], "Present Position", "Moving")
                    if all(now[i]["Moving"] == 0 and abs(now[i]["Present Position"] - goal[i]) < 5 for i in (1, 2)):
                        break
                    time.sleep(0.05)
                assert all(abs(now[i]["Present Position"] - goal[i]) < 5 for i in (1, 2))
            time.sleep(0.3)
            latest = first
            while not worlds.empty():
                latest = worlds.get()
            assert latest.seq > first.seq
            assert list(latest.servo_positions) != list(first.servo_positions)
    finally:
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=15) == 0
