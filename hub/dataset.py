"""The dataset file: one self-describing ``.npz`` file per training (or test) set.

A set is the frames of every sensor at every location class of one pass through the range
(seed 000: 40 classes x 15 frames, seed 001: 40 x 10), or frames imported from recorded images.
The file is a plain numpy ``.npz`` (a zip of ``.npy`` arrays, no pickles) holding a JSON header
and the arrays; ``docs/datasets.md`` documents every entry so that other tools can read it.

Writes are atomic: the file is written under a hidden temporary name in the same folder,
flushed and fsynced, then renamed over the target, so a crash leaves either the old file or no
file, never one that looks complete. A sha256 over the header and the arrays is stored beside
them and verified on load; any unreadable, truncated, altered or foreign file raises
:class:`DatasetError` naming the file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import hashlib
import json
import logging
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from inhand.common import __version__
from inhand.common.atomic import atomic_file
from inhand.common.errors import InhandError
from inhand.hub.perception.features import FeatureSet, feature_names

log = logging.getLogger(__name__)

FORMAT = "inhand-dataset"
FORMAT_VERSION = 1
UNITS = ("mm", "deg")
PARTIAL_SUFFIX = ".partial"
# ``extra["direction"]`` of a set (written by collect) as FeatureSet.directions' sign.
DIRECTION_SIGN = {"up": 1, "down": -1}

# name -> (dtype, shape template); S frames, P pins (all sensors), C classes, Q sensors, D pose fields.
ARRAYS: dict[str, tuple[str, tuple[str, ...]]] = {
    "pins": ("<f8", ("S", "P", "2")),
    "reference": ("<f8", ("P", "2")),
    "deflections": ("<f8", ("S", "P", "2")),
    "seen": ("|b1", ("S", "P")),
    "labels": ("<f8", ("S",)),
    "classes": ("<i4", ("S",)),
    "class_values": ("<f8", ("C",)),
    "epochs": ("<i8", ("S",)),
    "capture_ns": ("<i8", ("S", "Q")),
}
OPTIONAL_ARRAYS: dict[str, tuple[str, tuple[str, ...]]] = {
    "true_pose": ("<f8", ("S", "D")),
}


class DatasetError(InhandError, ValueError):
    """A dataset file is missing, truncated, corrupt, altered or not a dataset; names the file."""


class DiskFullError(InhandError, OSError):
    """No space left (or the quota is used up) writing a file; names it. Nothing partial is left.

    An ``OSError`` with ``errno`` ENOSPC or EDQUOT, so callers that test for those still work.
    """

    def __init__(self, path: str | Path, code: int = errno.ENOSPC) -> None:
        self.message = (f"{path}: the disk is full (no space left on its file system) writing this file; "
                        "nothing was written: free space and write it again")
        super().__init__(code, self.message, str(path))

    def __str__(self) -> str:
        return self.message


DISK_FULL = (errno.ENOSPC, errno.EDQUOT)


@dataclass(frozen=True)
class Sensor:
    """One sensor of the rig as stored: its name and its pin count, in feature order."""

    name: str
    n_pins: int


@dataclass(frozen=True, eq=False)
class Dataset:
    """One set of labelled frames with everything needed to reuse it without its context.

    Arrays (S frames, P = total pins over sensors, in the feature order of
    :mod:`inhand.hub.perception.features`): ``pins`` (S, P, 2) px; ``reference`` (P, 2) rest pins px;
    ``deflections`` (S, P, 2) px = pins - reference; ``seen`` (S, P) whether the tracker saw
    each pin in that frame; ``labels`` (S,) location in ``units``; ``classes`` (S,) class index
    0..C-1; ``class_values`` (C,) each class's nominal location in ``units``; ``epochs`` (S,)
    the hub's move counter (the frames of one move share it); ``capture_ns`` (S, Q) each
    sensor's capture time, its own clock, ns; ``true_pose`` (S, D) or None, the twin's pose of
    the object per frame, fields named by ``true_pose_fields``; ``label_field`` names the
    ``true_pose`` field that is the true value of ``labels`` when there is one.
    """

    pins: np.ndarray
    reference: np.ndarray
    deflections: np.ndarray
    seen: np.ndarray
    labels: np.ndarray
    classes: np.ndarray
    class_values: np.ndarray
    epochs: np.ndarray
    capture_ns: np.ndarray
    sensors: tuple[Sensor, ...]
    units: str
    label_name: str = "location"
    hand: str = ""
    object: str = ""
    rig: str = ""
    frames_per_move: int | None = None
    true_pose: np.ndarray | None = None
    true_pose_fields: tuple[str, ...] = ()
    label_field: str | None = None
    software_version: str = __version__
    created_utc: str = ""
    extra: Mapping[str, Any] = field(default_factory=dict)
    sha256: str = ""  # of the file it was loaded from (not stored in the file itself)

    def __post_init__(self) -> None:
        problems = _shape_problems(self)
        if problems:
            raise ValueError("inconsistent dataset: " + "; ".join(problems))

    @classmethod
    def create(
        cls,
        pins: np.ndarray,
        reference: np.ndarray,
        labels: np.ndarray,
        classes: np.ndarray,
        class_values: np.ndarray,
        sensors: Sequence[Sensor],
        units: str,
        *,
        seen: np.ndarray | None = None,
        epochs: np.ndarray | None = None,
        capture_ns: np.ndarray | None = None,
        **meta: Any,
    ) -> Dataset:
        """A dataset from pins (S, P, 2) px and rest pins (P, 2) px; deflections are computed.

        Missing ``seen`` means all seen; missing ``epochs`` gives each frame its own move;
        missing ``capture_ns`` is zeros. ``meta`` takes the remaining fields by name.
        """
        pins = np.asarray(pins, dtype=np.float64)
        reference = np.asarray(reference, dtype=np.float64)
        s = pins.shape[0]
        q = len(sensors)
        meta.setdefault("created_utc", datetime.now(UTC).isoformat(timespec="seconds"))
        if meta.get("true_pose") is not None:
            meta["true_pose"] = np.asarray(meta["true_pose"], dtype=np.float64)
        meta["true_pose_fields"] = tuple(meta.get("true_pose_fields", ()))
        return cls(
            pins=pins,
            reference=reference,
            deflections=pins - reference,
            seen=np.ones(pins.shape[:2], bool) if seen is None else np.asarray(seen, dtype=bool),
            labels=np.asarray(labels, dtype=np.float64),
            classes=np.asarray(classes, dtype=np.int32),
            class_values=np.asarray(class_values, dtype=np.float64),
            epochs=np.arange(s, dtype=np.int64) if epochs is None else np.asarray(epochs, dtype=np.int64),
            capture_ns=(np.zeros((s, q), np.int64) if capture_ns is None
                        else np.asarray(capture_ns, dtype=np.int64).reshape(s, q)),
            sensors=tuple(sensors),
            units=units,
            **meta,
        )

    @property
    def n_frames(self) -> int:
        return int(self.pins.shape[0])

    @property
    def n_classes(self) -> int:
        return int(self.class_values.shape[0])

    @property
    def sensor_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.sensors)

    @property
    def pin_counts(self) -> tuple[int, ...]:
        return tuple(s.n_pins for s in self.sensors)

    def features(self) -> np.ndarray:
        """Deflection features ``(S, F)`` px, ``F = 2 P``, in the documented feature order."""
        return self.deflections.reshape(self.n_frames, -1)

    def feature_names(self) -> list[str]:
        return feature_names(self.sensor_names, self.pin_counts)

    def truth(self) -> np.ndarray:
        """The best known location of each frame ``(S,)``: the twin's pose if stored, else ``labels``."""
        if self.true_pose is not None and self.label_field in self.true_pose_fields:
            return self.true_pose[:, self.true_pose_fields.index(self.label_field)]
        return self.labels

    def feature_set(self, group: int = 0) -> FeatureSet:
        """The frames as the models see them; ``group`` tags this set for cross-validation."""
        return FeatureSet(
            X=self.features(), classes=self.classes.astype(np.int64), labels=self.truth(),
            moves=self.epochs, groups=np.full(self.n_frames, group, np.int64),
            class_values=self.class_values, units=self.units,
            directions=np.full(self.n_frames, DIRECTION_SIGN.get(str(self.extra.get("direction")), 0), np.int8),
        )

    def header(self) -> dict[str, Any]:
        """The JSON header (without the array manifest) describing this set."""
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "software_version": self.software_version,
            "created_utc": self.created_utc,
            "units": self.units,
            "label_name": self.label_name,
            "hand": self.hand,
            "object": self.object,
            "rig": self.rig,
            "frames_per_move": self.frames_per_move,
            "sensors": [{"name": s.name, "n_pins": s.n_pins} for s in self.sensors],
            "n_frames": self.n_frames,
            "n_classes": self.n_classes,
            "true_pose_fields": list(self.true_pose_fields),
            "label_field": self.label_field,
            "feature_order": "sensor, pin, axis (x then y): feature 2*(offset_s+i)+a",
            "extra": dict(self.extra),
        }

    def arrays(self) -> dict[str, np.ndarray]:
        """The stored arrays by name, in their on-disk dtypes."""
        out = {name: np.ascontiguousarray(getattr(self, name), dtype=np.dtype(dt))
               for name, (dt, _) in ARRAYS.items()}
        if self.true_pose is not None:
            out["true_pose"] = np.ascontiguousarray(self.true_pose, dtype="<f8")
        return out


