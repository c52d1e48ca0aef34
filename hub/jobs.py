"""The hub daemon's jobs: requests checked against the data root, a bounded queue, the runners.

A client sends a :class:`inhand.common.wire.JobRequest` to the daemon's queryable
(``keys.hub_jobs``); :func:`plan_job` turns it into a job spec or raises :class:`JobRefused`
saying what was wrong. Nothing from the network becomes a path, a command or an object
without a check here:

- ``out``, ``train``, ``test`` are *names* (:data:`NAME_RE`: one folder name, no ``/``, no
  leading ``.``), resolved inside the daemon's :class:`DataRoot`; a name that is a symbolic
  link, or resolves outside the root, is refused. Training and test names must be folders
  of the root holding ``set_NN.npz`` files (at most :data:`MAX_SETS_PER_JOB`).
- ``method`` must be a key of :data:`inhand.hub.perception.improved.METHODS`.
- a kind takes only its own parameters (:data:`PARAMETERS`); another one set is refused, so a
  client's mistake is not silently ignored.
- ``collect`` refuses an ``out`` that already holds the sets it would write (unless
  ``resume``); ``validate``/``manipulate`` refuse an ``out`` that holds their result file.

:class:`JobQueue` holds at most ``max_waiting`` jobs besides the running one (one job at a
time), and :func:`run_job` runs one on the rig, reporting progress through a callback.
Cancellation sets the job's stop flag: a collect stops between classes (complete sets are
kept), a manipulation before its next move, a validation between its stages.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import logging
import re
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from inhand.common import wire
from inhand.common.atomic import write_text_atomic
from inhand.common.errors import InhandError
from inhand.common.progress import Progress
from inhand.common.session import StopFlag
from inhand.hub.collect import CollectError, RigContext, existing_sets, run_collect, set_path
from inhand.hub.config import HubConfig
from inhand.hub.dataset import Dataset, check_rig, load_feature_sets
from inhand.hub.fusion import SensorFusion
from inhand.hub.gripper.base import Gripper, GripperInterrupted
from inhand.hub.manipulation.loop import manipulate
from inhand.hub.manipulation.online import RigEnvironment, filter_config, make_targets, run_summary
from inhand.hub.perception.improved import METHODS, make_method
from inhand.hub.perception.validate import DEFAULT_ITERATIONS, PAPER_REGIONS, monte_carlo
from inhand.hub.transient import redo
from inhand.hub.truth import WorldTruth

log = logging.getLogger(__name__)

NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}")  # whole names only: fullmatch
#: Who asks (``JobRequest.client``, e.g. ``cli@hostname``): it goes into the daemon's log, so
#: nothing that could forge a log line (newlines, escapes, NUL).
CLIENT_RE = re.compile(r"[A-Za-z0-9_.@:\-]{0,64}")
SET_PATTERN = re.compile(r"^set_\d{2,3}\.npz$")
MAX_SETS_PER_JOB = 100
TERMINAL = ("done", "failed", "cancelled")
VALIDATION_FILE = "validation.json"
RESULTS_FILE = "results.json"

#: The request fields each kind takes (besides rig, kind, client, time_ns).
PARAMETERS: dict[str, frozenset[str]] = {
    "collect": frozenset({"out", "sets", "frames", "resume"}),
    "validate": frozenset({"train", "test", "method", "iterations", "frames", "out"}),
    "manipulate": frozenset({"train", "method", "frames", "moves", "out"}),
    "status": frozenset({"job_id"}),
    "cancel": frozenset({"job_id"}),
}
_ALWAYS = frozenset({"rig", "kind", "client", "time_ns"})


class JobRefused(InhandError, ValueError):
    """A request the daemon will not run; ``reason`` is a short kind for counting."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


