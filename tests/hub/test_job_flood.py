"""The hub daemon's job interface, flooded: nothing crashes, everything bad is refused and counted.

``tests/hub/test_daemon.py`` checks one request of each main kind of refusal on the daemon
process. This module floods the same interface (the :class:`inhand.hub.daemon.HubDaemon` queryable
on ``keys.hub_jobs``, over real Zenoh on 127.0.0.1) with ~1,000 bad requests: random bytes,
truncated and mutated valid requests of every kind, oversized payloads, wrong types in every
field, path traversal (``../../etc/passwd``, absolute paths, NUL bytes and newlines in
names, symbolic links out of the data root), shell metacharacters, unknown job kinds, absurd
numbers (10**9, NaN, inf, negative), pickles (one whose unpickling would create a file) and
a concurrent burst. The daemon runs in this process on its own session, with the real M2
gripper driver on the twin's emulated bus (tests/gripper_rig.py), so its counters and log
records can be read directly; a second session is the client.

Checked: every request gets one reply (or, in the burst, is dropped and counted as
"overloaded"); every bad one is a "refused" status with a reason; the daemon's counters
match the replies; each reason is logged once; no job is ever accepted; no file appears
outside the data root (nor inside it); a valid job afterwards runs to "done".
"""

from __future__ import annotations

import logging
import math
import os
import pickle
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh

from inhand.common import keys, wire
from inhand.common.errors import WireError
from inhand.common.session import StopFlag, loopback_config, open_session
from inhand.hub.client import ClientError, request_raw, wait_for
from inhand.hub.config import load_hub_config
from inhand.hub.daemon import HubDaemon
from inhand.hub.hands.m2 import M2Gripper
from inhand.hub.jobs import CLIENT_RE, DataRoot
from inhand.twin.config import load_twin_config
from inhand.twin.synth import SynthPlan, write_sets
from tests.conftest import REPO, free_loopback_port
from tests.gripper_rig import twin_rig

pytestmark = [pytest.mark.system, pytest.mark.timeout(60)]

RIG = "m2"
SENSOR = "thumb"
SEED = 20240612
#: The reasons the daemon may give (hub/daemon.py, hub/jobs.py); "internal" is a bug.
REASONS = {"empty", "oversized", "malformed", "rig", "parameter", "name", "not found", "sensors",
           "unknown job", "method", "exists", "overloaded"}
MARKER = Path(f"/tmp/inhand-pwn-{os.getpid()}")  # short: shell payloads must fit in 64 chars
DROP = object()  # a field to leave out of a request


@dataclass
class Daemon:
    daemon: HubDaemon
    client: zenoh.Session
    root: Path
    base: Path  # the module's temporary folder: the data root and "outside" live in it
    records: list[logging.LogRecord] = field(default_factory=list)
    token: Any = None

    def ask(self, payload: bytes | None, timeout: float = 5.0) -> list[wire.JobStatus]:
        return request_raw(self.client, RIG, payload, timeout)

    def sensor_up(self, up: bool) -> None:
        """A liveliness token of the rig's sensor from the client's session: the daemon then
        takes collect/manipulate requests as far as their names (nothing answers a reference
        query, so an accepted collect could not run: none may be accepted)."""
        if up and self.token is None:
            self.token = self.client.liveliness().declare_token(keys.sensor_token(RIG, SENSOR))
        elif not up and self.token is not None:
            self.token.undeclare()
            self.token = None
        want = "ok" if up else "lost"
        t_end = time.monotonic() + 5.0
        while self.daemon.sensors()[SENSOR] != want:
            assert time.monotonic() < t_end, f"the daemon never saw {SENSOR} {want}"
            time.sleep(0.01)


class _Recorder(logging.Handler):
    def __init__(self, out: list[logging.LogRecord]) -> None:
        super().__init__(logging.DEBUG)
        self.out = out

    def emit(self, record: logging.LogRecord) -> None:
        self.out.append(record)


