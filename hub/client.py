"""``inhand-hub job``: ask the hub daemon (``inhand-hub run``) to run jobs, follow and cancel them.

::

    inhand-hub job collect    --config HUB.toml --out train-a [--sets N] [--frames K] [--resume] [--wait]
    inhand-hub job validate   --config HUB.toml --train train-a [...] --test test-a [...]
                              [--method paper] [--iterations N] [--frames K] [--out NAME] [--wait]
    inhand-hub job manipulate --config HUB.toml --train train-a [...] [--method paper] [--test test-a ...]
                              [--frames K] [--moves N] [--out NAME] [--wait]
    inhand-hub job grasp|release|regrasp --config HUB.toml [--wait]
    inhand-hub job status     --config HUB.toml [JOB_ID] [--json]
    inhand-hub job cancel     --config HUB.toml [JOB_ID]
    inhand-hub job watch      --config HUB.toml JOB_ID

``--config`` gives the rig and its Zenoh section (``--rig NAME`` instead works too). Names
(``--out``, ``--train``, ``--test``) are folders inside the daemon's data root, not paths on
this machine. A refused request prints the daemon's reason and exits with status 1; with
``--wait`` (and ``watch``) the exit status is 0 only if the job ends ``done``.
"""

from __future__ import annotations

import argparse
import json
import logging
import queue
import socket
import sys
import time
from collections.abc import Callable

import zenoh

from inhand.common import keys, wire
from inhand.common.config import ZenohSection
from inhand.common.errors import InhandError, UsageError, WireError
from inhand.common.session import ZenohOptions, add_zenoh_arguments, client_of, make_config, open_session
from inhand.hub.jobs import TERMINAL

log = logging.getLogger(__name__)

REQUEST_TIMEOUT_S = 5.0


class ClientError(InhandError, ConnectionError):
    """No hub daemon answered, or its answer could not be read."""


def request(session: zenoh.Session, req: wire.JobRequest,
            timeout: float = REQUEST_TIMEOUT_S) -> list[wire.JobStatus]:
    """Send ``req`` to the rig's daemon; its replies (one per job asked about).

    Raises :class:`ClientError` when no daemon answers within ``timeout`` seconds.
    """
    return request_raw(session, req.rig, wire.encode(req), timeout)


def request_raw(session: zenoh.Session, rig: str, payload: bytes | None,
                timeout: float = REQUEST_TIMEOUT_S) -> list[wire.JobStatus]:
    """As :func:`request`, with any payload (tests send malformed ones)."""
    out: list[wire.JobStatus] = []
    errors: list[str] = []
    for reply in session.get(keys.hub_jobs(rig), payload=payload, timeout=timeout,
                             consolidation=zenoh.ConsolidationMode.NONE):
        if reply.ok is None:
            errors.append(reply.err.payload.to_string()[:200] if reply.err is not None else "error reply")
            continue
        try:
            out.append(wire.decode(reply.ok.payload.to_bytes(), wire.JobStatus))
        except WireError as exc:
            errors.append(f"unreadable reply: {exc}")
    if not out:
        raise ClientError(
            f"no hub daemon answered on {keys.hub_jobs(rig)} within {timeout:.0f} s"
            + (f" ({'; '.join(errors)})" if errors else
               ": is `inhand-hub run` running for this rig, and are the --connect endpoints right?"))
    return out


