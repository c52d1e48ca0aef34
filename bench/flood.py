"""Bad-input flood: every key the hub and the agents subscribe to, flooded with bad messages.

The subscribers are the real ones on real Zenoh sessions on 127.0.0.1: the hub's
:class:`inhand.hub.fusion.SensorFusion` (pins of each sensor, liveliness), :class:`inhand.hub.monitor.Monitor`
(all pins, liveliness), :class:`inhand.hub.truth.WorldTruth` (the twin's world) and an
:class:`inhand.edge.agent.EdgeAgent` with its :class:`inhand.twin.camera.SyntheticCamera`
(the hub's epoch, the twin's contact). Each key receives, per kind of bad input, ``per_kind``
messages (:data:`KINDS`: random bytes, truncated and mutated valid messages, wrong shapes and
types, messages of another kind, NaN and inf, future versions, oversized payloads, messages
claiming another sensor's or rig's name) while valid traffic flows beside them from other
publishers. Everything is sent with congestion control BLOCK, so nothing is lost on the
way and every message must be accounted for: refused, or accepted when it happens to be
well-formed (a mutation inside the pin coordinates is just other coordinates: a decoder
cannot tell; integrity on the wire is TLS's job, see docs/security.md).

What is expected of each subscriber is computed independently by :func:`oracle`, the
strict decoder plus the name checks, per message.

    .venv/bin/python -m bench.flood [--per-kind 2000] [--seed 1]

Prints the figures per key and ends with ONE JSON line. The baseline, measured in the same
run: the decode time of valid messages, beside the time to refuse each kind of bad one.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import logging
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import msgpack
import numpy as np
import zenoh

from inhand.common import keys, wire
from inhand.common.errors import WireError
from inhand.common.session import free_loopback_port, loopback_config, open_session
from inhand.edge.agent import EdgeAgent
from inhand.edge.config import (
    CalibrateSection,
    EdgeConfig,
    PublishSection,
    SourceSection,
)
from inhand.hub.fusion import GatherError, SensorFusion
from inhand.hub.monitor import Monitor
from inhand.hub.truth import WorldTruth
from inhand.twin.camera import SyntheticCamera
from inhand.twin.render import RenderParams

REPO = Path(__file__).resolve().parents[1]

log = logging.getLogger("bench.flood")
M = TypeVar("M", bound=wire.Message)

KINDS = ("random_bytes", "truncated", "mutated", "wrong_shape", "wrong_kind", "non_finite",
         "future_version", "oversized", "wrong_name")
FLOAT_ARRAYS = frozenset({"pins", "posterior", "servo_positions"})
#: Payloads over wire.MAX_PAYLOAD per generator: each costs a MiB to build and to move, so
#: only a few; the other "oversized" messages break the decoder's row, string and array bounds.
OVER_LIMIT_MAX = 8

RIG = "flood"             # the hub side: fusion, monitor, truth
SENSORS = ("left", "right")
EDGE_RIG = "floodedge"    # the agent under test (its own rig, so its frames do not mix in)
CAM = "cam"
RENDER = RenderParams(width=320, height=240, pin_radius=3.0, surround=False, glints=0)
#: The modules whose log records the flood must not multiply.
SUBSCRIBER_LOGGERS = ("inhand.hub.fusion", "inhand.hub.monitor", "inhand.hub.truth", "inhand.edge.agent",
                      "inhand.twin.camera")


def grid_pins(n_side: int = 6, pitch: float = 36.0) -> np.ndarray:
    """(n_side², 2) float32 px: a grid in the middle of a 320x240 frame."""
    xs = (np.arange(n_side) - (n_side - 1) / 2) * pitch + 159.5
    ys = (np.arange(n_side) - (n_side - 1) / 2) * pitch * 0.8 + 119.5
    return np.array([(x, y) for y in ys for x in xs], np.float32)


# ----------------------------------------------------------------------------- bad messages
def _body(msg: wire.Message) -> dict[str, Any]:
    out: dict[str, Any] = msgpack.unpackb(wire.encode(msg), raw=False)
    return out


def _pack(obj: Any) -> bytes:
    return bytes(msgpack.packb(obj, use_bin_type=True))


def random_name(rng: np.random.Generator, lo: int = 1, hi: int = 12) -> str:
    """A name valid in a key expression (inhand.common.keys.check_name), ``lo``..``hi`` characters."""
    first, rest = "abcdefghijklmnopqrstuvwxyz0123456789", "abcdefghijklmnopqrstuvwxyz0123456789_-"
    n = int(rng.integers(lo, hi + 1))
    return first[int(rng.integers(0, len(first)))] + "".join(
        rest[int(i)] for i in rng.integers(0, len(rest), n - 1))


class BadMessages:
    """Makes bad payloads of each of :data:`KINDS` from one valid ``template`` message.

    ``others``: valid messages of other kinds (for ``wrong_kind``); ``neighbours``: names a
    message may falsely claim (the other real sensors, or rigs) besides random ones.
    """

    def __init__(self, template: wire.Message, rng: np.random.Generator, *,
                 others: Sequence[wire.Message], neighbours: Sequence[str] = ()) -> None:
        self.template = template
        self.rng = rng
        self.others = list(others)
        self.neighbours = list(neighbours)
        self.valid = wire.encode(template)
        self.body = _body(template)
        self.arrays = [k for k, v in self.body.items() if isinstance(v, dict) and set(v) == {"shape", "data"}]
        self._over = 0

    def make(self, kind: str) -> bytes:
        if kind not in KINDS:
            raise ValueError(f"unknown kind {kind!r}: one of {', '.join(KINDS)}")
        maker: Callable[[], bytes] = getattr(self, "_" + kind)
        return maker()

    def _copy(self) -> dict[str, Any]:
        return {k: (dict(v) if isinstance(v, dict) else v) for k, v in self.body.items()}

    def _pick(self, seq: Sequence[Any]) -> Any:
        return seq[int(self.rng.integers(0, len(seq)))]

    def _fields(self) -> list[str]:
        return [k for k in self.body if k not in ("k", "v")]

    def _random_bytes(self) -> bytes:
        return self.rng.bytes(int(self.rng.integers(0, 600)))

    def _truncated(self) -> bytes:
        return self.valid[: int(self.rng.integers(0, len(self.valid)))]

    def _mutated(self) -> bytes:
        b = bytearray(self.valid)
        for _ in range(int(self.rng.integers(1, 5))):
            b[int(self.rng.integers(0, len(b)))] = int(self.rng.integers(0, 256))
        return bytes(b)

    def _wrong_shape(self) -> bytes:
        b = self._copy()
        edits = ["type", "missing", "extra", "not_a_map", "unknown_kind", "version_type"]
        if self.arrays:
            edits += ["rows", "cols", "dims", "short_data", "list_data", "negative", "shape_str"]
        edit = self._pick(edits)
        if edit in ("rows", "cols", "dims", "short_data", "list_data", "negative", "shape_str"):
            name = self._pick(self.arrays)
            arr = b[name]
            shape = list(arr["shape"])
            if edit == "rows":
                arr["shape"] = [shape[0] + int(self.rng.integers(1, 10)), *shape[1:]]
            elif edit == "cols":
                arr["shape"] = [shape[0], 3] if len(shape) == 2 else [shape[0], 2]
            elif edit == "dims":
                arr["shape"] = [shape[0] * (shape[1] if len(shape) == 2 else 1)] if len(shape) == 2 else [shape[0], 1]
            elif edit == "short_data":
                arr["data"] = arr["data"][:-1]
            elif edit == "list_data":
                arr["data"] = list(np.frombuffer(arr["data"], np.uint8)[:8].tolist())
            elif edit == "negative":
                arr["shape"] = [-shape[0], *shape[1:]]
            else:
                arr["shape"] = "x".join(map(str, shape))
        elif edit == "type":
            name = self._pick(self._fields())
            wrong = [v for v in ("x", 7, -1, 3.5, True, None, [1, 2], {"a": 1}, b"\x00")
                     if type(v) is not type(b[name])]
            b[name] = self._pick(wrong)
        elif edit == "missing":
            del b[self._pick(self._fields())]
        elif edit == "extra":
            b[random_name(self.rng)] = 1
        elif edit == "not_a_map":
            return _pack(self._pick([list(b.values())[:5], 42, "pins", None, 1.5]))
        elif edit == "unknown_kind":
            b["k"] = random_name(self.rng)
        else:
            b["v"] = self._pick(["1", 1.0, None, [1], 0, -3])
        return _pack(b)

    def _wrong_kind(self) -> bytes:
        return wire.encode(self._pick(self.others))

    def _non_finite(self) -> bytes:
        b = self._copy()
        value = self._pick([float("nan"), float("inf"), float("-inf")])
        scalars = [k for k, v in b.items() if isinstance(v, float)]
        arrays = [k for k in self.arrays if k in FLOAT_ARRAYS and b[k]["shape"][0] > 0]
        name = self._pick(scalars + arrays)
        if name in scalars:
            b[name] = value
        else:
            data = np.frombuffer(b[name]["data"], "<f4").copy()
            data[int(self.rng.integers(0, data.size))] = value
            b[name]["data"] = data.tobytes()
        return _pack(b)

    def _future_version(self) -> bytes:
        b = self._copy()
        b["v"] = type(self.template).VERSION + int(self.rng.integers(1, 1000))
        if self.rng.random() < 0.5:
            b["added_in_" + str(b["v"])] = 1.0
        return _pack(b)

    def _oversized(self) -> bytes:
        b = self._copy()
        modes = ["long_str", "big_bin", "long_array"]
        if self.arrays:
            modes.append("rows")
        if self._over < OVER_LIMIT_MAX and self.rng.random() < 0.05:
            self._over += 1
            b["pad"] = bytes(wire.MAX_PAYLOAD + int(self.rng.integers(1, 65536)))
            return _pack(b)
        mode = self._pick(modes)
        strings = [k for k, v in b.items() if isinstance(v, str) and k != "k"]
        if mode == "long_str" and strings:
            b[self._pick(strings)] = "x" * int(self.rng.integers(1025, 65536))
        elif mode == "rows":
            rows = wire.MAX_PINS + int(self.rng.integers(1, 200))
            for name in self.arrays:
                cols = b[name]["shape"][1:] or []
                itemsize = 4 if name in FLOAT_ARRAYS else 1
                b[name] = {"shape": [rows, *cols], "data": bytes(rows * (cols[0] if cols else 1) * itemsize)}
        elif mode == "long_array":
            b[self._pick(self._fields())] = list(range(wire.MAX_PINS + 1 + int(self.rng.integers(0, 100))))
        else:
            b[self._pick(self._fields())] = bytes(int(self.rng.integers(1000, 300_000)))
        return _pack(b)

    def _wrong_name(self) -> bytes:
        b = self._copy()
        name = "sensor" if "sensor" in b else "rig"
        choices = [n for n in self.neighbours if n != b[name]]
        b[name] = self._pick(choices) if choices and self.rng.random() < 0.5 else random_name(self.rng)
        return _pack(b)


# ----------------------------------------------------------------------------- the oracle
def decodes(payload: bytes, cls: type[M]) -> M | None:
    """The message if the strict decoder accepts ``payload`` as ``cls``, else None."""
    try:
        return wire.decode(payload, cls)
    except WireError:
        return None


def oracle(payload: bytes, cls: type[wire.Message], rig: str, sensor: str | None = None,
           size: tuple[int, int] | None = None) -> bool:
    """Whether a strict subscriber should accept ``payload``: it decodes as ``cls``, names
    ``rig`` (and ``sensor``), and (for contacts) has the image ``size`` (width, height)."""
    msg = decodes(payload, cls)
    if msg is None:
        return False
    if getattr(msg, "rig", rig) != rig or (sensor is not None and getattr(msg, "sensor", sensor) != sensor):
        return False
    return size is None or (getattr(msg, "width", None), getattr(msg, "height", None)) == size


# ----------------------------------------------------------------------------- valid messages
def pin_frame(rig: str, sensor: str, seq: int, epoch: int, pins: np.ndarray) -> wire.PinFrame:
    now = time.time_ns()
    return wire.PinFrame(rig=rig, sensor=sensor, seq=seq, epoch=epoch, capture_ns=now, width=320,
                         height=240, pins=pins, seen=np.ones(len(pins), np.uint8), publish_ns=now)


def world_state(rig: str, seq: int) -> wire.WorldState:
    return wire.WorldState(rig=rig, seq=seq, time_ns=time.time_ns(), hand="gr2", object_mm=25.0,
                           pose=float(seq % 40) - 20.0, units="deg", grip_force=1.5,
                           servo_positions=np.array([2048.0, 2048.0], np.float32))


def contact(rig: str, sensor: str, seq: int, pins: np.ndarray, width: int = 320,
            height: int = 240) -> wire.SensorContact:
    return wire.SensorContact(rig=rig, sensor=sensor, world_seq=seq, time_ns=time.time_ns(), width=width,
                              height=height, pins=pins, pose=0.0)


def one_of_each_kind(rig: str, pins: np.ndarray) -> list[wire.Message]:
    """One valid message of every kind, to be sent where another kind is expected."""
    now = time.time_ns()
    return [
        pin_frame(rig, "left", 1, 0, pins),
        wire.Reference(rig=rig, sensor="left", time_ns=now, width=320, height=240, pins=pins),
        wire.SensorHealth(rig=rig, sensor="left", time_ns=now, camera="ok", fps=30.0, proc_ms_mean=1.0,
                          proc_ms_p99=2.0, pins_seen=36, pins_total=36, frames=10, drops=0),
        wire.Epoch(rig=rig, epoch=3, time_ns=now),
        wire.HubState(rig=rig, time_ns=now, state="idle", epoch=3),
        world_state(rig, 1),
        contact(rig, "left", 1, pins),
    ]


# ----------------------------------------------------------------------------- the flooded keys
@dataclass(frozen=True)
class KeySpec:
    """A flooded key: the template its bad messages are made from and what its subscriber
    must accept (:func:`oracle`). ``exclude``: payloads not sent in the common flood because
    a test of their own covers them (see tests/hub/test_flood.py)."""

    key: str
    template: wire.Message
    cls: type[wire.Message]
    rig: str
    sensor: str | None
    neighbours: tuple[str, ...]
    size: tuple[int, int] | None = None
    exclude: Callable[[bytes], bool] | None = None


def _contact_of_other_size(payload: bytes) -> bool:
    m = decodes(payload, wire.SensorContact)
    return m is not None and (m.rig, m.sensor) == (EDGE_RIG, CAM) and (m.width, m.height) != (320, 240)


def _world_from_the_future(payload: bytes) -> bool:
    m = decodes(payload, wire.WorldState)
    return m is not None and m.seq > WORLD_TEMPLATE_SEQ


WORLD_TEMPLATE_SEQ = 1


def key_specs(pins: np.ndarray) -> list[KeySpec]:
    """Every key the hub and the agent subscribe to, but liveliness (see flood_liveliness)."""
    specs = [KeySpec(keys.pins(RIG, s), pin_frame(RIG, s, 10**6, 0, pins), wire.PinFrame, RIG, s,
                     tuple(x for x in SENSORS if x != s) + (CAM,)) for s in SENSORS]
    specs.append(KeySpec(keys.hub_epoch(EDGE_RIG), wire.Epoch(rig=EDGE_RIG, epoch=10**6, time_ns=1, move=0.5),
                         wire.Epoch, EDGE_RIG, None, (RIG, "m2", "gr2")))
    specs.append(KeySpec(keys.sim_contact(EDGE_RIG, CAM), contact(EDGE_RIG, CAM, 10**6, pins), wire.SensorContact,
                         EDGE_RIG, CAM, ("left", "right"), size=(320, 240), exclude=_contact_of_other_size))
    specs.append(KeySpec(keys.sim_world(RIG), world_state(RIG, WORLD_TEMPLATE_SEQ), wire.WorldState, RIG, None,
                         (EDGE_RIG, "m2", "gr2"), exclude=_world_from_the_future))
    return specs


@dataclass
class KeyFigures:
    """What was sent on one key, per kind, and the oracle's verdicts."""

    key: str
    sent: Counter[str] = field(default_factory=Counter)
    refused_by_decoder: Counter[str] = field(default_factory=Counter)
    should_refuse: Counter[str] = field(default_factory=Counter)

    @property
    def bad_sent(self) -> int:
        return sum(self.sent.values())

    @property
    def refused_expected(self) -> int:
        return sum(self.should_refuse.values())

    @property
    def decoder_refusals(self) -> int:
        return sum(self.refused_by_decoder.values())

    @property
    def accepted_bad(self) -> int:
        """Bad messages that are well-formed after all (e.g. a mutation inside the pins)."""
        return self.bad_sent - self.refused_expected


