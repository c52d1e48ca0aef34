"""The twin's world: configs load, steps give truth and contacts, publishing over real Zenoh."""

from __future__ import annotations

import csv
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from inhand.common import keys, wire
from inhand.common.errors import ConfigError
from inhand.common.session import loopback_config, open_session
from inhand.twin.config import load_twin_config
from inhand.twin.recorder import Recorder, read_recording, record_sequence
from inhand.twin.render import FrameRenderer
from inhand.twin.world import World, WorldPublisher

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast


REPO = Path(__file__).resolve().parents[2]
M2_TOML = REPO / "deploy" / "rigs" / "m2" / "twin.toml"
GR2_TOML = REPO / "deploy" / "rigs" / "gr2" / "twin.toml"


def test_example_configs_load_and_build_worlds() -> None:
    m2 = load_twin_config(M2_TOML)
    assert m2.rig.hand == "m2" and m2.object.diameter_mm == 25.0
    assert list(m2.sensors) == ["thumb"] and m2.sensors["thumb"].kind == "tacthumb"
    gr2 = load_twin_config(GR2_TOML)
    assert gr2.rig.hand == "gr2" and gr2.object.diameter_mm == 20.0
    assert gr2.sides == {"left": "left", "right": "right"}
    for cfg, pins in ((m2, {"thumb": 26}), (gr2, {"left": 127, "right": 127})):
        world = World.from_config(cfg)
        assert {n: len(p) for n, p in world.references().items()} == pins
        assert set(world.render) == set(pins)


def test_config_errors_name_the_file_and_key(tmp_path: Path) -> None:
    bad = tmp_path / "twin.toml"
    bad.write_text('[rig]\nname = "x"\nhand = "m2"\n[object]\ndiameter_mm = 99.0\n')
    with pytest.raises(ConfigError, match=r"twin.toml.*object.diameter_mm"):
        load_twin_config(bad)
    bad.write_text('[rig]\nname = "x"\nhand = "m2"\n[sensors.left]\nkind = "tactip"\n')
    with pytest.raises(ConfigError, match="tacthumb"):
        load_twin_config(bad)
    bad.write_text('[rig]\nname = "x"\nhand = "gr2"\n[sensors.a]\nkind = "tactip"\n')
    with pytest.raises(ConfigError, match="left"):
        load_twin_config(bad)
    bad.write_text('[rig]\nname = "x"\nhand = "gr2"\n[sensors.left.render]\npin_radius = -2.0\n')
    with pytest.raises(ConfigError, match="pin_radius"):
        load_twin_config(bad)


def test_step_gives_truth_and_contacts_and_records_them(tmp_path: Path) -> None:
    cfg = load_twin_config(GR2_TOML)
    truth_csv = tmp_path / "truth.csv"
    world = World(cfg.rig.name, World.from_config(cfg).plant, World.from_config(cfg).sensors,
                  truth_csv=truth_csv)
    with world:
        positions = world.plant.range_positions(40)
        for k in (0, 20, 39):
            state, contacts = world.step(positions[k], time_ns=1000 + k)
            assert state.hand == "gr2" and state.units == "deg" and state.in_contact
            assert set(contacts) == {"left", "right"}
            for c in contacts.values():
                assert c.world_seq == state.seq and c.pose == state.pose
                assert c.pins.shape == (127, 2) and c.pins.dtype == np.float32
            np.testing.assert_array_equal(state.servo_positions,
                                          [positions[k][i] for i in world.plant.servo_ids])
        assert [s.seq for s in world.truth] == [0, 1, 2]
        assert world.truth[0].pose == pytest.approx(-34.4, abs=1.5)  # slip and regrasp noise
        assert world.truth[2].pose > 30
        # under contact the pins have left their rest positions
        moved = np.abs(contacts["left"].pins - world.references()["left"]).max()
        assert moved > 1.0
    rows = list(csv.DictReader(truth_csv.open()))
    assert [int(r["seq"]) for r in rows] == [0, 1, 2]
    assert float(rows[2]["pose"]) == pytest.approx(world.truth[2].pose, abs=1e-5)


