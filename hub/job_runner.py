"""Running the hub daemon's jobs on its rig: collect, validate, manipulate.

:func:`run_job` runs one job planned by :func:`inhand.hub.jobs.plan_job` on the daemon's
:class:`Rig`, reporting progress through a callback. Cancellation sets the job's stop flag: a
collect stops between classes (complete sets are kept), a manipulation before its next move; a
validation, a matter of seconds, runs to its end.

Every collect and manipulate job records its run (:mod:`inhand.hub.recording`) into the data
root's ``recordings/`` folder as ``<UTC time>-<job id>-<kind>.mcap``, which is kept within
``[record] max_files`` and ``max_bytes`` (:func:`inhand.hub.recording.rotation.rotate`).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from inhand.common.atomic import write_text_atomic
from inhand.common.errors import InhandError
from inhand.common.progress import Progress
from inhand.hub.collect import CollectError, existing_sets, set_path
from inhand.hub.config import HubConfig
from inhand.hub.dataset import load_dataset
from inhand.hub.gripper.base import Gripper, GripperInterrupted
from inhand.hub.jobs import (
    VALIDATION_FILE,
    CollectSpec,
    DataRoot,
    HandSpec,
    Job,
    ManipulateSpec,
    ValidateSpec,
)
from inhand.hub.manipulation.online import make_targets
from inhand.hub.manipulation.report import write_run
from inhand.hub.recording.rotation import rotate
from inhand.hub.rig import Rig
from inhand.hub.tasks import (
    TaskError,
    ValidationInputError,
    collect_task,
    grasp,
    load_offline,
    load_training,
    manipulate_offline_task,
    manipulate_task,
    release,
    validate_task,
)

log = logging.getLogger(__name__)


@dataclass
class JobSite:
    """What the daemon's jobs act on: its rig, without reference pins (each job fetches them when
    it starts: an agent may have recalibrated), its data root, and the job options.

    ``on_belief(posterior (C,), estimate, target)`` (label units) is called after every
    decision of a manipulation; ``frames`` overrides ``collect.frames_per_class``;
    ``record``: record the jobs (and ``[record] enabled``).
    """

    rig: Rig
    root: DataRoot
    on_belief: Callable[[np.ndarray, float, float], None] = lambda p, e, t: None
    frames: int | None = None
    reference_timeout_s: float = 10.0
    record: bool = True


RECORDINGS = "recordings"  # the data root's folder of the jobs' recordings


def _recording(job: Job, site: JobSite) -> Path | None:
    """Where ``job`` records (made room for: the oldest recordings deleted), or None."""
    rec = site.rig.cfg.record
    if not (site.record and rec.enabled):
        return None
    folder = site.root.path / RECORDINGS
    try:
        folder.mkdir(exist_ok=True)
        rotate(folder, rec.max_files, rec.max_bytes, room=1)
    except OSError as exc:  # the job goes on unrecorded rather than fail for its recording
        log.error("job %s: cannot make room for its recording in %s (%s): not recorded", job.id, folder, exc)
        return None
    path = folder / f"{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}-{job.id}-{job.kind}.mcap"
    job.recording = path
    return path


def _recorded(job: Job, site: JobSite) -> None:
    """After a job: its recording in its files, and the folder back within its bounds."""
    path = job.recording
    if path is None:
        return
    if path.exists():
        job.files += (site.root.relative(path),)
    rec = site.rig.cfg.record
    rotate(path.parent, rec.max_files, rec.max_bytes, keep=[path])


class JobFailed(InhandError, RuntimeError):
    """A job cannot run as asked (its data do not fit the rig, ...); says what and why."""


class _JobProgress(Progress):
    """Progress that counts into a job and reports every step (nothing printed)."""

    def __init__(self, job: Job, notify: Callable[[Job], None]) -> None:
        super().__init__(max(1, job.total), job.kind, enabled=False)
        self.job, self.notify, self.base = job, notify, job.done

    def advance(self, n: int = 1, note: str = "") -> None:
        super().advance(n, note)
        self.job.done = self.base + self.done
        self.job.message = note
        self.notify(self.job)


def _frames(site: JobSite, frames: int | None) -> HubConfig:
    k = frames or site.frames
    cfg = site.rig.cfg
    if k is not None:
        cfg = dataclasses.replace(cfg, collect=dataclasses.replace(cfg.collect, frames_per_class=k),
                                  manipulate=dataclasses.replace(cfg.manipulate, frames=k))
    return cfg


def _context(site: JobSite, cfg: HubConfig) -> Rig:
    """A job's view of the rig, with rest pins fetched now (an agent may have recalibrated)."""
    refs = site.rig.fusion.fetch_references(timeout=site.reference_timeout_s)
    return Rig(cfg, site.rig.gripper, site.rig.fusion, site.rig.truth,
               {s: r.pins.astype(np.float64) for s, r in refs.items()}, exact=site.rig.exact)


