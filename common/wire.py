"""The versioned msgpack messages that cross the network, and the only code that decodes them.

Every message is a msgpack map ``{"k": kind, "v": version, ...fields}``. Arrays travel as
``{"shape": [rows, cols], "data": <raw little-endian bytes>}`` (float32 for coordinates,
uint8 for masks), never as lists of floats: a 331-pin frame is ~2.7 KB and packs in a few µs.

Decoding is strict and bounded. Wrong type, unknown kind, a version newer than this code,
missing or unexpected fields, shapes that disagree with the byte count, more than
:data:`MAX_PINS` rows, non-finite values and payloads over :data:`MAX_PAYLOAD` bytes all
raise :class:`inhand.common.errors.WireError` with a message that says what was wrong, and nothing
else. A receiver counts and drops such a message; it is never fatal.

Compatibility rule: a decoder accepts versions ``1..SCHEMA_VERSION`` of a kind; a newer
version is refused (it may mean something this code does not know). Adding a field is a
version bump.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import msgpack
import numpy as np

from inhand.common.errors import WireError
from inhand.common.wire_fields import (
    _COUNT,
    _NAME,
    _NS,
    _SIZE,
    MAX_CLASSES,
    MAX_LIST,
    MAX_MAP,
    MAX_PAYLOAD,
    MAX_PINS,
    MAX_REQUEST,
    MAX_STR,
    _Array,
    _Bool,
    _f,
    _Float,
    _Int,
    _Str,
    _StrList,
    _StrMap,
)

SCHEMA_VERSION = 1

__all__ = [
    "MAX_LIST",
    "MAX_PAYLOAD",
    "MAX_PINS",
    "MAX_REQUEST",
    "SCHEMA_VERSION",
    "Epoch",
    "HubState",
    "JobRequest",
    "JobStatus",
    "Message",
    "PinFrame",
    "Reference",
    "SensorContact",
    "SensorHealth",
    "ServoStates",
    "TruthPose",
    "WireError",
    "WorldState",
    "capture_stamp",
    "decode",
    "encode",
    "stamp_of",
    "problem_kind",
]


# ----------------------------------------------------------------------------- messages
class Message:
    """Base of the wire messages: frozen dataclasses that validate themselves on creation."""

    KIND: ClassVar[str]
    VERSION: ClassVar[int] = 1

    def __post_init__(self) -> None:
        for name, spec, _required in _specs(type(self)):
            object.__setattr__(self, name, spec.check(name, getattr(self, name)))
        self._check()

    def _check(self) -> None:
        """Cross-field checks; raise WireError."""

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray):
                if not (isinstance(b, np.ndarray) and a.shape == b.shape and np.array_equal(a, b)):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True, eq=False)
class PinFrame(Message):
    """One camera frame's tracked pins from one sensor.

    ``pins``: (N, 2) float32, image pixels (x right, y down), in the fixed identity order of
    the sensor's reference pins. ``seen``: (N,) uint8, 1 where the pin was detected in this
    frame (0: its last known position is repeated). ``capture_ns``: the edge's wall clock when
    the frame was captured; ``epoch``: the latest hub epoch the edge had seen at capture.
    """

    KIND: ClassVar[str] = "pins"
    rig: str = _f(_NAME)
    sensor: str = _f(_NAME)
    seq: int = _f(_COUNT)
    epoch: int = _f(_COUNT)
    capture_ns: int = _f(_NS)
    width: int = _f(_SIZE)
    height: int = _f(_SIZE)
    pins: np.ndarray = _f(_Array("<f4", 2))
    seen: np.ndarray = _f(_Array("u1", 0))
    detected: int = _f(_COUNT, 0)  # blobs the detector found (before matching)
    proc_us: int = _f(_COUNT, 0)  # detect + track time on the edge
    publish_ns: int = _f(_NS, 0)

    def _check(self) -> None:
        if self.seen.shape[0] != self.pins.shape[0]:
            raise WireError(
                f"PinFrame: seen mask has {self.seen.shape[0]} entries for {self.pins.shape[0]} pins"
            )


@dataclass(frozen=True, eq=False)
class Reference(Message):
    """A sensor's reference (rest, no contact) pins: the identity order every PinFrame uses.

    ``pins``: (N, 2) float32 px, the per-pin median over ``frames`` frames.
    """

    KIND: ClassVar[str] = "reference"
    rig: str = _f(_NAME)
    sensor: str = _f(_NAME)
    time_ns: int = _f(_NS)
    width: int = _f(_SIZE)
    height: int = _f(_SIZE)
    pins: np.ndarray = _f(_Array("<f4", 2))
    frames: int = _f(_COUNT, 1)


CAMERA_STATES = ("starting", "ok", "lost", "reconnecting", "stopped")


@dataclass(frozen=True, eq=False)
class SensorHealth(Message):
    """An edge agent's health record (served on its health queryable)."""

    KIND: ClassVar[str] = "health"
    rig: str = _f(_NAME)
    sensor: str = _f(_NAME)
    time_ns: int = _f(_NS)
    camera: str = _f(_Str(CAMERA_STATES))
    fps: float = _f(_Float())
    proc_ms_mean: float = _f(_Float())
    proc_ms_p99: float = _f(_Float())
    pins_seen: int = _f(_COUNT)
    pins_total: int = _f(_COUNT)
    frames: int = _f(_COUNT)
    drops: int = _f(_COUNT)
    reconnects: int = _f(_COUNT, 0)
    uptime_s: float = _f(_Float(), 0.0)
    message: str = _f(_Str(max_len=1024), "")


