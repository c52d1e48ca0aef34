"""The hub daemon on the twin: jobs over Zenoh, progress, refusals, sensor loss, SIGTERM.

Everything here is the real software: the twin (emulated servo bus + world) and the M2's edge
agent run as separate processes (:class:`inhand.twin.TwinRig`), the daemon is ``python -m inhand.hub.cli
run`` in its own process driving the emulated servos through dynamixel-sdk, and this process
is a client on real Zenoh over 127.0.0.1.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from inhand.common import keys, wire
from inhand.common.config import ZenohSection
from inhand.common.session import make_config, open_session
from inhand.hub.client import request, request_raw, wait_for
from inhand.hub.dataset import load_dataset
from inhand.hub.recording.replay import read_recording, replay
from inhand.twin.rig import TwinRig
from tests.conftest import m2_twin_hub_config

REPO = Path(__file__).resolve().parents[2]
M2 = REPO / "deploy" / "rigs" / "m2"
RIG = "m2"

pytestmark = [pytest.mark.system, pytest.mark.timeout(60)]


@dataclass
class Hub:
    """The rig, the daemon process and what this client saw on its state and status keys."""

    rig: TwinRig
    session: zenoh.Session
    hub_toml: Path
    root: Path
    logdir: Path
    proc: subprocess.Popen[bytes] | None = None
    log: Path | None = None
    states: list[wire.HubState] = field(default_factory=list)
    statuses: list[wire.JobStatus] = field(default_factory=list)
    servos: list[wire.ServoStates] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    started: int = 0

    def start_daemon(self) -> None:
        self.started += 1
        self.log = self.logdir / f"daemon-{self.started}.log"
        with self.log.open("wb") as f:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "inhand.hub.cli", "run", "--config", str(self.hub_toml),
                 "--port", self.rig.port, "--connect", self.rig.endpoint, "--mode", "client",
                 "--data-root", str(self.root), "--frames-per-class", "2", "--state-hz", "5"],
                cwd=REPO, stdout=f, stderr=subprocess.STDOUT,
                env={"PATH": "/usr/bin:/bin", "ZENOH_CONFIG": "", "PYTHONUNBUFFERED": "1"})
        self.wait_state(lambda s: s.sensors == {"thumb": "ok"} and s.state == "idle", 40,
                        since=len(self.states))

    def tail(self) -> str:
        return "\n" + "\n".join(self.log.read_text(errors="replace").splitlines()[-25:]) if self.log else ""

    def wait_state(self, pred: Callable[[wire.HubState], bool], timeout: float,
                   since: int = 0) -> wire.HubState:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            with self.lock:
                hit = next((s for s in self.states[since:] if pred(s)), None)
            if hit is not None:
                return hit
            assert self.proc is None or self.proc.poll() is None, "daemon died" + self.tail()
            time.sleep(0.05)
        raise AssertionError(f"no matching HubState within {timeout} s; last: "
                             f"{self.states[-1] if self.states else None}" + self.tail())

    def ask(self, **kw: object) -> list[wire.JobStatus]:
        return request(self.session, wire.JobRequest(rig=RIG, client="test", **kw))  # type: ignore[arg-type]

    def job_statuses(self, job_id: str) -> list[wire.JobStatus]:
        with self.lock:
            return [s for s in self.statuses if s.job_id == job_id]

    def stop_daemon(self, timeout: float = 20.0) -> int:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise AssertionError(f"the daemon did not stop within {timeout} s" + self.tail()) from None


@pytest.fixture(scope="module")
def hub(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Hub]:
    tmp = tmp_path_factory.mktemp("daemon")
    hub_toml = m2_twin_hub_config(tmp)
    root = tmp / "data"
    root.mkdir()
    with TwinRig(M2 / "twin.toml", [M2 / "edge-thumb.toml"], tmp / "logs") as rig:
        conf = make_config(ZenohSection(mode="client", connect=(rig.endpoint,)), env={})
        with open_session(conf) as session:
            h = Hub(rig, session, hub_toml, root, tmp / "logs")

            def on_state(sample: zenoh.Sample) -> None:
                msg = wire.decode(sample.payload.to_bytes(), wire.HubState)
                with h.lock:
                    h.states.append(msg)

            def on_status(sample: zenoh.Sample) -> None:
                msg = wire.decode(sample.payload.to_bytes(), wire.JobStatus)
                with h.lock:
                    h.statuses.append(msg)

            def on_servos(sample: zenoh.Sample) -> None:
                msg = wire.decode(sample.payload.to_bytes(), wire.ServoStates)
                with h.lock:
                    h.servos.append(msg)

            subs = [session.declare_subscriber(keys.hub_state(RIG), on_state),
                    session.declare_subscriber(keys.hub_job_status(RIG), on_status),
                    session.declare_subscriber(keys.hub_servos(RIG), on_servos)]
            try:
                h.start_daemon()
                yield h
            finally:
                for s in subs:
                    s.undeclare()
                if h.proc is not None and h.proc.poll() is None:
                    h.proc.kill()
                    h.proc.wait()


def test_daemon_announces_itself_and_its_sensors(hub: Hub) -> None:
    tokens = [str(r.ok.key_expr) for r in hub.session.liveliness().get(keys.hub_token(RIG), timeout=5)
              if r.ok is not None]
    assert tokens == [keys.hub_token(RIG)]
    st = hub.wait_state(lambda s: s.state == "idle", 5)
    assert st.rig == RIG and st.units == "mm" and st.sensors == {"thumb": "ok"} and st.job == ""
    (reply,) = hub.ask(kind="status")
    assert reply.state == "idle" and reply.message == "no jobs yet"


def test_daemon_publishes_its_servos_read_from_the_bus_while_idle(hub: Hub) -> None:
    t_end = time.monotonic() + 10
    while time.monotonic() < t_end:
        with hub.lock:
            fresh = [s for s in hub.servos if s.fresh]
        if len(fresh) >= 2:
            break
        time.sleep(0.1)
    assert len(fresh) >= 2, hub.servos[-3:]
    last = fresh[-1]
    assert last.rig == RIG and last.hand == "m2" and last.roles == ("antagonist", "agonist")
    assert last.ok.tolist() == [1, 1] and last.errors == ("", "")
    assert all(0 < p < 4096 for p in last.position) and all(0.0 <= n <= 1.0 for n in last.norm)
    assert fresh[-1].time_ns > fresh[-2].time_ns


def _req(**kw: object) -> bytes:
    """A request with any field values, valid or not (built as msgpack, not as a JobRequest,
    which would refuse bad values on this side already)."""
    body = msgpack.unpackb(wire.encode(wire.JobRequest(rig=RIG, kind="status", client="test")))
    body.update({k: list(v) if isinstance(v, tuple) else v for k, v in kw.items()})
    return msgpack.packb(body, use_bin_type=True)


def test_bad_requests_are_refused_with_reasons_counted_and_serving_goes_on(hub: Hub) -> None:
    (hub.root / "escape").symlink_to("/etc")
    cases = [
        (None, "empty request"),
        (b"\xc1 not msgpack", "malformed request: not a valid msgpack"),
        (b"\x00" * (wire.MAX_REQUEST + 1), f"exceeds the limit of {wire.MAX_REQUEST} bytes"),
        (_req(kind="explode"),
         "'explode' is not one of collect, validate, manipulate, grasp, release, regrasp, status, cancel"),
        (wire.encode(wire.Epoch(rig=RIG, epoch=1, time_ns=1)), "expected a 'job_request' message, got 'epoch'"),
        (_req(kind="collect", out="x" * 65), "exceeds 64"),
        (_req(kind="collect", out="../x"), "out '../x' is not a valid name"),
        (_req(kind="collect", out="/etc"), "out '/etc' is not a valid name"),
        (_req(kind="collect", out=".."), "out '..' is not a valid name"),
        (_req(kind="collect", out="escape"), "link out of the data root"),
        (_req(kind="collect", train=("a",)), "does not take train"),
        (_req(kind="validate", train=("../x",), test=("t",)), "train '../x' is not a valid name"),
        (_req(kind="validate", train=("nothing",), test=("t",)), "train 'nothing': no set_NN.npz files"),
        (_req(kind="manipulate", train=("nothing",), method="rm -rf /"), "train 'nothing'"),
        (_req(kind="status", job_id="nope"), "no job 'nope'"),
        (_req(kind="cancel"), "no job is running"),
        (_req(rig="gr2"), "this hub serves rig 'm2', not 'gr2'"),
    ]
    before = hub.ask(kind="status")[0].refused
    for payload, needle in cases:
        replies = request_raw(hub.session, RIG, payload)
        assert len(replies) == 1, (payload, replies)
        assert replies[0].state == "refused", (payload, replies[0])
        assert needle in replies[0].message, (needle, replies[0].message)
    # a method name is looked up in the registry only; the method is checked after the sets
    (hub.root / "fake").mkdir()
    (hub.root / "fake" / "set_01.npz").write_bytes(b"not a dataset")
    (bad_method,) = hub.ask(kind="validate", train=("fake",), test=("fake",), method="rm -rf /")
    assert bad_method.state == "refused" and "unknown method 'rm -rf /'; known: paper" in bad_method.message
    after = hub.ask(kind="status")[0]
    assert after.refused - before == len(cases) + 1
    assert after.requests >= after.refused
    assert hub.proc is not None and hub.proc.poll() is None
    assert not (hub.root / "x").exists() and not (hub.root.parent / "x").exists()


def test_collect_job_reports_progress_from_0_to_1_and_writes_a_set_that_verifies(hub: Hub) -> None:
    n_states = len(hub.states)
    (accepted,) = hub.ask(kind="collect", out="train-a", sets=1)
    assert accepted.state == "queued" and accepted.kind == "collect" and accepted.out == "train-a"
    job = accepted.job_id
    last = wait_for(hub.session, RIG, job, timeout=50)
    assert last.state == "done", last.message + hub.tail()
    assert last.progress == 1.0 and last.done == last.total == 40
    # the set, and the job's recording in the data root's recordings/ (docs/recording.md)
    assert last.files[0] == "train-a/set_01.npz" and len(last.files) == 2, last.files
    assert last.files[1].startswith("recordings/") and last.files[1].endswith(f"-{job}-collect.mcap")
    rec = read_recording(hub.root / last.files[1])
    assert rec.complete and rec.counts["/thumb/pins"] == 80 and rec.counts["/joint_states"] >= 1
    time.sleep(0.3)  # the final publication may trail the status reply by a few ms
    seen = hub.job_statuses(job)
    progress = [s.progress for s in seen]
    assert progress[0] == 0.0 and progress[-1] == 1.0
    assert progress == sorted(progress) and len(set(progress)) > 10
    assert [s.state for s in seen][-1] == "done" and "running" in {s.state for s in seen}
    with hub.lock:
        states = [s for s in hub.states[n_states:] if s.job == job]
    assert any(s.state == "collecting" and 0.0 < s.progress < 1.0 for s in states)
    assert states[-1].progress == 1.0 and states[-1].state == "idle"
    assert [s.epoch for s in states] == sorted(s.epoch for s in states) and states[-1].epoch >= 40
    # while the job drove the hand the daemon left the bus alone and sent what the driver read in
    # its moves: many readings inside the job's span, the positions moving
    with hub.lock:
        during = [s for s in hub.servos if s.fresh and seen[0].time_ns < s.time_ns < seen[-1].time_ns]
    assert len({s.time_ns for s in during}) > 10, [(s.fresh, s.time_ns) for s in hub.servos[-5:]]
    assert len({tuple(s.position.tolist()) for s in during}) > 5
    assert all(s.roles == ("antagonist", "agonist") and s.ok.tolist() == [1, 1] for s in during)

    ds = load_dataset(hub.root / "train-a" / "set_01.npz")
    assert ds.n_classes == 40 and ds.frames_per_move == 2 and ds.n_frames == 80
    assert ds.sensor_names == ("thumb",) and ds.true_pose is not None
    # the twin's true pose follows the classes: the hand really rolled the object
    assert np.corrcoef(ds.truth(), ds.classes)[0, 1] > 0.9

    (again,) = hub.ask(kind="collect", out="train-a", sets=1)
    assert again.state == "refused" and "already holds set_01.npz" in again.message

    cli = subprocess.run(
        [sys.executable, "-m", "inhand.hub.cli", "job", "status", job, "--rig", RIG, "--mode", "client",
         "--connect", hub.rig.endpoint, "--json"],
        cwd=REPO, capture_output=True, text=True, timeout=30)
    assert cli.returncode == 0, cli.stderr
    shown = json.loads(cli.stdout.strip().splitlines()[-1])
    assert shown["job_id"] == job and shown["state"] == "done" and shown["files"] == list(last.files)


def test_validate_and_manipulate_jobs_use_the_data_root_and_publish_the_belief(hub: Hub) -> None:
    (v,) = hub.ask(kind="validate", train=("train-a",), test=("train-a",), method="paper", iterations=50)
    assert v.state == "queued", v.message
    done = wait_for(hub.session, RIG, v.job_id, timeout=30)
    assert done.state == "done", done.message
    report = json.loads((hub.root / done.files[0]).read_text())
    assert report["method"] == "paper" and report["iterations"] == 50 and len(report["per_class"]) == 40

    n_states = len(hub.states)
    (m,) = hub.ask(kind="manipulate", train=("train-a",), moves=3, out="manip-a")
    assert m.state == "queued", m.message
    done = wait_for(hub.session, RIG, m.job_id, timeout=40)
    assert done.state == "done", done.message + hub.tail()
    assert done.done == done.total == 3
    result = json.loads((hub.root / "manip-a" / "results.json").read_text())
    assert result["moves"] == 3 and len(result["estimates"]) == 3 and result["method"] == "paper"
    (recording,) = [f for f in done.files if f.endswith("-manipulate.mcap")]
    replayed = replay(read_recording(hub.root / recording))
    assert replayed.same and replayed.replayed.tolist() == pytest.approx(result["estimates"], abs=1e-4)
    belief = hub.wait_state(lambda s: s.job == m.job_id and s.posterior.size == 40, 5, since=n_states)
    assert belief.estimate is not None and belief.target is not None
    assert abs(float(belief.posterior.sum()) - 1.0) < 1e-3


def test_the_command_line_and_the_daemon_manipulate_alike(hub: Hub, tmp_path: Path) -> None:
    """One task behind both front ends: the same training set and moves through ``inhand-hub
    manipulate`` and through a daemon job give the same results.json fields and the same
    deterministic figures (targets, moves, outages)."""
    daemon = json.loads((hub.root / "manip-a" / "results.json").read_text())  # the job above
    assert hub.stop_daemon() == 0, hub.tail()  # one owner of the servo port at a time
    try:
        cli = subprocess.run(
            [sys.executable, "-m", "inhand.hub.cli", "manipulate", "--config", str(hub.hub_toml),
             "--train", str(hub.root / "train-a" / "set_01.npz"), "--method", "paper", "--moves", "3",
             "--out", str(tmp_path), "--port", hub.rig.port, "--connect", hub.rig.endpoint, "--mode", "client"],
            cwd=REPO, capture_output=True, text=True, timeout=120,
            env={"PATH": "/usr/bin:/bin", "ZENOH_CONFIG": "", "PYTHONUNBUFFERED": "1"})
        assert cli.returncode == 0, cli.stdout + cli.stderr
    finally:
        hub.start_daemon()
    alone = json.loads((tmp_path / "results.json").read_text())
    assert set(daemon) - {"job"} == set(alone)
    for key in ("hand", "object", "method", "training_sets", "units", "moves", "targets", "sensor_outages"):
        assert alone[key] == daemon[key], key
    assert alone["train"] == [str(hub.root / "train-a" / "set_01.npz")] and daemon["train"] == ["train-a/set_01.npz"]
    assert len(alone["estimates"]) == len(daemon["estimates"]) == 3
    # Both scored against the twin's truth. The errors themselves are not compared: the twin runs
    # in real time, and three moves on a loaded machine differed by up to 1.7 mm between runs.
    assert all(isinstance(r["mean_error"], float) and len(r["true"]) == 3 for r in (alone, daemon))
    # the command line recorded its run beside results.json (docs/recording.md); it replays alike
    assert replay(read_recording(tmp_path / "run.mcap")).same


def test_offline_the_command_line_and_the_daemon_give_the_same_figures(hub: Hub, tmp_path: Path) -> None:
    """The papers' virtual environment through both front ends: with the same sets, method and
    seed, the same results.json, figure for figure."""
    (m,) = hub.ask(kind="manipulate", train=("train-a",), test=("train-a",), method="paper", moves=25,
                   out="offline-a")
    assert m.state == "queued", m.message
    last = wait_for(hub.session, RIG, m.job_id, timeout=60)
    assert last.state == "done" and "25 offline moves" in last.message, last.message
    daemon = json.loads((hub.root / "offline-a" / "results.json").read_text())
    sets = str(hub.root / "train-a" / "set_01.npz")
    cli = subprocess.run(
        [sys.executable, "-m", "inhand.hub.cli", "manipulate", "--offline", "--config", str(hub.hub_toml),
         "--train", sets, "--test", sets, "--method", "paper", "--moves", "25", "--frames", "2",
         "--out", str(tmp_path)],
        cwd=REPO, capture_output=True, text=True, timeout=120, env={"PATH": "/usr/bin:/bin", "PYTHONUNBUFFERED": "1"})
    assert cli.returncode == 0, cli.stdout + cli.stderr
    assert "25 offline moves, mean error" in cli.stdout and (tmp_path / "trajectory.png").stat().st_size > 1000
    alone = json.loads((tmp_path / "results.json").read_text())
    assert set(daemon) - {"job"} == set(alone) and alone["mode"] == daemon["mode"] == "offline"
    for key in set(alone) - {"train", "test"}:
        assert alone[key] == daemon[key], key
    assert daemon["train"] == daemon["test"] == ["train-a/set_01.npz"] and alone["test"] == [sets]
    assert isinstance(alone["mean_error"], float) and len(alone["estimates"]) == 25


def test_release_grasp_and_regrasp_jobs_change_the_grasp_without_stopping_the_daemon(hub: Hub) -> None:
    n_states = len(hub.states)
    for kind, holds in (("release", False), ("grasp", True), ("regrasp", True)):
        (j,) = hub.ask(kind=kind)
        assert j.state == "queued" and j.kind == kind, j.message
        last = wait_for(hub.session, RIG, j.job_id, timeout=60)
        assert last.state == "done" and last.done == last.total == 1, last.message + hub.tail()
        assert ("holds the object at class" in last.message) == holds, last.message
        assert ("the hand is open" in last.message) != holds, last.message
    seen = {s.state for s in hub.states[n_states:]}
    assert {"grasping", "releasing"} <= seen, seen
    (refused,) = hub.ask(kind="grasp", out="somewhere")
    assert refused.state == "refused" and "a grasp job takes no parameters" in refused.message, refused.message


def test_sigterm_during_a_job_stops_the_move_and_exits_0(hub: Hub) -> None:
    (c,) = hub.ask(kind="collect", out="interrupted", sets=1, frames=6)
    assert c.state == "queued", c.message
    hub.wait_state(lambda s: s.job == c.job_id and s.state == "collecting" and s.progress > 0.05, 30)
    t0 = time.monotonic()
    assert hub.stop_daemon(timeout=20) == 0, hub.tail()
    assert time.monotonic() - t0 < 20
    time.sleep(0.2)
    assert hub.states[-1].state == "stopped"
    final = hub.job_statuses(c.job_id)[-1]
    assert final.state == "cancelled" and 0 < final.done < 40
    assert not (hub.root / "interrupted" / "set_01.npz").exists()  # never a set that looks complete
    assert not [r for r in hub.session.liveliness().get(keys.hub_token(RIG), timeout=2) if r.ok is not None]
    assert hub.log is not None and "hub daemon exited cleanly" in hub.log.read_text()


def test_a_sensor_lost_during_a_job_fails_it_naming_the_sensor_and_holds_the_hand(hub: Hub) -> None:
    hub.start_daemon()  # a new daemon on the same data root and the same (held) hand
    (c,) = hub.ask(kind="collect", out="lost", sets=1, frames=6)
    assert c.state == "queued", c.message
    hub.wait_state(lambda s: s.job == c.job_id and s.state == "collecting" and s.progress > 0.05, 30)
    edge = next(p for name, p, _ in hub.rig.procs if name.startswith("edge-"))
    edge.send_signal(signal.SIGTERM)
    last = wait_for(hub.session, RIG, c.job_id, timeout=20)
    assert last.state == "failed"
    assert "sensor 'thumb' is gone" in last.message and "the hand is held" in last.message
    holding = hub.wait_state(lambda s: s.state == "holding", 5)
    assert holding.sensors == {"thumb": "lost"} and "thumb" in holding.message
    (refused,) = hub.ask(kind="collect", out="lost2", sets=1)
    assert refused.state == "refused" and "sensor(s) thumb offline" in refused.message
    assert edge.wait(timeout=10) == 0
    assert hub.stop_daemon() == 0, hub.tail()


def test_the_systemd_unit_runs_the_daemon_with_a_data_root_and_stops_it_with_sigterm() -> None:
    import shlex

    from inhand.common.cli import build_parser
    from inhand.hub.cli import COMMANDS

    kv: dict[str, list[str]] = {}
    for line in (REPO / "deploy/systemd/inhand-hub.service").read_text().splitlines():
        if "=" in line and not line.lstrip().startswith("#"):
            k, v = line.split("=", 1)
            kv.setdefault(k.strip(), []).append(v.strip())
    assert kv["KillSignal"] == ["SIGTERM"] and kv["Restart"] == ["on-failure"]
    assert kv["User"] == ["inhand"] and "dialout" in kv["SupplementaryGroups"][0]
    assert kv["ProtectSystem"] == ["strict"] and kv["DevicePolicy"] == ["closed"]
    assert 15 <= int(kv["TimeoutStopSec"][0]) <= 60  # above the daemon's own bound on stopping a job
    argv = shlex.split(kv["ExecStart"][0])
    assert argv[0] == "/opt/inhand/venv/bin/inhand-hub"
    args = build_parser("inhand-hub", "", COMMANDS, "run").parse_args(argv[1:])
    assert (args.command, args.config, args.data_root) == ("run", "/etc/inhand/hub.toml", "/var/lib/inhand/hub")
    assert "inhand/hub" in kv["StateDirectory"][0]


def test_the_daemon_moves_within_the_saved_calibration_not_the_configs_range(tmp_path: Path) -> None:
    """A calibration file whose agonist stops short of the object (narrower than the config's
    range): the daemon's grasp must stop at that limit and say so; with the config's range it
    would close on the object (the module's daemon does, above)."""
    import dataclasses as dc

    from inhand.hub.gripper.base import load_gripper_config
    from inhand.hub.gripper.calibration import Calibration, save_calibration

    hub_toml = m2_twin_hub_config(tmp_path)
    grip = tmp_path / "gripper.toml"
    cal_path = tmp_path / "narrow.calibration.toml"
    grip.write_text(grip.read_text().replace('calibration = ""', f'calibration = "{cal_path}"'))
    base = Calibration.from_config(load_gripper_config(grip))
    ago = base.servos["agonist"]
    save_calibration(base.with_servos({**base.servos, "agonist": dc.replace(ago, max_ticks=700)}), cal_path)
    root = tmp_path / "data"
    root.mkdir()
    with TwinRig(M2 / "twin.toml", [M2 / "edge-thumb.toml"], tmp_path / "logs") as rig:
        conf = make_config(ZenohSection(mode="client", connect=(rig.endpoint,)), env={})
        with open_session(conf) as session:
            h = Hub(rig, session, hub_toml, root, tmp_path / "logs")
            sub = session.declare_subscriber(keys.hub_state(RIG), lambda s: h.states.append(
                wire.decode(s.payload.to_bytes(), wire.HubState)))
            try:
                h.start_daemon()
                (j,) = h.ask(kind="grasp")
                last = wait_for(session, RIG, j.job_id, timeout=60)
                assert last.state == "failed" and "without meeting the object" in last.message, last.message
                assert h.stop_daemon() == 0, h.tail()
            finally:
                sub.undeclare()
                if h.proc is not None and h.proc.poll() is None:
                    h.proc.kill()
                    h.proc.wait()
    assert h.log is not None and f"calibration from {cal_path}" in h.log.read_text()
