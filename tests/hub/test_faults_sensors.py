"""Sensor faults (issue #8): a frozen edge agent, and one killed during manipulation.

- A frozen agent (SIGSTOP: its socket stays open, as with a pulled cable) is only noticed when
  its Zenoh link lease expires: the hub and the agent run with the shipped deploy/zenoh
  configs and the detection time is measured against the lease they configure. After SIGCONT
  the agent reconnects by itself and the hub sees it again.
- An agent SIGKILLed during online manipulation on the twin (real twin process, real edge
  agent process, real servos on the emulated bus): the hub notices within 1 s, holds the hand
  (no move starts until the sensor is back), names the sensor, and then resumes the same move
  or aborts, as ``[manipulate] on_sensor_lost`` says, when a new agent process comes up.

The manipulation here uses the papers' method fitted on random deflections of the rig's pin
count: these tests measure what happens around the fault, not localisation accuracy.
"""

from __future__ import annotations

import dataclasses
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import pytest

from inhand.common.config import ZenohSection
from inhand.common.session import make_config, open_session
from inhand.edge.calibrate import write_reference_file
from inhand.hub.config import HubConfig, load_hub_config, load_rig_gripper
from inhand.hub.fusion import SensorFusion, SensorLostError
from inhand.hub.gripper import make_gripper
from inhand.hub.gripper.driver import ServoGripper
from inhand.hub.manipulation.loop import FilterConfig, manipulate
from inhand.hub.manipulation.online import RigEnvironment
from inhand.hub.perception.improved import LocationMethod, make_method
from inhand.hub.rig import Rig, attach_sensors
from inhand.twin.rig import TwinRig
from tests.conftest import free_loopback_port

REPO = Path(__file__).resolve().parents[2]
M2 = REPO / "deploy" / "rigs" / "m2"
ZENOH = REPO / "deploy" / "zenoh"

pytestmark = [pytest.mark.system, pytest.mark.timeout(60)]


def shipped_lease_s(name: str) -> float:
    """``transport.link.tx.lease`` of a shipped json5 config, in s."""
    m = re.search(r"lease:\s*(\d+)", (ZENOH / name).read_text())
    assert m, f"no lease in deploy/zenoh/{name}"
    return int(m.group(1)) / 1000.0


def wait_until(cond, timeout: float, every: float = 0.005) -> float | None:  # type: ignore[no-untyped-def]
    """Poll ``cond()`` until true; the monotonic time it became true, or None after ``timeout``."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if cond():
            return time.monotonic()
        time.sleep(every)
    return None


# ----------------------------------------------------------------------------- frozen agent
def test_a_frozen_agent_is_noticed_within_the_shipped_lease_and_seen_again_after_sigcont(
        tmp_path: Path) -> None:
    hub_lease, edge_lease = shipped_lease_s("hub-router.json5"), shipped_lease_s("edge-client.json5")
    assert hub_lease == edge_lease == 2.0  # the figure; the assertions below use the files
    port = free_loopback_port()
    conf = make_config(ZenohSection(config_file=str(ZENOH / "hub-router.json5"),
                                    listen=(f"tcp/127.0.0.1:{port}",)), env={})
    with open_session(conf) as session:
        fusion = SensorFusion(session, "fz", ["frozen"])
        log = (tmp_path / "fake.log").open("wb")
        edge = subprocess.Popen(
            [sys.executable, "-m", "inhand.edge.cli", "--log-level", "WARNING", "fake", "--rig", "fz",
             "--sensor", "frozen", "--pins", "64", "--rate", "50", "--duration", "60",
             "--zenoh-config", str(ZENOH / "edge-client.json5"), "--connect", f"tcp/127.0.0.1:{port}"],
            cwd=REPO, env={"PATH": "/usr/bin:/bin", "ZENOH_CONFIG": ""}, stdout=log, stderr=subprocess.STDOUT)
        try:
            fusion.wait_alive(timeout=20.0)
            assert wait_until(lambda: fusion.received["frozen"] > 20, 10.0)

            t_stop = time.monotonic()
            edge.send_signal(signal.SIGSTOP)
            assert wait_until(lambda: fusion.alive["frozen"] is False, edge_lease + 3.0), \
                "a frozen agent was not noticed"
            detected = fusion.lost_at["frozen"] - t_stop
            print(f"frozen agent noticed after {detected:.2f} s (lease {edge_lease:.1f} s)")
            # noticed by the lease, not earlier (its socket is open) and not much later
            assert 0.3 * edge_lease < detected <= edge_lease + 1.0

            got = fusion.received["frozen"]
            edge.send_signal(signal.SIGCONT)
            t_cont = time.monotonic()
            back = wait_until(lambda: fusion.alive["frozen"] is True, 20.0)
            assert back is not None, "the agent was not seen again after SIGCONT"
            print(f"seen again {back - t_cont:.2f} s after SIGCONT")
            assert wait_until(lambda: fusion.received["frozen"] > got + 20, 10.0), "no frames after SIGCONT"
            fusion.publish_epoch()
            g = fusion.gather(k=3, timeout=5.0)
            assert g.pins["frozen"].shape == (3, 64, 2)
        finally:
            if edge.poll() is None:
                edge.send_signal(signal.SIGCONT)
                edge.kill()
            edge.wait(10)
            log.close()
            fusion.close()


# ----------------------------------------------------------------------------- killed agent
@dataclass
class Manip:
    """The twin rig, the hub's session, gripper and sensors, and how to (re)start the agent."""

    rig: TwinRig
    cfg: HubConfig
    ctx: Rig
    gripper: ServoGripper
    method: LocationMethod
    edge_toml: Path  # the agent's config with the rest pins taken at the start, as on a rig
    logdir: Path
    edge: subprocess.Popen[bytes] | None = None
    restarts: list[subprocess.Popen[bytes]] = field(default_factory=list)

    def start_agent(self) -> subprocess.Popen[bytes]:
        log = (self.logdir / f"edge-restart-{len(self.restarts) + 1}.log").open("wb")
        p = subprocess.Popen([sys.executable, "-m", "inhand.edge.cli", "run", "--config", str(self.edge_toml),
                              "--mode", "client", "--connect", self.rig.endpoint],
                             cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                             env={"PATH": "/usr/bin:/bin", "ZENOH_CONFIG": "", "PYTHONUNBUFFERED": "1"})
        log.close()
        self.restarts.append(p)
        self.edge = p
        return p

    def kill_agent(self) -> float:
        assert self.edge is not None and self.edge.poll() is None
        t = time.monotonic()
        self.edge.kill()
        self.edge.wait(10)
        return t