# ----------------------------------------------------------------------------- the data root
class DataRoot:
    """The one folder jobs read and write; every name from the network resolves inside it."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path).expanduser().resolve()
        self.path.mkdir(parents=True, exist_ok=True)

    @staticmethod
    def check_name(value: str, what: str) -> str:
        # fullmatch: "$" with re.match also accepts a trailing newline ("train\n")
        if not isinstance(value, str) or not NAME_RE.fullmatch(value) or value in (".", ".."):
            raise JobRefused(
                "name", f"{what} {value!r} is not a valid name: give one folder name of 1-64 "
                "letters, digits, '_', '.', '-' (not starting with '.'; no '/', no paths): it is "
                "resolved inside the daemon's data root")
        return value

    def folder(self, name: str, what: str) -> Path:
        """``root/name`` after checking the name; refused if a link or outside the root."""
        p = self.path / self.check_name(name, what)
        if p.is_symlink() or (p.exists() and p.resolve().parent != self.path):
            raise JobRefused("name", f"{what} {name!r} is a link out of the data root: refused")
        if p.exists() and not p.is_dir():
            raise JobRefused("name", f"{what} {name!r} exists in the data root and is not a folder")
        return p

    def sets(self, name: str, what: str) -> tuple[Path, ...]:
        """The dataset files of folder ``name`` (``set_NN.npz``, sorted)."""
        p = self.folder(name, what)
        files = sorted(f for f in p.iterdir() if SET_PATTERN.match(f.name) and f.is_file()
                       and not f.is_symlink()) if p.is_dir() else []
        if not files:
            known = self.known()
            raise JobRefused(
                "not found", f"{what} {name!r}: no set_NN.npz files in that folder of the data root"
                + (f" (folders with sets: {', '.join(known)})" if known else " (it holds no sets yet: "
                   "collect some first)"))
        return tuple(files)

    def known(self, limit: int = 10) -> list[str]:
        """Names of folders that hold sets (at most ``limit``, for messages)."""
        out = []
        for p in sorted(self.path.iterdir()):
            if p.is_dir() and not p.is_symlink() and NAME_RE.fullmatch(p.name) and any(
                    SET_PATTERN.match(f.name) for f in p.iterdir()):
                out.append(p.name)
                if len(out) >= limit:
                    break
        return out

    def relative(self, p: Path) -> str:
        return str(p.relative_to(self.path))


# ----------------------------------------------------------------------------- specs
@dataclass(frozen=True)
class CollectSpec:
    out: Path
    sets: int
    frames: int | None
    resume: bool


@dataclass(frozen=True)
class ValidateSpec:
    train: tuple[Path, ...]
    test: tuple[Path, ...]
    method: str
    iterations: int
    frames: int | None
    out: Path


@dataclass(frozen=True)
class ManipulateSpec:
    train: tuple[Path, ...]
    method: str
    frames: int | None
    moves: int | None
    out: Path


Spec = CollectSpec | ValidateSpec | ManipulateSpec


def given_fields(req: wire.JobRequest) -> set[str]:
    """The request's fields that differ from their defaults."""
    out = set()
    for f in dataclasses.fields(req):
        default = f.default if f.default is not dataclasses.MISSING else None
        if f.name not in _ALWAYS and getattr(req, f.name) != default:
            out.add(f.name)
    return out


def check_parameters(req: wire.JobRequest) -> None:
    """Refuse fields that the request's kind does not take, and a client label that is not
    a plain name (the daemon logs it)."""
    if not CLIENT_RE.fullmatch(req.client):
        raise JobRefused("name", f"client {req.client!r} is not a valid label: up to 64 letters, "
                         "digits, '_', '.', '-', '@', ':' (e.g. cli@hostname)")
    extra = sorted(given_fields(req) - PARAMETERS[req.kind])
    if extra:
        raise JobRefused("parameter", f"a {req.kind} job takes {', '.join(sorted(PARAMETERS[req.kind]))}; "
                         f"it does not take {', '.join(extra)}")


def _method(name: str, default: str) -> str:
    name = name or default
    if name not in METHODS:
        raise JobRefused("method", f"unknown method {name!r}; known: {', '.join(METHODS)}")
    return name


