"""The hub daemon killed during a run and started again (issue #8): it reattaches by itself.

The rig of tests/hub/test_daemon.py (its ``hub`` fixture: the twin and the M2's edge agent as
processes, ``python -m inhand.hub.cli run`` as the daemon process, this process a Zenoh client): a
collect job is running when the daemon is SIGKILLed (no shutdown code runs: no exit policy, no
undeclare, the serial port closed only by the kernel). A new daemon process on the same
config, port and data root, with no manual step in between, must see its sensors live again,
open the servo bus again and run a job that moves the hand and reads the sensors.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from inhand.common import keys
from inhand.hub.client import wait_for
from inhand.hub.dataset import PARTIAL_SUFFIX, load_dataset
from tests.hub.test_daemon import RIG, Hub, hub  # noqa: F401  (the rig fixture, reused)

pytestmark = [pytest.mark.system, pytest.mark.timeout(60)]


def hub_tokens(h: Hub) -> list[str]:
    return [str(r.ok.key_expr) for r in h.session.liveliness().get(keys.hub_token(RIG), timeout=2)
            if r.ok is not None]


def test_a_daemon_killed_mid_job_and_restarted_reattaches_to_sensors_and_bus(hub: Hub) -> None:  # noqa: F811
    first = hub.proc
    assert first is not None and hub_tokens(hub) == [keys.hub_token(RIG)]
    (c,) = hub.ask(kind="collect", out="run-a", sets=1, frames=2)
    assert c.state == "queued", c.message
    hub.wait_state(lambda s: s.job == c.job_id and s.state == "collecting" and s.progress > 0.1, 40)

    t_kill = time.monotonic()
    first.kill()
    assert first.wait(10) < 0
    t_end = time.monotonic() + 5
    while hub_tokens(hub) and time.monotonic() < t_end:
        time.sleep(0.05)
    assert not hub_tokens(hub), "the killed daemon's liveliness token is still there"
    print(f"killed daemon's token gone after {time.monotonic() - t_kill:.2f} s")
    out = hub.root / "run-a"
    # killed mid-set: nothing under a set's name, at most a hidden leftover
    assert not list(out.glob("set_*.npz"))
    assert all(p.name.startswith(".") and p.name.endswith(PARTIAL_SUFFIX) for p in out.iterdir())

    # a new daemon, started exactly like the first (what systemd's Restart=on-failure does)
    t_start = time.monotonic()
    n_states = len(hub.states)
    hub.start_daemon()  # returns once it publishes "idle" with every sensor "ok"
    print(f"restarted daemon idle with its sensors live after {time.monotonic() - t_start:.1f} s")
    assert hub.proc is not first and hub.proc is not None and hub.proc.poll() is None
    assert hub_tokens(hub) == [keys.hub_token(RIG)]
    with hub.lock:
        fresh = hub.states[n_states:]
    assert fresh and fresh[-1].sensors == {"thumb": "ok"} and fresh[-1].state == "idle"
    assert fresh[-1].epoch == 0  # a new process: its own epochs, and the agent follows them

    # the bus and the sensors work: the interrupted collect resumes and the hand really moves
    (again,) = hub.ask(kind="collect", out="run-a", sets=1, frames=2, resume=True)
    assert again.state == "queued", again.message
    done = wait_for(hub.session, RIG, again.job_id, timeout=60)
    assert done.state == "done", done.message + hub.tail()
    sets = [f for f in done.files if not f.startswith("recordings/")]
    assert sets == ["run-a/set_01.npz"], done.files  # and the job's recording (docs/recording.md)
    assert [f for f in done.files if f.endswith(".mcap")], done.files
    ds = load_dataset(out / "set_01.npz")
    assert ds.n_classes == 40 and ds.frames_per_move == 2 and ds.true_pose is not None
    assert np.corrcoef(ds.truth(), ds.classes)[0, 1] > 0.9  # the emulated servos rolled the object
    assert not list(out.glob(f"*{PARTIAL_SUFFIX}"))
    assert hub.log is not None
    text = hub.log.read_text(errors="replace")
    assert "Traceback" not in text and "ERROR" not in text, hub.tail()
    assert hub.stop_daemon() == 0, hub.tail()