@dataclass(frozen=True, eq=False)
class Epoch(Message):
    """The hub's move counter: published after each move has settled.

    Edges stamp frames with the latest epoch they saw, so the hub can take only frames
    captured after the move without trusting clocks of different machines to agree.
    """

    KIND: ClassVar[str] = "epoch"
    rig: str = _f(_NAME)
    epoch: int = _f(_COUNT)
    time_ns: int = _f(_NS)
    move: float = _f(_Float(), 0.0)  # the commanded move that just settled, in class units
    note: str = _f(_Str(), "")


HUB_STATES = ("idle", "collecting", "validating", "manipulating", "grasping", "releasing", "holding", "error",
              "stopped")


@dataclass(frozen=True, eq=False)
class HubState(Message):
    """The hub's published state: what it does, where it believes the object is."""

    KIND: ClassVar[str] = "hub_state"
    rig: str = _f(_NAME)
    time_ns: int = _f(_NS)
    state: str = _f(_Str(HUB_STATES))
    epoch: int = _f(_COUNT)
    job: str = _f(_Str(), "")
    units: str = _f(_Str(("", "mm", "deg")), "")
    posterior: np.ndarray = _f(_Array("<f4", 0, max_rows=MAX_CLASSES), None)
    estimate: float | None = _f(_Float(optional=True), None)
    target: float | None = _f(_Float(optional=True), None)
    sensors: dict[str, str] = _f(_StrMap(), {})
    progress: float = _f(_Float(), 0.0)  # 0..1 of the current job
    message: str = _f(_Str(max_len=1024), "")

    def __post_init__(self) -> None:
        if self.posterior is None:
            object.__setattr__(self, "posterior", np.zeros(0, np.float32))
        super().__post_init__()


JOB_KINDS = ("collect", "validate", "manipulate", "grasp", "release", "regrasp", "status", "cancel")
JOB_STATES = ("idle", "queued", "running", "done", "failed", "cancelled", "refused")