def _sets(root: DataRoot, names: Sequence[str], what: str) -> tuple[Path, ...]:
    if not names:
        raise JobRefused("parameter", f"a job of this kind needs {what}: folder name(s) of the data root")
    files: list[Path] = []
    for n in dict.fromkeys(names):
        files += root.sets(n, what)
    if len(files) > MAX_SETS_PER_JOB:
        raise JobRefused("parameter", f"{what}: {len(files)} set files exceed {MAX_SETS_PER_JOB}")
    return tuple(files)


def _fresh_out(root: DataRoot, name: str, result: str) -> Path:
    out = root.folder(name, "out")
    if (out / result).exists():
        raise JobRefused("exists", f"out {name!r} already holds {result}: choose another name")
    return out


def plan_job(req: wire.JobRequest, root: DataRoot, cfg: HubConfig, job_id: str) -> Spec:
    """The spec of a collect/validate/manipulate request, or :class:`JobRefused`.

    ``job_id`` is the default ``out`` name.
    """
    check_parameters(req)
    frames = req.frames or None
    if req.kind == "collect":
        sets = req.sets or 1
        out = root.folder(req.out or job_id, "out")
        if not req.resume:
            clash = [set_path(out, i).name for i in range(sets) if set_path(out, i).exists()]
            if clash:
                raise JobRefused("exists", f"out {out.name!r} already holds {clash[0]}: set resume to "
                                 "keep complete sets and collect the rest, or choose another name")
        return CollectSpec(out=out, sets=sets, frames=frames, resume=req.resume)
    if req.kind == "validate":
        return ValidateSpec(
            train=_sets(root, req.train, "train"), test=_sets(root, req.test, "test"),
            method=_method(req.method, cfg.perception.method),
            iterations=req.iterations or DEFAULT_ITERATIONS, frames=frames,
            out=_fresh_out(root, req.out or job_id, VALIDATION_FILE))
    if req.kind == "manipulate":
        return ManipulateSpec(
            train=_sets(root, req.train, "train"), method=_method(req.method, cfg.perception.method),
            frames=frames, moves=req.moves or None, out=_fresh_out(root, req.out or job_id, RESULTS_FILE))
    raise JobRefused("parameter", f"{req.kind} is not a job that runs")


# ----------------------------------------------------------------------------- jobs and the queue
@dataclass(eq=False)
class Job:
    """One accepted job and its progress (``done`` of ``total`` steps)."""

    id: str
    kind: str
    spec: Spec
    client: str = ""
    state: str = "queued"
    done: int = 0
    total: int = 0
    message: str = ""
    files: tuple[str, ...] = ()
    stop: StopFlag = field(default_factory=StopFlag)  # never installed: set on cancel or shutdown
    error: Exception | None = None  # why it failed
    accepted_s: float = field(default_factory=time.monotonic)

    @property
    def progress(self) -> float:
        if self.state == "done":
            return 1.0
        return min(1.0, self.done / self.total) if self.total else 0.0

    @property
    def out(self) -> str:
        return self.spec.out.name

    def status(self, rig: str, **counts: int) -> wire.JobStatus:
        return wire.JobStatus(
            rig=rig, time_ns=time.time_ns(), state=self.state, job_id=self.id, kind=self.kind,
            progress=self.progress, done=self.done, total=self.total, out=self.out,
            files=self.files[-wire.MAX_LIST:], message=self.message[:1024], **counts)


