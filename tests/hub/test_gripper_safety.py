"""Safety: limits at register level, faults, the watchdog and the exit torque policy.

Real dynamixel-sdk on the emulated bus, both protocols, the twin's plants wired in. Every
Goal Position the emulator ever received is checked (``RecordingEmulator``).
"""

from __future__ import annotations

import dataclasses
import re
import threading
import time

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from inhand.hub.dynamixel.bus import ServoBus
from inhand.hub.dynamixel.errors import (
    HW_INPUT_VOLTAGE,
    HW_OVERHEATING,
    HW_OVERLOAD,
    ServoCorruptError,
    ServoTimeoutError,
)
from inhand.hub.gripper import make_gripper
from inhand.hub.gripper.base import GripperCommError, GripperFault, GripperLimitError
from inhand.hub.gripper.calibration import Calibration
from inhand.hub.gripper.safety import GoalGuard
from inhand.hub.hands.m2 import M2Gripper
from tests.gripper_rig import REPO, TORQUE, twin_rig, wait_for

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast

both = pytest.mark.parametrize("protocol", [1, 2])


# ---------------------------------------------------------------------------- the choke point
def test_goal_position_is_written_only_by_the_guard():
    writers = []
    for path in sorted((REPO / "hub" / "gripper").glob("*.py")):
        for m in re.finditer(r"\.(?:sync_)?write\([^)]*[\"']Goal Position[\"']", path.read_text()):
            writers.append((path.name, m.group(0)))
    assert writers and {name for name, _ in writers} == {"safety.py"}


@both
def test_guard_sends_all_or_nothing_and_only_inside_the_limits(protocol):
    with twin_rig("m2", protocol) as rig, ServoBus(dataclasses.replace(rig.config.bus)) as bus:
        cal = Calibration.from_config(rig.config)
        guard = GoalGuard(bus, cal.servos)
        mark = rig.emu.mark()
        with pytest.raises(GripperLimitError, match=r"servo 2 \(agonist\): goal 2458 .* limits 205\.\.2457"):
            guard.write({"antagonist": 1000, "agonist": 2458})
        with pytest.raises(GripperLimitError, match="per-move bound of 100 ticks"):
            guard.write({"antagonist": 1300}, reference={"antagonist": 1000}, max_jump={"antagonist": 100})
        with pytest.raises(GripperLimitError, match="whole number"):
            guard.write({"antagonist": 1000.5})  # type: ignore[dict-item]
        guard.write({"antagonist": 1000, "agonist": 900})
        assert wait_for(lambda: rig.emu.since(mark, "Goal Position") == [(1, 1000), (2, 900)])
        assert rig.emu.read_register(2, "Goal Position") == 900


# ---------------------------------------------------------------------------- random commands
_COMMANDS = st.lists(
    st.one_of(
        st.tuples(st.just("step"), st.integers(-7, 7)),
        st.tuples(st.just("to"), st.integers(-2, 42)),
        st.tuples(st.just("home"), st.just(0)),
        st.tuples(st.just("hold"), st.just(0)),
    ),
    min_size=2, max_size=6,
)



def _narrowed(g, hand):  # type: ignore[no-untyped-def]
    """Hard limits tighter than the class range needs, so random commands run into them."""
    cal, start = g.calibration, g.start_pose()
    s = cal.servos
    if hand == "m2":
        ago = s["agonist"]
        servos = {**s, "agonist": dataclasses.replace(ago, max_ticks=ago.to_ticks(start["agonist"] + 25 * 0.005))}
    else:
        inc = cal.classes.increment
        left, right = s["left"], s["right"]
        servos = {**s,
                  "left": dataclasses.replace(left, max_ticks=left.to_ticks(start["left"] + cal.classes.range_lo
                                                                            + 30 * inc)),
                  "right": dataclasses.replace(right, min_ticks=right.to_ticks(start["right"] + 0.12))}
    return cal.with_servos(servos).with_grasp(start)