def wait_for(session: zenoh.Session, rig: str, job_id: str, *, timeout: float | None = None,
             on_status: Callable[[wire.JobStatus], None] | None = None,
             poll_s: float = 2.0) -> wire.JobStatus:
    """Follow job ``job_id`` until it ends; returns its last status.

    Listens to the published statuses and asks for the job's status every ``poll_s`` (a job
    may end before the subscription is up). Raises :class:`ClientError` after ``timeout``.
    """
    got: queue.Queue[wire.JobStatus] = queue.Queue()

    def on_sample(sample: zenoh.Sample) -> None:
        try:
            st = wire.decode(sample.payload.to_bytes(), wire.JobStatus)
        except WireError:
            return
        if st.job_id == job_id:
            got.put(st)

    sub = session.declare_subscriber(keys.hub_job_status(rig), on_sample)
    seen: tuple[object, ...] = ()
    try:
        t_end = None if timeout is None else time.monotonic() + timeout
        next_poll = time.monotonic()
        while True:
            if time.monotonic() >= next_poll:
                for st in request(session, wire.JobRequest(rig=rig, kind="status", job_id=job_id,
                                                           client=_client_name())):
                    if st.state == "refused":
                        raise ClientError(f"job {job_id}: {st.message}")
                    got.put(st)
                next_poll = time.monotonic() + poll_s
            try:
                st = got.get(timeout=0.2)
            except queue.Empty:
                if t_end is not None and time.monotonic() > t_end:
                    raise ClientError(f"job {job_id} did not end within {timeout:.0f} s") from None
                continue
            now = (st.state, st.done, st.total, st.message)
            if on_status is not None and now != seen:
                on_status(st)
            seen = now
            if st.state in TERMINAL:
                return st
    finally:
        sub.undeclare()


def _client_name() -> str:
    return f"cli@{socket.gethostname()}"[:64]


# ----------------------------------------------------------------------------- command line
def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--config", help="hub TOML file (gives the rig and its [zenoh] section)")
        p.add_argument("--rig", help="rig name (instead of --config)")
        p.add_argument("--timeout", type=float, default=REQUEST_TIMEOUT_S, help="seconds to wait for the daemon")
        p.add_argument("--json", action="store_true", help="print statuses as JSON lines")
        add_zenoh_arguments(p)

    def waiting(p: argparse.ArgumentParser) -> None:
        p.add_argument("--wait", action="store_true", help="follow the job's progress until it ends")
        p.add_argument("--wait-timeout", type=float, default=None, help="give up waiting after this many s")

    p = sub.add_parser("collect", help="training runs through the hand: K frames per sensor per class")
    common(p)
    waiting(p)
    p.add_argument("--out", default="", help="folder NAME in the daemon's data root (default: the job id)")
    p.add_argument("--sets", type=int, default=0, help="sets to collect, 1..100 (default 1)")
    p.add_argument("--frames", type=int, default=0, help="frames per class (default: the daemon's)")
    p.add_argument("--resume", action="store_true", help="keep complete sets already in --out")

    p = sub.add_parser("validate", help="Monte Carlo validation of a method on test sets")
    common(p)
    waiting(p)
    p.add_argument("--train", nargs="+", required=True, help="training set folder NAME(s)")
    p.add_argument("--test", nargs="+", required=True, help="test set folder NAME(s)")
    p.add_argument("--method", default="", help="location method (default: the daemon's config)")
    p.add_argument("--iterations", type=int, default=0, help="decisions per class (default 1000)")
    p.add_argument("--frames", type=int, default=0, help="frames per decision (default: whole moves)")
    p.add_argument("--out", default="", help="folder NAME for validation.json (default: the job id)")

    p = sub.add_parser("manipulate", help="move the object along the configured trajectory by touch")
    common(p)
    waiting(p)
    p.add_argument("--train", nargs="+", required=True, help="training set folder NAME(s)")
    p.add_argument("--test", nargs="+", default=[],
                   help="offline: test set folder NAME(s) for the papers' virtual environment (the hand stays)")
    p.add_argument("--method", default="", help="location method (default: the daemon's config)")
    p.add_argument("--frames", type=int, default=0, help="frames per decision (default: the daemon's)")
    p.add_argument("--moves", type=int, default=0, help="stop after this many moves (default: all)")
    p.add_argument("--out", default="", help="folder NAME for results.json (default: the job id)")

    for name, text in (("grasp", "grasp the object (the hand must be open or holding nothing)"),
                       ("release", "let go of the object: the hand opens"),
                       ("regrasp", "release and grasp again: a new placement of the object")):
        p = sub.add_parser(name, help=text)
        common(p)
        waiting(p)

    for name, text in (("status", "the daemon's jobs (or one)"), ("cancel", "cancel a job (default: the running one)"),
                       ("watch", "follow a job until it ends")):
        p = sub.add_parser(name, help=text)
        common(p)
        p.add_argument("job_id", nargs="?" if name != "watch" else None, default="", help="job id")
        if name == "watch":
            p.add_argument("--wait-timeout", type=float, default=None, help="give up after this many s")