@pytest.fixture(scope="module")
def hub(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Daemon]:
    base = tmp_path_factory.mktemp("jobflood")
    root = base / "data"
    (base / "outside").mkdir()
    # what the flood may name: one real training folder, a link out, a file, a folder of a
    # linked set file (links are never followed)
    write_sets(load_twin_config(REPO / "deploy/rigs/m2/twin.toml"), 1, root / "train-ok",
               SynthPlan(classes=10, frames_per_class=2, reference_frames=5))
    (root / "escape").symlink_to(base / "outside")
    (root / "afile").write_text("not a folder")
    (root / "linkset").mkdir()
    (root / "linkset" / "set_01.npz").symlink_to(root / "train-ok" / "set_01.npz")
    cfg = load_hub_config(REPO / "deploy/rigs/m2/hub.toml")
    port = free_loopback_port()
    records: list[logging.LogRecord] = []
    handler = _Recorder(records)
    loggers = [logging.getLogger(n) for n in ("inhand.hub.daemon", "inhand.hub.jobs", "inhand.hub.job_runner")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.addHandler(handler)
        lg.setLevel(logging.INFO)
    stop = StopFlag()  # never installed: set by the teardown
    try:
        with twin_rig("m2", 2) as rig, M2Gripper(rig.config) as gripper, \
                open_session(loopback_config(port)) as hub_session, \
                open_session(loopback_config(connect_ports=[port])) as client:
            daemon = HubDaemon(cfg, hub_session, gripper, DataRoot(root), state_hz=4.0).start()
            runner = threading.Thread(target=daemon.run, args=(stop,), name="daemon-run", daemon=True)
            runner.start()
            d = Daemon(daemon, client, root, base, records)
            try:
                t_end = time.monotonic() + 10.0
                while True:  # the client's first get needs the route to the queryable
                    try:
                        (st,) = d.ask(wire.encode(wire.JobRequest(rig=RIG, kind="status", client="t")), 1.0)
                        break
                    except ClientError:
                        assert time.monotonic() < t_end, "the daemon's queryable never answered"
                assert st.state == "idle"
                yield d
            finally:
                if d.token is not None:
                    d.sensor_up(False)
                stop.set()
                runner.join(5.0)
                daemon.close()
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.removeHandler(handler)
            lg.setLevel(level)


# ----------------------------------------------------------------------------- requests
TEMPLATES = {
    "collect": wire.JobRequest(rig=RIG, kind="collect", client="t", out="new-set", sets=1, frames=2),
    "validate": wire.JobRequest(rig=RIG, kind="validate", client="t", train=("nothing",), test=("none",),
                                method="paper", iterations=50, out="v-out"),
    "manipulate": wire.JobRequest(rig=RIG, kind="manipulate", client="t", train=("nothing",), moves=3),
    "status": wire.JobRequest(rig=RIG, kind="status", client="t"),
    "cancel": wire.JobRequest(rig=RIG, kind="cancel", client="t"),
}


def raw(template: str = "status", /, **fields: Any) -> bytes:
    """:data:`TEMPLATES` ``[template]`` with any field values (built as msgpack, not as a
    JobRequest, which would refuse them on this side); ``DROP`` leaves a field out."""
    body = msgpack.unpackb(wire.encode(TEMPLATES[template]))
    for k, v in fields.items():
        if v is DROP:
            body.pop(k, None)
        else:
            body[k] = list(v) if isinstance(v, tuple) else v
    return msgpack.packb(body, use_bin_type=True)


class Evil:
    """Unpickling this runs a shell command that creates :data:`MARKER`."""

    def __reduce__(self) -> tuple[Callable[..., Any], tuple[str]]:
        return os.system, (f"touch {MARKER}",)


TRAVERSAL = ["../../etc/passwd", "/etc/passwd", "..", ".", "../x", "a/b", "/", "//x", ".hidden",
             "~", "~root", "x\x00", "\x00", "a\x00b", "train-ok\x00/../../x", "train\n", "x\ny",
             "train-ok/", "..\\..\\x", "%2e%2e%2fx", "\u2024\u2024/x", "tr\u0430in", " x", "x ",
             "escape", "afile", "linkset", "x" * 65, "", str(Path(__file__).parent / "x")]
SHELL = [f"$(touch {MARKER})", f"`touch {MARKER}`", f";touch {MARKER}", f"|touch {MARKER}",
         f"&&touch {MARKER}", "$HOME", "*", "x;rm -rf /", "a'b", 'a"b', "{a,b}", "x>y"]
NUMBERS = [10**9, -1, -(2**63), 2**64 - 1, math.nan, math.inf, -math.inf, 1.5, True, "5", None, [1], {"a": 1}]


def targeted() -> list[tuple[str, bytes | None, str]]:
    """(case, payload, text the refusal must contain) for requests that are refused whatever
    the sensors' state (names outside collect/manipulate, numbers, types, kinds, pickles)."""
    out: list[tuple[str, bytes | None, str]] = [
        ("empty", None, "empty request"), ("zero bytes", b"", "empty request"),
        ("over the limit", b"\x00" * (wire.MAX_REQUEST + 1), "exceeds the limit"),
        ("one MiB", os.urandom(1 << 20), "exceeds the limit"),
        ("valid but padded", raw(client="x" * (wire.MAX_REQUEST + 10)), "exceeds the limit"),
        ("top level list", msgpack.packb([1, 2, 3]), "message must be a map"),
        ("top level int", msgpack.packb(7), "message must be a map"),
        ("top level str", msgpack.packb("status"), "message must be a map"),
        ("future version", raw(v=2), "newer than this software"),
        ("version 0", raw(v=0), "bad version"),
        ("no kind tag", raw(k=DROP), "unknown message kind"),
        ("no rig", raw(rig=DROP), "missing field 'rig'"),
        ("unknown field", raw(path="/etc/passwd"), "unexpected fields"),
        ("another message", wire.encode(wire.Epoch(rig=RIG, epoch=1, time_ns=1)), "expected a 'job_request'"),
        ("non-str map key", msgpack.packb({1: "x", "k": "job_request", "v": 1}), "not a valid msgpack"),
        ("ext type", msgpack.packb({"k": "job_request", "v": 1, "rig": RIG, "kind": "status",
                                    "client": msgpack.ExtType(42, pickle.dumps(Evil()))}), "not a valid msgpack"),
        ("pickle in a field", raw(client=pickle.dumps(Evil())), "expected a string"),
        ("deep nesting", b"\x91" * 3000 + b"\x00", "not a valid msgpack"),
        ("another rig", raw(rig="gr2"), "this hub serves rig 'm2'"),
        ("rig traversal", raw(rig="../m2"), "this hub serves rig"),
    ]
    out += [(f"pickle protocol {p}", pickle.dumps(Evil(), protocol=p), "malformed request")
            for p in range(pickle.HIGHEST_PROTOCOL + 1)]
    out += [("pickled request", pickle.dumps({"k": "job_request", "v": 1, "rig": RIG, "kind": "status"}),
             "malformed request")]
    for kind in ("explode", "COLLECT", "collect ", "", "__import__('os')", "status\x00", "rm -rf /"):
        out.append((f"kind {kind!r}", raw(kind=kind), "is not one of collect"))
    out += [("kind int", raw(kind=1), "expected a string"), ("kind list", raw(kind=["collect"]), "expected a string")]
    for name in ("sets", "frames", "iterations", "moves", "time_ns"):
        for v in NUMBERS:
            out.append((f"{name}={v!r}", raw("collect", **{name: v}), f"field '{name}"))
    for v in NUMBERS + [1, "yes"]:
        out.append((f"resume={v!r}", raw("collect", resume=v), "field 'resume"))
    for fld in ("out", "method", "client", "job_id"):
        for v in (1, 1.5, None, True, b"bytes", ["a"], {"a": "b"}):
            out.append((f"{fld}={v!r}", raw(**{fld: v}), f"field '{fld}"))
    for fld in ("train", "test"):
        for v in ("a", 1, None, ["a"] * 17, [1], [None], [["a"]], {"a": 1}):
            out.append((f"{fld}={v!r}", raw("validate", **{fld: v}), f"field '{fld}"))
    # values the schema takes (10**9 ns is a time) are not bad input here
    out = [c for c in out if not decodes(c[1]) or "=" not in c[0] or c[0].startswith(("kind", "client"))]
    # the names of a validation and the job ids of status, whatever the sensors do
    for name in TRAVERSAL + SHELL:
        if name not in ("", "linkset"):  # valid out names: the validation would run
            out.append((f"validate out={name!r}", raw("validate", train=("train-ok",), test=("train-ok",), out=name),
                        name_refusal(name)))
        out.append((f"validate train={name!r}", raw("validate", train=(name,), test=("train-ok",)),
                    "no set_NN.npz" if name == "linkset" else name_refusal(name)))
        out.append((f"validate test={name!r}", raw("validate", train=("train-ok",), test=(name,)),
                    "no set_NN.npz" if name == "linkset" else name_refusal(name)))
        if name:  # "" is the running job
            out.append((f"status job_id={name!r}", raw(job_id=name),
                        "no job" if name in ("escape", "afile", "linkset") else name_refusal(name)))
    for name in SHELL + ["a\nb", "x\x1b[2J", "a\x00", "a b", "../x"]:
        out.append((f"client={name!r}", raw(client=name), "client"))
        out.append((f"method={name!r}", raw("validate", train=("train-ok",), test=("train-ok",), method=name),
                    "unknown method"))
    out += [("cancel nothing", raw("cancel"), "no job is running"),
            ("status with sets", raw(sets=3), "does not take sets"),
            ("collect with train", raw("collect", train=("train-ok",)), "does not take train")]
    return out


def decodes(payload: bytes | None) -> bool:
    try:
        wire.decode(payload or b"", wire.JobRequest)
    except WireError:
        return False
    return True


def name_refusal(name: str) -> str:
    """The text refusing ``name`` as a folder of the data root."""
    if len(name) > 64:
        return "exceeds 64"
    return {"escape": "link out of the data root", "afile": "is not a folder"}.get(name, "is not a valid name")


def rig_targeted() -> list[tuple[str, bytes | None, str]]:
    """Requests that move the hand, refused for their names or values once the sensors are up."""
    out: list[tuple[str, bytes | None, str]] = []
    for name in TRAVERSAL + SHELL:
        if name in ("", "linkset"):
            continue  # valid (collect's default out; an empty folder): would start a collect
        out.append((f"collect out={name!r}", raw("collect", out=name), name_refusal(name)))
        out.append((f"manipulate out={name!r}", raw("manipulate", train=("train-ok",), out=name),
                    name_refusal(name)))
        out.append((f"manipulate train={name!r}", raw("manipulate", train=(name,)), name_refusal(name)))
    out += [("collect sets=10**9", raw("collect", sets=10**9), "field 'sets'"),
            ("collect frames=-1", raw("collect", frames=-1), "field 'frames'"),
            ("collect into training sets", raw("collect", out="train-ok"), "already holds set_01.npz"),
            ("manipulate method", raw("manipulate", train=("train-ok",), method="$(reboot)"), "unknown method"),
            ("manipulate linked sets", raw("manipulate", train=("linkset",)), "no set_NN.npz")]
    return out


def fuzzed(rng: np.random.Generator, n: int) -> list[tuple[str, bytes]]:
    """Random bytes, and truncated and mutated valid requests of every kind (seeded)."""
    out: list[tuple[str, bytes]] = []
    for _ in range(n):
        out.append(("random", rng.bytes(int(rng.integers(1, 400)))))
    for kind, req in TEMPLATES.items():
        valid = wire.encode(req)
        for _ in range(n // 5):
            out.append((f"truncated {kind}", valid[: int(rng.integers(1, len(valid)))]))
            b = bytearray(valid)
            for _ in range(int(rng.integers(1, 5))):
                b[int(rng.integers(0, len(b)))] = int(rng.integers(0, 256))
            out.append((f"mutated {kind}", bytes(b)))
    return out


def decodes_as_status(payload: bytes | None) -> bool:
    """Could the daemon answer this with job statuses rather than a refusal (a well-formed
    status request of this rig with no other field)?"""
    try:
        req = wire.decode(payload or b"", wire.JobRequest)
    except WireError:
        return False
    default = wire.JobRequest(rig=RIG, kind="status")
    return req.rig == RIG and req.kind == "status" and bool(CLIENT_RE.fullmatch(req.client)) and all(
        getattr(req, f) == getattr(default, f) for f in ("job_id", "out", "sets", "frames", "resume", "method",
                                                         "train", "test", "iterations", "moves"))


# ----------------------------------------------------------------------------- checks
def tree(folder: Path) -> dict[str, tuple[str, int]]:
    """Every entry under ``folder`` (not following links): relative path -> (type, size)."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        for n in dirnames + filenames:
            p = Path(dirpath) / n
            kind = "link" if p.is_symlink() else "dir" if p.is_dir() else "file"
            out[str(p.relative_to(folder))] = (kind, 0 if kind != "file" else p.stat().st_size)
    return out


@dataclass
class Outcome:
    refused: Counter[str] = field(default_factory=Counter)  # case -> refusals
    answered: int = 0
    failures: list[str] = field(default_factory=list)


def send_all(hub: Daemon, cases: list[tuple[str, bytes | None, str]]) -> Outcome:
    """Send each case, one at a time: each must get exactly one reply, "refused" with its
    text, unless it is a well-formed status request (:func:`decodes_as_status`): then "idle"
    (no job has ever been accepted)."""
    res = Outcome()
    for case, payload, needle in cases:
        replies = hub.ask(payload)
        res.answered += 1
        if len(replies) != 1:
            res.failures.append(f"{case}: {len(replies)} replies")
            continue
        st = replies[0]
        if decodes_as_status(payload):
            if st.state != "idle":
                res.failures.append(f"{case}: a status request answered {st.state} {st.message!r}")
        elif st.state != "refused":
            res.failures.append(f"{case}: not refused: {st.state} {st.job_id} {st.message!r}")
        elif not st.message or needle not in st.message:
            res.failures.append(f"{case}: refused with {st.message!r}, wanted {needle!r}")
        else:
            res.refused[case] += 1
    return res


def refused_lines(hub: Daemon, since: int) -> list[str]:
    return [r.getMessage() for r in hub.records[since:] if "refused a request" in r.getMessage()]


# ----------------------------------------------------------------------------- tests
def test_every_bad_request_is_refused_with_its_reason_counted_and_logged_once(hub: Daemon) -> None:
    outside = tree(hub.base / "outside")
    inside = tree(hub.root)
    cwd = set(os.listdir(Path.cwd()))
    before_refused, before_requests = hub.daemon.refused, hub.daemon.requests
    before_reasons = Counter(hub.daemon.refusals)
    n_records = len(hub.records)
    cases = targeted()
    res = send_all(hub, cases)
    hub.sensor_up(True)
    try:
        rig_cases = rig_targeted()
        res_rig = send_all(hub, rig_cases)
    finally:
        hub.sensor_up(False)
    assert not res.failures, "\n".join(res.failures[:30])
    assert not res_rig.failures, "\n".join(res_rig.failures[:30])
    total = len(cases) + len(rig_cases)
    assert not [c for c, p, _ in cases + rig_cases if decodes_as_status(p)], "a case is a valid request"
    assert sum(res.refused.values()) + sum(res_rig.refused.values()) == total
    # counted: the daemon's own figures agree with the replies, by reason
    assert hub.daemon.refused - before_refused == total
    assert hub.daemon.requests - before_requests == total
    reasons = Counter(hub.daemon.refusals)
    reasons.subtract(before_reasons)
    reasons = +reasons
    assert set(reasons) <= REASONS, f"unexpected reasons: {set(reasons) - REASONS} (internal = a bug)"
    assert {"empty", "oversized", "malformed", "rig", "parameter", "name", "not found", "method",
            "unknown job", "exists"} <= set(reasons), reasons
    # logged once per kind, not once per request; no traceback
    lines = refused_lines(hub, n_records)
    assert len(lines) <= len(reasons) and lines, lines
    assert not [r for r in hub.records[n_records:] if r.exc_info], "a request raised inside the daemon"
    assert all("\n" not in r.getMessage() for r in hub.records[n_records:]), "a forged log line"
    # nothing was created or run: no job, no file anywhere, no marker of a command or pickle
    assert hub.daemon.queue.jobs() == []
    assert not MARKER.exists()
    assert tree(hub.base / "outside") == outside
    assert tree(hub.root) == inside
    assert not (hub.base / "x").exists() and not (hub.root.parent / "etc").exists()
    assert not {"x", "etc", "passwd", "y", "b"} & (set(os.listdir(Path.cwd())) - cwd)
    print(f"\n{total} targeted requests refused; by reason {dict(reasons)}; {len(lines)} log lines")


def test_random_truncated_and_mutated_requests_never_start_a_job(hub: Daemon) -> None:
    rng = np.random.default_rng(SEED)
    cases = fuzzed(rng, 150)
    inside = tree(hub.root)
    before = hub.daemon.refused
    n_records = len(hub.records)
    t0 = time.perf_counter()
    res = send_all(hub, [(c, p, "") for c, p in cases])
    dt = time.perf_counter() - t0
    assert not res.failures, "\n".join(res.failures[:30])
    n_refused = sum(res.refused.values())
    # every payload that the strict decoder refuses is refused, and only well-formed status
    # requests were answered otherwise
    must = sum(not decodes_as_status(p) for _, p in cases)
    assert n_refused == must, (n_refused, must)
    assert hub.daemon.refused - before == n_refused
    assert "internal" not in hub.daemon.refusals
    assert len(refused_lines(hub, n_records)) <= len(REASONS)
    assert hub.daemon.queue.jobs() == [] and tree(hub.root) == inside
    print(f"\n{len(cases)} fuzzed requests in {dt:.1f} s: {n_refused} refused, "
          f"{len(cases) - n_refused} well-formed status requests answered")


def test_a_burst_is_answered_or_dropped_and_counted_never_lost(hub: Daemon) -> None:
    """300 requests without waiting for replies: the daemon's queue of pending requests is
    bounded; what does not fit is dropped (no reply) and counted as "overloaded"."""
    rng = np.random.default_rng(SEED + 1)
    before = Counter(hub.daemon.refusals)
    before_requests = hub.daemon.requests
    pending = [hub.client.get(keys.hub_jobs(RIG), payload=rng.bytes(int(rng.integers(1, 200))), timeout=10.0,
                              consolidation=zenoh.ConsolidationMode.NONE) for _ in range(300)]
    answered = dropped = 0
    for handler in pending:
        replies = [r for r in handler if r.ok is not None]
        assert len(replies) <= 1
        if replies:
            st = wire.decode(replies[0].ok.payload.to_bytes(), wire.JobStatus)  # type: ignore[union-attr]
            assert st.state == "refused" and st.message
            answered += 1
        else:
            dropped += 1
    assert answered + dropped == 300
    assert hub.daemon.requests - before_requests == 300
    assert hub.daemon.refusals["overloaded"] - before["overloaded"] == dropped
    print(f"\nburst of 300: {answered} answered (refused), {dropped} dropped as overloaded")


def test_a_valid_job_still_runs_after_the_flood(hub: Daemon) -> None:
    assert hub.daemon.queue.jobs() == [] and hub.daemon._service is not None and hub.daemon._service.is_alive()
    req = wire.JobRequest(rig=RIG, kind="validate", client="cli@test", train=("train-ok",), test=("train-ok",),
                          method="paper", iterations=50, out="after-flood")
    (accepted,) = hub.ask(wire.encode(req))
    assert accepted.state == "queued", accepted.message
    last = wait_for(hub.client, RIG, accepted.job_id, timeout=40)
    assert last.state == "done", last.message
    assert last.files == ("after-flood/validation.json",)
    assert (hub.root / "after-flood" / "validation.json").is_file()
    # the same request again is refused (its result exists), and is counted like the rest
    (again,) = hub.ask(wire.encode(req))
    assert again.state == "refused" and "already holds validation.json" in again.message
    assert not MARKER.exists()