@pytest.fixture(scope="module")
def manip(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Manip]:
    tmp = tmp_path_factory.mktemp("faults-sensors")
    cfg = load_hub_config(M2 / "hub.toml")
    cfg = dataclasses.replace(cfg, collect=dataclasses.replace(cfg.collect, frames_per_class=2))
    with TwinRig(M2 / "twin.toml", [M2 / "edge-thumb.toml"], tmp / "logs") as rig:
        gcfg = rig.gripper_config(load_rig_gripper(cfg))
        with open_session(rig.zenoh_config()) as session, make_gripper(gcfg) as gripper:
            ctx = attach_sensors(cfg, session, gripper)
            try:
                # a restarted agent must not take its rest pins with the object pressing on it:
                # like a real rig it reads them from a file (those the first agent took at start)
                ref = ctx.fusion.fetch_references(timeout=10.0)["thumb"]
                write_reference_file(tmp / "thumb-ref.json", ref)
                text = (M2 / "edge-thumb.toml").read_text()
                assert 'reference_file = ""' in text
                edge_toml = tmp / "edge-thumb.toml"
                edge_toml.write_text(text.replace('reference_file = ""',
                                                  f'reference_file = "{tmp / "thumb-ref.json"}"'))
                rng = np.random.default_rng(8)
                n_feat = 2 * ctx.reference.shape[0]
                classes = np.repeat(np.arange(40), 4)
                X = rng.normal(0.0, 1.0, (classes.size, n_feat)) + 0.05 * classes[:, None]
                method = make_method("paper").fit(X, classes, 40, class_values=cfg.class_values(40))
                gripper.grasp()
                first = next(p for name, p, _ in rig.procs if name.startswith("edge-"))
                yield Manip(rig, cfg, ctx, gripper, method, edge_toml, tmp / "logs", edge=first)
            finally:
                ctx.fusion.close()
                if ctx.truth is not None:
                    ctx.truth.close()


@pytest.fixture
def agents(manip: Manip) -> Iterator[Manip]:
    """Every agent process a test started is stopped after it (the fixture's first one by TwinRig)."""
    yield manip
    for p in manip.restarts:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


class RecordingEnvironment(RigEnvironment):
    """The real rig environment; records when each move starts (monotonic s)."""

    def __init__(self, *args, **kwargs) -> None:  # type: ignore[no-untyped-def]
        super().__init__(*args, **kwargs)
        self.move_times: list[float] = []

    def move(self, steps: int) -> None:
        self.move_times.append(time.monotonic())
        super().move(steps)


def with_policy(m: Manip, policy: Literal["abort", "resume"], timeout_s: float = 30.0) -> Rig:
    cfg = dataclasses.replace(m.cfg, manipulate=dataclasses.replace(
        m.cfg.manipulate, on_sensor_lost=policy, sensor_return_timeout_s=timeout_s))
    return dataclasses.replace(m.ctx, cfg=cfg, references=dict(m.ctx.references))


def targets(n: int) -> np.ndarray:
    """A short back-and-forth around the middle (label units)."""
    return np.array([9.0, 9.5, 10.0, 10.5, 10.0, 9.5, 9.0, 9.5, 10.0, 10.5][:n])


