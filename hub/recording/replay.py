"""Reading a recording back, and re-running a manipulation's perception and filter on it.

:func:`read_recording` reads an MCAP file in file order (so a recording cut off by a crash is
read up to its last complete chunk) and decodes it with ``mcap-ros2-support``'s decoder, a
reader the project did not write. :func:`replay` refits the recorded method on the training
files attached to the recording, feeds the loop of :mod:`inhand.hub.manipulation.loop` the pin
frames each decision used (minus the rest pins in force then) and compares its estimates with
the recorded ones: the same model on the same frames gives the same estimates.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from inhand.common.errors import InhandError
from inhand.hub.dataset import DatasetError, load_feature_sets
from inhand.hub.manipulation.loop import FilterConfig, ManipulationRun, manipulate
from inhand.hub.perception.features import FeatureSet
from inhand.hub.perception.improved import make_method
from inhand.hub.recording import schemas
from inhand.hub.tasks import join_training, measured_class_values

log = logging.getLogger(__name__)

__all__ = ["Recording", "ReplayError", "ReplayResult", "read_recording", "replay"]


class ReplayError(InhandError, ValueError):
    """A file that cannot be replayed (not MCAP, damaged, not an inhand recording); says which and why."""


@dataclass
class Frame:
    """One recorded pin frame, with the rest pins in force when it was written."""

    epoch: int
    move: int
    deflection: bool
    xy: np.ndarray  # (N, 2) float64
    reference: np.ndarray | None


@dataclass
class Recording:
    """What a recording holds: metadata by name, attachments by name, the decoded messages of
    each topic (counts), the pin frames per sensor and the moves; ``complete`` is False for a
    file that ends early (cut off by a crash: read up to its last complete chunk)."""

    path: Path
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    types: dict[str, str] = field(default_factory=dict)
    frames: dict[str, list[Frame]] = field(default_factory=dict)
    moves: list[Any] = field(default_factory=list)
    complete: bool = True
    problem: str = ""

    def run(self) -> dict[str, Any]:
        """The ``inhand.run`` metadata, its JSON values decoded."""
        out: dict[str, Any] = {}
        for k, v in self.metadata.get("inhand.run", {}).items():
            try:
                out[k] = json.loads(v)
            except ValueError:
                out[k] = v
        return out


def read_recording(path: str | Path) -> Recording:
    """Every record of ``path``, in file order; :class:`ReplayError` for a file that is not MCAP,
    not an inhand recording or damaged before its end. A file cut off mid-record (a crash) is
    read up to there (``complete`` False)."""
    from mcap.exceptions import EndOfFile, InvalidMagic, McapError
    from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    from mcap_ros2.decoder import DecoderFactory

    p = Path(path)
    rec = Recording(p)
    if not p.is_file():
        raise ReplayError(f"{p}: no such file")
    factory = DecoderFactory()
    schemas_by_id: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    refs: dict[str, np.ndarray] = {}
    with p.open("rb") as f:
        reader = StreamReader(f, skip_magic=False, validate_crcs=True)
        try:
            for r in reader.records:
                if isinstance(r, Schema):
                    schemas_by_id[r.id] = r
                elif isinstance(r, Channel):
                    channels[r.id] = r
                elif isinstance(r, Metadata):
                    rec.metadata[r.name] = dict(r.metadata)
                elif isinstance(r, Attachment):
                    rec.attachments[r.name] = bytes(r.data)
                elif isinstance(r, Message):
                    ch = channels[r.channel_id]
                    schema = schemas_by_id[ch.schema_id]
                    decode = factory.decoder_for(ch.message_encoding, schema)
                    if decode is None:
                        raise ReplayError(f"{p}: channel {ch.topic} is not ROS 2 (CDR) encoded: not an inhand "
                                          "recording")
                    _take(rec, ch.topic, schema.name, decode(r.data), refs)
                elif isinstance(r, Footer):
                    break
            else:
                rec.complete, rec.problem = False, "it has no footer"
        except InvalidMagic:
            raise ReplayError(f"{p}: not an MCAP file (no MCAP magic at its start)") from None
        except EndOfFile:
            rec.complete, rec.problem = False, "it ends in the middle of a record (cut off?)"
        except ReplayError:
            raise
        except (McapError, KeyError, ValueError, OSError, Exception) as exc:
            raise ReplayError(f"{p}: damaged MCAP file ({type(exc).__name__}: {exc})") from None
    info = rec.metadata.get("inhand.recording")
    if info is None:
        raise ReplayError(f"{p}: an MCAP file, but not an inhand recording (no inhand.recording metadata)")
    if info.get("format") != schemas.FORMAT:
        raise ReplayError(f"{p}: recording format {info.get('format')!r}, this software reads {schemas.FORMAT!r}")
    if not rec.complete:
        log.warning("%s: %s; read up to its last complete record", p, rec.problem)
    return rec


def _take(rec: Recording, topic: str, type_name: str, msg: Any, refs: dict[str, np.ndarray]) -> None:
    rec.counts[topic] = rec.counts.get(topic, 0) + 1
    rec.types[topic] = type_name
    if type_name == "inhand_msgs/msg/Reference":
        refs[msg.sensor] = np.column_stack([np.asarray(msg.x, np.float64), np.asarray(msg.y, np.float64)])
    elif type_name == "inhand_msgs/msg/PinFrame":
        xy = np.column_stack([np.asarray(msg.x, np.float64), np.asarray(msg.y, np.float64)])
        rec.frames.setdefault(msg.sensor, []).append(
            Frame(int(msg.epoch), int(msg.move), bool(msg.deflection), xy, refs.get(msg.sensor)))
    elif type_name == "inhand_msgs/msg/Move":
        rec.moves.append(msg)


class ReplayEnvironment:
    """The loop's environment over a recording: each observation the frames a recorded decision
    used; the hand's position follows the recorded positions (the recorded world)."""

    def __init__(self, observations: Sequence[np.ndarray], moves: Sequence[Any], n_classes: int) -> None:
        self.observations = observations
        self.moves = moves
        self.n_classes = n_classes
        self.t = 0
        self._pos = int(moves[0].position)

    def observe(self) -> np.ndarray:
        return self.observations[self.t]

    def move(self, steps: int) -> None:
        nxt = self.t + 1
        self._pos = int(self.moves[nxt].position) if nxt < len(self.moves) else self._pos + steps
        self.t = nxt

    def position(self) -> int:
        return self._pos

    def true_location(self) -> float | None:
        if self.t == 0:
            return None
        v = float(self.moves[self.t - 1].true_location)
        return v if np.isfinite(v) else None