@dataclass(frozen=True, eq=False)
class JobRequest(Message):
    """A client's request to the hub daemon (a query on ``keys.hub_jobs``).

    ``kind``: ``collect`` (``out``, ``sets``, ``frames``, ``resume``), ``validate`` (``train``,
    ``test``, ``method``, ``iterations``, ``frames``, ``out``), ``manipulate`` (``train``,
    ``test``, ``method``, ``frames``, ``moves``, ``out``; with ``test``: offline), ``grasp`` /
    ``release`` / ``regrasp`` (no fields: the hand takes, lets go of, or takes the object afresh),
    ``status`` / ``cancel`` (``job_id``; "" = the current job). Names (``out``, ``train``,
    ``test``) are folder names inside the daemon's data root, never paths; 0 / "" mean "the
    daemon's configured default". The daemon checks what this schema cannot (names, which fields
    a kind takes) and refuses with a reason.
    """

    KIND: ClassVar[str] = "job_request"
    rig: str = _f(_NAME)
    kind: str = _f(_Str(JOB_KINDS))
    client: str = _f(_NAME, "")  # who asks, for the daemon's log
    job_id: str = _f(_NAME, "")
    out: str = _f(_NAME, "")
    sets: int = _f(_Int(0, 100), 0)
    frames: int = _f(_Int(0, 200), 0)
    resume: bool = _f(_Bool(), False)
    method: str = _f(_NAME, "")
    train: tuple[str, ...] = _f(_StrList(max_items=16), ())
    test: tuple[str, ...] = _f(_StrList(max_items=16), ())
    iterations: int = _f(_Int(0, 20_000), 0)
    moves: int = _f(_Int(0, 100_000), 0)
    time_ns: int = _f(_NS, 0)


@dataclass(frozen=True, eq=False)
class JobStatus(Message):
    """A job's state: the daemon's reply to every :class:`JobRequest` (``refused`` with the
    reason in ``message``, or the job accepted/asked about) and its progress, published on
    ``keys.hub_job_status``. ``progress`` = ``done / total`` (0..1); ``files``: what the job
    wrote, relative to the data root; ``queued``: jobs waiting; ``requests`` / ``refused``:
    the daemon's counts of requests received and refused since it started.
    """

    KIND: ClassVar[str] = "job_status"
    rig: str = _f(_NAME)
    time_ns: int = _f(_NS)
    state: str = _f(_Str(JOB_STATES))
    job_id: str = _f(_NAME, "")
    kind: str = _f(_Str(("", *JOB_KINDS)), "")
    progress: float = _f(_Float(), 0.0)
    done: int = _f(_COUNT, 0)
    total: int = _f(_COUNT, 0)
    out: str = _f(_NAME, "")
    files: tuple[str, ...] = _f(_StrList(max_len=MAX_STR), ())
    message: str = _f(_Str(max_len=1024), "")
    queued: int = _f(_Int(0, 1024), 0)
    requests: int = _f(_COUNT, 0)
    refused: int = _f(_COUNT, 0)

    def _check(self) -> None:
        if not 0.0 <= self.progress <= 1.0:
            raise WireError(f"JobStatus: progress {self.progress} is outside 0..1")


@dataclass(frozen=True, eq=False)
class ServoStates(Message):
    """The hand's servos as the hub daemon last read them (``keys.hub_servos``), for viewers.

    One entry per servo role, in the hand's order: ``position`` ticks, ``norm`` the normalised
    position (0..1), ``load`` a signed fraction of full torque; ``ok`` is 0 where that servo
    could not be read (its values are then 0 and ``errors`` says why). ``time_ns``: when they
    were read. While a job drives the hand the daemon does not read the bus itself (a read would
    wait for the move's lock): it sends what the driver last read in its moves; ``fresh`` is
    False when nothing was read since the previous message (these are the same values again).
    ``grasped`` and the classes are from the last whole reading.
    """

    KIND: ClassVar[str] = "servos"
    rig: str = _f(_NAME)
    time_ns: int = _f(_NS)
    hand: str = _f(_NAME)
    roles: tuple[str, ...] = _f(_StrList(max_items=16))
    position: np.ndarray = _f(_Array("<f4", 0, max_rows=16))
    norm: np.ndarray = _f(_Array("<f4", 0, max_rows=16))
    load: np.ndarray = _f(_Array("<f4", 0, max_rows=16))
    ok: np.ndarray = _f(_Array("u1", 0, max_rows=16))
    errors: tuple[str, ...] = _f(_StrList(max_items=16, max_len=MAX_STR), ())
    grasped: bool = _f(_Bool(), False)
    class_position: float | None = _f(_Float(optional=True), None)
    measured_class: float | None = _f(_Float(optional=True), None)
    faulted: bool = _f(_Bool(), False)
    fresh: bool = _f(_Bool(), True)

    def _check(self) -> None:
        n = len(self.roles)
        for name in ("position", "norm", "load", "ok"):
            got = getattr(self, name).shape[0]
            if got != n:
                raise WireError(f"ServoStates: {name} has {got} entries for {n} servos")
        if self.errors and len(self.errors) != n:
            raise WireError(f"ServoStates: errors has {len(self.errors)} entries for {n} servos")
        if np.abs(self.load).max(initial=0.0) > 2.0:
            raise WireError("ServoStates: a load is outside -2..2 (fractions of full torque)")


