"""Load benchmark: four edge agents (331 pins at 120 Hz each) into one hub, plain and with TLS.

Four ``inhand-edge fake`` processes (the real fake edge: liveliness token, epoch subscriber,
the real publisher and QoS) publish PinFrames for ``--seconds`` into one hub process, a fresh
interpreter running :func:`hub_main`: a Zenoh **router** (the hub's role in ``deploy/``) with
one subscriber on ``keys.all_pins`` that decodes every frame with :func:`inhand.common.wire.decode`.
It measures, per sensor, the delivered rate and the loss; over all frames the one-way latency
(the edge's ``capture_ns`` to the hub's receipt: same machine, same wall clock), the decode
time and the hub process's CPU time per message (``time.process_time_ns``: every thread of
the process, Zenoh's receive and TLS threads included, from the first frame to the last).

Run twice in the same process tree, same machine, same load:

- **plain**: the shipped ``deploy/zenoh/hub-router.json5`` / ``edge-client.json5`` (tcp), the
  baseline;
- **tls**: the shipped ``deploy/zenoh/tls/hub-router.json5`` / ``edge-client.json5``: TLS
  only, mutual authentication, user/password admission and the access control, with a PKI
  made by ``deploy/make-certs.sh`` in a temporary folder. Only file paths, endpoints, user
  names and passwords are changed. The shipped ACL names three sensors; the extra ones are
  added as ``deploy/zenoh/tls/README.md`` says ("Adding a sensor": copy the rules, subject and
  policy of an existing sensor of the rig, rename).

Everything is on 127.0.0.1; every session is closed (the hub's when told to stop, the edges'
at the end of their ``--duration``) and every process reaped.

    .venv/bin/python -m bench.load [--seconds 8] [--rate 120] [--pins 331] [--sensors 4]

Prints a table and the ratio TLS / plain of each figure; the last line is one JSON object.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import select
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from inhand.common import keys, wire
from inhand.common.session import close_bounded, free_loopback_port

REPO = Path(__file__).resolve().parents[1]

RIG = "gr2"  # the shipped ACL's rig with two sensors; more are added like a lab would add them
SENSORS = ("left", "right", "third", "fourth")
PLAIN = REPO / "deploy" / "zenoh"
TLS = REPO / "deploy" / "zenoh" / "tls"
MAKE_CERTS = REPO / "deploy" / "make-certs.sh"
READY = "READY"
#: Bounds: a hub that does not come up, edges that do not finish, a hub that does not report.
START_TIMEOUT_S = 30.0
REPORT_TIMEOUT_S = 30.0
FIGURES = ("rate_min_hz", "loss_pct", "latency_p50_ms", "latency_p99_ms", "decode_p50_us",
           "decode_p99_us", "cpu_us_per_msg")




# ----------------------------------------------------------------------------- the hub process
class HubRecorder:
    """What the hub's subscriber saw: per frame sensor, seq, latency, decode time (thread-safe)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.sensor: list[str] = []
        self.seq: list[int] = []
        self.recv_ns: list[int] = []
        self.lat_ns: list[int] = []
        self.dec_ns: list[int] = []
        self.bad = 0
        self.cpu_first_ns: int | None = None
        self.cpu_last_ns = 0

    def on_sample(self, payload: bytes) -> None:
        recv = time.time_ns()
        t0 = time.perf_counter_ns()
        try:
            msg = wire.decode(payload, wire.PinFrame)
        except wire.WireError:
            with self.lock:
                self.bad += 1
            return
        dec = time.perf_counter_ns() - t0
        cpu = time.process_time_ns()
        with self.lock:
            if self.cpu_first_ns is None:
                self.cpu_first_ns = cpu
            self.cpu_last_ns = cpu
            self.sensor.append(msg.sensor)
            self.seq.append(msg.seq)
            self.recv_ns.append(recv)
            self.lat_ns.append(recv - msg.capture_ns)
            self.dec_ns.append(dec)

    def report(self) -> dict[str, Any]:
        with self.lock:
            per: dict[str, dict[str, Any]] = {}
            for name in sorted(set(self.sensor)):
                idx = [i for i, s in enumerate(self.sensor) if s == name]
                seqs = [self.seq[i] for i in idx]
                t = [self.recv_ns[i] for i in idx]
                span = (max(t) - min(t)) / 1e9
                per[name] = {"received": len(idx), "seq_min": min(seqs), "seq_max": max(seqs),
                             "duplicates": len(seqs) - len(set(seqs)),
                             "rate_hz": (len(idx) - 1) / span if span > 0 else float("nan")}
            n = len(self.seq)
            cpu = (self.cpu_last_ns - self.cpu_first_ns) if self.cpu_first_ns is not None else 0
            return {"per_sensor": per, "received": n, "bad": self.bad,
                    "latency_ms": [x / 1e6 for x in self.lat_ns], "decode_us": [x / 1e3 for x in self.dec_ns],
                    # the first message's CPU is not in the window: n - 1 messages in it
                    "cpu_s": cpu / 1e9, "cpu_us_per_msg": cpu / 1e3 / (n - 1) if n > 1 else float("nan")}