class OfflineReplayEnvironment(ReplayEnvironment):
    """An offline run's frames came from test sets: their direction is the recorded one."""

    def frames_direction(self) -> int:
        return int(self.moves[self.t].direction)


@dataclass(frozen=True)
class ReplayResult:
    """The recorded and the replayed estimates (label units), per move."""

    mode: str
    method: str
    units: str
    recorded: np.ndarray
    replayed: np.ndarray
    commands_recorded: np.ndarray
    commands_replayed: np.ndarray
    complete: bool
    run: ManipulationRun

    @property
    def max_difference(self) -> float:
        return float(np.max(np.abs(self.recorded - self.replayed))) if self.recorded.size else 0.0

    @property
    def same(self) -> bool:
        return bool(np.array_equal(self.recorded, self.replayed))

    def as_dict(self) -> dict[str, object]:
        return {"mode": self.mode, "method": self.method, "units": self.units, "moves": int(self.recorded.size),
                "same_estimates": self.same, "max_difference": self.max_difference, "complete": self.complete,
                "same_commands": bool(np.array_equal(self.commands_recorded, self.commands_replayed)),
                "recorded": self.recorded.tolist(), "replayed": self.replayed.tolist()}


def _training(rec: Recording, run: dict[str, Any]) -> FeatureSet:
    names = list(run.get("train_attachments") or [])
    missing = [n for n in names if n not in rec.attachments]
    if not names or missing:
        raise ReplayError(f"{rec.path}: the training files are not attached ({', '.join(missing) or 'none'}): "
                          "cannot refit the model")
    with tempfile.TemporaryDirectory(prefix="inhand-replay-") as tmp:
        paths = []
        for n in names:
            p = Path(tmp) / Path(n).name
            p.write_bytes(rec.attachments[n])
            paths.append(p)
        try:
            if run.get("train_join") == "files":  # as manipulate --offline joins them
                fs = join_training([load_feature_sets([p])[0] for p in paths])
            else:
                fs, _ = load_feature_sets(paths)
        except DatasetError as exc:
            raise ReplayError(f"{rec.path}: an attached training file does not load: {exc}") from None
    if run.get("class_value_mode") == "measured":
        fs = dataclasses.replace(fs, class_values=measured_class_values(fs))
    return fs