def _rig_and_zenoh(args: argparse.Namespace) -> tuple[str, ZenohSection]:
    if args.config:
        from inhand.hub.config import load_hub_config

        cfg = load_hub_config(args.config)
        if args.rig and args.rig != cfg.rig.name:
            raise UsageError(f"--rig {args.rig} disagrees with {args.config} (rig {cfg.rig.name})")
        return cfg.rig.name, client_of(cfg.zenoh)  # the daemon listens; this connects
    if not args.rig:
        raise UsageError("give --config HUB.toml or --rig NAME")
    return keys.check_name(args.rig, "rig"), ZenohSection()


def _is_router_file(path: str) -> bool:
    """Whether the Zenoh json5 file ``path`` configures a router (unreadable: not ours to say)."""
    try:
        return json.loads(zenoh.Config.from_file(path).get_json("mode")) == "router"
    except Exception:  # zenoh's errors for a missing or bad file: make_config says what is wrong
        return False


def _build(args: argparse.Namespace, rig: str) -> wire.JobRequest:
    base: dict[str, object] = {"rig": rig, "kind": args.action, "client": _client_name(), "time_ns": time.time_ns()}
    if args.action in ("status", "cancel", "watch"):
        return wire.JobRequest(**{**base, "kind": "status" if args.action == "watch" else args.action,  # type: ignore[arg-type]
                                  "job_id": args.job_id})
    fields = {"collect": ("out", "sets", "frames", "resume"),
              "validate": ("train", "test", "method", "iterations", "frames", "out"),
              "manipulate": ("train", "test", "method", "frames", "moves", "out")}.get(args.action, ())
    for f in fields:
        v = getattr(args, f)
        base[f] = tuple(v) if isinstance(v, list) else v
    try:
        return wire.JobRequest(**base)  # type: ignore[arg-type]
    except WireError as exc:
        raise UsageError(f"invalid job request: {exc}") from None


def _show(st: wire.JobStatus, as_json: bool) -> None:
    if as_json:
        print(json.dumps({"job_id": st.job_id, "kind": st.kind, "state": st.state, "progress": st.progress,
                          "done": st.done, "total": st.total, "out": st.out, "files": list(st.files),
                          "message": st.message, "queued": st.queued, "requests": st.requests,
                          "refused": st.refused}), flush=True)
        return
    who = f"{st.job_id} ({st.kind})" if st.job_id else "hub"
    pct = f" {100 * st.progress:3.0f}% ({st.done}/{st.total})" if st.total else ""
    print(f"{who}: {st.state}{pct}{': ' + st.message if st.message else ''}", flush=True)


def main(args: argparse.Namespace) -> int:
    rig, section = _rig_and_zenoh(args)
    req = _build(args, rig)
    options = ZenohOptions.from_args(args)
    if section.config_file and not options.config_file and _is_router_file(section.config_file):
        raise UsageError(f"{args.config} names the daemon's router file {section.config_file}: a client of it "
                         "needs its own, e.g. --zenoh-config /etc/inhand/zenoh/hub-client.json5")
    if section.mode == "router" and not options.mode and not options.connect:
        raise UsageError(f"{args.config}: the daemon's [zenoh] section is a router with no listen endpoint; "
                         "give --connect ENDPOINT (the daemon's)")
    conf = make_config(section, options)
    with open_session(conf) as session:
        if args.action == "watch":
            last = wait_for(session, rig, args.job_id, timeout=args.wait_timeout,
                            on_status=lambda s: _show(s, args.json))
            return 0 if last.state == "done" else 1
        replies = request(session, req, timeout=args.timeout)
        for st in replies:
            _show(st, args.json)
        if any(st.state == "refused" for st in replies):
            return 1
        if getattr(args, "wait", False):
            job_id = replies[0].job_id
            last = wait_for(session, rig, job_id, timeout=args.wait_timeout,
                            on_status=lambda s: _show(s, args.json))
            if last.files and not args.json:
                print("wrote: " + ", ".join(last.files), file=sys.stderr)
            return 0 if last.state == "done" else 1
    return 0