@both
@pytest.mark.parametrize("hand", ["m2", "gr2"])
def test_no_goal_ever_leaves_the_limits_under_random_commands(hand, protocol):
    with twin_rig(hand, protocol, speed=6.0) as rig:
        g = make_gripper(rig.config)
        with g:
            g.grasp()
            wide = g.calibration
            narrow = _narrowed(g, hand)
            g.set_calibration(narrow, keep_grasp=True)
            mark = rig.emu.mark()
            refused = []

            @settings(max_examples=8, deadline=None, database=None, derandomize=True,
                      suppress_health_check=list(HealthCheck))
            @given(_COMMANDS)
            @example([("to", 39), ("to", 0)])  # both ends: at least one is beyond the narrowed limits
            def run(commands):  # type: ignore[no-untyped-def]
                for kind, n in commands:
                    try:
                        if kind == "step":
                            g.step(n)
                        elif kind == "to":
                            g.move_to_class(n)
                        elif kind == "home":
                            g.home()
                        else:
                            g.hold()
                    except GripperLimitError as exc:
                        refused.append(str(exc))
                    g.feed()
                c = g.state().class_position
                assert c is not None and -0.3 <= c <= 39.3

            run()
        assert refused  # the limits were really in the way
        by_id = {s.id: s for s in wide.servos.values()}
        for sid, goal in rig.emu.received("Goal Position"):  # every goal ever received ...
            assert by_id[sid].min_ticks <= goal <= by_id[sid].max_ticks
        tight = {s.id: s for s in narrow.servos.values()}
        for sid, goal in rig.emu.since(mark, "Goal Position"):  # ... and after narrowing, the narrow ones
            assert tight[sid].min_ticks <= goal <= tight[sid].max_ticks, (sid, goal, tight[sid])


# ---------------------------------------------------------------------------- faults
_INJECT = {
    "no reply": (lambda emu: emu.set_silent(2), ServoTimeoutError),
    "bad checksum": (lambda emu: emu.set_corrupt(2), ServoCorruptError),
    "late reply": (lambda emu: emu.set_late(2, 0.5), ServoTimeoutError),  # > 3 attempts of 100 ms
}


@both
@pytest.mark.parametrize("fault", sorted(_INJECT))
def test_a_bus_fault_ends_in_a_comm_error_naming_the_servo(protocol, fault):
    inject, bus_error = _INJECT[fault]
    with twin_rig("m2", protocol) as rig, M2Gripper(rig.config) as g:
        g.grasp()
        g.step(1)
        inject(rig.emu)
        with pytest.raises(GripperCommError, match=r"step 1: servo 2 \(agonist\)") as info:
            g.step(1)
        assert info.value.servo_id == 2 and info.value.role == "agonist"
        assert isinstance(info.value.__cause__, bus_error)
        rig.emu.clear_faults()
        time.sleep(0.6)  # let any late reply arrive (the next instruction discards it)
        state = g.state()
        ant = state.servos["antagonist"]
        assert ant.goal is not None and ant.position is not None and abs(ant.goal - ant.position) <= 3  # held
        assert any("servo 2 (agonist)" in e for e in state.errors)
        assert g.move_to_class(2).class_position == 2.0  # the bus works again: so does the hand