def flood_key(session: zenoh.Session, spec: KeySpec, per_kind: int, rng: np.random.Generator,
              kinds: Sequence[str] = KINDS) -> KeyFigures:
    """Send ``per_kind`` bad messages of each of ``kinds`` on ``spec.key`` (BLOCK: none lost)."""
    figures = KeyFigures(spec.key)
    gen = BadMessages(spec.template, rng, neighbours=spec.neighbours,
                      others=[m for m in one_of_each_kind(spec.rig, grid_pins()) if not isinstance(m, spec.cls)])
    pub = session.declare_publisher(spec.key, congestion_control=zenoh.CongestionControl.BLOCK)
    try:
        for kind in kinds:
            for _ in range(per_kind):
                payload = gen.make(kind)
                for _retry in range(100):
                    if spec.exclude is None or not spec.exclude(payload):
                        break
                    payload = gen.make(kind)
                else:
                    continue
                if decodes(payload, spec.cls) is None:
                    figures.refused_by_decoder[kind] += 1
                if not oracle(payload, spec.cls, spec.rig, spec.sensor, spec.size):
                    figures.should_refuse[kind] += 1
                figures.sent[kind] += 1
                pub.put(payload)
    finally:
        pub.undeclare()
    return figures


def flood_liveliness(session: zenoh.Session, rng: np.random.Generator, n: int) -> int:
    """Declare and withdraw ``n`` tokens: of unknown sensors, and (one in four) of the
    configured ones while they are up, claiming their names. Returns the declarations."""
    for i in range(n):
        name = SENSORS[i % len(SENSORS)] if i % 4 == 0 else random_name(rng)
        session.liveliness().declare_token(keys.sensor_token(RIG, name)).undeclare()
    return n