class JobQueue:
    """At most ``max_waiting`` jobs wait behind the running one; finished ones are remembered."""

    def __init__(self, max_waiting: int = 4, history: int = 16) -> None:
        self.max_waiting = max_waiting
        self._cond = threading.Condition()
        self._waiting: collections.deque[Job] = collections.deque()
        self._history: collections.deque[Job] = collections.deque(maxlen=history)
        self.current: Job | None = None
        self.last: Job | None = None  # the running job or the one that finished last
        self._closed = False

    def submit(self, job: Job) -> int:
        """Queue ``job``; returns how many jobs are ahead of it."""
        with self._cond:
            if self._closed:
                raise JobRefused("stopping", "the daemon is stopping: no new jobs")
            if len(self._waiting) >= self.max_waiting:
                raise JobRefused("queue full", f"the queue is full ({len(self._waiting)} jobs waiting): "
                                 "wait, or cancel one")
            ahead = len(self._waiting) + (self.current is not None)
            self._waiting.append(job)
            self._cond.notify_all()
            return ahead

    def take(self, timeout: float) -> Job | None:
        """The next job, now running (None after ``timeout`` or once closed)."""
        with self._cond:
            t_end = time.monotonic() + timeout
            while not self._waiting and not self._closed:
                left = t_end - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            if self._closed or not self._waiting:
                return None
            job = self._waiting.popleft()
            job.state = "running"
            self.current = self.last = job
            return job

    def finish(self, job: Job) -> None:
        with self._cond:
            if self.current is job:
                self.current = None
            self._history.append(job)
            self._cond.notify_all()

    def find(self, job_id: str) -> Job | None:
        with self._cond:
            for j in (*self._waiting, *([self.current] if self.current else []), *self._history):
                if j.id == job_id:
                    return j
        return None

    def cancel(self, job_id: str) -> Job:
        """Cancel a waiting job at once, or ask the running one to stop ("" = the running one)."""
        with self._cond:
            job = self.current if not job_id else self.find(job_id)
            if job is None:
                raise JobRefused("unknown job", "no job is running" if not job_id else
                                 f"no job {job_id!r} (known: {', '.join(j.id for j in self.jobs()) or 'none'})")
            if job in self._waiting:
                self._waiting.remove(job)
                job.state, job.message = "cancelled", "cancelled before it started"
                self._history.append(job)
            elif job.state == "running":
                job.stop.set()
                job.message = "cancelling: stopping at the next safe point"
            return job

    def jobs(self) -> list[Job]:
        """Every known job: finished (oldest first), running, waiting."""
        with self._cond:
            return [*self._history, *([self.current] if self.current else []), *self._waiting]

    @property
    def waiting(self) -> int:
        with self._cond:
            return len(self._waiting)

    def close(self) -> list[Job]:
        """No more jobs: waiting ones are cancelled (returned); the running one is asked to stop."""
        with self._cond:
            self._closed = True
            dropped = list(self._waiting)
            self._waiting.clear()
            for j in dropped:
                j.state, j.message = "cancelled", "the daemon stopped before the job started"
                self._history.append(j)
            if self.current is not None:
                self.current.stop.set()
            self._cond.notify_all()
            return dropped


# ----------------------------------------------------------------------------- running jobs
@dataclass
class Rig:
    """What jobs act on: the daemon's config, its gripper, sensors, ground truth and data root.

    ``on_belief(posterior (C,), estimate, target)`` (label units) is called after every
    decision of a manipulation; ``frames`` overrides ``collect.frames_per_class``.
    """

    cfg: HubConfig
    gripper: Gripper
    fusion: SensorFusion
    truth: WorldTruth | None
    root: DataRoot
    on_belief: Callable[[np.ndarray, float, float], None] = lambda p, e, t: None
    frames: int | None = None
    reference_timeout_s: float = 10.0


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


def _frames(rig: Rig, frames: int | None) -> HubConfig:
    k = frames or rig.frames
    cfg = rig.cfg
    if k is not None:
        cfg = dataclasses.replace(cfg, collect=dataclasses.replace(cfg.collect, frames_per_class=k),
                                  manipulate=dataclasses.replace(cfg.manipulate, frames=k))
    return cfg


def _context(rig: Rig, cfg: HubConfig) -> RigContext:
    """A job's view of the rig, with rest pins fetched now (an agent may have recalibrated)."""
    refs = rig.fusion.fetch_references(timeout=rig.reference_timeout_s)
    return RigContext(cfg, rig.gripper, rig.fusion, rig.truth,
                      {s: r.pins.astype(np.float64) for s, r in refs.items()})


def _ensure_grasped(ctx: RigContext, stop: Callable[[], bool]) -> None:
    """Grasp unless the hand holds the object; a grasp cut short by a transient fault is redone
    from a release (:func:`inhand.hub.transient.redo`)."""
    g = ctx.gripper
    if g.state().grasped:
        return
    tries = 0

    def grasp() -> None:
        nonlocal tries
        tries += 1
        if tries > 1:
            g.release()
        g.grasp()

    _redo(ctx, "grasp", grasp, stop)