def observations(rec: Recording, run: dict[str, Any]) -> list[np.ndarray]:
    """Each recorded decision's features (K, F): its frames of each sensor in feature order,
    minus the rest pins in force then (offline: the recorded deflections)."""
    sensors = list(run["sensors"])
    offline = run.get("mode") == "offline"
    out = []
    for m in rec.moves:
        parts = []
        for s in sensors:
            fr = [f for f in rec.frames.get(s, []) if f.move == int(m.move) and (offline or f.epoch == int(m.epoch))]
            if not fr:
                raise ReplayError(f"{rec.path}: move {m.move} has no frames of sensor {s} recorded")
            if offline:
                parts.append(np.stack([f.xy for f in fr]))
            else:
                if fr[0].reference is None:
                    raise ReplayError(f"{rec.path}: sensor {s}'s rest pins were not recorded before its frames")
                parts.append(np.stack([f.xy - f.reference for f in fr]))
        k = {p.shape[0] for p in parts}
        if len(k) != 1:
            raise ReplayError(f"{rec.path}: move {m.move} has unequal frame counts per sensor {sorted(k)}")
        out.append(np.concatenate(parts, axis=1).reshape(k.pop(), -1))
    return out


def replay(rec: Recording, method: str | None = None) -> ReplayResult:
    """Refit the recorded method (or ``method``) on the attached training files and re-run the
    filter on the recorded frames; the moves of a cut-off recording up to its last complete one."""
    run = rec.run()
    mode = run.get("mode")
    if mode not in ("online", "offline"):
        raise ReplayError(f"{rec.path}: a {mode or 'unknown'} recording holds no manipulation to replay")
    if not rec.moves:
        raise ReplayError(f"{rec.path}: no complete move recorded")
    name = method or str(run["method"])
    train = _training(rec, run)
    try:
        model = make_method(name).fit_set(train)
    except ValueError as exc:
        raise ReplayError(f"{rec.path}: cannot fit {name!r} on the attached training files: {exc}") from None
    f = dict(run["filter"])
    if f.get("kernel") is not None:
        f["kernel"] = tuple(float(v) for v in f["kernel"])
    filt = FilterConfig(**f)
    values = np.asarray(run["class_values"], np.float64)
    obs = observations(rec, run)
    env_type = OfflineReplayEnvironment if mode == "offline" else ReplayEnvironment
    env = env_type(obs, rec.moves, values.size)
    targets = np.asarray([m.target for m in rec.moves], np.float64)
    out = manipulate(env, model, targets, values, filt, units=str(run.get("units", "")))
    return ReplayResult(
        mode=str(mode), method=name, units=str(run.get("units", "")),
        recorded=np.asarray([m.estimate for m in rec.moves], np.float64), replayed=out.estimates,
        commands_recorded=np.asarray([m.command for m in rec.moves], int), commands_replayed=out.commands,
        complete=rec.complete, run=out)