def _set(conf: Any, key: str, value: object) -> None:
    conf.insert_json5(key, json.dumps(value))


def add_sensors_to_acl(acl: dict[str, Any], rig: str, template: str, names: Sequence[str]) -> dict[str, Any]:
    """The shipped access control with sensors ``names`` of ``rig`` added by copying the rules,
    subject and policy of sensor ``template`` (deploy/zenoh/tls/README.md, "Adding a sensor")."""
    old = f"{rig}/{template}"
    out = json.loads(json.dumps(acl))
    own = [r for r in acl["rules"] if r["id"].startswith(f"{old}:")]
    (subject,) = [s for s in acl["subjects"] if s["id"] == f"edge {old}"]
    (policy,) = [p for p in acl["policies"] if p["id"] == old]
    if not own:
        raise ValueError(f"the shipped ACL has no rules of {old}: cannot copy them")
    for name in names:
        if any(p["id"] == f"{rig}/{name}" for p in out["policies"]):
            continue
        new = f"{rig}/{name}"

        def rename(text: str, name: str = name, new: str = new) -> str:
            return (text.replace(f"{old}:", f"{new}:")
                    .replace(f"inhand/{rig}/sensor/{template}/", f"inhand/{rig}/sensor/{name}/")
                    .replace(f"sim/contact/{template}", f"sim/contact/{name}"))

        out["rules"] += [{**r, "id": rename(r["id"]), "key_exprs": [rename(k) for k in r["key_exprs"]]}
                         for r in own]
        out["subjects"].append({**subject, "id": f"edge {new}", "cert_common_names": [f"edge:{rig}:{name}"],
                                "usernames": [f"edge-{rig}-{name}"]})
        out["policies"].append({**policy, "id": new, "subjects": [f"edge {new}"],
                                "rules": [rename(r) for r in policy["rules"]]})
    return out


def hub_config(mode: str, port: int, pki: Path | None, sensors: Sequence[str]) -> Any:
    """The shipped router config of ``mode`` ("plain" or "tls") on 127.0.0.1:``port``."""
    import zenoh

    if mode == "plain":
        conf = zenoh.Config.from_file(str(PLAIN / "hub-router.json5"))
        _set(conf, "listen/endpoints", [f"tcp/127.0.0.1:{port}"])
        return conf
    assert pki is not None
    conf = zenoh.Config.from_file(str(TLS / "hub-router.json5"))
    _set(conf, "listen/endpoints", [f"tls/127.0.0.1:{port}"])
    _set(conf, "transport/link/tls/root_ca_certificate", str(pki / "ca.pem"))
    _set(conf, "transport/link/tls/listen_certificate", str(pki / "hub.pem"))
    _set(conf, "transport/link/tls/listen_private_key", str(pki / "hub.key"))
    _set(conf, "transport/auth/usrpwd/dictionary_file", str(pki / "usrpwd.txt"))
    acl = json.loads(conf.get_json("access_control"))
    extra = [s for s in sensors if s not in ("left", "right")]
    _set(conf, "access_control", add_sensors_to_acl(acl, RIG, "left", extra))
    return conf