def run_with_kill(m: Manip, ctx: Rig, kill_before_move: int, moves: int, *,
                  restart_after_s: float | None):  # type: ignore[no-untyped-def]
    """Manipulate; SIGKILL the agent just before move ``kill_before_move``; start a new agent
    ``restart_after_s`` after the hub noticed (None: never). Returns env, run or error, and times."""
    env = RecordingEnvironment(ctx, 2)
    times: dict[str, float] = {}
    pose: dict[str, float] = {}

    def on_move(t: int, *_: object) -> None:
        if t == kill_before_move:
            times["kill"] = m.kill_agent()

    def restarter() -> None:
        if wait_until(lambda: m.ctx.fusion.alive["thumb"] is False, 20.0) is None:
            return
        times["noticed"] = m.ctx.fusion.lost_at["thumb"]  # when the liveliness DELETE arrived
        if wait_until(lambda: bool(env.outages), 20.0) is None:  # the loop has held the hand
            return
        w = ctx.truth.latest() if ctx.truth is not None else None
        if w is not None:
            pose["lost"] = w.pose
        if restart_after_s is None:
            return
        time.sleep(restart_after_s)  # the hand must stay put meanwhile
        w = ctx.truth.latest() if ctx.truth is not None else None
        if w is not None:
            pose["before_restart"] = w.pose
        times["restart"] = time.monotonic()
        m.start_agent()

    th = threading.Thread(target=restarter, daemon=True)
    th.start()
    result: object
    try:
        result = manipulate(env, m.method, targets(moves), m.cfg.class_values(40), FilterConfig(max_step=2),
                            units="mm", on_move=on_move)
    except SensorLostError as exc:
        result = exc
    th.join(30)
    return env, result, times, pose


def test_killed_agent_with_resume_holds_then_continues_the_same_move_when_it_returns(
        agents: Manip) -> None:
    m = agents
    ctx = with_policy(m, "resume")
    env, run, times, pose = run_with_kill(m, ctx, kill_before_move=2, moves=6, restart_after_s=1.5)
    assert not isinstance(run, Exception), run
    assert run.targets.size == 6 and len(env.move_times) == 6  # type: ignore[attr-defined]
    (out,) = env.outages
    assert out.sensor == "thumb" and out.move == 3 and out.back_s is not None
    lost_at = out.lost_s
    detect = times["noticed"] - times["kill"]
    print(f"killed agent: liveliness lost {detect * 1e3:.1f} ms after SIGKILL, the loop held "
          f"{lost_at - times['kill']:.2f} s after it (it finished the move under way); back after "
          f"{out.back_s - out.lost_s:.2f} s")
    assert detect < 1.0
    assert "thumb" not in m.ctx.fusion.lost_at  # alive again: cleared when the token returned
    # held: no move started between the loss and the sensor's return (and the restart came later)
    assert not [t for t in env.move_times if lost_at <= t <= out.back_s]
    assert times["restart"] < out.back_s
    # the twin's true pose of the object did not change while the hand was held
    assert abs(pose["before_restart"] - pose["lost"]) < 0.05, pose
    assert m.ctx.fusion.alive["thumb"] is True


def test_killed_agent_with_abort_holds_names_the_sensor_and_the_rig_recovers_when_it_returns(
        agents: Manip) -> None:
    m = agents
    if m.edge is None or m.edge.poll() is not None:
        m.start_agent()
        assert wait_until(lambda: m.ctx.fusion.alive["thumb"] is True, 30.0)
    ctx = with_policy(m, "abort")
    env, err, times, _pose = run_with_kill(m, ctx, kill_before_move=1, moves=5, restart_after_s=None)
    assert isinstance(err, SensorLostError), err
    assert err.sensor == "thumb"
    text = str(err)
    assert "sensor 'thumb' is gone" in text and "aborted before move 3" in text and "the hand is held" in text
    (out,) = env.outages
    assert out.back_s is None and times["noticed"] - times["kill"] < 1.0
    assert len(env.move_times) == 2 and max(env.move_times) < out.lost_s  # nothing after the loss
    held = m.gripper.state()
    assert held.grasped and held.class_position is not None
    # the sensor returns: the hub sees it, the hand has not moved, and a new run starts cleanly
    m.start_agent()
    assert wait_until(lambda: m.ctx.fusion.alive["thumb"] is True, 30.0), "restarted agent not seen"
    assert m.gripper.state().class_position == held.class_position
    again = RigEnvironment(with_policy(m, "abort"), 2)
    run = manipulate(again, m.method, targets(2), m.cfg.class_values(40), FilterConfig(max_step=2), units="mm")
    assert run.targets.size == 2 and not again.outages


def test_resume_gives_up_after_the_configured_timeout_naming_the_sensor(agents: Manip) -> None:
    m = agents
    if m.edge is None or m.edge.poll() is not None:
        m.start_agent()
        assert wait_until(lambda: m.ctx.fusion.alive["thumb"] is True, 30.0)
    ctx = with_policy(m, "resume", timeout_s=1.0)
    env, err, times, _pose = run_with_kill(m, ctx, kill_before_move=0, moves=3, restart_after_s=None)
    assert isinstance(err, SensorLostError) and err.sensor == "thumb"
    assert "did not return within 1.0 s" in str(err) and "the hand is held" in str(err)
    (out,) = env.outages
    assert out.back_s is None
    assert len(env.move_times) == 1 and env.move_times[0] < out.lost_s