@dataclass(frozen=True, eq=False)
class WorldState(Message):
    """The digital twin's ground truth: the object's pose in the hand (never seen by the hub's
    perception, only by evaluation).

    ``pose``: position along the thumb in mm (M2) or orientation in degrees (GR2).
    ``servo_positions``: present positions of the emulated servos, encoder ticks.
    """

    KIND: ClassVar[str] = "world"
    rig: str = _f(_NAME)
    seq: int = _f(_COUNT)
    time_ns: int = _f(_NS)
    hand: str = _f(_NAME)
    object_mm: float = _f(_Float())
    pose: float = _f(_Float())
    units: str = _f(_Str(("mm", "deg")))
    grip_force: float = _f(_Float())
    placement_mm: float = _f(_Float(), 0.0)
    in_contact: bool = _f(_Bool(), True)
    servo_positions: np.ndarray = _f(_Array("<f4", 0, max_rows=16), None)

    def __post_init__(self) -> None:
        if self.servo_positions is None:
            object.__setattr__(self, "servo_positions", np.zeros(0, np.float32))
        super().__post_init__()


@dataclass(frozen=True, eq=False)
class SensorContact(Message):
    """The twin's true (noise-free) pin image positions of one sensor, for its synthetic camera.

    ``pins``: (N, 2) float32 px in reference order; the synthetic camera adds its own noise.
    ``world_seq``: the :class:`WorldState` these pins belong to.
    """

    KIND: ClassVar[str] = "contact"
    rig: str = _f(_NAME)
    sensor: str = _f(_NAME)
    world_seq: int = _f(_COUNT)
    time_ns: int = _f(_NS)
    width: int = _f(_SIZE)
    height: int = _f(_SIZE)
    pins: np.ndarray = _f(_Array("<f4", 2))
    pose: float = _f(_Float())


@dataclass(frozen=True, eq=False)
class TruthPose(Message):
    """The object's pose measured by a truth camera (an overhead camera and an ArUco marker on
    the cylinder's end face; ``inhand-edge truth``), for evaluation only, like the twin's
    :class:`WorldState`.

    ``pose``: position along the thumb in mm (M2) or orientation in degrees (GR2), in the
    hand's frame of the camera's config. ``time_ns``: when the frame was captured.
    ``centre_x_px``/``centre_y_px``, ``angle_deg``, ``side_px``: the marker as seen (pixels, counter-clockwise
    degrees on screen).
    """

    KIND: ClassVar[str] = "truth"
    rig: str = _f(_NAME)
    camera: str = _f(_NAME)
    seq: int = _f(_COUNT)
    time_ns: int = _f(_NS)
    pose: float = _f(_Float())
    units: str = _f(_Str(("mm", "deg")))
    marker_id: int = _f(_COUNT)
    centre_x_px: float = _f(_Float())
    centre_y_px: float = _f(_Float())
    angle_deg: float = _f(_Float())
    side_px: float = _f(_Float())


_SPECS: dict[type, tuple[tuple[str, Any, bool], ...]] = {}


def _specs(cls: type) -> tuple[tuple[str, Any, bool], ...]:
    """(name, field kind, required) per field of a message class, computed once (hot path)."""
    got = _SPECS.get(cls)
    if got is None:
        got = _SPECS[cls] = tuple(
            (
                f.name,
                f.metadata["wire"],
                f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING,
            )
            for f in dataclasses.fields(cls)
        )
    return got


_KINDS: dict[str, type[Message]] = {
    cls.KIND: cls
    for cls in (PinFrame, Reference, SensorHealth, Epoch, HubState, JobRequest, JobStatus, WorldState,
                SensorContact, TruthPose, ServoStates)
}

M = TypeVar("M", bound=Message)