def hub_main(mode: str, port: int, pki: str, sensors: Sequence[str], max_s: float) -> int:
    """The hub process: open the router, subscribe, say READY, record until "stop" on stdin
    (or EOF, or ``max_s``), close the session, print the figures as one JSON line."""
    import zenoh

    rec = HubRecorder()
    session = zenoh.open(hub_config(mode, port, Path(pki) if pki else None, sensors))
    try:
        sub = session.declare_subscriber(keys.all_pins(RIG), lambda s: rec.on_sample(s.payload.to_bytes()))
        print(READY, flush=True)
        ready, _, _ = select.select([sys.stdin], [], [], max_s)
        if ready:
            sys.stdin.readline()
        sub.undeclare()
    finally:
        closed = close_bounded(session)
    out = rec.report()
    out["session_closed"] = closed
    print(json.dumps(out), flush=True)
    return 0


# ----------------------------------------------------------------------------- the edges
def make_pki(folder: Path, sensors: Sequence[str]) -> Path:
    """A CA, the hub's and one certificate and password per sensor (deploy/make-certs.sh)."""
    if shutil.which("openssl") is None:
        raise SystemExit("load: openssl is not installed (apt-get install -y openssl): "
                         "deploy/make-certs.sh needs it for the TLS run")
    done = subprocess.run(["bash", str(MAKE_CERTS), "--out", str(folder), "hub",
                           *(f"{RIG}/{s}" for s in sensors)], capture_output=True, text=True, timeout=120)
    if done.returncode != 0:
        raise SystemExit(f"load: deploy/make-certs.sh failed: {done.stderr.strip()}")
    return folder


def edge_tls_file(pki: Path, sensor: str, out: Path) -> Path:
    """The shipped deploy/zenoh/tls/edge-client.json5 as sensor ``sensor``'s Pi would have it
    (its certificate, key, user name and password; the lab's CA), written to ``out``."""
    stem = f"edge-{RIG}-{sensor}"
    text = (TLS / "edge-client.json5").read_text()
    # quoted: the values, not the comments that name the same files
    for old, new in (('"/etc/inhand/tls/ca.pem"', json.dumps(str(pki / "ca.pem"))),
                     ('"/etc/inhand/tls/edge.pem"', json.dumps(str(pki / f"{stem}.pem"))),
                     ('"/etc/inhand/tls/edge.key"', json.dumps(str(pki / f"{stem}.key"))),
                     ('user: "edge-gr2-left"', f'user: "{stem}"'),
                     ('"REPLACE-with-edge-gr2-left.password"',
                      json.dumps((pki / f"{stem}.password").read_text().strip()))):
        if text.count(old) != 1:
            raise SystemExit(f"load: {TLS / 'edge-client.json5'} no longer holds {old!r} once: update bench/load.py")
        text = text.replace(old, new)
    out.write_text(text)
    return out


SENT_RE = re.compile(r"fake sensor \S+/(\S+): sent (\d+) frames")


def _wait_line(proc: subprocess.Popen[str], want: str, timeout: float) -> None:
    assert proc.stdout is not None
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        ready, _, _ = select.select([proc.stdout], [], [], 0.2)
        if ready:
            line = proc.stdout.readline()
            if line.strip() == want:
                return
            if not line and proc.poll() is not None:
                break
    raise RuntimeError(f"the hub process did not say {want} within {timeout:.0f} s (exit {proc.poll()})")