def flood_unknown_sensors(session: zenoh.Session, rng: np.random.Generator, n: int, pins: np.ndarray) -> int:
    """One well-formed frame each on the pin keys of ``n`` sensors nobody configured."""
    for _ in range(n):
        name = random_name(rng)
        session.put(keys.pins(RIG, name), wire.encode(pin_frame(RIG, name, 0, 0, pins)),
                    congestion_control=zenoh.CongestionControl.BLOCK)
    return n


# ----------------------------------------------------------------------------- the system under test
class Feeder:
    """Publishes valid messages ``make(i)`` on ``key`` every ``period`` s from its own thread."""

    def __init__(self, session: zenoh.Session, key: str, make: Callable[[int], wire.Message],
                 period: float) -> None:
        self._pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        self._make = make
        self._period = period
        self._stop = threading.Event()
        self.sent = 0
        self.last: wire.Message | None = None
        self._thread = threading.Thread(target=self._run, name=f"feed {key}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self._period):
            msg = self._make(self.sent)
            self._pub.put(wire.encode(msg))
            self.last = msg
            self.sent += 1

    def stop(self) -> int:
        if not self._stop.is_set():
            self._stop.set()
            self._thread.join(5.0)
            self._pub.undeclare()
        return self.sent


class System:
    """The hub's subscribers on one session; an agent and its synthetic camera on another;
    the valid edges, hub and twin on a third; the flood from a fourth. All on 127.0.0.1."""

    def __init__(self, stack: ExitStack, port: int) -> None:
        self.hub = stack.enter_context(open_session(loopback_config(port)))
        self.edge = stack.enter_context(open_session(loopback_config(connect_ports=[port])))
        self.valid = stack.enter_context(open_session(loopback_config(connect_ports=[port])))
        self.attacker = stack.enter_context(open_session(loopback_config(connect_ports=[port])))
        time.sleep(0.3)  # the links up
        self.pins = grid_pins()
        self.fusion = SensorFusion(self.hub, RIG, SENSORS, buffer=256)
        stack.callback(self.fusion.close)
        self.monitor = Monitor(self.hub, RIG)
        stack.callback(self.monitor.close)
        self.truth = WorldTruth(self.hub, RIG)
        stack.callback(self.truth.close)
        tokens = [self.valid.liveliness().declare_token(keys.sensor_token(RIG, s)) for s in SENSORS]
        stack.callback(lambda: [t.undeclare() for t in tokens])
        # The agent: real detection and tracking on frames its synthetic camera renders.
        self.agent_frames: list[wire.PinFrame] = []
        sub = self.hub.declare_subscriber(keys.pins(EDGE_RIG, CAM), lambda s: self.agent_frames.append(
            wire.decode(s.payload.to_bytes(), wire.PinFrame)))
        stack.callback(sub.undeclare)
        cfg = EdgeConfig(
            rig=EDGE_RIG, sensor=CAM, health_period_s=0.0, frame_timeout_s=1.0, max_frame_age_s=0.5,
            source=SourceSection(kind="synthetic", synthetic=dict(fps=50.0, seed=3, render=dataclasses.asdict(RENDER))),
            calibrate=CalibrateSection(frames=3), publish=PublishSection(preview_hz=0.0),
        )
        self.camera = SyntheticCamera(cfg.source.synthetic, self.edge, EDGE_RIG, CAM)
        self._agent_stop = threading.Event()
        self.agent = EdgeAgent(cfg, self.edge, self.camera, stop=self._agent_stop)
        self.agent_thread = threading.Thread(target=self.agent.run, name="agent", daemon=True)
        stack.callback(self._stop_agent)
        self.feeders = {
            **{keys.pins(RIG, s): Feeder(self.valid, keys.pins(RIG, s),
                                         functools.partial(self._valid_frame, s), 0.002)
               for s in SENSORS},
            keys.sim_world(RIG): Feeder(self.valid, keys.sim_world(RIG),
                                        lambda i: world_state(RIG, WORLD_TEMPLATE_SEQ + 1 + i), 0.01),
            keys.sim_contact(EDGE_RIG, CAM): Feeder(self.valid, keys.sim_contact(EDGE_RIG, CAM),
                                                    lambda i: contact(EDGE_RIG, CAM, i, self.pins), 0.01),
            keys.hub_epoch(EDGE_RIG): Feeder(self.valid, keys.hub_epoch(EDGE_RIG),
                                             lambda i: wire.Epoch(rig=EDGE_RIG, epoch=i + 1, time_ns=time.time_ns()),
                                             0.02),
        }
        stack.callback(self.stop_feeders)
        self.agent_thread.start()

    def _valid_frame(self, sensor: str, i: int) -> wire.PinFrame:
        # A valid edge stamps its frames with the newest epoch the hub announced.
        return pin_frame(RIG, sensor, i, self.fusion.epoch, self.pins)

    def _stop_agent(self) -> None:
        self._agent_stop.set()
        self.agent_thread.join(5.0)

    def stop_feeders(self) -> dict[str, int]:
        return {k: f.stop() for k, f in self.feeders.items()}




def wait_for(cond: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:.1f} s waiting for {what}")
        time.sleep(0.01)


@contextmanager
def system(port: int) -> Iterator[System]:
    with ExitStack() as stack:
        yield System(stack, port)


class Recorder(logging.Handler):
    """Keeps the records of the subscribers' loggers (INFO and up) and of zenoh's (WARNING
    and up: an exception in a callback lands there) while ``active``."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []
        self.active = False
        self._levels: dict[str, int] = {}

    def emit(self, record: logging.LogRecord) -> None:
        if self.active:
            self.records.append(record)

    @contextmanager
    def attached(self) -> Iterator[Recorder]:
        for name, level in [*((n, logging.INFO) for n in SUBSCRIBER_LOGGERS), ("zenoh", logging.WARNING)]:
            lg = logging.getLogger(name)
            self._levels[name] = lg.level
            lg.setLevel(level)
            lg.addHandler(self)
        try:
            yield self
        finally:
            for name, level in self._levels.items():
                logging.getLogger(name).removeHandler(self)
                logging.getLogger(name).setLevel(level)

    def lines(self) -> dict[str, int]:
        """Records per logger: the subscribers' modules, and 'zenoh' for zenoh's own."""
        return dict(Counter("zenoh" if r.name.startswith("zenoh") else r.name for r in self.records))


@dataclass
class FloodResult:
    figures: dict[str, Any]
    records: list[logging.LogRecord]


# ----------------------------------------------------------------------------- the run
def run(per_kind: int, seed: int, port: int) -> FloodResult:
    """Flood every subscribed key with ``per_kind`` messages of every kind while valid
    traffic and gathers go on; returns the figures and the log records of the flood."""
    rng = np.random.default_rng(seed)
    rec = Recorder()
    with rec.attached(), system(port) as s:
        wait_for(lambda: len(s.agent_frames) >= 5, 15.0, "the agent's first frames")
        wait_for(lambda: all(s.fusion.alive.values()), 5.0, "the edges' liveliness tokens")
        gathers = Counter[str]()
        stop = threading.Event()

        def gather_loop() -> None:
            while not stop.is_set():
                epoch = s.fusion.publish_epoch()
                try:
                    g = s.fusion.gather(5, timeout=3.0, epoch=epoch)
                    gathers["ok" if all(p.shape[0] == 5 for p in g.pins.values()) else "failed"] += 1
                except GatherError:
                    gathers["failed"] += 1

        gatherer = threading.Thread(target=gather_loop, name="gathers", daemon=True)
        frames_before = len(s.agent_frames)
        rec.active = True
        t0 = time.perf_counter()
        gatherer.start()
        figures = [flood_key(s.attacker, spec, per_kind, rng) for spec in key_specs(s.pins)]
        n_tokens = flood_liveliness(s.attacker, rng, max(per_kind // 10, 40))
        n_unknown = flood_unknown_sensors(s.attacker, rng, max(per_kind // 10, 40), s.pins)
        flood_s = time.perf_counter() - t0
        stop.set()
        gatherer.join(5.0)
        agent_frames_during = len(s.agent_frames) - frames_before
        time.sleep(0.3)  # valid traffic after the flood, and the last bad messages in flight
        valid_sent = s.stop_feeders()
        unheard = settle(s, figures, valid_sent)
        rec.active = False
        out = summarise(s, figures, valid_sent)
        out["pins_unheard"] = unheard  # sent on the hub's pin keys but not arrived (BLOCK: expect 0)
        last_epoch = s.feeders[keys.hub_epoch(EDGE_RIG)].last
        last_world = s.feeders[keys.sim_world(RIG)].last
        latest = s.truth.latest()
        out.update({
            "bad_sent": sum(f.bad_sent for f in figures),
            "tokens_flooded": n_tokens,
            "unknown_sensor_frames": n_unknown,
            "flood_s": round(flood_s, 3),
            "gathers_ok": gathers["ok"],
            "gathers_failed": gathers["failed"],
            "agent_alive": s.agent_thread.is_alive(),
            "agent_frames_during_flood": agent_frames_during,
            "agent_reconnects": s.agent.stats.reconnects,
            "agent_camera": s.agent.stats.camera,
            "agent_epoch": s.agent.epoch,
            "last_valid_epoch": getattr(last_epoch, "epoch", None),
            "truth_seq": None if latest is None else latest.seq,
            "last_valid_world_seq": getattr(last_world, "seq", None),
            "fusion_alive": dict(s.fusion.alive),
            "fusion_problem_kinds": len(s.fusion.problems.counts),
            "monitor_problem_kinds": len(s.monitor.problems.counts),
            "monitor_streams": len(s.monitor.streams),
        })
    out["bad_per_s"] = round(out["bad_sent"] / out["flood_s"], 1)
    out["log_lines"] = rec.lines()
    return FloodResult(out, rec.records)


def settle(s: System, figures: list[KeyFigures], valid_sent: dict[str, int], timeout: float = 15.0) -> int:
    """Wait (bounded) until the hub has heard every pin message sent, then a little more for
    the subscribers that cannot be counted that way. Returns how many it had not heard (0)."""
    by_key = {f.key: f for f in figures}

    def unheard() -> int:
        return sum(valid_sent[keys.pins(RIG, x)] + by_key[keys.pins(RIG, x)].bad_sent
                   - s.fusion.received[x] - s.fusion.bad[x] for x in SENSORS)

    try:
        wait_for(lambda: unheard() == 0, timeout, "every pin message at the hub")
    except TimeoutError:
        log.warning("%d pin message(s) had not arrived %.1f s after the flood: the figures will show it",
                    unheard(), timeout)
    time.sleep(0.3)
    return unheard()


def summarise(s: System, figures: list[KeyFigures], valid_sent: dict[str, int]) -> dict[str, Any]:
    """One row per (key, subscriber): bad sent, refused (its counter) and what the oracle
    expects; valid sent and delivered where the subscriber sees every message."""
    by_key = {f.key: f for f in figures}
    rows: list[dict[str, Any]] = []

    def row(f: KeyFigures, who: str, refused: int, delivered: int | None) -> None:
        rows.append({"key": f.key, "subscriber": who, "bad_sent": f.bad_sent, "refused": refused,
                     "refused_expected": f.refused_expected, "refused_by_decoder": f.decoder_refusals,
                     "accepted_bad": f.accepted_bad, "valid_sent": valid_sent[f.key],
                     "valid_delivered": delivered, "sent_per_kind": dict(f.sent)})

    for sensor in SENSORS:
        f = by_key[keys.pins(RIG, sensor)]
        row(f, "fusion", s.fusion.bad[sensor], s.fusion.received[sensor] - f.accepted_bad)
        mon = s.monitor.streams.get(sensor)
        row(f, "monitor", mon.bad if mon else 0, (mon.received if mon else 0) - f.accepted_bad)
    # The agent keeps its count of bad epochs in a private OncePerKind (no public figure).
    row(by_key[keys.hub_epoch(EDGE_RIG)], "agent", s.agent._bad.total, None)
    row(by_key[keys.sim_contact(EDGE_RIG, CAM)], "camera", s.camera.bad_messages, None)
    row(by_key[keys.sim_world(RIG)], "truth", s.truth.problems.total, None)
    return {"keys": rows}


def decode_costs(n: int, rng: np.random.Generator) -> dict[str, float]:
    """µs per wire.decode of a valid PinFrame (the baseline) and of each kind of bad one."""
    spec = key_specs(grid_pins())[0]
    gen = BadMessages(spec.template, rng, others=one_of_each_kind(RIG, grid_pins())[1:], neighbours=("right",))
    batches = {"valid": [wire.encode(spec.template)] * n}
    batches.update({kind: [gen.make(kind) for _ in range(n)] for kind in KINDS})
    out: dict[str, float] = {}
    for kind, batch in batches.items():
        t0 = time.perf_counter()
        for p in batch:
            decodes(p, wire.PinFrame)
        out[kind] = round((time.perf_counter() - t0) / len(batch) * 1e6, 2)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    p.add_argument("--per-kind", type=int, default=2000, help="bad messages per kind and key (default 2000)")
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.ERROR, format="%(levelname)s %(name)s: %(message)s")
    for h in logging.getLogger().handlers:  # the subscribers' lines are counted, not shown
        h.setLevel(logging.ERROR)
    res = run(args.per_kind, args.seed, free_loopback_port()).figures
    res["decode_us"] = decode_costs(2000, np.random.default_rng(args.seed))
    print(f"{'key':<34} {'subscriber':<8} {'bad sent':>8} {'refused':>8} {'expected':>8} "
          f"{'valid sent':>10} {'delivered':>9}")
    for r in res["keys"]:
        delivered = "-" if r["valid_delivered"] is None else r["valid_delivered"]
        print(f"{r['key']:<34} {r['subscriber']:<8} {r['bad_sent']:>8} {r['refused']:>8} "
              f"{r['refused_expected']:>8} {r['valid_sent']:>10} {delivered:>9}")
    print(f"{res['bad_sent']} bad messages in {res['flood_s']} s ({res['bad_per_s']:.0f}/s), "
          f"{res['tokens_flooded']} liveliness tokens, {res['unknown_sensor_frames']} unknown sensors; "
          f"gathers meanwhile: {res['gathers_ok']} ok, {res['gathers_failed']} failed; "
          f"agent frames meanwhile: {res['agent_frames_during_flood']}")
    print("log lines per module during the flood:", res["log_lines"])
    print("decode µs per message (valid = the baseline):", res["decode_us"])
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
