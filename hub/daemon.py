"""The hub daemon: ``inhand-hub run --config HUB.toml``, the long-running service of one rig.

It owns the servo bus (one gripper, on the configured port or ``--port``) and the sensor
subscriptions (:class:`inhand.hub.fusion.SensorFusion`), on one Zenoh session for the process, and:

- publishes its state (:class:`inhand.common.wire.HubState`: what it does, the epoch, the job and its
  progress, the posterior, estimate and target of a manipulation, each sensor's liveliness)
  on ``keys.hub_state`` at ``--state-hz`` and at once on every change;
- publishes the servos (:class:`inhand.common.wire.ServoStates`: positions, loads) on
  ``keys.hub_servos`` at ``--state-hz``, read from the bus only while no job drives the hand (a
  read then would queue behind the job's move for the driver's lock); during such a job, what
  the driver last read in its moves' settle polls (``Gripper.last_servos``), or the last reading
  again, marked not fresh, when nothing was read since;
- declares the liveliness token ``keys.hub_token`` (clients see the daemon come and go);
- serves jobs on the queryable ``keys.hub_jobs``: a :class:`inhand.common.wire.JobRequest` gets one
  :class:`inhand.common.wire.JobStatus` reply per job asked about (accepted, or refused with the
  reason); progress of every job is published on ``keys.hub_job_status``
  (:mod:`inhand.hub.jobs` checks requests; :mod:`inhand.hub.client` is the command line that sends them);
- never crashes on a request: a bad one (empty, over :data:`inhand.common.wire.MAX_REQUEST` bytes,
  malformed, for another rig, with bad names or parameters) is refused, counted and logged
  once per kind;
- when a sensor's liveliness token disappears during a job, the gather stops at once, the job
  fails with a message naming the sensor and the hand is held; jobs that need the sensors are
  refused until every sensor is back;
- on SIGTERM/SIGINT: waiting jobs are cancelled, the running one stops at its next safe point
  (a move in progress is aborted and held), the gripper's exit policy is applied, the
  session is closed; exit status 0.

Example (on the twin: ``inhand-hub twin --config deploy/rigs/m2/twin.toml`` prints the port)::

    inhand-hub run --config deploy/rigs/m2/hub.toml --port /dev/pts/5 --data-root /var/lib/inhand/hub
    inhand-hub job collect --config deploy/rigs/m2/hub.toml --out train-a --sets 1 --wait
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import os
import queue
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from inhand.common import keys, wire
from inhand.common.errors import UsageError, WireError
from inhand.common.logs import OncePerKind
from inhand.common.session import (
    StopFlag,
    ZenohOptions,
    add_zenoh_arguments,
    make_config,
    open_session,
)
from inhand.hub.config import HubConfig, load_hub_config, load_rig_gripper
from inhand.hub.fusion import SensorFusion
from inhand.hub.gripper.base import Gripper, GripperCommError, GripperFault, ServoState
from inhand.hub.job_runner import JobSite, moves_hand, run_job
from inhand.hub.jobs import (
    DataRoot,
    Job,
    JobQueue,
    JobRefused,
    check_parameters,
    plan_job,
)
from inhand.hub.rig import Rig, rig_truth, saved_calibration
from inhand.hub.truth import Truth, WorldTruth

log = logging.getLogger(__name__)

STATE_BY_KIND = {"collect": "collecting", "validate": "validating", "manipulate": "manipulating",
                 "grasp": "grasping", "release": "releasing", "regrasp": "grasping"}


def needs_sensors(kind: str, test: object) -> bool:
    """Whether a job reads the sensors (a manipulate job with test sets is offline)."""
    return kind == "collect" or (kind == "manipulate" and not test)
MAX_PENDING_QUERIES = 32
STOP_JOB_TIMEOUT_S = 15.0


class HubDaemon:
    """The service of one rig on an open session and a connected gripper.

    ``start()`` declares everything, ``run(stop)`` publishes state until ``stop`` is set,
    ``close()`` stops the jobs and undeclares (the caller then disconnects the gripper and
    closes the session). :meth:`handle` answers one request's payload (thread-safe).
    """

    def __init__(self, cfg: HubConfig, session: zenoh.Session, gripper: Gripper, root: DataRoot, *,
                 state_hz: float = 4.0, max_waiting: int = 4, frames: int | None = None,
                 feed_period_s: float = 0.1) -> None:
        self.cfg = cfg
        self.rig = cfg.rig.name
        self.session = session
        self.gripper = gripper
        self.root = root
        self.state_hz = state_hz
        self.frames = frames
        self.feed_period_s = feed_period_s  # well inside the gripper's watchdog
        self.queue = JobQueue(max_waiting)
        self.requests = 0
        self.refused = 0
        self.refusals: Counter[str] = Counter()
        self.problems = OncePerKind(log)
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._queries: queue.Queue[Any] = queue.Queue(MAX_PENDING_QUERIES)
        self._belief: tuple[np.ndarray, float | None, float | None] = (np.zeros(0, np.float32), None, None)
        self._error = ""
        self._servos: wire.ServoStates | None = None
        self._n = 0
        self._boot = time.strftime("%Y%m%d-%H%M%S")
        self._closing = threading.Event()
        self._decls: list[Any] = []
        self.fusion: SensorFusion | None = None
        self.truth: Truth | None = None
        self.exact: WorldTruth | None = None
        self._worker: threading.Thread | None = None
        self._service: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> HubDaemon:
        s = self.session
        self._state_pub = s.declare_publisher(keys.hub_state(self.rig),
                                              congestion_control=zenoh.CongestionControl.DROP)
        self._job_pub = s.declare_publisher(keys.hub_job_status(self.rig),
                                            congestion_control=zenoh.CongestionControl.BLOCK)
        self._servo_pub = s.declare_publisher(keys.hub_servos(self.rig),
                                              congestion_control=zenoh.CongestionControl.DROP)
        self.fusion = SensorFusion(s, self.rig, self.cfg.sensors,
                                   on_liveliness=lambda _s, _a: self._wake.set())
        self.truth, self.exact = rig_truth(self.cfg, s)
        self._worker = threading.Thread(target=self._work, name="hub-jobs", daemon=True)
        self._worker.start()
        self._service = threading.Thread(target=self._serve, name="hub-requests", daemon=True)
        self._service.start()
        self._decls.append(s.declare_queryable(keys.hub_jobs(self.rig), self._on_query))
        self._decls.append(s.liveliness().declare_token(keys.hub_token(self.rig)))
        log.info("hub daemon for rig %s (%s, sensors %s): jobs on %s, state on %s, data root %s",
                 self.rig, self.cfg.rig.hand, ", ".join(self.cfg.sensors), keys.hub_jobs(self.rig),
                 keys.hub_state(self.rig), self.root.path)
        return self

    def run(self, stop: StopFlag) -> None:
        """Publish the state at ``state_hz`` and on change until ``stop``; feed the watchdog
        while no job drives the hand (the daemon's loop is the hand's controller then)."""
        period = 1.0 / self.state_hz
        next_put = 0.0
        while not stop.is_set():
            changed = self._wake.wait(min(period, self.feed_period_s))
            self._wake.clear()
            job = self.queue.current
            if job is None or not moves_hand(job):
                self.gripper.feed()
            now = time.monotonic()
            if changed or now >= next_put:
                self.publish_state()
            if now >= next_put:
                job = self.queue.current  # again: a job that started meanwhile owns the bus now
                self.publish_servos(read=job is None or not moves_hand(job))
                next_put = now + period

    def close(self) -> None:
        """Cancel waiting jobs, stop the running one (bounded), publish "stopped", undeclare."""
        self._closing.set()
        for job in self.queue.close():
            self._notify(job)
        if self._worker is not None:
            self._worker.join(STOP_JOB_TIMEOUT_S)
            if self._worker.is_alive():
                log.warning("the running job did not stop within %.0f s; leaving it", STOP_JOB_TIMEOUT_S)
        for d in reversed(self._decls):
            with contextlib.suppress(Exception):
                d.undeclare()
        self._decls.clear()
        with contextlib.suppress(queue.Full):
            self._queries.put_nowait(None)
        if self._service is not None:
            self._service.join(2.0)
        self._drain_queries()
        with contextlib.suppress(Exception):
            self.publish_state(final=True)
        if self.fusion is not None:
            self.fusion.close()
        for t in (self.truth, self.exact):
            if t is not None:
                t.close()
        for pub in (self._state_pub, self._job_pub, self._servo_pub):
            with contextlib.suppress(Exception):
                pub.undeclare()
        log.info("hub daemon stopped: %d request(s), %d refused %s", self.requests, self.refused,
                 dict(self.refusals) or "")

    # ------------------------------------------------------------------ state
    def sensors(self) -> dict[str, str]:
        assert self.fusion is not None
        alive = dict(self.fusion.alive)
        return {s: {True: "ok", False: "lost", None: "unknown"}[alive.get(s)] for s in self.cfg.sensors}

    def hub_state(self, final: bool = False) -> wire.HubState:
        sensors = self.sensors()
        lost = [s for s, v in sensors.items() if v == "lost"]
        job = self.queue.current
        last = self.queue.last
        with self._lock:
            posterior, estimate, target = self._belief
            error = self._error
        if final:
            state, message = "stopped", "the daemon has stopped"
        elif job is not None:
            state, message = STATE_BY_KIND[job.kind], job.message
        elif lost:
            state = "holding"
            message = f"sensor(s) {', '.join(lost)} lost: the hand is held; jobs that move it are refused"
        elif error:
            state, message = "error", error
        else:
            state, message = "idle", (f"last job {last.id}: {last.state}: {last.message}" if last else "")
        assert self.fusion is not None
        return wire.HubState(
            rig=self.rig, time_ns=time.time_ns(), state=state, epoch=self.fusion.epoch,
            job=last.id if last else "", units=self.cfg.object.units, posterior=posterior,
            estimate=estimate, target=target, sensors=sensors,
            progress=last.progress if last else 0.0, message=message[:1024])

    def publish_state(self, final: bool = False) -> None:
        self._state_pub.put(wire.encode(self.hub_state(final)))

    def servo_states(self, read: bool = True) -> wire.ServoStates | None:
        """The servos: read from the bus now (``read``: no job drives the hand), else what the
        driver last read (a move's settle polls), never waiting for the job's lock; ``fresh``
        False when nothing was read since the last publication. None before any reading or when
        the bus cannot be read (logged once per kind)."""
        last = self._servos
        if not read:
            cached = self.gripper.last_servos()
            if cached is None or last is None or cached[0] <= last.time_ns:
                return None if last is None else dataclasses.replace(last, fresh=False)
            # the hand's class and grasp stay as last read whole (reading them takes the lock)
            msg = self._servo_message(cached[0], cached[1], last.grasped, last.class_position,
                                      last.measured_class, last.faulted)
        else:
            try:
                st = self.gripper.state()
            except Exception as exc:  # a status read must never stop the daemon; the jobs report bus errors
                self.problems("servo read", "cannot read the servos for their published state: %s", exc)
                return None
            msg = self._servo_message(time.time_ns(), st.servos, st.grasped, st.class_position, st.measured_class,
                                      st.faulted)
        self._servos = msg
        return msg

    def _servo_message(self, time_ns: int, by_role: dict[str, ServoState], grasped: bool,
                       class_position: float | None, measured_class: float | None,
                       faulted: bool) -> wire.ServoStates:
        servos = list(by_role.values())

        def col(attr: str) -> np.ndarray:
            return np.array([float(getattr(v, attr) or 0.0) for v in servos], np.float32)

        def finite(x: float | None) -> float | None:
            return x if x is not None and np.isfinite(x) else None

        return wire.ServoStates(
            rig=self.rig, time_ns=time_ns, hand=self.cfg.rig.hand, roles=tuple(by_role),
            position=col("position"), norm=col("norm"), load=np.clip(col("load"), -2.0, 2.0),
            ok=np.array([v.position is not None and v.norm is not None and not v.error for v in servos], np.uint8),
            errors=tuple(v.error[:wire.MAX_STR] for v in servos), grasped=grasped,
            class_position=finite(class_position), measured_class=finite(measured_class), faulted=faulted,
            fresh=True)

    def publish_servos(self, read: bool = True) -> None:
        msg = self.servo_states(read)
        if msg is not None:
            self._servo_pub.put(wire.encode(msg))

    def _on_belief(self, posterior: np.ndarray, estimate: float, target: float) -> None:
        with self._lock:
            self._belief = (np.asarray(posterior, np.float32), float(estimate), float(target))

    def _counts(self) -> dict[str, int]:
        return {"queued": self.queue.waiting, "requests": self.requests, "refused": self.refused}

    def _plain_status(self, state: str, message: str) -> wire.JobStatus:
        """A status about no job (a refusal, or "idle")."""
        return wire.JobStatus(rig=self.rig, time_ns=time.time_ns(), state=state, message=message[:1024],
                              queued=self.queue.waiting, requests=self.requests, refused=self.refused)

    def _notify(self, job: Job) -> None:
        """A job changed: publish its status now, and wake the state loop."""
        try:
            self._job_pub.put(wire.encode(job.status(self.rig, **self._counts())))
        except Exception as exc:  # a status that cannot be sent must not stop the job
            self.problems("status put", "cannot publish job status: %s", exc)
        self._wake.set()

    # ------------------------------------------------------------------ jobs
    def _work(self) -> None:
        while not self._closing.is_set():
            job = self.queue.take(timeout=0.5)
            if job is None:
                continue
            assert self.fusion is not None
            rig = JobSite(Rig(self.cfg, self.gripper, self.fusion, self.truth, {}, exact=self.exact), self.root,
                          on_belief=self._on_belief, frames=self.frames)
            with self._lock:
                self._belief = (np.zeros(0, np.float32), None, None)
            try:
                run_job(job, rig, self._notify)
            except BaseException as exc:  # run_job handles job errors; this is a bug: keep serving
                job.state, job.message = "failed", f"internal error: {type(exc).__name__}: {exc}"
                log.exception("job %s", job.id)
            with self._lock:
                if job.state == "failed" and isinstance(job.error, GripperFault | GripperCommError):
                    self._error = f"{job.id}: {job.message}"
                elif job.state == "done":
                    self._error = ""
            self.queue.finish(job)
            self._notify(job)

    # ------------------------------------------------------------------ requests
    def _on_query(self, query: zenoh.Query) -> None:
        # a Zenoh thread: hand over, never block (a flood is dropped and counted)
        try:
            self._queries.put_nowait(query)
        except queue.Full:
            with self._lock:
                self.requests += 1
                self.refused += 1
                self.refusals["overloaded"] += 1
            self.problems("overloaded", "dropping a request: %d are waiting", MAX_PENDING_QUERIES)
            query.drop()

    def _serve(self) -> None:
        while True:
            query = self._queries.get()
            if query is None:
                return
            try:
                payload = query.payload
                data: bytes | int | None = None
                if payload is not None:
                    size = len(payload)  # checked before copying: a huge payload is not read
                    data = size if size > wire.MAX_REQUEST else payload.to_bytes()
                for st in self.handle(data):
                    query.reply(keys.hub_jobs(self.rig), wire.encode(st))
            except Exception as exc:  # a reply that fails (client gone) must not stop the service
                self.problems("reply", "could not answer a request: %s", exc)
            finally:
                query.drop()  # the asking side's get() ends only when every Query is dropped

    def _drain_queries(self) -> None:
        while True:
            try:
                q = self._queries.get_nowait()
            except queue.Empty:
                return
            if q is not None:
                q.drop()

    def handle(self, data: bytes | int | None) -> list[wire.JobStatus]:
        """The replies to one request: ``data`` is its payload (an int: the size of one too
        large to read). Never raises; a refusal is a ``refused`` status saying why."""
        with self._lock:
            self.requests += 1
        try:
            return self._handle(data)
        except JobRefused as exc:
            reason, text = exc.reason, str(exc)
        except Exception as exc:  # a bug must not take the service down: refuse and log it
            log.exception("request handling failed")
            reason, text = "internal", f"internal error handling the request: {type(exc).__name__}: {exc}"
        with self._lock:
            self.refused += 1
            self.refusals[reason] += 1
        self.problems(reason, "refused a request (%s): %s", reason, text)
        return [self._plain_status("refused", text)]

    def _handle(self, data: bytes | int | None) -> list[wire.JobStatus]:
        if isinstance(data, int):
            raise JobRefused("oversized", f"request of {data} bytes exceeds the limit of {wire.MAX_REQUEST} "
                             "bytes; refused unread")
        if not data:
            raise JobRefused("empty", "empty request: send an encoded JobRequest (see inhand-hub job --help)")
        try:
            req = wire.decode(data, wire.JobRequest)
        except WireError as exc:
            raise JobRefused("malformed", f"malformed request: {exc}") from None
        if req.rig != self.rig:
            raise JobRefused("rig", f"this hub serves rig {self.rig!r}, not {req.rig!r}")
        check_parameters(req)
        if req.job_id:
            DataRoot.check_name(req.job_id, "job_id")
        counts = self._counts()
        if req.kind == "status":
            if req.job_id:
                job = self.queue.find(req.job_id)
                if job is None:
                    raise JobRefused("unknown job", f"no job {req.job_id!r}")
                return [job.status(self.rig, **counts)]
            jobs = self.queue.jobs()
            if not jobs:
                return [self._plain_status("idle", "no jobs yet")]
            return [j.status(self.rig, **counts) for j in jobs]
        if req.kind == "cancel":
            job = self.queue.cancel(req.job_id)
            log.info("%s: cancel asked by %s", job.id, req.client or "a client")
            self._notify(job)
            return [job.status(self.rig, **self._counts())]
        if needs_sensors(req.kind, req.test):
            down = [s for s, v in self.sensors().items() if v != "ok"]
            if down:
                raise JobRefused("sensors", f"sensor(s) {', '.join(down)} offline (no liveliness token): "
                                 f"a {req.kind} job needs every sensor; start their edge agents")
        with self._lock:
            self._n += 1
            job_id = f"{req.kind}-{self._boot}-{self._n}"
        spec = plan_job(req, self.root, self.cfg, job_id)
        job = Job(job_id, req.kind, spec, client=req.client, message="accepted")
        ahead = self.queue.submit(job)  # the worker may start it at once: reply what was accepted
        log.info("%s accepted from %s: out %s", job.id, req.client or "a client", job.out)
        self._notify(job)
        accepted = job.status(self.rig, **self._counts())
        return [dataclasses.replace(accepted, state="queued", done=0, total=0, progress=0.0,
                                    message="accepted" + (f": {ahead} job(s) ahead" if ahead else ""))]


# ----------------------------------------------------------------------------- command line
def default_data_root(rig: str) -> Path:
    base = os.environ.get("XDG_DATA_HOME") or os.path.expanduser("~/.local/share")
    return Path(base) / "inhand" / rig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="hub TOML file, e.g. deploy/rigs/m2/hub.toml")
    parser.add_argument("--port", help="servo port (overrides the gripper file), e.g. the twin's /dev/pts/N")
    parser.add_argument("--protocol", type=int, choices=(1, 2), help="Dynamixel protocol override")
    parser.add_argument("--exit-policy", choices=("hold", "release"),
                        help="what the hand does when the daemon stops (default: the gripper file's)")
    parser.add_argument("--data-root", help="the only folder jobs read and write "
                        "(default $XDG_DATA_HOME/inhand/<rig>)")
    parser.add_argument("--frames-per-class", type=int, metavar="K",
                        help="frames per class and per decision (default: the config's collect.frames_per_class)")
    parser.add_argument("--state-hz", type=float, default=4.0, help="HubState rate besides changes (0.5..50)")
    parser.add_argument("--max-queue", type=int, default=4, help="jobs that may wait behind the running one")
    add_zenoh_arguments(parser)


def main(args: argparse.Namespace) -> int:
    from inhand.hub.gripper import make_gripper

    if not 0.5 <= args.state_hz <= 50:
        raise UsageError(f"--state-hz must be 0.5..50, got {args.state_hz}")
    if not 1 <= args.max_queue <= 64:
        raise UsageError(f"--max-queue must be 1..64, got {args.max_queue}")
    if args.frames_per_class is not None and not 1 <= args.frames_per_class <= 200:
        raise UsageError(f"--frames-per-class must be 1..200, got {args.frames_per_class}")
    cfg = load_hub_config(args.config)
    gcfg = load_rig_gripper(cfg).with_overrides(port=args.port, protocol=args.protocol,
                                                exit_policy=args.exit_policy)
    where = args.data_root or default_data_root(cfg.rig.name)
    try:
        root = DataRoot(where)
    except OSError as exc:
        raise UsageError(f"--data-root {where}: cannot use it: {exc.strerror or exc}") from None
    conf = make_config(cfg.zenoh, ZenohOptions.from_args(args))
    with StopFlag() as stop, open_session(conf) as session, \
            make_gripper(gcfg, saved_calibration(gcfg), stop=stop) as gripper:
        daemon = HubDaemon(cfg, session, gripper, root, state_hz=args.state_hz,
                           max_waiting=args.max_queue, frames=args.frames_per_class,
                           feed_period_s=gcfg.safety.watchdog_s / 4)
        try:
            daemon.start()
            daemon.run(stop)
        finally:
            daemon.close()
    log.info("hub daemon exited cleanly")
    return 0


__all__ = ["HubDaemon", "add_arguments", "default_data_root", "main"]