def _reap(procs: Sequence[subprocess.Popen[Any]]) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def run_mode(mode: str, seconds: float, rate: float, pins: int, sensors: Sequence[str], tmp: Path,
             pki: Path | None) -> dict[str, Any]:
    """One run: the hub process, then the edges; returns the figures."""
    port = free_loopback_port()
    scheme = "tls" if mode == "tls" else "tcp"
    env = {**os.environ, "ZENOH_CONFIG": "", "INHAND_LOG": "INFO", "PYTHONUNBUFFERED": "1"}
    logs = tmp / mode
    logs.mkdir()
    procs: list[subprocess.Popen[Any]] = []
    try:
        with (logs / "hub.log").open("w") as err:
            hub = subprocess.Popen(
                [sys.executable, __file__, "--hub", mode, str(port), str(pki or ""), ",".join(sensors),
                 str(seconds + 120)],
                cwd=REPO, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err, text=True)
        procs.append(hub)
        _wait_line(hub, READY, START_TIMEOUT_S)
        edges = []
        for i, name in enumerate(sensors):
            zconf = (edge_tls_file(pki, name, logs / f"edge-{name}.json5") if pki is not None
                     else PLAIN / "edge-client.json5")
            with (logs / f"edge-{name}.log").open("w") as err:
                edges.append(subprocess.Popen(
                    [sys.executable, "-m", "inhand.edge.cli", "fake", "--rig", RIG, "--sensor", name,
                     "--pins", str(pins), "--rate", str(rate), "--duration", str(seconds), "--seed", str(i),
                     "--mode", "client", "--zenoh-config", str(zconf),
                     "--connect", f"{scheme}/127.0.0.1:{port}"],
                    cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=err))
        procs += edges
        codes = [p.wait(timeout=seconds + 60) for p in edges]
        time.sleep(0.5)  # the last frames in flight
        assert hub.stdin is not None and hub.stdout is not None
        hub.stdin.write("stop\n")
        hub.stdin.flush()
        ready, _, _ = select.select([hub.stdout], [], [], REPORT_TIMEOUT_S)
        line = hub.stdout.readline() if ready else ""
        hub.wait(timeout=REPORT_TIMEOUT_S)
        if not line:
            raise RuntimeError(f"the {mode} hub process reported nothing; see {logs / 'hub.log'}")
        raw = json.loads(line)
    finally:
        _reap(procs)
    sent: dict[str, int] = {}
    for name in sensors:
        m = SENT_RE.search((logs / f"edge-{name}.log").read_text())
        if m:
            sent[m.group(1)] = int(m.group(2))
    return summarise(mode, raw, sent, codes, sensors)