def _shape_problems(ds: Dataset) -> list[str]:
    s, p = ds.pins.shape[:2] if ds.pins.ndim == 3 else (-1, -1)
    dims = {"S": s, "P": p, "2": 2, "C": ds.class_values.shape[0] if ds.class_values.ndim == 1 else -1,
            "Q": len(ds.sensors), "D": len(ds.true_pose_fields)}
    problems = []
    specs = dict(ARRAYS)
    if ds.true_pose is not None:
        specs.update(OPTIONAL_ARRAYS)
    for name, (_, template) in specs.items():
        want = tuple(dims[t] for t in template)
        got = np.shape(getattr(ds, name))
        if got != want:
            problems.append(f"{name} has shape {got}, expected {want} ({'x'.join(template)})")
    if ds.units not in UNITS:
        problems.append(f"units must be one of {UNITS}, got {ds.units!r}")
    if sum(x.n_pins for x in ds.sensors) != p:
        problems.append(f"sensors have {sum(x.n_pins for x in ds.sensors)} pins in all but pins has {p}")
    if len({x.name for x in ds.sensors}) != len(ds.sensors):
        problems.append("sensor names must be distinct")
    if ds.classes.size and (ds.classes.min() < 0 or ds.classes.max() >= dims["C"]):
        problems.append(f"classes must lie in 0..{dims['C'] - 1}")
    for name in ("pins", "reference", "labels", "class_values"):
        if not np.isfinite(getattr(ds, name)).all():
            problems.append(f"{name} contains NaN or infinity")
    if ds.label_field is not None and ds.true_pose is not None and ds.label_field not in ds.true_pose_fields:
        problems.append(f"label_field {ds.label_field!r} is not one of true_pose_fields {ds.true_pose_fields}")
    return problems


