"""Test rigs for the gripper tests: the twin's plant on an emulated bus under the real SDK.

``RecordingEmulator`` keeps every register write the emulator *received* (before it accepts or
refuses it), so tests can check every Goal Position that ever went down the wire.
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from inhand.hub.gripper.base import GripperConfig, load_gripper_config
from inhand.twin.config import load_twin_config
from inhand.twin.gr2_plant import Gr2Plant
from inhand.twin.m2_plant import M2Plant
from inhand.twin.plant import SlipParams
from inhand.twin.servo_chain import ServoChain
from inhand.twin.servo_emulator import EmulatorConfig, ServoEmulator

REPO = Path(__file__).resolve().parents[1]
TORQUE = {1: ("Torque Limit", 1023), 2: ("Goal PWM", 885)}


class RecordingChain(ServoChain):
    """A servo chain that records ``(servo id, register name, value)`` of every write received."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.writes: list[tuple[int, str, int]] = []
        self.lock = threading.Lock()

    # every write instruction (WRITE, REG_WRITE, ACTION, SYNC_WRITE, BULK_WRITE) is checked here
    def _check_write(self, s, addr, data):  # type: ignore[no-untyped-def]
        with self.lock:
            for r in self.table.overlapping(addr, len(data)):
                if r.address >= addr and r.end <= addr + len(data):
                    self.writes.append((s.id, r.name, r.from_bytes(data[r.address - addr:r.end - addr])))
        return super()._check_write(s, addr, data)


class RecordingEmulator(ServoEmulator):
    """A ServoEmulator whose chain records every write received (:class:`RecordingChain`)."""

    chain_type = RecordingChain

    @property
    def writes(self) -> list[tuple[int, str, int]]:
        assert isinstance(self.chain, RecordingChain)
        return self.chain.writes

    @property
    def _rec_lock(self) -> threading.Lock:
        assert isinstance(self.chain, RecordingChain)
        return self.chain.lock

    def received(self, name: str, servo_id: int | None = None) -> list[tuple[int, int]]:
        """``[(id, value)]`` of every write of register ``name`` received so far."""
        with self._rec_lock:
            return [(i, v) for i, n, v in self.writes if n == name and (servo_id is None or i == servo_id)]

    def mark(self) -> int:
        with self._rec_lock:
            return len(self.writes)

    def since(self, mark: int, name: str) -> list[tuple[int, int]]:
        with self._rec_lock:
            return [(i, v) for i, n, v in self.writes[mark:] if n == name]


@dataclass
class Rig:
    emu: RecordingEmulator
    plant: M2Plant | Gr2Plant
    config: GripperConfig

    @property
    def port(self) -> str:
        return self.emu.port_path


def gripper_config(hand: str, port: str, protocol: int, **sections: dict[str, object]) -> GripperConfig:
    """The shipped deploy config with ``--port``/``--protocol`` and section overrides."""
    cfg = load_gripper_config(REPO / "deploy" / "rigs" / hand / "gripper.toml").with_overrides(
        port=port, protocol=protocol)
    for name, values in sections.items():
        cfg = dataclasses.replace(cfg, **{name: dataclasses.replace(getattr(cfg, name), **values)})
    return cfg


@contextlib.contextmanager
def twin_rig(hand: str, protocol: int, *, diameter_mm: float | None = None, slip: bool = False,
             speed: float = 4.0, tick_s: float = 0.004, plant: dict[str, object] | None = None,
             **sections: dict[str, object]) -> Iterator[Rig]:
    """The twin's hand (from deploy/rigs/<hand>/twin.toml) on an emulated bus, servos open.

    The emulator runs ``speed`` times faster than real time. The bus waits 100 ms for a reply
    (not the SDK's 34 ms) unless ``bus=`` says otherwise: the test machine is shared and a
    starved emulator thread must not look like a dead servo.
    """
    twin = load_twin_config(REPO / "deploy" / "rigs" / hand / "twin.toml")
    d = diameter_mm or twin.object.diameter_mm
    params = twin.plant if slip else dataclasses.replace(twin.plant, slip=SlipParams(0, 0, 0, 0))
    params = dataclasses.replace(params, **(plant or {}))  # e.g. another roll per step
    model: M2Plant | Gr2Plant = M2Plant(params, d) if hand == "m2" else Gr2Plant(params, d)
    opened = model.open_positions()
    ids = tuple(model.servo_ids)
    cfg = EmulatorConfig(protocol=protocol, ids=ids, initial_positions=tuple(opened[i] for i in ids),  # type: ignore[arg-type]
                         return_delay_time=0, speed=speed, tick_s=tick_s)
    emu = RecordingEmulator(cfg, external_load=model.external_load, on_tick=model.on_tick)
    sections.setdefault("bus", {"timeout_ms": 100.0})
    with emu:
        yield Rig(emu, model, gripper_config(hand, emu.port_path, protocol, **sections))


def wait_for(predicate: Callable[[], bool], within_s: float = 5.0, every_s: float = 0.01) -> bool:
    """Poll ``predicate`` until true or ``within_s`` passed; returns its last value."""
    deadline = time.monotonic() + within_s
    while not (ok := predicate()) and time.monotonic() < deadline:
        time.sleep(every_s)
    return ok