@both
def test_overload_during_a_move_stops_it_and_names_the_servo(protocol):
    name, _ = TORQUE[protocol]
    with twin_rig("m2", protocol, motion={"speed_rpm": 0.5}) as rig, M2Gripper(rig.config) as g:
        emu = rig.emu
        g.grasp()
        target = g.calibration.servos["agonist"].to_ticks(g.start_pose()["agonist"] + 5 * 0.005)
        errors: list[BaseException] = []
        mover = threading.Thread(target=lambda: _catch(errors, g.step, 5))
        mover.start()
        # under way: the step's goal has arrived and the servo is on its way to it
        assert wait_for(lambda: emu.read_register(2, "Goal Position") == target)
        assert wait_for(lambda: emu.read_register(2, "Present Position") > target - 40)
        emu.inject_hardware_error(1, HW_OVERLOAD)
        mover.join(10.0)
        assert len(errors) == 1 and isinstance(errors[0], GripperFault), errors
        fault = errors[0]
        assert fault.servo_id == 1 and fault.role == "antagonist" and "overload" in fault.causes
        assert re.search(r"servo 1 \(antagonist\) hardware error: overload", str(fault))
        # the healthy servo was stopped short of its goal, where it was (the hold's SYNC_WRITE
        # has no status packet: give the bus a moment to carry it)
        assert wait_for(lambda: emu.read_register(2, "Goal Position") < target - 3, 1.0)
        goal = emu.read_register(2, "Goal Position")
        assert goal < target - 3 and abs(emu.read_register(2, "Present Position") - goal) <= 3
        # the overloaded one was shut down by its firmware (2.0: torque off; 1.0: Torque Limit 0)
        assert (emu.read_register(1, "Torque Enable") == 0) if protocol == 2 else (emu.read_register(1, name) == 0)
        state = g.state()
        assert state.faulted and any("overload" in e for e in state.errors)
        with pytest.raises(GripperFault, match="refused"):
            g.step(1)
        with pytest.raises(GripperFault, match="still reports overload"):
            g.clear_fault()  # the cause is still there
        emu.clear_faults()
        assert not g.clear_fault().faulted
        g.grasp()
        assert g.step(1).class_position == 1.0


def _catch(errors: list[BaseException], fn, *args) -> None:  # type: ignore[no-untyped-def]
    try:
        fn(*args)
    except BaseException as exc:  # handed to the test thread
        errors.append(exc)


@both
def test_a_hardware_error_while_idle_is_found_by_the_monitor(protocol):
    with twin_rig("m2", protocol) as rig, M2Gripper(rig.config) as g:
        g.grasp()
        mark = rig.emu.mark()
        rig.emu.inject_hardware_error(2, HW_OVERHEATING)

        def held() -> bool:
            g.feed()  # keep the watchdog quiet: the hold must come from the monitor
            return bool(rig.emu.since(mark, "Goal Position"))

        assert wait_for(held, within_s=3.0)
        state = g.state()
        assert state.faulted
        assert any(re.search(r"monitor: servo 2 \(agonist\) hardware error: overheating", e) for e in state.errors)


def test_connect_waits_for_a_servo_that_answers_late_and_names_one_that_never_does():
    # a servo still booting, or the twin's emulator thread not yet scheduled: silent at first
    with twin_rig("m2", 2, bus={"timeout_ms": 100.0, "connect_wait_s": 2.0}) as rig:
        rig.emu.set_silent(2)
        threading.Timer(0.4, rig.emu.set_silent, args=(2, False)).start()
        with M2Gripper(rig.config) as g:
            assert g.is_connected and not g.state().faulted
    with twin_rig("m2", 2, bus={"timeout_ms": 100.0, "connect_wait_s": 0.5}) as rig:
        rig.emu.set_silent(2)
        t = time.monotonic()
        with pytest.raises(GripperCommError, match=r"servo 2 \(agonist\).*exists at 1000000 bps"):
            M2Gripper(rig.config).connect()
        assert time.monotonic() - t >= 0.5


def test_a_servo_faulted_before_connect_is_reported():
    with twin_rig("m2", 2) as rig:
        rig.emu.inject_hardware_error(1, HW_INPUT_VOLTAGE)
        with M2Gripper(rig.config) as g:
            state = g.state()
            assert state.faulted and state.servos["agonist"].error == ""
            assert re.search(r"servo 1 \(antagonist\).*input voltage", state.servos["antagonist"].error)
            with pytest.raises(GripperFault, match=r"grasp refused: .*servo 1 \(antagonist\).*input voltage"):
                g.grasp()


