"""Sensor fusion against fake edge processes over real Zenoh on loopback."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from inhand.common.session import loopback_config, open_session
from inhand.hub.fusion import GatherError, SensorFusion, SensorLostError

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast


REPO = Path(__file__).resolve().parents[2]


def _fake(port: int, sensor: str, pins: int, duration: float = 20.0, rate: float = 100.0):
    return subprocess.Popen(
        [sys.executable, "-m", "inhand.edge.cli", "--log-level", "WARNING", "fake", "--rig", "fz",
         "--sensor", sensor, "--pins", str(pins), "--rate", str(rate), "--duration", str(duration),
         "--connect", f"tcp/127.0.0.1:{port}"],
        cwd=REPO, env={"PATH": "/usr/bin:/bin", "ZENOH_CONFIG": ""},
    )


def test_gather_two_sensors_by_epoch_and_missing_and_lost(port: int) -> None:
    with open_session(loopback_config(listen_port=port)) as s:
        procs = [_fake(port, "left", 127), _fake(port, "right", 331)]
        with_ghost = SensorFusion(s, "fz", ["left", "right", "ghost"])
        try:
            with pytest.raises(GatherError) as info:
                with_ghost.wait_alive(timeout=4.0)
            assert info.value.missing == ("ghost",)
        finally:
            with_ghost.close()
        fusion = SensorFusion(s, "fz", ["left", "right"])
        try:
            fusion.wait_alive(timeout=15.0)
            for move in range(3):
                t_pub = time.time_ns()
                epoch = fusion.publish_epoch(move=1.0)
                g = fusion.gather(k=5, timeout=5.0)
                assert g.epoch == epoch == move + 1
                assert g.pins["left"].shape == (5, 127, 2)
                assert g.pins["right"].shape == (5, 331, 2)
                assert g.seen["right"].dtype == bool
                # stamped with the new epoch means captured after it was announced
                assert all((g.capture_ns[n] >= t_pub - 2_000_000).all() for n in ("left", "right"))
                assert np.all(np.diff(g.seqs["left"]) > 0)
            # a sensor that does not deliver: name it and say what arrived
            with pytest.raises(GatherError, match="timed out") as info:
                fusion.gather(k=5, timeout=0.5, epoch=999)
            assert set(info.value.missing) == {"left", "right"}
            assert info.value.arrived == {"left": 0, "right": 0}
            # a sensor that dies: liveliness says so and the gather refuses
            procs[1].kill()
            procs[1].wait(5)
            t0 = time.monotonic()
            while fusion.alive["right"] is not False and time.monotonic() - t0 < 5:
                time.sleep(0.01)
            assert fusion.alive["right"] is False
            assert time.monotonic() - t0 < 1.0  # noticed within 1 s
            fusion.publish_epoch()
            with pytest.raises(SensorLostError, match="'right' is gone"):
                fusion.gather(k=3, timeout=2.0)
        finally:
            for p in procs:
                p.kill()
            fusion.close()
    assert fusion.bad == {"left": 0, "right": 0}
