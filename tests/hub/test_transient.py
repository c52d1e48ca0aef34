"""Transient bus faults are redone from a safe state (inhand.hub.transient), in collect and online.

The real gripper driver on the real dynamixel-sdk talks to the twin's plant on an emulated bus
in this process, so the test can make a servo stop answering mid-collect and start again. The
sensors are an in-process stand-in (this is about the servos: the frames only have to come).
"""

from __future__ import annotations

import dataclasses
import threading
from pathlib import Path

import numpy as np
import pytest

from inhand.hub.collect import run_collect
from inhand.hub.config import load_hub_config
from inhand.hub.dataset import PARTIAL_SUFFIX, load_dataset
from inhand.hub.fusion import Gathered, GatherError
from inhand.hub.gripper import make_gripper
from inhand.hub.gripper.base import GripperCommError
from inhand.hub.manipulation.online import RigEnvironment
from inhand.hub.rig import Rig
from inhand.hub.transient import Retries, redo
from tests.gripper_rig import REPO, twin_rig

pytestmark = [pytest.mark.system, pytest.mark.timeout(120)]

PINS = 26


class StandInSensors:
    """The fusion calls collect makes, with frames at once; ``on_gather(n)`` runs before the
    n-th gather (1-based) and may raise, as a late sensor would."""

    def __init__(self, on_gather=None) -> None:  # type: ignore[no-untyped-def]
        self.epoch = 0
        self.gathers = 0
        self.on_gather = on_gather

    def publish_epoch(self, move: float = 0.0) -> int:
        self.epoch += 1
        return self.epoch

    def gather(self, k: int, timeout: float, on_wait=None) -> Gathered:  # type: ignore[no-untyped-def]
        self.gathers += 1
        if self.on_gather is not None:
            self.on_gather(self.gathers)
        pins = np.full((k, PINS, 2), 100.0, np.float32) + self.epoch
        return Gathered(self.epoch, {"thumb": pins}, {"thumb": np.ones((k, PINS), bool)},
                        {"thumb": np.arange(k, dtype=np.int64)}, {"thumb": np.arange(k, dtype=np.int64)})

    def wait_alive(self, timeout: float, on_wait=None) -> None:  # type: ignore[no-untyped-def]
        return None


def _context(gripper, sensors: StandInSensors) -> Rig:  # type: ignore[no-untyped-def]
    cfg = load_hub_config(REPO / "deploy" / "rigs" / "m2" / "hub.toml")
    cfg = dataclasses.replace(cfg, collect=dataclasses.replace(cfg.collect, frames_per_class=1, settle_s=0.0,
                                                               ground_truth=False))
    return Rig(cfg, gripper, sensors, None, {"thumb": np.full((PINS, 2), 100.0)})  # type: ignore[arg-type]


def silence_for(emu, servo_id: int, seconds: float | None):  # type: ignore[no-untyped-def]
    """An ``on_gather`` hook: at its call, ``servo_id`` stops answering (for ``seconds``; None:
    for good), as a servo behind a glitching cable or a starved emulator would."""
    def start() -> None:
        emu.set_silent(servo_id, True)
        if seconds is not None:
            threading.Timer(seconds, emu.set_silent, args=(servo_id, False)).start()
    return start


def test_a_servo_silent_for_a_while_mid_collect_is_redone_and_the_set_completes(tmp_path: Path) -> None:
    with twin_rig("m2", 2, bus={"timeout_ms": 40.0, "retries": 1}) as rig, make_gripper(rig.config) as g:
        g.grasp()
        hook = silence_for(rig.emu, 2, 0.35)
        sensors = StandInSensors(lambda n: hook() if n == 6 else None)
        ctx = _context(g, sensors)
        files = run_collect(ctx, tmp_path / "train", 1)
        ds = load_dataset(files[0])
        assert ds.n_classes == 40 and ds.n_frames == 40  # every class once, none twice
        assert list(np.unique(ds.classes)) == list(range(40))
        assert ctx.retries.count >= 1 and ds.extra["retries"] == ctx.retries.count
        assert any("servo 2" in e for e in ctx.retries.events), ctx.retries.events
        assert not list((tmp_path / "train").glob(f"*{PARTIAL_SUFFIX}"))


def test_a_servo_that_never_comes_back_stops_collect_naming_it_with_the_hand_held(tmp_path: Path) -> None:
    with twin_rig("m2", 2, bus={"timeout_ms": 40.0, "retries": 1}) as rig, make_gripper(rig.config) as g:
        g.grasp()
        hook = silence_for(rig.emu, 2, None)
        ctx = _context(g, StandInSensors(lambda n: hook() if n == 6 else None))
        with pytest.raises(GripperCommError) as info:
            run_collect(ctx, tmp_path / "train", 1)
        assert info.value.servo_id == 2 and "servo 2" in str(info.value)
        assert ctx.retries.count == 2  # ATTEMPTS - 1 redos, then the fault is raised
        assert list((tmp_path / "train").iterdir()) == []  # no set, no partial: complete or absent
        # held: the servo that still answers sits at its goal, torque on
        pos = rig.emu.read_register(1, "Present Position")
        assert rig.emu.read_register(1, "Torque Enable") == 1
        assert abs(rig.emu.read_register(1, "Goal Position") - pos) <= 2


def test_online_moves_and_gathers_are_redone_after_transient_faults() -> None:
    with twin_rig("m2", 2, bus={"timeout_ms": 40.0, "retries": 1}) as rig, make_gripper(rig.config) as g:
        g.grasp()
        g.move_to_class(5)
        late = {3}

        def on_gather(n: int) -> None:
            if n in late:
                late.discard(n)
                raise GatherError("sensor thumb: 0 of 1 frames in time", ["thumb"], {"thumb": 0})

        ctx = _context(g, StandInSensors(on_gather))
        env = RigEnvironment(ctx, 1)
        for _ in range(4):
            env.observe()
        hook = silence_for(rig.emu, 1, 0.3)
        hook()
        env.move(3)
        assert env.position() == 8 and g.state().class_position == pytest.approx(8.0)
        assert ctx.retries.count >= 2
        assert any("gather" in e for e in ctx.retries.events) and any("to class 8" in e for e in ctx.retries.events)


def test_redo_raises_other_errors_at_once_and_counts_nothing() -> None:
    calls = []

    class Held:
        def hold(self) -> None:
            calls.append("hold")

    def step() -> None:
        calls.append("step")
        raise ValueError("not transient")

    retries = Retries()
    with pytest.raises(ValueError):
        redo("x", step, gripper=Held(), retries=retries)  # type: ignore[arg-type]
    assert calls == ["step"] and retries.count == 0