def checksum(header_bytes: bytes, arrays: Mapping[str, np.ndarray]) -> str:
    """sha256 hex of the header bytes followed by each array's raw C-order bytes, arrays in name order.

    Shapes and dtypes are covered because the header's ``arrays`` manifest lists them.
    """
    h = hashlib.sha256(header_bytes)
    for name in sorted(arrays):
        h.update(np.ascontiguousarray(arrays[name]).tobytes())
    return h.hexdigest()


def write_npz_atomic(path: Path, arrays: Mapping[str, np.ndarray], compressed: bool = False) -> None:
    """Write ``arrays`` as an ``.npz`` at ``path`` so that a crash never leaves a complete-looking file.

    The data go to a hidden ``.<name>.<random>.partial`` file in the same folder (same file
    system, so the rename is atomic), are fsynced, then renamed over ``path``; the folder is
    fsynced so the rename itself survives a power cut.
    """
    path = Path(path)
    members: dict[str, Any] = dict(arrays)
    try:
        with atomic_file(path, "wb", suffix=PARTIAL_SUFFIX) as f:
            if compressed:
                np.savez_compressed(f, **members)
            else:
                np.savez(f, **members)
    except OSError as exc:
        if exc.errno in DISK_FULL:
            raise DiskFullError(path, exc.errno) from exc
        raise


