"""``inhand-hub import-images``: a dataset from a folder of recorded sensor images and a labels CSV.

Published TacTip datasets come as camera frames (often already binarised) plus a targets CSV,
one row per image, with continuous labels. This runs the edge's own pin detector and tracker
offline and writes one dataset file (:mod:`inhand.hub.dataset`).

The CSV's first column names each image (relative to ``--images``) unless ``--image-column``
says otherwise; ``--label-column`` is the location label in ``--units``. ``--classes N`` bins
a continuous label into N equal-width location classes over its range (class value = bin
centre); without it every distinct label value is a class. Every other numeric column is kept
per frame in the dataset's ``true_pose`` (so the same import can be relabelled with
:func:`relabel`, e.g. by another pose component).

Reference (rest) pins come from ``--reference IMAGE`` or, without one, from the frames
themselves: the fullest taps matched to one of them by the skin's slide, turn and spread
(:func:`inhand.edge.track_free.reference_from_taps`), each pin its median over them.

Tracking: recorded taps are independent frames, and a strong tap moves pins by more than the
tracker's gate from rest, so matching each frame straight to the rest pins loses or swaps pins.
``--tracking auto`` (the default) is ``chain`` and then, for every frame the chain did not see
in full (under 99 % of the pins), ``aligned`` on that frame and a second tree of frames tracked
with :func:`inhand.edge.track_free.track_free` from their parents; a frame keeps whichever
tracking matched the most pins. ``chain`` links every frame to a similar one: a first pass
matches each frame to the rest pins, the frames become nodes of a nearest-neighbour graph on
those rough deflections (plus the rest layout itself), and each frame is then tracked from its
parent in the graph's minimum spanning tree, so identities propagate through small steps.
``independent`` matches every frame to the rest pins on its own; ``sequential`` tracks frame
to frame in CSV order (a continuous recording); ``aligned`` takes every frame on its own too,
but first lays the rest pins on it by the skin's slide, turn and spread and then grows the
matches from the sure ones (:mod:`inhand.edge.track_free`: for taps that move the whole skin).
These are import-time choices: the edge agent's live tracking (:class:`PinTracker`, frame to
frame) is not changed by them.
"""

from __future__ import annotations

import argparse
import csv
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np

from inhand.common.config import load
from inhand.common.errors import InhandError, UsageError
from inhand.edge.detect import DetectParams, PinDetector
from inhand.edge.track import PinTracker, ReferencePinsError, TrackParams, pitch_of, reference_from_frames
from inhand.edge.track_free import reference_from_taps, track_free
from inhand.hub.dataset import Dataset, DatasetError, Sensor, load_dataset, save_dataset

log = logging.getLogger(__name__)

Tracking = Literal["auto", "chain", "independent", "sequential", "aligned"]
NEIGHBOURS = 10
CHAIN_PASSES = 2
FULL = 0.99  # auto: a frame the chain saw at least this share of the pins of needs no more


class ImageImportError(InhandError, ValueError):
    """The images or the labels CSV cannot be turned into a dataset; names file, row or column."""


@dataclass(frozen=True)
class ImportConfig:
    """The TOML file of ``--config``: the edge's ``[detect]`` and ``[track]`` sections."""

    detect: DetectParams = field(default_factory=DetectParams)
    track: TrackParams = field(default_factory=TrackParams)


def read_labels(path: Path, label_column: str, image_column: str | None = None
                ) -> tuple[list[str], np.ndarray, dict[str, np.ndarray]]:
    """Image names, the label column (float) and every other numeric column of a labels CSV."""
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            columns = list(reader.fieldnames or [])
            rows = list(reader)
    except FileNotFoundError:
        raise ImageImportError(f"{path}: labels CSV not found") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ImageImportError(f"{path}: cannot read the labels CSV: {exc}") from None
    if not columns or not rows:
        raise ImageImportError(f"{path}: the labels CSV has no header or no rows")
    image_column = image_column or columns[0]
    for col, what in ((image_column, "--image-column"), (label_column, "--label-column")):
        if col not in columns:
            raise ImageImportError(f"{path}: no column {col!r} ({what}); columns are {', '.join(columns)}")
    names = [r[image_column] for r in rows]
    numeric: dict[str, np.ndarray] = {}
    for col in columns:
        if col == image_column:
            continue
        try:
            numeric[col] = np.array([float(r[col]) for r in rows])
        except (TypeError, ValueError):
            if col == label_column:
                bad = next(i for i, r in enumerate(rows) if not _is_float(r[col]))
                raise ImageImportError(f"{path}: row {bad + 2}: label {rows[bad][col]!r} in column "
                                   f"{col!r} is not a number") from None
    labels = numeric.pop(label_column)
    if not np.isfinite(labels).all():
        raise ImageImportError(f"{path}: column {label_column!r} holds NaN or infinite labels")
    return names, labels, numeric


