"""The twin's world: a hand (plant), its object and its sensors, stepped by servo positions.

:class:`World` turns the servos' present positions into the ground truth
(:class:`inhand.common.wire.WorldState`: the object's pose, grip force, placement) and, per sensor,
the true pin image positions (:class:`inhand.common.wire.SensorContact`) that a synthetic camera
renders (``inhand.twin.render.FrameRenderer(params).render(contact.pins)``). Every state is kept in
``World.truth`` (bounded) and optionally appended to a CSV file, for evaluation.

:class:`WorldPublisher` puts them on Zenoh: ``keys.sim_world(rig)`` and
``keys.sim_contact(rig, sensor)``, at once whenever the world changes (pose, grip, contact,
servo positions, drift) and otherwise at ``publish_hz`` (a heartbeat repeating the last state,
so late subscribers are served). It
can poll a positions source (e.g. the servo emulator's ``positions``) in its own thread.

``WorldState.servo_positions`` lists the servos in the plant's ``servo_ids`` order (M2:
antagonist, agonist; GR2: left, right), in encoder ticks.
"""

from __future__ import annotations

import csv
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np
import zenoh

from inhand.common import keys
from inhand.common.wire import SensorContact, WorldState, encode
from inhand.twin.config import TwinConfig, build_sensor
from inhand.twin.hand import twin_hand
from inhand.twin.optics import SensorModel
from inhand.twin.plant import Plant, PlantState
from inhand.twin.render import RenderParams

log = logging.getLogger(__name__)

__all__ = ["TRUTH_COLUMNS", "World", "WorldPublisher", "build_plant"]

TRUTH_COLUMNS = ("seq", "time_ns", "pose", "units", "grip_force_n", "in_contact", "placement_mm",
                 "slip", "friction", "servo_positions")


def build_plant(cfg: TwinConfig, models: Mapping[str, SensorModel]) -> Plant:
    """The plant of a twin config, with its sensors' contact constants."""
    _, twin = twin_hand(cfg.rig.hand)
    return twin.build_plant(cfg.plant, cfg.object, cfg.sensors, models, cfg.seed)