def test_drift_moves_all_pins_slowly_and_reproducibly() -> None:
    cfg = load_twin_config(M2_TOML)

    def run(seed: int) -> np.ndarray:
        w = World.from_config(cfg)
        w = World(w.rig, w.plant, w.sensors, drift={"thumb": (0.2, 5.0)}, seed=seed)
        pos = w.plant.grasp_positions()
        return np.array([w.step(pos, time_ns=int(t * 1e9))[1]["thumb"].pins for t in np.arange(0, 20, 0.5)])

    a, b, c = run(1), run(1), run(2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    step = np.abs(np.diff(a, axis=0)).max()
    total = np.abs(a - a[0]).max()
    assert 0 < step < total  # small steps that add up


class _Inbox:
    def __init__(self) -> None:
        self.world: list[wire.WorldState] = []
        self.contacts: list[wire.SensorContact] = []
        self.lock = threading.Lock()

    def on_world(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.world.append(wire.decode(sample.payload.to_bytes(), wire.WorldState))

    def on_contact(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.contacts.append(wire.decode(sample.payload.to_bytes(), wire.SensorContact))

    def wait(self, n_world: int, timeout: float = 5.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                if len(self.world) >= n_world:
                    return
            time.sleep(0.01)


@pytest.mark.timeout(30)
def test_world_publishes_over_zenoh_to_a_subscriber(port: int) -> None:
    cfg = load_twin_config(GR2_TOML)
    world = World.from_config(cfg)
    inbox = _Inbox()
    with open_session(loopback_config(listen_port=port)) as hub, \
            open_session(loopback_config(connect_ports=[port])) as twin:
        subs = [hub.declare_subscriber(keys.sim_world(world.rig), inbox.on_world)]
        subs += [hub.declare_subscriber(keys.sim_contact(world.rig, name), inbox.on_contact)
                 for name in world.sensors]
        with WorldPublisher(twin, world, publish_hz=1.0) as wp:
            assert wp.wait_for_subscribers(5.0)
            positions = world.plant.range_positions(40)
            assert wp.step(positions[0])
            assert not wp.step(positions[0])  # nothing changed, heartbeat not due
            assert wp.step(positions[0], force=True)
            assert wp.step(positions[10])  # the pose changed: published at once
            inbox.wait(3)
        for s in subs:
            s.undeclare()
    assert len(inbox.world) == 3 == wp.published
    assert [s.seq for s in inbox.world] == [0, 0, 1]  # an unchanged step is the same state
    assert inbox.world[-1].pose == pytest.approx(world.truth[-1].pose)
    assert inbox.world[-1].pose > inbox.world[0].pose
    assert sorted({c.sensor for c in inbox.contacts}) == ["left", "right"]
    last = [c for c in inbox.contacts if c.world_seq == 1]
    assert len(last) == 2 and all(c.pins.shape == (127, 2) for c in last)


@pytest.mark.timeout(30)
def test_publisher_thread_polls_positions_and_keeps_a_heartbeat(port: int) -> None:
    cfg = load_twin_config(M2_TOML)
    world = World.from_config(cfg)
    inbox = _Inbox()
    plan = world.plant.range_positions(40)
    current = {"k": 0}

    def positions() -> dict[int, int]:
        return plan[current["k"]]

    with open_session(loopback_config(listen_port=port)) as hub, \
            open_session(loopback_config(connect_ports=[port])) as twin:
        sub = hub.declare_subscriber(keys.sim_world(world.rig), inbox.on_world)
        with WorldPublisher(twin, world, publish_hz=20.0, poll_hz=200.0, positions=positions) as wp:
            assert not wp.wait_for_subscribers(0.0)  # nobody listens to the contact keys
            wp.start()
            inbox.wait(3)
            current["k"] = 10
            time.sleep(0.3)
        sub.undeclare()
    poses = [s.pose for s in inbox.world]
    assert len(poses) >= 4 and wp.errors == 0
    assert poses[0] == pytest.approx(0.0, abs=0.5) and max(poses) == pytest.approx(5.0, abs=0.6)
    # polled ~100 times, but the world changed only twice: two truth records, heartbeats between
    assert [s.seq for s in world.truth] == [0, 1]
    assert {s.seq for s in inbox.world} == {0, 1}


def test_recorder_round_trip(tmp_path: Path) -> None:
    world = World.from_config(load_twin_config(M2_TOML))
    folder = tmp_path / "rec"
    plan = world.plant.range_positions(40)[::10]
    record_sequence(world, plan, folder, frames_per_position=2, seed=3, meta={"note": "test"})
    rec = read_recording(folder)
    assert rec.meta["hand"] == "m2" and rec.meta["note"] == "test" and rec.meta["frames"] == 8
    assert rec.meta["sensors"]["thumb"] == {"width": 640, "height": 480, "pins": 26}
    assert len(rec.frames) == 8 and not list(tmp_path.glob("rec.tmp-*"))
    np.testing.assert_allclose(rec.reference["thumb"], world.references()["thumb"], atol=1e-3)
    # the stored truth is what was drawn: a fresh world and renderer with the same seeds agree
    twin = World.from_config(load_twin_config(M2_TOML))
    again = FrameRenderer(twin.render["thumb"], seed=3)
    expected = []
    for pos in plan:
        state, contacts = twin.step(pos)
        expected += [(state.pose, again.render(contacts["thumb"].pins).truth) for _ in range(2)]
    for f, (pose, truth) in zip(rec.frames, expected, strict=True):
        assert f.pose == pytest.approx(pose, abs=1e-5)
        np.testing.assert_allclose(f.truth, truth, atol=1e-3)
    assert [f.pose for f in rec.frames] == sorted(f.pose for f in rec.frames)
    img = rec.frames[3].image()
    assert img.shape == (480, 640)
    for x, y in rec.frames[3].truth:
        assert img[int(round(y)), int(round(x))] > 150
    with pytest.raises(FileExistsError):
        Recorder(folder)


def test_recorder_aborts_on_error(tmp_path: Path) -> None:
    folder = tmp_path / "broken"
    with pytest.raises(RuntimeError), Recorder(folder):
        raise RuntimeError("boom")
    assert not folder.exists() and not list(tmp_path.iterdir())


def test_world_observes_a_plant_driven_by_the_emulator_callbacks() -> None:
    world = World.from_config(load_twin_config(GR2_TOML))
    plant = world.plant
    plan = plant.range_positions(40)
    plant.on_tick(plan[30])  # what the servo emulator calls after each motion tick
    state, contacts = world.step(None)
    assert state.pose == pytest.approx(plant.state().pose)
    np.testing.assert_array_equal(state.servo_positions, [plan[30][i] for i in plant.servo_ids])
    assert world.step(None)[0].seq == state.seq  # nothing moved since
    plant.on_tick({plant.servo_ids[0]: plan[35][plant.servo_ids[0]]})  # one servo reported
    assert world.step(None)[0].pose > state.pose