def remove_partials(path: str | Path) -> list[Path]:
    """Delete the leftovers of interrupted writes of ``path`` (``.<name>.*.partial`` beside it).

    A process killed while writing leaves one (never a file under the real name); returns
    what was deleted.
    """
    path = Path(path)
    gone = []
    for p in path.parent.glob(f".{path.name}.*{PARTIAL_SUFFIX}"):
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
            gone.append(p)
    if gone:
        log.info("removed %d leftover(s) of interrupted writes of %s", len(gone), path)
    return gone


def save_dataset(dataset: Dataset, path: str | Path) -> str:
    """Write ``dataset`` to ``path`` (conventionally ``*.npz``) atomically; returns its sha256."""
    path = Path(path)
    arrays = dataset.arrays()
    header = dataset.header()
    header["arrays"] = {k: {"dtype": a.dtype.str, "shape": list(a.shape)} for k, a in sorted(arrays.items())}
    try:
        header_bytes = json.dumps(header, sort_keys=True, allow_nan=False).encode()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"dataset metadata for {path} is not plain JSON (str, number, list, dict): {exc}") from exc
    digest = checksum(header_bytes, arrays)
    write_npz_atomic(path, {
        "header": np.frombuffer(header_bytes, dtype=np.uint8),
        "sha256": np.frombuffer(digest.encode(), dtype=np.uint8),
        **arrays,
    })
    log.info("wrote dataset %s (%d frames, %d classes, sensors %s)",
             path, dataset.n_frames, dataset.n_classes, ",".join(dataset.sensor_names))
    return digest


def _read_npz(path: Path) -> tuple[bytes, str, dict[str, np.ndarray]]:
    if not path.is_file():
        raise DatasetError(f"{path}: no such dataset file")
    if path.name.endswith(PARTIAL_SUFFIX):
        raise DatasetError(f"{path}: this is the leftover of an interrupted write, not a dataset; delete it")
    # Say what the file is before numpy does: it would call a text file "pickled data" and
    # fail on a single .npy array with an unrelated error.
    try:
        with path.open("rb") as f:
            magic = f.read(6)
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read the dataset file: {exc.strerror or exc}") from None
    if not magic:
        raise DatasetError(f"{path}: the dataset file is empty (0 bytes): a write that never completed? "
                           "collect or copy it again")
    if magic == b"\x93NUMPY":
        raise DatasetError(f"{path}: is a single numpy array (.npy), not an inhand dataset (.npz)")
    if not magic.startswith(b"PK"):
        raise DatasetError(f"{path}: not an inhand dataset: it is not an .npz (zip) file at all "
                           f"(it starts with {magic!r}); was another kind of file given?")
    try:
        with np.load(path, allow_pickle=False) as z:
            if not isinstance(z, np.lib.npyio.NpzFile):
                raise DatasetError(f"{path}: is a single numpy array, not an inhand dataset (.npz)")
            names = set(z.files)
            if "header" not in names or "sha256" not in names:
                raise DatasetError(f"{path}: is an .npz without an inhand dataset header; not a dataset")
            contents = {k: z[k] for k in names}
    except DatasetError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as exc:
        # np.load of a non-numpy file raises ValueError (it would need pickle); a truncated zip
        # raises BadZipFile or EOFError; a damaged member a CRC or zlib error.
        raise DatasetError(f"{path}: not a readable dataset file (truncated or not an .npz?): {exc}") from exc
    except Exception as exc:  # zlib.error and friends on a damaged member
        raise DatasetError(f"{path}: damaged dataset file: {exc}") from exc
    header_bytes = bytes(contents.pop("header"))
    digest = bytes(contents.pop("sha256")).decode("ascii", errors="replace")
    return header_bytes, digest, contents