class World:
    """A plant plus sensor models; ``step(positions)`` -> (WorldState, {sensor: SensorContact}).

    ``drift``: per sensor ``(rms_mm, tau_s)`` of a slow Ornstein-Uhlenbeck shift of the whole
    skin (time from the ``time_ns`` passed to :meth:`step`). Thread-safe.
    """

    def __init__(
        self,
        rig: str,
        plant: Plant,
        sensors: Mapping[str, SensorModel],
        *,
        drift: Mapping[str, tuple[float, float]] | None = None,
        render: Mapping[str, RenderParams] | None = None,
        seed: int = 0,
        history: int = 100000,
        truth_csv: str | Path | None = None,
    ) -> None:
        self.rig = keys.check_name(rig, "rig")
        for name in sensors:
            keys.check_name(name, "sensor")
        self.plant = plant
        self.sensors = dict(sensors)
        self.render = dict(render or {})
        self._drift_cfg = dict(drift or {})
        self._drift = {name: np.zeros(2) for name in self.sensors}
        self._rng = np.random.default_rng([seed, 0x7717])
        self._lock = threading.Lock()
        self._seq = 0
        self._last_ns: int | None = None
        self.truth: deque[WorldState] = deque(maxlen=history)
        self._last: tuple[WorldState, dict[str, SensorContact]] | None = None
        self._last_key: tuple | None = None
        self._csv_file: IO[str] | None = None
        self._csv: Any = None  # csv.writer
        if truth_csv:
            path = Path(truth_csv)
            path.parent.mkdir(parents=True, exist_ok=True)
            new = not path.exists() or path.stat().st_size == 0
            self._csv_file = path.open("a", newline="", encoding="utf-8")
            self._csv = csv.writer(self._csv_file)
            if new:
                self._csv.writerow(TRUTH_COLUMNS)
            log.info("world %s: ground truth appended to %s", rig, path)

    @classmethod
    def from_config(cls, cfg: TwinConfig) -> World:
        built = {name: build_sensor(name, s) for name, s in cfg.sensors.items()}
        models = {name: m for name, (m, _) in built.items()}
        return cls(
            cfg.rig.name, build_plant(cfg, models), models,
            drift={name: (s.drift_mm, s.drift_tau_s) for name, s in cfg.sensors.items()},
            render={name: r for name, (_, r) in built.items()},
            seed=cfg.seed, history=cfg.world.history, truth_csv=cfg.world.truth_csv or None,
        )

    @property
    def hand(self) -> str:
        return self.plant.hand

    def references(self) -> dict[str, np.ndarray]:
        """Rest (no contact) pins of every sensor: {name: (N, 2) float32 px}."""
        return {name: m.rest_pins_px() for name, m in self.sensors.items()}

    def _advance_drift(self, time_ns: int) -> None:
        dt = 0.0 if self._last_ns is None else max(0.0, (time_ns - self._last_ns) / 1e9)
        self._last_ns = time_ns
        if dt <= 0.0:
            return
        for name, (rms, tau) in self._drift_cfg.items():
            if rms <= 0.0 or name not in self._drift:
                continue
            a = math.exp(-dt / tau)
            self._drift[name] = a * self._drift[name] + rms * math.sqrt(1.0 - a * a) * self._rng.standard_normal(2)

    def step(
        self, servo_positions: Mapping[int, int] | None, time_ns: int | None = None
    ) -> tuple[WorldState, dict[str, SensorContact]]:
        """Move the hand to ``servo_positions`` ({id: ticks}) and compute what everyone sees.

        ``None``: the plant is driven elsewhere (the servo emulator's ``on_tick``); take its
        latest state as it is (updating it again from a slightly older reading of the
        positions would move it back and forth).

        A step that changes nothing (same positions and pose, no drift) returns the previous
        state and contacts unchanged (same ``seq`` and ``time_ns``) and records nothing, so
        polling a resting hand does not flood the ground truth.
        """
        now = time.time_ns() if time_ns is None else int(time_ns)
        with self._lock:
            ps = self.plant.state() if servo_positions is None else self.plant.update(servo_positions)
            self._advance_drift(now)
            key = (ps.pose, ps.grip_force_n, ps.in_contact, tuple(ps.positions.items()),
                   tuple(float(v) for d in self._drift.values() for v in d))
            if self._last is not None and key == self._last_key:
                return self._last  # nothing moved: the same state, not a new record
            state = self._world_state(ps, now)
            contacts = {
                name: SensorContact(
                    rig=self.rig, sensor=name, world_seq=state.seq, time_ns=now,
                    width=m.width, height=m.height,
                    pins=m.pins_px(ps.contacts.get(name), (float(self._drift[name][0]), float(self._drift[name][1]))),
                    pose=ps.pose,
                )
                for name, m in self.sensors.items()
            }
            self.truth.append(state)
            if self._csv is not None:
                self._csv.writerow([state.seq, now, f"{ps.pose:.6f}", ps.units, f"{ps.grip_force_n:.6f}",
                                    int(ps.in_contact), ps.placement_mm, f"{ps.slip:.6f}",
                                    f"{ps.friction:.4f}",
                                    " ".join(str(ps.positions[i]) for i in self.plant.servo_ids)])
            self._seq += 1
            self._last, self._last_key = (state, contacts), key
            return state, contacts

    def _world_state(self, ps: PlantState, now: int) -> WorldState:
        return WorldState(
            rig=self.rig, seq=self._seq, time_ns=now, hand=ps.hand, object_mm=ps.diameter_mm,
            pose=ps.pose, units=ps.units, grip_force=ps.grip_force_n, placement_mm=ps.placement_mm,
            in_contact=ps.in_contact,
            servo_positions=np.array([ps.positions[i] for i in self.plant.servo_ids], np.float32),
        )

    def close(self) -> None:
        """Flush and close the ground-truth CSV, if any."""
        with self._lock:
            if self._csv_file is not None:
                self._csv_file.close()
                self._csv_file = None
                self._csv = None

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class WorldPublisher:
    """Publishes a :class:`World` on an open Zenoh session (see the module docstring).

    Use :meth:`step` from your own loop, or :meth:`start` a polling thread: it steps the
    world with ``positions()`` (a callable returning ``{servo id: ticks}``), or, without
    one, with the plant's own latest state (when the servo emulator drives the plant through
    ``on_tick``). :meth:`close` (or ``with``) stops it and undeclares the publishers. The
    session stays the caller's.
    """

    def __init__(
        self,
        session: zenoh.Session,
        world: World,
        *,
        publish_hz: float = 20.0,
        poll_hz: float = 200.0,
        positions: Callable[[], Mapping[int, int]] | None = None,
    ) -> None:
        if not (publish_hz > 0 and poll_hz > 0):
            raise ValueError(f"publish_hz and poll_hz must be > 0, got {publish_hz}, {poll_hz}")
        self.world = world
        self.period_s = 1.0 / publish_hz
        self.poll_s = 1.0 / poll_hz
        self._positions = positions
        # Ground truth must not be lost; the camera's input only needs the newest.
        self._world_pub = session.declare_publisher(
            keys.sim_world(world.rig), congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.DATA,
        )
        self._contact_pubs = {
            name: session.declare_publisher(
                keys.sim_contact(world.rig, name), congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.DATA_HIGH, express=True,
            )
            for name in world.sensors
        }
        self._last_key: int | None = None
        self._last_pub = -math.inf
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False
        self.published = 0
        self.errors = 0

    def wait_for_subscribers(self, timeout: float = 5.0) -> bool:
        """Wait until the world key and every contact key have a matching subscriber (so
        nothing published next is lost to discovery); False if ``timeout`` s passed first."""
        end = time.monotonic() + timeout
        pubs = (self._world_pub, *self._contact_pubs.values())
        while True:
            # zenoh 1.10 returns a MatchingStatus (.matching); its stub says bool
            if all(bool(getattr(p.matching_status, "matching", p.matching_status)) for p in pubs):
                return True
            if time.monotonic() >= end:
                return False
            time.sleep(0.01)

    def publish(self, state: WorldState, contacts: Mapping[str, SensorContact]) -> None:
        """Put one world state and its sensor contacts."""
        for name, c in contacts.items():
            self._contact_pubs[name].put(encode(c))
        self._world_pub.put(encode(state))
        self.published += 1

    def step(self, positions: Mapping[int, int] | None, time_ns: int | None = None, *,
             force: bool = False) -> bool:
        """Step the world; publish if it changed (a new ``seq``), the heartbeat is due, or
        ``force``. Returns True if it published."""
        state, contacts = self.world.step(positions, time_ns)
        key = state.seq
        now = time.monotonic()
        if not force and key == self._last_key and now - self._last_pub < self.period_s:
            return False
        self.publish(state, contacts)
        self._last_key = key
        self._last_pub = now
        return True

    def start(self) -> WorldPublisher:
        """Step and publish from a background thread at ``poll_hz`` until :meth:`close`."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"world-{self.world.rig}", daemon=True)
            self._thread.start()
            log.info("world %s: publishing (heartbeat %.1f Hz, poll %.0f Hz)",
                     self.world.rig, 1.0 / self.period_s, 1.0 / self.poll_s)
        return self

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                self.step(self._positions() if self._positions is not None else None)
            except Exception:  # a bad read must not kill the world; count and keep going
                self.errors += 1
                if self.errors == 1:
                    log.exception("world %s: step failed (further failures only counted)", self.world.rig)
            next_t += self.poll_s
            delay = next_t - time.monotonic()
            if delay < -10 * self.poll_s:
                next_t = time.monotonic()
            self._stop.wait(max(delay, 0.0))

    def close(self) -> None:
        """Stop the thread (if any) and undeclare the publishers."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for pub in (self._world_pub, *self._contact_pubs.values()):
            try:
                pub.undeclare()
            except Exception as exc:  # the session may be closing already
                log.debug("undeclare failed: %s", exc)

    def __enter__(self) -> WorldPublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