def summarise(mode: str, raw: dict[str, Any], sent: dict[str, int], codes: Sequence[int],
              sensors: Sequence[str]) -> dict[str, Any]:
    """Loss counts every frame from the first one received to the last one the edge sent
    (frames before the edge's publisher heard of the subscriber are never put on the wire:
    Zenoh's write-side filtering, a start-up effect and not a loss)."""
    per: dict[str, Any] = {}
    lost = expected = 0
    for name in sensors:
        s = raw["per_sensor"].get(name)
        if s is None:
            per[name] = {"received": 0, "rate_hz": 0.0, "loss_pct": 100.0, "sent": sent.get(name)}
            expected += sent.get(name, 0)
            lost += sent.get(name, 0)
            continue
        last = sent.get(name, s["seq_max"] + 1)
        window = last - s["seq_min"]
        got = s["received"] - s["duplicates"]
        per[name] = {"received": s["received"], "sent": sent.get(name), "window": window,
                     "rate_hz": round(s["rate_hz"], 2), "duplicates": s["duplicates"],
                     "loss_pct": round(100.0 * (1 - got / window), 3) if window else float("nan")}
        lost += window - got
        expected += window
    lat, dec = np.array(raw["latency_ms"]), np.array(raw["decode_us"])

    def pct(a: np.ndarray, q: float) -> float:
        return round(float(np.percentile(a, q)), 3) if a.size else float("nan")

    return {
        "mode": mode, "per_sensor": per, "received": raw["received"], "bad": raw["bad"],
        "edge_exit_codes": list(codes), "hub_session_closed": raw["session_closed"],
        "rate_min_hz": min((p["rate_hz"] for p in per.values()), default=0.0),
        "loss_pct": round(100.0 * lost / expected, 3) if expected else float("nan"),
        "latency_p50_ms": pct(lat, 50), "latency_p99_ms": pct(lat, 99),
        "decode_p50_us": pct(dec, 50), "decode_p99_us": pct(dec, 99),
        "cpu_s": round(raw["cpu_s"], 3), "cpu_us_per_msg": round(raw["cpu_us_per_msg"], 1),
    }


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--hub"]:
        mode, port, pki_dir, names, max_s = argv[1:6]
        return hub_main(mode, int(port), pki_dir, names.split(","), float(max_s))
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="publishing time per run (default 8)")
    ap.add_argument("--rate", type=float, default=120.0, help="frames per second per edge (default 120)")
    ap.add_argument("--pins", type=int, default=331, help="pins per frame (default 331)")
    ap.add_argument("--sensors", type=int, default=4, choices=range(1, len(SENSORS) + 1),
                    help=f"edge agents (default 4, at most {len(SENSORS)})")
    a = ap.parse_args(argv)
    if not 1.0 <= a.seconds <= 600.0:
        ap.error("--seconds must be 1..600")
    sensors = SENSORS[:a.sensors]
    print(f"load: {len(sensors)} edges x {a.pins} pins x {a.rate:g} Hz for {a.seconds:g} s into one hub "
          "(router) on 127.0.0.1; plain tcp, then TLS + mTLS + usrpwd + ACL")
    with tempfile.TemporaryDirectory(prefix="inhand-bench-load-") as tmp_s:
        tmp = Path(tmp_s)
        plain = run_mode("plain", a.seconds, a.rate, a.pins, sensors, tmp, None)
        t0 = time.perf_counter()
        certs = make_pki(tmp / "pki", sensors)
        pki_s = time.perf_counter() - t0
        tls = run_mode("tls", a.seconds, a.rate, a.pins, sensors, tmp, certs)
    print(f"{'':>6} {'rate min':>9} {'loss':>7} {'lat p50':>8} {'lat p99':>8} {'dec p50':>8} "
          f"{'dec p99':>8} {'cpu/msg':>8} {'bad':>4}")
    for r in (plain, tls):
        print(f"{r['mode']:>6} {r['rate_min_hz']:>7.1f}Hz {r['loss_pct']:>6.2f}% {r['latency_p50_ms']:>6.3f}ms "
              f"{r['latency_p99_ms']:>6.3f}ms {r['decode_p50_us']:>6.1f}us {r['decode_p99_us']:>6.1f}us "
              f"{r['cpu_us_per_msg']:>6.1f}us {r['bad']:>4}")
    for r in (plain, tls):
        print(f"  {r['mode']} per sensor: " + ", ".join(
            f"{k} {v['received']} recv {v['rate_hz']} Hz loss {v['loss_pct']}%" for k, v in r["per_sensor"].items()))
    # None where the baseline is 0 (no loss in either run): a ratio would be 0/0
    ratio = {k: (round(tls[k] / plain[k], 3) if plain[k] else None) for k in FIGURES}
    print("TLS / plain: " + ", ".join(f"{k} {v}" for k, v in ratio.items()))
    print(f"(PKI made by deploy/make-certs.sh in {pki_s:.1f} s; clocks: wall clock of this machine "
          "for latency, perf_counter for decode, process CPU time of the hub for cpu/msg)")
    print(json.dumps({"bench": "load", "sensors": len(sensors), "pins": a.pins, "rate_hz": a.rate,
                      "seconds": a.seconds, "plain": plain, "tls": tls, "ratio_tls_over_plain": ratio}))
    return 0


if __name__ == "__main__":
    with contextlib.suppress(BrokenPipeError):
        sys.exit(main())