def _write_json(path: Path, data: object) -> None:
    """Atomically: a crash leaves the old file or none, never half of one."""
    write_text_atomic(path, json.dumps(data, indent=2) + "\n")


def _run_collect(job: Job, spec: CollectSpec, site: JobSite, notify: Callable[[Job], None]) -> None:
    cfg = _frames(site, spec.frames)
    ctx = _context(site, cfg)
    n = site.rig.gripper.state().n_classes
    spec.out.mkdir(exist_ok=True)
    done = existing_sets(spec.out, spec.sets) if spec.resume else []
    todo = [i for i in range(spec.sets) if i not in done]
    job.total = len(todo) * n
    job.files = tuple(site.root.relative(set_path(spec.out, i)) for i in done)
    job.message = f"{len(todo)} set(s) of {n} classes x {cfg.collect.frames_per_class} frames"
    notify(job)

    def written(path: Path) -> None:
        job.files += (site.root.relative(path),)

    try:
        collect_task(ctx, spec.out, spec.sets, resume=spec.resume, stop=job.stop,
                     progress=_JobProgress(job, notify), on_written=written, record=_recording(job, site))
    except CollectError as exc:
        raise JobFailed(str(exc)) from None
    job.files = tuple(site.root.relative(set_path(spec.out, i)) for i in range(spec.sets))
    job.message = f"collected {spec.sets} set(s) in {spec.out.name}"
    if ctx.retries.count:
        job.message += f" ({ctx.retries.count} step(s) redone after transient faults)"


def _run_validate(job: Job, spec: ValidateSpec, site: JobSite, notify: Callable[[Job], None]) -> None:
    job.total = 2
    job.done, job.message = 1, f"{spec.method}: fitting on {len(spec.train)} set(s), then Monte Carlo"
    notify(job)
    try:
        v = validate_task(spec.train, spec.test, [spec.method], cfg=site.rig.cfg, iterations=spec.iterations,
                          frames=spec.frames, seed=0)
    except ValidationInputError as exc:
        raise JobFailed(str(exc)) from None
    (result,) = v.results
    result = dataclasses.replace(result, extra={**result.extra,
                                                "train": [site.root.relative(p) for p in spec.train],
                                                "test": [site.root.relative(p) for p in spec.test]})
    spec.out.mkdir(exist_ok=True)
    _write_json(spec.out / VALIDATION_FILE, result.to_dict())
    job.done = 2
    job.files = (site.root.relative(spec.out / VALIDATION_FILE),)
    job.message = f"{spec.method}: mean error {result.mean_error:.3g} {result.units}"


def _run_manipulate_offline(job: Job, spec: ManipulateSpec, site: JobSite, notify: Callable[[Job], None]) -> None:
    cfg = _frames(site, spec.frames)
    try:
        train, test = load_offline(spec.train, spec.test)
    except ValidationInputError as exc:
        raise JobFailed(str(exc)) from None
    values = train.class_values
    job.total = int(make_targets(cfg, lo=float(values[0]), hi=float(values[-1]))[:spec.moves].size)
    job.message = f"fitting {spec.method} (offline)"
    notify(job)

    def on_move(t: int, posterior: np.ndarray, est: float, target: float) -> None:
        job.done, job.message = t + 1, f"offline move {t + 1}/{job.total}: estimate {est:.2f}, target {target:.2f}"
        notify(job)

    record = _recording(job, site)
    result = manipulate_offline_task(cfg, spec.method, train, test, seed=0, moves=spec.moves,
                                     names=[site.root.relative(p) for p in spec.train],
                                     test_names=[site.root.relative(p) for p in spec.test],
                                     stop=job.stop.is_set, on_move=on_move, record=record,
                                     pin_counts=list(load_dataset(spec.test[0]).pin_counts) if record else None,
                                     train_files=spec.train)
    _finish_manipulate(job, spec, site, result)


def _finish_manipulate(job: Job, spec: ManipulateSpec, site: JobSite, result: dict[str, object]) -> None:
    result["job"] = job.id
    job.files = tuple(site.root.relative(p) for p in write_run(result, spec.out))
    err = result.get("mean_error")
    job.message = f"{result['moves']} {result['mode']} moves" + (
        f", mean error {err:.2f} {result['units']}" if isinstance(err, float) else "")