_VALUES = re.compile(r"'[^']*'|\"[^\"]*\"|\[[^\]]*\]|\([^)]*\)|-?\d+(\.\d+)?(e-?\d+)?")


def problem_kind(exc: BaseException) -> str:
    """A short category of a decoding error for once-per-kind logging and counting.

    Error messages carry values the sender chose (an unknown kind string, sizes, names); they
    are replaced by ``_`` so that a flood of distinct bad values is still one kind.
    """
    head = str(exc).split(":")[0]
    return _VALUES.sub("_", head)[:48]


# ----------------------------------------------------------------------------- codec
def encode(msg: Message) -> bytes:
    """Serialise a message to msgpack bytes."""
    body: dict[str, Any] = {"k": msg.KIND, "v": msg.VERSION}
    for name, spec, _required in _specs(type(msg)):
        body[name] = spec.pack(getattr(msg, name))
    return msgpack.packb(body, use_bin_type=True)


def decode(data: bytes | bytearray | memoryview, expect: type[M] | None = None) -> M:
    """Parse msgpack bytes into a message, checking everything.

    ``expect``: the message class the caller listens for; another kind is an error.
    Raises :class:`WireError` (only) on anything malformed.
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise WireError(f"payload must be bytes, got {type(data).__name__}")
    if len(data) > MAX_PAYLOAD:
        raise WireError(f"payload of {len(data)} bytes exceeds the limit of {MAX_PAYLOAD}")
    try:
        body = msgpack.unpackb(
            bytes(data),
            raw=False,
            strict_map_key=True,
            max_str_len=MAX_PAYLOAD,
            max_bin_len=MAX_PAYLOAD,
            max_array_len=MAX_PINS,
            max_map_len=MAX_MAP,
            max_ext_len=0,
        )
    except Exception as exc:  # msgpack raises a zoo of types (ValueError, ExtraData, ...)
        raise WireError(f"not a valid msgpack message: {type(exc).__name__}: {exc}") from None
    if not isinstance(body, dict):
        raise WireError(f"message must be a map, got {type(body).__name__}")
    kind, version = body.get("k"), body.get("v")
    if not isinstance(kind, str) or kind not in _KINDS:
        raise WireError(f"unknown message kind {kind!r}")
    cls = _KINDS[kind]
    if expect is not None and cls is not expect:
        raise WireError(f"expected a {expect.KIND!r} message, got {kind!r}")
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise WireError(f"{kind}: bad version {version!r}")
    if version > cls.VERSION:
        raise WireError(
            f"{kind}: version {version} is newer than this software understands "
            f"({cls.VERSION}); upgrade inhand on this machine"
        )
    specs = _specs(cls)
    if len(body) > len(specs) + 2 or not body.keys() - {"k", "v"} <= {n for n, _, _ in specs}:
        extra = set(body) - {n for n, _, _ in specs} - {"k", "v"}
        raise WireError(f"{kind}: unexpected fields {sorted(map(str, extra))}")
    kwargs: dict[str, Any] = {}
    for name, _spec, required in specs:
        if name in body:
            kwargs[name] = body[name]
        elif required:
            raise WireError(f"{kind}: missing field {name!r}")
    try:
        return cls(**kwargs)  # type: ignore[return-value]
    except WireError:
        raise
    except Exception as exc:  # defensive: a validator must never leak another type
        raise WireError(f"{kind}: {type(exc).__name__}: {exc}") from None


def capture_stamp(capture_ns: int) -> bytes:
    """The attachment a raw payload (a camera preview's JPEG) carries its capture time in:
    wall clock ns, 8 bytes little-endian (:func:`stamp_of` reads it)."""
    return int(capture_ns).to_bytes(8, "little", signed=True)


def stamp_of(attachment: bytes | None) -> int | None:
    """The capture time :func:`capture_stamp` wrote, or None for no, a malformed or an
    implausible attachment (before 2001 or after 2100: a foreign or damaged one)."""
    if attachment is None or len(attachment) != 8:
        return None
    ns = int.from_bytes(attachment, "little", signed=True)
    return ns if 978_307_200 * 10**9 <= ns < 4_102_444_800 * 10**9 else None
