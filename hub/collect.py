"""Training runs: step through the location classes, K frames per sensor at each, N times.

Goes to one end of the range and steps through the location classes, taking K frames per sensor
at each after the move settled (the epoch protocol of :mod:`inhand.hub.fusion`), N times. Each
set is written as one dataset file (``set_01.npz`` ...; :mod:`inhand.hub.dataset`), atomically:
a crash never leaves a file that looks complete; a resumed run keeps every set already on disk
that verifies and collects the rest. On the twin the world's true pose of every frame is stored
too. The command line is :mod:`inhand.hub.collect_cmd`; the task over a rig
:func:`inhand.hub.tasks.collect_task`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import numpy as np

from inhand.common.errors import InhandError
from inhand.common.progress import Progress
from inhand.hub.dataset import (
    Dataset,
    DatasetError,
    DiskFullError,
    load_dataset,
    remove_partials,
    save_dataset,
)
from inhand.hub.rig import Rig
from inhand.hub.transient import redo
from inhand.hub.truth import WorldTruth

log = logging.getLogger(__name__)


class CollectError(InhandError):
    """A training run cannot go on (disk full, sensors gone, interrupted); says what to do."""


def observe(ctx: Rig, k: int, move: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """After a settled move: announce a new epoch and gather ``k`` frames of every sensor.

    Returns pins (k, P, 2) px in feature order, seen (k, P), capture_ns (k, Q), epoch.
    """
    # settle in slices, feeding the watchdog: a settle_s longer than [safety] watchdog_s must
    # not make the watchdog hold the hand at every move
    t_end = time.monotonic() + ctx.cfg.collect.settle_s
    while (left := t_end - time.monotonic()) > 0:
        time.sleep(min(left, 0.1))
        ctx.gripper.feed()
    ctx.gripper.feed()
    epoch = ctx.fusion.publish_epoch(move=move)
    got = ctx.fusion.gather(k, timeout=ctx.cfg.collect.gather_timeout_s, on_wait=ctx.gripper.feed)
    ctx.gripper.feed()
    names = ctx.cfg.sensors
    pins = np.concatenate([got.pins[s] for s in names], axis=1)
    seen = np.concatenate([got.seen[s] for s in names], axis=1)
    cap = np.stack([got.capture_ns[s] for s in names], axis=1)
    return pins, seen, cap, epoch


class _Stop(Protocol):
    def is_set(self) -> bool: ...


def set_descends(direction: str, index: int) -> bool:
    """Whether set ``index`` (0-based) steps down through the classes under ``direction``."""
    return direction == "alternate" and index % 2 == 1


def collect_set(ctx: Rig, *, progress: Progress | None = None,
                stop: _Stop | None = None, descending: bool = False) -> Dataset:
    """One pass through all classes, from class 0 up (``descending``: from the last class
    down); returns the set (not yet saved)."""
    cfg = ctx.cfg
    g = ctx.gripper
    n = g.state().n_classes
    values = cfg.class_values(n)
    k = cfg.collect.frames_per_class
    rows: dict[str, list[np.ndarray]] = {"pins": [], "seen": [], "cap": [], "epoch": [], "cls": [], "true": []}
    fields = ctx.truth.FIELDS if ctx.truth is not None else WorldTruth.FIELDS
    order = range(n - 1, -1, -1) if descending else range(n)
    before = ctx.retries.count
    should_stop = stop.is_set if stop is not None else None

    def step(c: int, move: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        # a redo after a transient fault goes on toward the same class, in the set's direction
        # (the hand was held on its way there): the pass through the classes stays monotonic
        g.move_to_class(c)
        return observe(ctx, k, move=move)

    redo(f"move to class {order[0]}", lambda: g.move_to_class(order[0]), gripper=g,
         retries=ctx.retries, fusion=ctx.fusion, alive_timeout_s=cfg.collect.online_timeout_s,
         should_stop=should_stop)
    for c in order:
        if stop is not None and stop.is_set():
            raise CollectError("collection interrupted; rerun with --resume to continue")
        move = 0.0 if c == order[0] else (-1.0 if descending else 1.0)
        pins, seen, cap, epoch = redo(f"class {c}", lambda c=c, move=move: step(c, move),  # type: ignore[misc]
                                      gripper=g, retries=ctx.retries, fusion=ctx.fusion,
                                      alive_timeout_s=cfg.collect.online_timeout_s, should_stop=should_stop)
        truth = ctx.truth.settled_row() if ctx.truth is not None else None
        rows["pins"].append(pins)
        rows["seen"].append(seen)
        rows["cap"].append(cap)
        rows["epoch"].append(np.full(k, epoch, np.int64))
        rows["cls"].append(np.full(k, c, np.int32))
        rows["true"].append(np.tile(np.array(truth if truth else (np.nan,) * len(fields)), (k, 1)))
        if progress is not None:
            progress.advance(note=f"class {c + 1}/{n}")
    # the set is done: hold the hand deliberately, so that writing it and whatever the hub
    # does next (fitting models) is not taken for a stalled loop by the watchdog
    g.hold()
    classes = np.concatenate(rows["cls"])
    true = np.concatenate(rows["true"])
    has_truth = bool(np.isfinite(true).all())
    if ctx.truth is not None and not has_truth:
        log.warning("set: the truth (%s) was missing at %d of %d classes; the set records nominal class values "
                    "only", cfg.truth.source, int(np.count_nonzero(~np.isfinite(true).all(axis=1))) // k, n)
    return Dataset.create(
        pins=np.concatenate(rows["pins"]), reference=ctx.reference, labels=values[classes],
        classes=classes, class_values=values, sensors=ctx.sensor_specs, units=cfg.object.units,
        seen=np.concatenate(rows["seen"]), epochs=np.concatenate(rows["epoch"]),
        capture_ns=np.concatenate(rows["cap"]), hand=cfg.rig.hand, object=cfg.object.name,
        rig=cfg.rig.name, frames_per_move=k,
        label_name="position along the thumb" if cfg.object.units == "mm" else "orientation",
        true_pose=true if has_truth else None,
        true_pose_fields=fields if has_truth else (),
        label_field="pose" if has_truth else None,
        extra={"direction": "down" if descending else "up", "retries": ctx.retries.count - before},
    )


def set_path(out: Path, i: int) -> Path:
    return out / f"set_{i + 1:02d}.npz"


def existing_sets(out: Path, n: int) -> list[int]:
    """Indices of sets already complete and verifiable in ``out`` (others are redone)."""
    done = []
    for i in range(n):
        p = set_path(out, i)
        if not p.exists():
            continue
        try:
            load_dataset(p)
        except DatasetError as exc:
            log.warning("%s does not verify (%s): collecting it again", p, exc)
            continue
        done.append(i)
    return done


def check_out(out: Path, sets: int, *, resume: bool = False) -> None:
    """:class:`CollectError` if ``out`` holds a set this run would write and it does not resume."""
    if not resume:
        clash = [set_path(out, i) for i in range(sets) if set_path(out, i).exists()]
        if clash:
            raise CollectError(f"{clash[0]} exists: use --resume to keep it or another --out")


def run_collect(ctx: Rig, out: Path, sets: int, *, resume: bool = False,
                stop: _Stop | None = None, progress: Progress | None = None,
                on_written: Callable[[Path], None] | None = None) -> list[Path]:
    """Collect ``sets`` training sets into ``out``; returns the files (all of them, old and new).

    ``progress`` (default: a line on stderr) advances once per class; ``on_written(path)`` is
    called after each set is safely on disk.
    """
    check_out(out, sets, resume=resume)
    out.mkdir(parents=True, exist_ok=True)
    done = existing_sets(out, sets) if resume else []
    todo = [i for i in range(sets) if i not in done]
    for i in todo:
        remove_partials(set_path(out, i))  # what a killed run was writing: never a complete set
    if done:
        log.info("resuming: %d of %d sets already complete", len(done), sets)
    n = ctx.gripper.state().n_classes
    progress = progress or Progress(len(todo) * n, "collect")
    for i in todo:
        ds = collect_set(ctx, progress=progress, stop=stop,
                         descending=set_descends(ctx.cfg.collect.direction, i))
        path = set_path(out, i)
        try:
            save_dataset(ds, path)
        except DiskFullError:
            kept = len(done) + todo.index(i)
            raise CollectError(f"disk full: {path} could not be written (no space left on its file "
                               f"system; no partial file is left): free space, then collect again with "
                               f"--resume ({kept} complete set(s) are kept)") from None
        log.info("set %d/%d written: %s", i + 1, sets, path)
        if on_written is not None:
            on_written(path)
    return [set_path(out, i) for i in range(sets)]