def _run_manipulate(job: Job, spec: ManipulateSpec, site: JobSite, notify: Callable[[Job], None]) -> None:
    if spec.test:
        _run_manipulate_offline(job, spec, site, notify)
        return
    cfg = _frames(site, spec.frames)
    try:
        train = load_training(cfg, spec.train)  # before the hand or the sensors are touched
    except TaskError as exc:
        raise JobFailed(str(exc)) from None
    ctx = _context(site, cfg)
    targets = make_targets(cfg)
    if spec.moves is not None:
        targets = targets[:spec.moves]
    job.total = int(targets.size)
    job.message = f"fitting {spec.method}"
    notify(job)

    def on_move(t: int, posterior: np.ndarray, est: float, target: float) -> None:
        job.done, job.message = t + 1, f"move {t + 1}/{targets.size}: estimate {est:.2f}, target {target:.2f}"
        site.on_belief(posterior, est, target)
        notify(job)

    try:
        result = manipulate_task(ctx, spec.method, train, targets, stop=job.stop.is_set,
                                 names=[site.root.relative(p) for p in spec.train], on_move=on_move,
                                 record=_recording(job, site), train_files=spec.train)
    except TaskError as exc:
        raise JobFailed(str(exc)) from None
    _finish_manipulate(job, spec, site, result)


def _run_hand(job: Job, spec: HandSpec, site: JobSite, notify: Callable[[Job], None]) -> None:
    job.total = 1
    job.message = {"grasp": "grasping", "release": "releasing", "regrasp": "releasing, then grasping"}[spec.action]
    notify(job)
    rig = site.rig
    if spec.action == "release":
        release(rig, job.stop.is_set)
    else:
        grasp(rig, job.stop.is_set, what=spec.action, release=spec.action == "regrasp")
    state = rig.gripper.state()
    job.done = 1
    job.message = (f"{spec.action}: the hand holds the object at class {state.class_position:.2f}"
                   if state.grasped and state.class_position is not None else f"{spec.action}: the hand is open")


def moves_hand(job: Job) -> bool:
    """Whether ``job`` moves the hand (a validate job or an offline manipulation does not)."""
    spec = job.spec
    return isinstance(spec, CollectSpec | HandSpec) or (isinstance(spec, ManipulateSpec) and not spec.test)


def run_job(job: Job, site: JobSite, notify: Callable[[Job], None]) -> None:
    """Run ``job`` to an end state (done, failed, cancelled); never raises for a job's failure.

    On failure the hand is held where it is (a lost sensor, a bus error, bad data), and the
    message says what happened.
    """
    notify(job)
    t0 = time.monotonic()
    try:
        if isinstance(job.spec, CollectSpec):
            _run_collect(job, job.spec, site, notify)
        elif isinstance(job.spec, ValidateSpec):
            _run_validate(job, job.spec, site, notify)
        elif isinstance(job.spec, HandSpec):
            _run_hand(job, job.spec, site, notify)
        else:
            _run_manipulate(job, job.spec, site, notify)
    except Exception as exc:
        text = str(exc) or type(exc).__name__
        job.error = exc
        # a signal to the daemon aborts the move before the job's own flag is set
        if job.stop.is_set() or isinstance(exc, GripperInterrupted):
            job.state = "cancelled"
            job.message = f"stopped at step {job.done}/{job.total}: {text}"
            log.info("%s: %s", job.id, job.message)
        else:
            job.state = "failed"
            held = _hold(site.rig.gripper) if moves_hand(job) and "hand is held" not in text else ""
            job.message = f"{type(exc).__name__}: {text}{held}"
            log.error("%s failed: %s", job.id, job.message)
    else:
        if job.stop.is_set() and job.done < job.total:
            job.state, job.message = "cancelled", f"stopped at step {job.done}/{job.total}"
        else:
            job.state = "done"
        log.info("%s %s in %.1f s: %s", job.id, job.state, time.monotonic() - t0, job.message)
    try:  # also a failed or cancelled job's recording: it shows how it ended
        _recorded(job, site)
    except OSError as exc:
        log.warning("%s: recordings folder: %s", job.id, exc)
    notify(job)


def _hold(gripper: Gripper) -> str:
    try:
        gripper.hold()
    except Exception as exc:  # the job's own error is the one to report; this one is logged
        log.error("could not hold the hand after a failed job: %s", exc)
        return f"; holding the hand failed too: {exc}"
    return "; the hand is held"
