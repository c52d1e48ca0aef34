"""The hub's tasks, once for every front end: collect and manipulate over a :class:`Rig`;
validate and manipulate offline (the papers' virtual environment) over dataset files.

The command line (``inhand-hub collect``, ``manipulate``, ``validate``) opens a rig for one task
(validation needs none); the daemon's jobs run them on its long-lived rig
(:mod:`inhand.hub.job_runner`). Both get the same checks, the same redos after transient faults
(:mod:`inhand.hub.transient`) and the same results; a front end only adds what is its own (the
daemon: the job's ID and file names relative to its data root; the command line: the report
and the figures).
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from inhand.common.errors import InhandError, UsageError
from inhand.common.progress import Progress
from inhand.hub.collect import check_out, run_collect
from inhand.hub.config import HubConfig
from inhand.hub.dataset import Dataset, check_rig, load_feature_sets
from inhand.hub.gripper.hand import UnknownHandError, get_hand
from inhand.hub.gripper.motion import StopSignal
from inhand.hub.manipulation.loop import FilterConfig, ManipulationRun, Step, TestSetEnvironment, manipulate
from inhand.hub.manipulation.online import (
    RigEnvironment,
    SensorOutage,
    filter_config,
    make_targets,
    run_summary,
    warn_one_way,
)
from inhand.hub.perception.features import FeatureSet
from inhand.hub.perception.improved import LocationMethod, make_method
from inhand.hub.perception.validate import DEFAULT_ITERATIONS, ValidationResult, monte_carlo
from inhand.hub.recording.recorder import Recorder, open_recording, record_rig
from inhand.hub.rig import Rig
from inhand.hub.transient import redo

log = logging.getLogger(__name__)

__all__ = [
    "TaskError",
    "Validation",
    "ValidationInputError",
    "collect_task",
    "ensure_grasped",
    "grasp",
    "home",
    "load_training",
    "release",
    "load_offline",
    "manipulate_offline_task",
    "manipulate_task",
    "steer",
    "steer_offline",
    "validate_task",
]


class TaskError(InhandError, ValueError):
    """A task cannot run as asked on this rig (its data do not fit it); says what and why."""


#: ``on_move(move, posterior (C,), estimate, target)`` after each decision of a manipulation.
OnMove = Callable[[int, np.ndarray, float, float], None]


def _redo(rig: Rig, what: str, step: Callable[[], object], stop: Callable[[], bool]) -> None:
    redo(what, step, gripper=rig.gripper, retries=rig.retries, fusion=rig.fusion,
         alive_timeout_s=rig.cfg.collect.online_timeout_s, should_stop=stop)


def grasp(rig: Rig, stop: Callable[[], bool], *, what: str = "grasp", release: bool = False) -> None:
    """Grasp (after releasing, with ``release``: a new grasp of the object); a grasp cut short
    by a transient fault is redone from a release (:func:`inhand.hub.transient.redo`)."""
    g = rig.gripper
    tries = 0

    def step() -> None:
        nonlocal tries
        tries += 1
        if release or tries > 1:
            g.release()
        g.grasp()

    _redo(rig, what, step, stop)


def ensure_grasped(rig: Rig, stop: Callable[[], bool]) -> None:
    """Grasp unless the hand holds the object (:func:`grasp`)."""
    if not rig.gripper.state().grasped:
        grasp(rig, stop)


def home(rig: Rig, stop: Callable[[], bool]) -> None:
    """Back to the start pose (redone after a transient fault)."""
    _redo(rig, "home", rig.gripper.home, stop)


def release(rig: Rig, stop: Callable[[], bool]) -> None:
    """Let go of the object: the hand opens (redone after a transient fault)."""
    _redo(rig, "release", rig.gripper.release, stop)


def collect_task(rig: Rig, out: Path, sets: int, *, resume: bool = False, stop: StopSignal | None = None,
                 progress: Progress | None = None, on_written: Callable[[Path], None] | None = None,
                 go_home: bool = True, record: Path | None = None) -> list[Path]:
    """Grasp, collect ``sets`` training sets into ``out`` (:func:`inhand.hub.collect.run_collect`,
    complete-or-absent files), go home (unless ``go_home`` is false: a session that collects
    again at once, as the papers' experiments do, leaves the object where the sets ended);
    returns every set file. ``stop``: a flag with ``is_set()``, checked between classes.
    ``record``: the MCAP file of the run (:mod:`inhand.hub.recording`; unless ``[record]
    enabled`` is false)."""
    should_stop = stop.is_set if stop is not None else (lambda: False)
    check_out(out, sets, resume=resume)  # before the hand moves
    ensure_grasped(rig, should_stop)
    with open_recording(record, "collect", rig.cfg) or contextlib.nullcontext() as rec, record_rig(rig, rec):
        if rec is not None:
            rec.metadata("inhand.run", {"mode": "collect", "sets": sets, "out": str(out), "resume": resume,
                                        "sensors": list(rig.cfg.sensors),
                                        "pin_counts": [s.n_pins for s in rig.sensor_specs]})
        files = run_collect(rig, out, sets, resume=resume, stop=stop, progress=progress, on_written=on_written)
    if go_home:
        home(rig, should_stop)
    return files


def load_training(cfg: HubConfig, train: Sequence[Path], class_values: str = "nominal") -> FeatureSet:
    """The training sets for a manipulation on the rig of ``cfg``: sets of another rig, other
    sensors or units are refused (:class:`TaskError`, naming the file) before anything of the
    rig is touched. ``class_values = "measured"``: each class at the mean true location of its
    training frames (:func:`measured_class_values`; the sets must hold a truth: the twin's or
    a truth camera's), as seed 001 measured its classes by video."""
    fs, datasets = load_feature_sets(train)
    check_rig(datasets, train, hand=cfg.rig.hand, sensors=cfg.sensors, units=cfg.object.units)
    if datasets[0].sensor_names != cfg.sensors:
        raise TaskError(f"the training sets are of sensors {list(datasets[0].sensor_names)}, this rig "
                        f"has {list(cfg.sensors)}")
    if class_values == "measured":
        bare = [str(p) for p, d in zip(train, datasets, strict=True) if d.true_pose is None or d.label_field is None]
        if bare:
            raise TaskError(f"--class-values measured needs sets recorded with a truth (the twin's pose or a truth "
                            f"camera's); {', '.join(bare)} hold(s) nominal class values only")
        fs = replace(fs, class_values=measured_class_values(fs))
    elif class_values != "nominal":
        raise TaskError(f"class values must be 'nominal' or 'measured', got {class_values!r}")
    warn_one_way(fs)
    return fs


def manipulate_task(rig: Rig, method: str, train: FeatureSet, targets: np.ndarray, *,
                    stop: Callable[[], bool], names: Sequence[str],
                    on_move: OnMove | None = None, record: Path | None = None,
                    train_files: Sequence[str | Path] = (), class_values: str = "nominal") -> dict[str, object]:
    """Move the object along ``targets`` (label units) by touch alone with location ``method``
    fitted on ``train`` (:func:`load_training`); returns the results (``results.json``'s
    fields; ``names``: the training files as recorded there). ``record``: the run's MCAP file
    (:mod:`inhand.hub.recording`), with ``train_files`` (paths; default ``names``) attached
    for replay and ``class_values`` the mode they were loaded with (:func:`load_training`).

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
    with open_recording(record, "online", cfg) or contextlib.nullcontext() as rec:
        run, outages = steer(rig, model, targets, train.class_values, filter_config(cfg, train), stop=stop,
                             on_move=on_move, recorder=rec, train_files=train_files or names,
                             class_value_mode=class_values)
    return {"mode": "online", "hand": cfg.rig.hand, "object": cfg.object.name, "method": method,
            "training_sets": len(names), "train": [str(p) for p in names], **run_summary(run),
            **truth_summary(rig, run),
            "sensor_outages": [o.as_dict() for o in outages], **rig.retries.as_dict()}


def truth_summary(rig: Rig, run: ManipulationRun) -> dict[str, object]:
    """Where the run's truth came from (``truth``: "world", "camera" or "none"); with a truth
    camera on the twin, the twin's exact pose after each move (``exact``) and how far the
    camera's was from it (``truth_error``: mean and max |camera - exact|, label units)."""
    if rig.truth is None:
        return {"truth": "none"}
    out: dict[str, object] = {"truth": rig.cfg.truth.source}
    exact = run.extras.get("exact", [])
    assert isinstance(exact, list)
    pairs = [(c, e) for c, e in zip(run.true, exact, strict=False) if e is not None and np.isfinite(c)]
    if exact and any(e is not None for e in exact):
        out["exact"] = [None if e is None else round(float(e), 4) for e in exact]
    if pairs:
        d = np.abs(np.array([c - e for c, e in pairs]))
        out["truth_error"] = {"mean": float(d.mean()), "max": float(d.max()), "moves": len(pairs)}
    return out


def steer(rig: Rig, model: LocationMethod, targets: np.ndarray, class_values: np.ndarray, filt: FilterConfig, *,
          stop: Callable[[], bool] | None = None, on_move: OnMove | None = None,
          recorder: Recorder | None = None, train_files: Sequence[str | Path] = (),
          class_value_mode: str = "nominal") -> tuple[ManipulationRun, list[SensorOutage]]:
    """One online run from where the hand holds the object: ``model`` (fitted) and the filter
    ``filt`` steer it along ``targets`` (label units), each decision from the rig's
    ``[manipulate] frames`` (else ``[collect] frames_per_class``) frames. Returns the run and
    the sensor outages it rode out. :func:`manipulate_task` and the experiments' runs both
    steer through here. ``recorder``: the run goes into it (with ``train_files`` attached, loaded
    with ``class_value_mode``, for replay)."""
    cfg = rig.cfg
    env = RigEnvironment(rig, cfg.manipulate.frames or cfg.collect.frames_per_class, should_stop=stop)
    on_step = None
    if recorder is not None:
        recorder.begin_run(method=getattr(model, "name", type(model).__name__), filt=filt, targets=targets,
                           class_values=class_values, units=cfg.object.units, sensors=cfg.sensors,
                           pin_counts=[s.n_pins for s in rig.sensor_specs], train=train_files,
                           class_value_mode=class_value_mode)
        rec = recorder

        def on_step(step: Step) -> None:
            rec.step(step, units=cfg.object.units)
    with record_rig(rig, recorder):
        run = manipulate(env, model, targets, class_values, filt, units=cfg.object.units, on_move=on_move,
                         should_stop=stop, on_step=on_step)
    if env.exact:  # a truth camera on the twin; the first reading is the start's, before move 1
        run.extras["exact"] = env.exact[1:]
    return run, list(env.outages)


# --- validation ----------------------------------------------------------------------------


class ValidationInputError(InhandError, ValueError):
    """Training and test files that cannot be validated together; the message names them."""


# --- inputs ------------------------------------------------------------------------------------


def check_compatible(train: Sequence[Dataset], test: Sequence[Dataset],
                     train_paths: Sequence[str | Path], test_paths: Sequence[str | Path]) -> None:
    """Raise :class:`ValidationInputError` unless every file describes the same rig and range.

    Same hand, sensors (names and pin counts), label units and location classes (count and
    values); a different object or rig name is allowed (a generalisation test) but logged.
    """
    ref, ref_path = train[0], train_paths[0]
    for d, p in [*zip(train[1:], train_paths[1:], strict=True), *zip(test, test_paths, strict=True)]:
        problems = []
        if d.hand != ref.hand:
            problems.append(f"hand {d.hand!r} vs {ref.hand!r}")
        if d.units != ref.units:
            problems.append(f"label units {d.units!r} vs {ref.units!r}")
        if d.sensor_names != ref.sensor_names or d.pin_counts != ref.pin_counts:
            problems.append(f"sensors {list(zip(d.sensor_names, d.pin_counts, strict=True))} vs "
                            f"{list(zip(ref.sensor_names, ref.pin_counts, strict=True))}")
        if d.n_classes != ref.n_classes:
            problems.append(f"{d.n_classes} location classes vs {ref.n_classes}")
        elif not np.allclose(d.class_values, ref.class_values, atol=1e-6):
            problems.append(f"class values {d.class_values[0]:g}..{d.class_values[-1]:g} vs "
                            f"{ref.class_values[0]:g}..{ref.class_values[-1]:g} {ref.units}")
        if problems:
            raise ValidationInputError(
                f"{p} cannot be validated with {ref_path}: " + "; ".join(problems)
                + " (train and test files must come from the same rig, sensors and range)")
        if d.object != ref.object or d.rig != ref.rig:
            log.warning("%s: object %r / rig %r differ from %s (%r / %r): validating across them",
                        p, d.object, d.rig, ref_path, ref.object, ref.rig)
    shared = {d.sha256 for d in train} & {d.sha256 for d in test}
    if shared:
        log.warning("%d file(s) are both training and test data: the errors will be optimistic", len(shared))


def load_inputs(train_paths: Sequence[str | Path], test_paths: Sequence[str | Path],
                ) -> tuple[list[FeatureSet], FeatureSet, list[Dataset], list[Dataset]]:
    """Per-file training feature sets, the joined test set, and the datasets (checked)."""
    if not train_paths or not test_paths:
        raise UsageError("need at least one training file (--train) and one test file (--test)")
    train_sets, train_ds = [], []
    for p in train_paths:
        fs, (ds,) = load_feature_sets([p])
        train_sets.append(fs)
        train_ds.append(ds)
    test, test_ds = load_feature_sets(list(test_paths))
    check_compatible(train_ds, test_ds, train_paths, test_paths)
    return train_sets, test, train_ds, test_ds


def regions_for(dataset: Dataset) -> dict[str, tuple[float, float]]:
    """The regions the dataset's hand reports accuracy over (:attr:`Hand.regions`: the
    papers' for the M2 and the GR2), {} for a dataset of no registered hand."""
    try:
        return dict(get_hand(dataset.hand).regions)
    except UnknownHandError:
        return {}


def join_training(sets: Sequence[FeatureSet]) -> FeatureSet:
    """The per-file training sets as one (:class:`ValidationInputError` if they do not join)."""
    try:
        return FeatureSet.concat(list(sets))
    except ValueError as exc:
        raise ValidationInputError(f"cannot join the training files: {exc}") from exc




def measured_class_values(train: FeatureSet) -> np.ndarray:
    """Each class's mean true location over the training frames ``(C,)`` (the twin's pose, or
    the recorded label): what a tracker measured, instead of the nominal line fit."""
    sums = np.bincount(train.classes, weights=train.labels, minlength=train.n_classes)
    counts = np.bincount(train.classes, minlength=train.n_classes)
    return np.where(counts > 0, sums / np.maximum(counts, 1), train.class_values)


def fit_and_validate(name: str, train: FeatureSet, test: FeatureSet, *, iterations: int,
                      frames: int | None, seed: int, regions: Mapping[str, tuple[float, float]],
                      class_values: str = "nominal", extra: Mapping[str, Any] | None = None,
                      ) -> ValidationResult:
    method = make_method(name)
    values = train.class_values if class_values == "nominal" else measured_class_values(train)
    t0 = time.perf_counter()
    method.fit(train.X, train.classes, train.n_classes, class_values=values,
               groups=train.groups, moves=train.moves, directions=train.directions)
    fit_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    result = monte_carlo(method, test, iterations=iterations, frames=frames, seed=seed, regions=regions,
                         extra={**(extra or {}), "fit_s": round(fit_s, 4),
                                "temperature": float(getattr(method, "temperature", 1.0)),
                                "n_train_frames": int(train.X.shape[0])})
    return replace(result, extra={**result.extra, "monte_carlo_s": round(time.perf_counter() - t1, 4)})


def run_methods(names: Sequence[str], train: FeatureSet, test: FeatureSet, *,
                iterations: int = DEFAULT_ITERATIONS, frames: int | None = None, seed: int = 0,
                regions: Mapping[str, tuple[float, float]] | None = None, class_values: str = "nominal",
                progress: Progress | None = None) -> list[ValidationResult]:
    """Fit and validate each method of ``names`` on the same data, in order. ``class_values``:
    ``"nominal"`` (the files' class values) or ``"measured"`` (:func:`measured_class_values`)."""
    out = []
    for name in names:
        out.append(fit_and_validate(name, train, test, iterations=iterations, frames=frames,
                                     seed=seed, regions=regions or {}, class_values=class_values))
        if progress is not None:
            progress.advance(note=f"{name} done")
    return out


@dataclass(frozen=True)
class Validation:
    """A validation's inputs and results: the per-file training sets, the joined test set, the
    datasets, the papers' regions of the hand, and one result per method."""

    train_sets: list[FeatureSet]
    test: FeatureSet
    train_datasets: list[Dataset]
    test_datasets: list[Dataset]
    regions: dict[str, tuple[float, float]]
    results: list[ValidationResult]


def validate_task(train: Sequence[str | Path], test: Sequence[str | Path], methods: Sequence[str], *,
                  cfg: HubConfig | None = None, iterations: int = DEFAULT_ITERATIONS,
                  frames: int | None = None, seed: int = 0, class_values: str = "nominal",
                  progress: Progress | None = None) -> Validation:
    """Fit each of ``methods`` on the training files and run the papers' Monte Carlo on the test
    files (:func:`inhand.hub.perception.validate.monte_carlo`). Files that cannot be validated
    together, or (with ``cfg``) that are of another rig, are refused naming the file."""
    train_sets, test_fs, train_ds, test_ds = load_inputs(train, test)
    if cfg is not None:
        check_rig(train_ds + test_ds, [*train, *test], hand=cfg.rig.hand, sensors=cfg.sensors,
                  units=cfg.object.units)
    regions = regions_for(train_ds[0])
    try:
        results = run_methods(methods, join_training(train_sets), test_fs, iterations=iterations, frames=frames,
                              seed=seed, regions=regions, class_values=class_values, progress=progress)
    except ValueError as exc:
        if isinstance(exc, InhandError):
            raise
        raise ValidationInputError(f"cannot validate these files: {exc}") from exc
    return Validation(train_sets, test_fs, train_ds, test_ds, regions, results)


# --- offline manipulation ------------------------------------------------------------------

def load_offline(train: Sequence[str | Path], test: Sequence[str | Path]) -> tuple[FeatureSet, FeatureSet]:
    """The training sets (joined) and the test sets of an offline manipulation, checked to come
    from one rig, sensors and class range (:class:`ValidationInputError` names the file)."""
    train_sets, test_set, _, _ = load_inputs(train, test)
    return join_training(train_sets), test_set


def manipulate_offline_task(cfg: HubConfig, method: str, train: FeatureSet, test: FeatureSet, *,
                            names: Sequence[str | Path], test_names: Sequence[str | Path], seed: int = 0,
                            moves: int | None = None, csv: str | None = None,
                            stop: Callable[[], bool] = lambda: False,
                            on_move: OnMove | None = None, record: Path | None = None,
                            pin_counts: Sequence[int] | None = None,
                            train_files: Sequence[str | Path] = ()) -> dict[str, object]:
    """The papers' virtual environment: ``method`` fitted on ``train`` steers a virtual hand
    whose observations are moves drawn (seeded) from ``test`` at its true class; the filter and
    the trajectory are ``cfg``'s, over the training sets' class range. Returns the results, the
    fields of :func:`manipulate_task` with ``mode = "offline"``, the test files and the seed.
    The same inputs and seed give the same figures. ``record``: the run's MCAP file, the test
    frames each decision used split per sensor by ``pin_counts`` (default: equal parts), the
    training files ``train_files`` (paths; default ``names``) attached."""
    n = train.n_classes
    values = train.class_values
    if moves is not None and moves < 1:
        raise UsageError(f"moves must be at least 1, got {moves}")
    targets = make_targets(cfg, csv, lo=float(values[0]), hi=float(values[-1]))[:moves]
    try:
        start = get_hand(cfg.rig.hand).grasp_class(n)
    except UnknownHandError:
        start = n // 2
    model = make_method(method).fit_set(train)
    with open_recording(record, "offline", cfg) or contextlib.nullcontext() as rec:
        run = steer_offline(model, test, targets, values, filter_config(cfg, train), start=start, seed=seed,
                            frames=cfg.manipulate.frames or None, stop=stop, on_move=on_move, recorder=rec,
                            train_files=train_files or names, sensors=cfg.sensors, pin_counts=pin_counts,
                            extra={"test_files": [str(p) for p in test_names], "train_join": "files"})
    return {"mode": "offline", "hand": cfg.rig.hand, "object": cfg.object.name, "method": method,
            "training_sets": len(names), "train": [str(p) for p in names],
            "test": [str(p) for p in test_names], "seed": int(seed), "start_class": int(start),
            **run_summary(run)}


def steer_offline(model: LocationMethod, test: FeatureSet, targets: np.ndarray, class_values: np.ndarray,
                  filt: FilterConfig, *, start: int, seed: int = 0, frames: int | None = None,
                  stop: Callable[[], bool] | None = None, on_move: OnMove | None = None,
                  recorder: Recorder | None = None, train_files: Sequence[str | Path] = (),
                  sensors: Sequence[str] = ("sensor",), pin_counts: Sequence[int] | None = None,
                  extra: Mapping[str, object] | None = None) -> ManipulationRun:
    """One run in the papers' virtual environment: ``model`` (fitted) steers a virtual hand from
    class ``start``, each observation a move drawn (``seed``) from ``test`` at its true class
    (``frames`` of its frames; None: all). ``recorder``: the run goes into it, each decision's
    test frames as deflections of ``sensors`` (``pin_counts`` each; default: equal parts), with
    ``train_files`` attached for replay."""
    env = TestSetEnvironment(test, start=start, frames=frames, seed=seed)
    on_step = None
    if recorder is not None:
        pins = test.X.shape[1] // 2
        counts = list(pin_counts) if pin_counts is not None else [pins // len(sensors)] * len(sensors)
        if sum(counts) != pins:
            raise TaskError(f"the test sets have {pins} pins, not the {counts} of sensors {list(sensors)}")
        recorder.begin_run(method=getattr(model, "name", type(model).__name__), filt=filt, targets=targets,
                           class_values=class_values, units=test.units, sensors=sensors, pin_counts=counts,
                           train=train_files, extra={"seed": seed, "start_class": start, **(extra or {})})
        rec = recorder

        def on_step(step: Step) -> None:
            rec.step(step, units=test.units, pin_counts=counts, sensors=sensors)
    return manipulate(env, model, targets, class_values, filt, units=test.units, on_move=on_move, should_stop=stop,
                      on_step=on_step)