def _is_float(s: str | None) -> bool:
    try:
        float(s or "")
    except ValueError:
        return False
    return True


def bin_labels(labels: np.ndarray, n_classes: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Class index (S,) and class values (C,) for continuous ``labels`` (S,).

    ``n_classes`` N: N equal-width bins over [min, max], values = bin centres; None: each
    distinct value is a class, values sorted.
    """
    labels = np.asarray(labels, dtype=np.float64)
    if n_classes is None:
        values, classes = np.unique(labels, return_inverse=True)
        return classes.astype(np.int32), values
    if n_classes < 1:
        raise ValueError(f"the number of classes must be at least 1, got {n_classes}")
    lo, hi = float(labels.min()), float(labels.max())
    if hi <= lo:
        raise ValueError("all labels are equal; nothing to bin into classes")
    edges = np.linspace(lo, hi, n_classes + 1)
    classes = np.clip(np.digitize(labels, edges[1:-1]), 0, n_classes - 1).astype(np.int32)
    return classes, 0.5 * (edges[1:] + edges[:-1])


def bin_into(labels: np.ndarray, class_values: np.ndarray, *, clip: bool = False,
             where: str = "labels") -> tuple[np.ndarray, int]:
    """Class index (S,) of each of ``labels`` (S,) in an existing set of location classes
    ``class_values`` (C,) (a training set's): the class whose bin holds it, the bins split
    halfway between neighbouring values and reaching half a bin beyond the ends. A label
    outside is an :class:`ImageImportError` saying how many and the range, unless ``clip``:
    then it goes to the end class. Returns the classes and how many were clipped."""
    v = np.asarray(class_values, dtype=np.float64)
    labels = np.asarray(labels, dtype=np.float64)
    if v.size == 1:
        return np.zeros(labels.size, np.int32), 0
    inner = 0.5 * (v[1:] + v[:-1])
    lo, hi = v[0] - (inner[0] - v[0]), v[-1] + (v[-1] - inner[-1])
    outside = (labels < lo - 1e-9) | (labels > hi + 1e-9)
    n_out = int(outside.sum())
    if n_out and not clip:
        first = int(np.argmax(outside))
        raise ImageImportError(
            f"{where}: {n_out} of {labels.size} labels lie outside the training classes' range "
            f"{lo:g}..{hi:g} (the first: row {first + 2}, {labels[first]:g}); import them with --clip-labels "
            "to put them in the end classes, or leave those images out")
    return np.clip(np.searchsorted(inner, labels, side="right"), 0, v.size - 1).astype(np.int32), n_out


def track_frames(centres: Sequence[np.ndarray], reference: np.ndarray, tracking: Tracking = "auto",
                 track_params: TrackParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pins (S, N, 2) float32 px in reference order and seen (S, N) bool for detections
    ``centres`` [(M_s, 2) px] of S frames; ``tracking`` as the module docstring says."""
    ref = np.asarray(reference, dtype=np.float64)
    n, s = ref.shape[0], len(centres)
    pins = np.zeros((s, n, 2), np.float32)
    seen = np.zeros((s, n), bool)
    if tracking == "auto":
        pins, seen = track_frames(centres, ref, "chain", track_params)
        return _fill_in(centres, ref, pins, seen)
    if tracking == "aligned":  # every frame on its own, the skin's slide, turn and spread first
        pitch = pitch_of(ref)
        for i, c in enumerate(centres):
            match, where = track_free(ref, c, pitch)
            pins[i], seen[i] = where, match >= 0
        return pins, seen
    tracker = PinTracker(ref, track_params)
    for i, c in enumerate(centres):
        if tracking != "sequential":
            tracker.reset()
        r = tracker.update(c)
        pins[i], seen[i] = r.pins, r.seen
    if tracking != "chain" or s < 2:
        return pins, seen
    # The graph is built on the deflections tracked so far; once the chain has fixed the
    # strong taps, a second graph on the better deflections links them better still.
    for _ in range(CHAIN_PASSES):
        pins, seen = _chain_pass(centres, ref, pins, track_params)
    return pins, seen


def _fill_in(centres: Sequence[np.ndarray], ref: np.ndarray, pins: np.ndarray, seen: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """``auto`` after the chain: every frame seen in less than :data:`FULL` is tracked on its
    own by :func:`track_free` and then from its parent in a tree over the new deflections; a
    frame keeps whichever matched the most pins."""
    pitch = pitch_of(ref)
    redo = seen.mean(axis=1) < FULL
    if not redo.any():
        return pins, seen
    for i in np.flatnonzero(redo).tolist():
        match, where = track_free(ref, centres[i], pitch)
        if (match >= 0).sum() > seen[i].sum():
            pins[i], seen[i] = where, match >= 0
    if len(centres) < 2:
        return pins, seen
    order, parent = _tree(pins, ref)
    state = {len(centres): ref}
    for node in order[1:]:
        if redo[node]:
            match, where = track_free(ref, centres[node], pitch, start=state[parent[node]])
            if (match >= 0).sum() > seen[node].sum():
                pins[node], seen[node] = where, match >= 0
        state[node] = pins[node].astype(np.float64)
    return pins, seen


def _tree(pins: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Breadth-first order from the rest layout (node S) and parents of the minimum spanning
    tree of a nearest-neighbour graph over the deflections ``pins - ref`` (S frames)."""
    from scipy import sparse
    from scipy.sparse.csgraph import breadth_first_order, minimum_spanning_tree
    from scipy.spatial import cKDTree

    s = len(pins)
    rough = (pins - ref.astype(np.float32)).reshape(s, -1)
    k = min(NEIGHBOURS, s - 1)
    dist, idx = cKDTree(rough).query(rough, k=k + 1)
    rest = s
    rows = np.concatenate([np.repeat(np.arange(s), k), np.full(s, rest)])
    cols = np.concatenate([idx[:, 1:].ravel(), np.arange(s)])
    # A tiny offset keeps zero-distance (identical) frames as edges of the sparse graph.
    w = np.concatenate([dist[:, 1:].ravel(), np.linalg.norm(rough, axis=1)]) + 1e-6
    graph = sparse.coo_matrix((w, (rows, cols)), shape=(s + 1, s + 1)).tocsr()
    tree = minimum_spanning_tree(graph.maximum(graph.T))
    order, parent = breadth_first_order(tree.maximum(tree.T), rest, directed=False)
    return order, parent


def _chain_pass(centres: Sequence[np.ndarray], ref: np.ndarray, pins: np.ndarray,
                track_params: TrackParams | None) -> tuple[np.ndarray, np.ndarray]:
    """Track every frame from its parent in the minimum spanning tree of a nearest-neighbour
    graph over the deflections ``pins - ref`` (rest layout = extra node at zero)."""
    order, parent = _tree(pins, ref)
    rest = len(centres)
    out = np.zeros_like(pins)
    seen = np.zeros(pins.shape[:2], bool)
    state = {rest: ref}
    for node in order[1:]:
        r = PinTracker(state[parent[node]], track_params).update(centres[node])
        out[node], seen[node] = r.pins, r.seen
        state[node] = r.pins.astype(np.float64)
    return out, seen


def import_images(
    images: str | Path,
    labels_csv: str | Path,
    label_column: str,
    units: str,
    *,
    image_column: str | None = None,
    n_classes: int | None = None,
    reference_image: str | Path | None = None,
    tracking: Tracking = "auto",
    detect_params: DetectParams | None = None,
    track_params: TrackParams | None = None,
    sensor: str = "tactip",
    hand: str = "",
    object_name: str = "",
    classes_from: Dataset | None = None,
    clip_labels: bool = False,
    pins: int | None = None,
) -> Dataset:
    """Detect and track the pins of every image named in ``labels_csv``; a :class:`Dataset`.

    Each image is its own move (epoch = row number). Labels are in ``units`` ("mm"/"deg").
    ``classes_from``: a training set to import into, its location classes (:func:`bin_into`,
    ``clip_labels``), reference pins and pin order and sensor name, so that the features of the
    two line up (a published val/test split). ``pins``: the pin count the reference must have.
    """
    import cv2

    images, labels_csv = Path(images), Path(labels_csv)
    if not images.is_dir():
        raise ImageImportError(f"{images}: images folder not found")
    names, labels, others = read_labels(labels_csv, label_column, image_column)
    clipped = 0
    if classes_from is not None:
        check_classes_from(classes_from, label_column, units, pins)
        classes, clipped = bin_into(labels, classes_from.class_values, clip=clip_labels, where=str(labels_csv))
        class_values = classes_from.class_values
        sensor = classes_from.sensor_names[0]
        if clipped:
            log.warning("%d of %d labels were outside the training range: put in the end classes", clipped,
                        labels.size)
    else:
        classes, class_values = bin_labels(labels, n_classes)
    detector = PinDetector(detect_params)

    def read(path: Path, row: int | None) -> np.ndarray:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            where = f"{labels_csv}: row {row + 2}: " if row is not None else ""
            raise ImageImportError(f"{where}{path}: missing or not an image OpenCV can read")
        return img

    centres = []
    for i, name in enumerate(names):
        centres.append(np.asarray(detector.detect(read(images / name, i)).centres, np.float64))
    counts = np.array([len(c) for c in centres])
    log.info("detected pins in %d images: median %d, min %d, max %d",
             len(names), np.median(counts), counts.min(), counts.max())
    try:
        if classes_from is not None:
            reference = classes_from.reference.astype(np.float64)  # the training set's pins, in its order
        elif reference_image is not None:
            rest = detector.detect(read(Path(reference_image), None))
            reference = reference_from_frames([rest], track_params)
        else:
            reference = reference_from_taps(centres)
    except ReferencePinsError as exc:
        raise ImageImportError(f"cannot find reference pins: {exc}") from exc
    if pins is not None and reference.shape[0] != pins:
        raise ImageImportError(f"the reference has {reference.shape[0]} pins, --pins says {pins}: check the "
                               "detection settings (--config [detect]) on these images (inhand-edge autotune)")
    tracked, seen = track_frames(centres, reference, tracking, track_params)
    log.info("tracked %d pins: %.2f%% seen over all frames", reference.shape[0], 100 * seen.mean())
    return Dataset.create(
        tracked, reference, labels, classes, class_values, (Sensor(sensor, int(reference.shape[0])),), units,
        seen=seen, label_name=label_column, hand=hand, object=object_name,
        true_pose=np.stack([labels, *others.values()], axis=1),
        true_pose_fields=(label_column, *others.keys()), label_field=label_column,
        frames_per_move=1,
        extra={"source_images": str(images), "labels_csv": str(labels_csv), "image_names": names,
               "tracking": tracking, "reference": _reference_note(classes_from, reference_image),
               "classes": n_classes if classes_from is None else int(class_values.size),
               **({} if classes_from is None else {"classes_from": classes_from.sha256, "clipped_labels": clipped})},
    )


def _reference_note(classes_from: Dataset | None, reference_image: str | Path | None) -> str:
    if classes_from is not None:
        return f"the training set's ({classes_from.sha256[:12]})"
    return f"image {reference_image}" if reference_image else "per-pin median of the set's fullest taps, aligned"


def check_classes_from(train: Dataset, label_column: str, units: str, pins: int | None, where: str = "") -> None:
    """Refuse a ``--classes-from`` set this import cannot line up with, saying why."""
    what = f"--classes-from {where}" if where else "--classes-from"
    if len(train.sensors) != 1:
        raise ImageImportError(f"{what}: it has {len(train.sensors)} sensors; an image import is of one")
    if train.units != units:
        raise ImageImportError(f"{what}: its labels are in {train.units}, --units says {units}")
    if train.label_name and train.label_name != label_column:
        raise ImageImportError(f"{what}: its label is {train.label_name!r}, --label-column says {label_column!r}")
    if pins is not None and train.pin_counts[0] != pins:
        raise ImageImportError(f"{what}: it has {train.pin_counts[0]} pins, --pins says {pins}")


def relabel(dataset: Dataset, field_name: str, units: str, n_classes: int | None = None) -> Dataset:
    """The same frames labelled by another stored ``true_pose`` field (e.g. pose_2 instead of pose_6)."""
    if dataset.true_pose is None or field_name not in dataset.true_pose_fields:
        raise ValueError(f"{field_name!r} is not a stored field; have {dataset.true_pose_fields}")
    labels = dataset.true_pose[:, dataset.true_pose_fields.index(field_name)]
    classes, values = bin_labels(labels, n_classes)
    return replace(dataset, labels=labels, classes=classes, class_values=values, units=units,
                   label_name=field_name, label_field=field_name,
                   extra={**dataset.extra, "classes": n_classes})


# --- command line --------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--images", required=True, type=Path, help="folder of sensor images")
    parser.add_argument("--labels", required=True, type=Path, help="CSV, one row per image")
    parser.add_argument("--label-column", required=True, help="the location label column")
    parser.add_argument("--units", required=True, choices=("mm", "deg"), help="units of the label")
    parser.add_argument("--out", required=True, type=Path, help="dataset file to write (.npz)")
    parser.add_argument("--image-column", default=None, help="column naming the images (default: the first)")
    parser.add_argument("--classes", type=int, default=None, metavar="N",
                        help="bin the label into N equal-width classes (default: one per distinct value)")
    parser.add_argument("--classes-from", type=Path, default=None, metavar="TRAIN.npz",
                        help="import into this (training) dataset's location classes, reference pins and pin "
                             "order: a published val/test split beside its train split")
    parser.add_argument("--clip-labels", action="store_true",
                        help="with --classes-from: put labels outside the training range in the end classes "
                             "(counted) instead of refusing them")
    parser.add_argument("--pins", type=int, default=None, metavar="N",
                        help="the sensor's pin count: the reference (and a --classes-from set) must have N")
    parser.add_argument("--reference", type=Path, default=None, metavar="IMAGE",
                        help="an image of the sensor at rest (default: the pins of the set's fullest taps)")
    parser.add_argument("--tracking", choices=("auto", "chain", "independent", "sequential", "aligned"),
                        default="auto",
                        help="how pins get their identities (module docstring); auto: the chain, then frames it "
                             "did not see in full aligned by the skin's slide, turn and spread")
    parser.add_argument("--config", type=Path, default=None,
                        help="TOML file with [detect] and [track] sections (edge settings)")
    parser.add_argument("--sensor", default="tactip", help="sensor name stored in the dataset")
    parser.add_argument("--hand", default="", help="hand name stored in the dataset")
    parser.add_argument("--object", default="", help="object name stored in the dataset")


def main(args: argparse.Namespace) -> int:
    cfg = ImportConfig() if args.config is None else load(ImportConfig, args.config)
    detect_params, track_params = cfg.detect, cfg.track
    train = None
    if args.classes_from is not None:  # checked before any image is read
        if args.classes is not None:
            raise UsageError("--classes and --classes-from: the classes come from the one or the other")
        if args.reference is not None:
            raise UsageError("--reference and --classes-from: the reference pins come from the training set")
        try:
            train = load_dataset(args.classes_from)
        except DatasetError as exc:
            raise ImageImportError(f"--classes-from: {exc}") from None
        check_classes_from(train, args.label_column, args.units, args.pins, str(args.classes_from))
    elif args.clip_labels:
        raise UsageError("--clip-labels is for --classes-from")
    ds = import_images(args.images, args.labels, args.label_column, args.units,
                       image_column=args.image_column, n_classes=args.classes,
                       reference_image=args.reference, tracking=args.tracking,
                       detect_params=detect_params, track_params=track_params,
                       sensor=args.sensor, hand=args.hand, object_name=args.object,
                       classes_from=train, clip_labels=args.clip_labels, pins=args.pins)
    digest = save_dataset(ds, args.out)
    print(f"{args.out}: {ds.n_frames} frames, {ds.pin_counts[0]} pins, {ds.n_classes} classes, "
          f"{100 * ds.seen.mean():.2f}% pins seen, sha256 {digest[:12]}")
    return 0