def load_dataset(path: str | Path) -> Dataset:
    """Read and verify a dataset written by :func:`save_dataset`."""
    path = Path(path)
    header_bytes, digest, arrays = _read_npz(path)
    try:
        header = json.loads(header_bytes.decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: dataset header is not valid JSON: {exc}") from exc
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        fmt = header.get("format") if isinstance(header, dict) else None
        raise DatasetError(f"{path}: not an inhand dataset (format {fmt!r}, expected {FORMAT!r})")
    if header.get("format_version") != FORMAT_VERSION:
        raise DatasetError(
            f"{path}: dataset format version {header.get('format_version')} is not supported by this "
            f"software (reads version {FORMAT_VERSION}); upgrade inhand"
        )
    if checksum(header_bytes, arrays) != digest:
        raise DatasetError(f"{path}: checksum mismatch: the file was altered or damaged after it was written")
    manifest = header.get("arrays", {})
    for name, spec in manifest.items():
        a = arrays.get(name)
        if a is None or a.dtype.str != spec["dtype"] or list(a.shape) != spec["shape"]:
            raise DatasetError(f"{path}: array {name!r} does not match the header's manifest")
    missing = set(ARRAYS) - set(arrays)
    if missing:
        raise DatasetError(f"{path}: missing arrays {sorted(missing)}")
    try:
        return Dataset(
            **{name: arrays[name] for name in ARRAYS},
            sensors=tuple(Sensor(str(s["name"]), int(s["n_pins"])) for s in header["sensors"]),
            units=header["units"],
            label_name=header.get("label_name", "location"),
            hand=header.get("hand", ""),
            object=header.get("object", ""),
            rig=header.get("rig", ""),
            frames_per_move=header.get("frames_per_move"),
            true_pose=arrays.get("true_pose"),
            true_pose_fields=tuple(header.get("true_pose_fields", ())),
            label_field=header.get("label_field"),
            software_version=header.get("software_version", ""),
            created_utc=header.get("created_utc", ""),
            extra=header.get("extra", {}),
            sha256=digest,
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise DatasetError(f"{path}: inconsistent dataset: {exc}") from exc


def calibration_groups(directions: Sequence[str | None]) -> list[int]:
    """The cross-validation group of each set, given the direction each was collected in.

    Each set is its own group, except that sets stepped up and sets stepped down
    (``[collect] direction = "alternate"``) are paired, one of each per group: a fold that held
    out a set of one direction while the rest held mostly the other would judge the model on
    a direction it never saw, and calibrate it far too flat. Sets of one direction only (the
    papers' protocol, or files without the field) keep one group each.
    """
    ups = [i for i, d in enumerate(directions) if d == "up"]
    downs = [i for i, d in enumerate(directions) if d == "down"]
    group = list(range(len(directions)))
    if not ups or not downs:
        return group
    next_id = 0
    for k in range(max(len(ups), len(downs))):
        for i in (ups[k:k + 1] + downs[k:k + 1]):
            group[i] = next_id
        next_id += 1
    for i, d in enumerate(directions):
        if d not in ("up", "down"):
            group[i] = next_id
            next_id += 1
    return group


def load_feature_sets(paths: Sequence[str | Path]) -> tuple[FeatureSet, list[Dataset]]:
    """Load several set files and join them; each file is its own cross-validation group
    (sets of alternating directions in pairs, see :func:`calibration_groups`)."""
    datasets = [load_dataset(p) for p in paths]
    if not datasets:
        raise DatasetError("no dataset files given")
    first = datasets[0]
    for p, d in zip(paths[1:], datasets[1:], strict=True):
        if d.sensor_names != first.sensor_names or d.pin_counts != first.pin_counts:
            raise DatasetError(f"{p}: sensors {d.sensor_names} {d.pin_counts} differ from "
                               f"{paths[0]}: {first.sensor_names} {first.pin_counts}")
    try:
        joined = join_feature_sets(datasets)
    except ValueError as exc:
        raise DatasetError(f"cannot combine {', '.join(map(str, paths))}: {exc}") from exc
    return joined, datasets


def join_feature_sets(datasets: Sequence[Dataset]) -> FeatureSet:
    """The sets' frames as one :class:`FeatureSet`, cross-validation groups per
    :func:`calibration_groups`; ``ValueError`` when they describe different features or ranges."""
    joined = FeatureSet.concat([d.feature_set(group=i) for i, d in enumerate(datasets)])
    groups = calibration_groups([d.extra.get("direction") for d in datasets])
    # concat numbers the parts' groups apart: pair them afterwards
    return dataclasses.replace(joined, groups=np.asarray(groups, np.int64)[joined.groups])


def check_rig(datasets: Sequence[Dataset], paths: Sequence[str | Path], *, hand: str,
              sensors: Sequence[str], units: str) -> None:
    """Raise :class:`DatasetError` naming the first file that was not recorded on this rig
    (another hand, other sensors or pin order, other label units): its features would be
    silently meaningless to this rig's model."""
    for p, d in zip(paths, datasets, strict=True):
        problems = []
        if d.hand and d.hand != hand:
            problems.append(f"it was recorded on a {d.hand!r} hand, this rig is {hand!r}")
        if d.sensor_names != tuple(sensors):
            problems.append(f"its sensors are {list(d.sensor_names)}, this rig's {list(sensors)}")
        if d.units != units:
            problems.append(f"its labels are in {d.units}, this rig's in {units}")
        if problems:
            raise DatasetError(f"{p}: a dataset of another rig ({'; '.join(problems)}): give sets "
                               "collected on this rig")


def provenance(datasets: Sequence[Dataset], paths: Sequence[str | Path]) -> dict[str, Any]:
    """Metadata for a model or a result built from these sets: units, sensors, files and checksums."""
    if not datasets:
        return {}
    first = datasets[0]
    return {
        "units": first.units, "label_name": first.label_name, "hand": first.hand, "object": first.object,
        "sensors": [{"name": s.name, "n_pins": s.n_pins} for s in first.sensors],
        "class_values": first.class_values.tolist(),
        "files": [{"path": str(p), "sha256": d.sha256, "frames": d.n_frames}
                  for p, d in zip(paths, datasets, strict=True)],
        "software_version": __version__,
    }


def export_mat(dataset: Dataset, path: str | Path) -> None:
    """Write ``dataset`` as a MATLAB ``.mat`` file (v5, compressed), atomically.

    Same array names as the ``.npz`` (``classes`` stay 0-based; ``classes + 1`` indexes
    ``class_values`` in MATLAB), ``seen`` as uint8, sensor names as a cell array, the header
    as a JSON string ``header_json`` and its main fields in a struct ``meta``.
    """
    from scipy.io import savemat

    path = Path(path)
    arrays = dataset.arrays()
    arrays["seen"] = arrays["seen"].astype(np.uint8)
    header = dataset.header()
    mdict: dict[str, Any] = {
        **arrays,
        "sensor_names": np.array(dataset.sensor_names, dtype=object),
        "sensor_pin_counts": np.array(dataset.pin_counts, dtype=np.float64),
        "header_json": json.dumps(header, sort_keys=True),
        "meta": {k: ("" if header[k] is None else header[k])
                 for k in ("units", "label_name", "hand", "object", "rig", "software_version", "created_utc")},
    }
    with atomic_file(path, "wb", suffix=PARTIAL_SUFFIX) as f:
        savemat(f, mdict, do_compression=True, oned_as="column")
    log.info("exported %s to MATLAB file %s", dataset.sensor_names, path)