def _home(ctx: RigContext, stop: Callable[[], bool]) -> None:
    _redo(ctx, "home", ctx.gripper.home, stop)


def _redo(ctx: RigContext, what: str, step: Callable[[], object], stop: Callable[[], bool]) -> None:
    redo(what, step, gripper=ctx.gripper, retries=ctx.retries, fusion=ctx.fusion,
         alive_timeout_s=ctx.cfg.collect.online_timeout_s, should_stop=stop)


def _write_json(path: Path, data: object) -> None:
    """Atomically: a crash leaves the old file or none, never half of one."""
    write_text_atomic(path, json.dumps(data, indent=2) + "\n")


def _run_collect(job: Job, spec: CollectSpec, rig: Rig, notify: Callable[[Job], None]) -> None:
    cfg = _frames(rig, spec.frames)
    ctx = _context(rig, cfg)
    n = rig.gripper.state().n_classes
    spec.out.mkdir(exist_ok=True)
    done = existing_sets(spec.out, spec.sets) if spec.resume else []
    todo = [i for i in range(spec.sets) if i not in done]
    job.total = len(todo) * n
    job.files = tuple(rig.root.relative(set_path(spec.out, i)) for i in done)
    job.message = f"{len(todo)} set(s) of {n} classes x {cfg.collect.frames_per_class} frames"
    notify(job)
    _ensure_grasped(ctx, job.stop.is_set)

    def written(path: Path) -> None:
        job.files += (rig.root.relative(path),)

    try:
        run_collect(ctx, spec.out, spec.sets, resume=spec.resume, stop=job.stop,
                    progress=_JobProgress(job, notify), on_written=written)
    except CollectError as exc:
        raise JobFailed(str(exc)) from None
    _home(ctx, job.stop.is_set)
    job.files = tuple(rig.root.relative(set_path(spec.out, i)) for i in range(spec.sets))
    job.message = f"collected {spec.sets} set(s) in {spec.out.name}"
    if ctx.retries.count:
        job.message += f" ({ctx.retries.count} step(s) redone after transient faults)"


def _check_rig(cfg: HubConfig, datasets: Sequence[Dataset], paths: Sequence[Path]) -> None:
    """Sets of another rig (hand, sensors, units) are refused, naming the file."""
    check_rig(datasets, paths, hand=cfg.rig.hand, sensors=cfg.sensors, units=cfg.object.units)


def _run_validate(job: Job, spec: ValidateSpec, rig: Rig, notify: Callable[[Job], None]) -> None:
    job.total = 3
    train, train_ds = load_feature_sets(spec.train)
    test, test_ds = load_feature_sets(spec.test)
    _check_rig(rig.cfg, train_ds + test_ds, spec.train + spec.test)
    if train.X.shape[1] != test.X.shape[1]:
        raise JobFailed(f"train has {train.X.shape[1]} features, test {test.X.shape[1]}: sets of "
                        "different sensors")
    job.done, job.message = 1, f"fitting {spec.method} on {len(spec.train)} set(s)"
    notify(job)
    method = make_method(spec.method).fit_set(train)
    if job.stop.is_set():
        return
    job.done, job.message = 2, f"Monte Carlo, {spec.iterations} decisions per class"
    notify(job)
    result = monte_carlo(method, test, iterations=spec.iterations, frames=spec.frames, seed=0,
                         regions=PAPER_REGIONS.get(rig.cfg.rig.hand),
                         extra={"train": [rig.root.relative(p) for p in spec.train],
                                "test": [rig.root.relative(p) for p in spec.test]})
    spec.out.mkdir(exist_ok=True)
    _write_json(spec.out / VALIDATION_FILE, result.to_dict())
    job.done = 3
    job.files = (rig.root.relative(spec.out / VALIDATION_FILE),)
    job.message = f"{spec.method}: mean error {result.mean_error:.3g} {result.units}"


