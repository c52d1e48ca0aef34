"""The tasks that move a hand, once for every front end: collect and manipulate over a :class:`Rig`.

The command line (``inhand-hub collect``, ``inhand-hub manipulate``) opens a rig for one task;
the daemon's jobs run them on its long-lived rig (:mod:`inhand.hub.job_runner`). Both get the
same checks, the same redos after transient faults (:mod:`inhand.hub.transient`) and the same
``results.json`` fields; a front end only adds what is its own (the daemon: the job's ID).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from inhand.common.errors import InhandError
from inhand.common.progress import Progress
from inhand.hub.collect import check_out, run_collect
from inhand.hub.config import HubConfig
from inhand.hub.dataset import check_rig, load_feature_sets
from inhand.hub.manipulation.loop import manipulate
from inhand.hub.manipulation.online import RigEnvironment, filter_config, run_summary, warn_one_way
from inhand.hub.perception.features import FeatureSet
from inhand.hub.perception.improved import make_method
from inhand.hub.rig import Rig
from inhand.hub.transient import redo

log = logging.getLogger(__name__)

__all__ = ["TaskError", "collect_task", "ensure_grasped", "home", "load_training", "manipulate_task"]

class TaskError(InhandError, ValueError):
    """A task cannot run as asked on this rig (its data do not fit it); says what and why."""


#: ``on_move(move, posterior (C,), estimate, target)`` after each decision of a manipulation.
OnMove = Callable[[int, np.ndarray, float, float], None]


def _redo(rig: Rig, what: str, step: Callable[[], object], stop: Callable[[], bool]) -> None:
    redo(what, step, gripper=rig.gripper, retries=rig.retries, fusion=rig.fusion,
         alive_timeout_s=rig.cfg.collect.online_timeout_s, should_stop=stop)


def ensure_grasped(rig: Rig, stop: Callable[[], bool]) -> None:
    """Grasp unless the hand holds the object; a grasp cut short by a transient fault is redone
    from a release (:func:`inhand.hub.transient.redo`)."""
    g = rig.gripper
    if g.state().grasped:
        return
    tries = 0

    def grasp() -> None:
        nonlocal tries
        tries += 1
        if tries > 1:
            g.release()
        g.grasp()

    _redo(rig, "grasp", grasp, stop)


def home(rig: Rig, stop: Callable[[], bool]) -> None:
    """Back to the start pose (redone after a transient fault)."""
    _redo(rig, "home", rig.gripper.home, stop)


def collect_task(rig: Rig, out: Path, sets: int, *, resume: bool = False, stop=None,  # type: ignore[no-untyped-def]
                 progress: Progress | None = None,
                 on_written: Callable[[Path], None] | None = None) -> list[Path]:
    """Grasp, collect ``sets`` training sets into ``out`` (:func:`inhand.hub.collect.run_collect`,
    complete-or-absent files), go home; returns every set file. ``stop``: a flag with
    ``is_set()``, checked between classes."""
    should_stop = stop.is_set if stop is not None else (lambda: False)
    check_out(out, sets, resume=resume)  # before the hand moves
    ensure_grasped(rig, should_stop)
    files = run_collect(rig, out, sets, resume=resume, stop=stop, progress=progress, on_written=on_written)
    home(rig, should_stop)
    return files


def load_training(cfg: HubConfig, train: Sequence[Path]) -> FeatureSet:
    """The training sets for a manipulation on the rig of ``cfg``: sets of another rig, other
    sensors or units are refused (:class:`TaskError`, naming the file) before anything of the
    rig is touched."""
    fs, datasets = load_feature_sets(train)
    check_rig(datasets, train, hand=cfg.rig.hand, sensors=cfg.sensors, units=cfg.object.units)
    if datasets[0].sensor_names != cfg.sensors:
        raise TaskError(f"the training sets are of sensors {list(datasets[0].sensor_names)}, this rig "
                        f"has {list(cfg.sensors)}")
    warn_one_way(fs)
    return fs


def manipulate_task(rig: Rig, method: str, train: FeatureSet, targets: np.ndarray, *,
                    stop: Callable[[], bool], names: Sequence[str],
                    on_move: OnMove | None = None) -> dict[str, object]:
    """Move the object along ``targets`` (label units) by touch alone with location ``method``
    fitted on ``train`` (:func:`load_training`); returns the results (``results.json``'s
    fields; ``names``: the training files as recorded there).

    Training sets of another number of classes than the gripper's, or another pin count than
    the sensors have now, are refused (:class:`TaskError`) before the hand moves.
    """
    cfg = rig.cfg
    n = rig.gripper.state().n_classes
    if train.n_classes != n:
        raise TaskError(f"the training sets have {train.n_classes} classes, the gripper {n}")
    if 2 * rig.reference.shape[0] != train.X.shape[1]:
        raise TaskError(f"the sensors now have {rig.reference.shape[0]} pins, the training sets "
                        f"{train.X.shape[1] // 2}: recollect after recalibrating")
    model = make_method(method).fit_set(train)
    ensure_grasped(rig, stop)
    home(rig, stop)
    env = RigEnvironment(rig, cfg.manipulate.frames or cfg.collect.frames_per_class, should_stop=stop)
    run = manipulate(env, model, targets, train.class_values, filter_config(cfg, train), units=train.units,
                     on_move=on_move, should_stop=stop)
    return {"hand": cfg.rig.hand, "object": cfg.object.name, "method": method,
            "training_sets": len(names), "train": [str(p) for p in names], **run_summary(run),
            "sensor_outages": [o.as_dict() for o in env.outages], **rig.retries.as_dict()}