# ---------------------------------------------------------------------------- watchdog
def test_watchdog_holds_the_hand_after_half_a_second_without_feed():
    with twin_rig("gr2", 2, speed=6.0) as rig, make_gripper(rig.config) as g:
        emu = rig.emu
        g.grasp()
        g.step(1)  # right finger torque-limited, its goal beyond the object
        right = g.calibration.servos["right"].id
        assert abs(emu.read_register(right, "Goal Position") - emu.read_register(right, "Present Position")) > 50
        mark = emu.mark()
        for _ in range(12):  # fed every 0.1 s: no hold
            time.sleep(0.1)
            g.feed()
            fed = time.monotonic()
        assert emu.since(mark, "Goal Position") == []
        assert wait_for(lambda: bool(emu.since(mark, "Goal Position")), within_s=3.0)
        # never before the timeout (a lower bound: a slow machine only makes it later)
        assert time.monotonic() - fed >= 0.5
        holds = dict(emu.since(mark, "Goal Position"))
        assert abs(holds[right] - emu.read_register(right, "Present Position")) <= 3  # goal := present
        state = g.state()
        assert state.watchdog_holds == 1 and any("watchdog" in e for e in state.errors)
        time.sleep(0.8)
        assert len(emu.since(mark, "Goal Position")) == 2  # once per stall, not a hold every tick
        assert g.step(1).watchdog_holds == 1  # a command re-arms it and moves as usual


def test_a_deliberate_hold_is_not_followed_by_a_watchdog_hold():
    """After hold() the hub may compute (fit models) for longer than watchdog_s: the hand is
    already held, so the watchdog waits for the next command instead of holding again."""
    with twin_rig("gr2", 2, speed=6.0) as rig, make_gripper(rig.config) as g:
        g.grasp()
        g.step(1)
        g.hold()
        time.sleep(1.2)  # well past the 0.5 s watchdog
        assert g.state().watchdog_holds == 0
        g.step(1)  # a command re-arms it
        assert wait_for(lambda: g.state().watchdog_holds == 1, within_s=3.0)


# ---------------------------------------------------------------------------- exit policy
@both
@pytest.mark.parametrize("policy", ["hold", "release"])
def test_exit_policy_on_an_exception(protocol, policy):
    with twin_rig("m2", protocol, safety={"exit_policy": policy}) as rig:
        emu = rig.emu
        with pytest.raises(RuntimeError, match="controller crashed"), M2Gripper(rig.config) as g:
            g.grasp()
            g.step(2)
            mark = emu.mark()
            raise RuntimeError("controller crashed")
        torque = [emu.read_register(i, "Torque Enable") for i in (1, 2)]
        if policy == "hold":
            assert torque == [1, 1]
            holds = dict(emu.since(mark, "Goal Position"))
            assert set(holds) == {1, 2}
            for sid, goal in holds.items():
                assert abs(goal - emu.read_register(sid, "Present Position")) <= 3
            assert rig.plant.state().in_contact  # still holding the object
        else:
            assert torque == [0, 0]
            assert emu.since(mark, "Goal Position") == []


@pytest.mark.parametrize("hand", ["m2", "gr2"])
def test_a_hand_released_with_torque_on_is_not_taken_as_holding_at_the_next_connect(hand: str) -> None:
    """The exit policy "hold" leaves torque on: after a grasp the next program resumes the
    grasp; after a release it must not (the open pose is no class's pose), or it would step an
    empty hand from a class it is not at."""
    with twin_rig(hand, 2, speed=6.0) as rig:
        with make_gripper(rig.config) as g:
            g.grasp()
            cal = g.calibration.with_grasp(g.start_pose())
            held = g.class_position
        with make_gripper(rig.config, cal) as g:
            assert g.state().grasped and g.class_position == pytest.approx(held, abs=0.3)
            g.release()
        with make_gripper(rig.config, cal) as g:
            assert not g.state().grasped and g.class_position is None
