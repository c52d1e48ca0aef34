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
- ``grasp``, ``release`` and ``regrasp`` take no parameters: the hand takes the object, lets
  go of it, or takes it afresh (a new placement) without the daemon being stopped.
- ``collect`` refuses an ``out`` that already holds the sets it would write (unless
  ``resume``); ``validate``/``manipulate`` refuse an ``out`` that holds their result file.

:class:`JobQueue` holds at most ``max_waiting`` jobs besides the running one (one job at a
time); :mod:`inhand.hub.job_runner` runs them on the rig.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import re
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from inhand.common import wire
from inhand.common.errors import InhandError
from inhand.common.session import StopFlag
from inhand.hub.collect import set_path
from inhand.hub.config import HubConfig
from inhand.hub.manipulation.report import RESULTS_FILE
from inhand.hub.perception.improved import METHODS
from inhand.hub.perception.validate import DEFAULT_ITERATIONS

log = logging.getLogger(__name__)

NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}")  # whole names only: fullmatch
#: Who asks (``JobRequest.client``, e.g. ``cli@hostname``): it goes into the daemon's log, so
#: nothing that could forge a log line (newlines, escapes, NUL).
CLIENT_RE = re.compile(r"[A-Za-z0-9_.@:\-]{0,64}")
SET_PATTERN = re.compile(r"^set_\d{2,3}\.npz$")
MAX_SETS_PER_JOB = 100
TERMINAL = ("done", "failed", "cancelled")
VALIDATION_FILE = "validation.json"

#: The request fields each kind takes (besides rig, kind, client, time_ns).
PARAMETERS: dict[str, frozenset[str]] = {
    "collect": frozenset({"out", "sets", "frames", "resume"}),
    "validate": frozenset({"train", "test", "method", "iterations", "frames", "out"}),
    "manipulate": frozenset({"train", "test", "method", "frames", "moves", "out"}),
    "grasp": frozenset(),
    "release": frozenset(),
    "regrasp": frozenset(),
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
    """``test`` given: offline, the papers' virtual environment on those sets (no hand moves)."""

    train: tuple[Path, ...]
    method: str
    frames: int | None
    moves: int | None
    out: Path
    test: tuple[Path, ...] = ()


@dataclass(frozen=True)
class HandSpec:
    """A grasp, release or regrasp (release, then grasp afresh: a new placement)."""

    action: Literal["grasp", "release", "regrasp"]


Spec = CollectSpec | ValidateSpec | ManipulateSpec | HandSpec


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
        takes = ", ".join(sorted(PARAMETERS[req.kind])) or "no parameters"
        raise JobRefused("parameter", f"a {req.kind} job takes {takes}; it does not take {', '.join(extra)}")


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
            frames=frames, moves=req.moves or None, out=_fresh_out(root, req.out or job_id, RESULTS_FILE),
            test=_sets(root, req.test, "test") if req.test else ())
    if req.kind in ("grasp", "release", "regrasp"):
        return HandSpec(req.kind)  # type: ignore[arg-type]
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
    recording: Path | None = None  # the job's MCAP recording, while and after it runs

    @property
    def progress(self) -> float:
        if self.state == "done":
            return 1.0
        return min(1.0, self.done / self.total) if self.total else 0.0

    @property
    def out(self) -> str:
        return "" if isinstance(self.spec, HandSpec) else self.spec.out.name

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