def _run_manipulate(job: Job, spec: ManipulateSpec, rig: Rig, notify: Callable[[Job], None]) -> None:
    cfg = _frames(rig, spec.frames)
    train, datasets = load_feature_sets(spec.train)
    _check_rig(rig.cfg, datasets, spec.train)
    if datasets[0].sensor_names != rig.cfg.sensors:
        raise JobFailed(f"the training sets are of sensors {list(datasets[0].sensor_names)}, this rig "
                        f"has {list(rig.cfg.sensors)}")
    n = rig.gripper.state().n_classes
    if train.n_classes != n:
        raise JobFailed(f"the training sets have {train.n_classes} classes, the gripper {n}")
    ctx = _context(rig, cfg)
    if 2 * ctx.reference.shape[0] != train.X.shape[1]:
        raise JobFailed(f"the sensors now have {ctx.reference.shape[0]} pins, the training sets "
                        f"{train.X.shape[1] // 2}: recollect after recalibrating")
    job.message = f"fitting {spec.method}"
    notify(job)
    method = make_method(spec.method).fit_set(train)
    targets = make_targets(cfg)
    if spec.moves is not None:
        targets = targets[:spec.moves]
    job.total = int(targets.size)
    _ensure_grasped(ctx, job.stop.is_set)
    _home(ctx, job.stop.is_set)
    env = RigEnvironment(ctx, cfg.manipulate.frames or cfg.collect.frames_per_class,
                         should_stop=job.stop.is_set)

    def on_move(t: int, posterior: np.ndarray, est: float, target: float) -> None:
        job.done, job.message = t + 1, f"move {t + 1}/{targets.size}: estimate {est:.2f}, target {target:.2f}"
        rig.on_belief(posterior, est, target)
        notify(job)

    run = manipulate(env, method, targets, train.class_values, filter_config(cfg, train), units=train.units,
                     on_move=on_move, should_stop=job.stop.is_set)
    spec.out.mkdir(exist_ok=True)
    result = {"hand": cfg.rig.hand, "object": cfg.object.name, "method": spec.method,
              "training_sets": len(spec.train), "train": [rig.root.relative(p) for p in spec.train],
              "job": job.id, **run_summary(run),
              "sensor_outages": [o.as_dict() for o in env.outages], **ctx.retries.as_dict()}
    _write_json(spec.out / RESULTS_FILE, result)
    job.files = (rig.root.relative(spec.out / RESULTS_FILE),)
    err = result.get("mean_error")
    job.message = f"{run.targets.size} moves" + (f", mean error {err:.2f} {train.units}"
                                                 if isinstance(err, float) else "")


def run_job(job: Job, rig: Rig, notify: Callable[[Job], None]) -> None:
    """Run ``job`` to an end state (done, failed, cancelled); never raises for a job's failure.

    On failure the hand is held where it is (a lost sensor, a bus error, bad data), and the
    message says what happened.
    """
    notify(job)
    t0 = time.monotonic()
    try:
        if isinstance(job.spec, CollectSpec):
            _run_collect(job, job.spec, rig, notify)
        elif isinstance(job.spec, ValidateSpec):
            _run_validate(job, job.spec, rig, notify)
        else:
            _run_manipulate(job, job.spec, rig, notify)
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
            held = _hold(rig.gripper) if job.kind != "validate" and "hand is held" not in text else ""
            job.message = f"{type(exc).__name__}: {text}{held}"
            log.error("%s failed: %s", job.id, job.message)
    else:
        if job.stop.is_set() and job.done < job.total:
            job.state, job.message = "cancelled", f"stopped at step {job.done}/{job.total}"
        else:
            job.state = "done"
        log.info("%s %s in %.1f s: %s", job.id, job.state, time.monotonic() - t0, job.message)
    notify(job)


def _hold(gripper: Gripper) -> str:
    try:
        gripper.hold()
    except Exception as exc:  # the job's own error is the one to report; this one is logged
        log.error("could not hold the hand after a failed job: %s", exc)
        return f"; holding the hand failed too: {exc}"
    return "; the hand is held"
