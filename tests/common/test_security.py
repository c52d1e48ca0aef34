"""TLS, mutual authentication, user/password admission and access control, on loopback.

The certificates are made by the shipped deploy/make-certs.sh in a temporary folder; the
Zenoh configs are the shipped deploy/zenoh/tls/*.json5 files with only their file paths and
endpoints pointed at the test's (every ACL rule, subject and TLS setting is the shipped one).
This process opens the hub's session as the router (a Python router, as deployed) and the
Pis' sessions as clients over tls/127.0.0.1.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from inhand.common import keys, wire
from inhand.common.session import close_bounded
from tests.conftest import REPO, free_loopback_port

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast


SCRIPT = REPO / "deploy" / "make-certs.sh"
TLS_CONF = REPO / "deploy" / "zenoh" / "tls"
RIG = "gr2"
DEVICES = ("hub", "viewer", "gr2/left", "gr2/right", "gr2/overhead")
# Nothing may be lost on the way, or "nothing arrived" would prove nothing (bursts overflow a
# DROP queue over TLS).
BLOCK = zenoh.CongestionControl.BLOCK



def make_certs(out: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["bash", str(SCRIPT), "--out", str(out), *args], capture_output=True, text=True,
                          timeout=60)


def openssl(*args: str) -> str:
    return subprocess.run(["openssl", *args], capture_output=True, text=True, check=True, timeout=30).stdout


def digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


@dataclass(frozen=True)
class Pki:
    lab: Path    # the lab's CA and devices
    rogue: Path  # another CA with certificates of the same names

    def password(self, stem: str, folder: Path | None = None) -> str:
        return ((folder or self.lab) / f"{stem}.password").read_text().strip()


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    assert shutil.which("openssl"), ("openssl is not installed: apt-get install -y openssl "
                                     "(deploy/make-certs.sh needs it)")
    root = tmp_path_factory.mktemp("tls")
    for name in ("lab", "rogue"):
        done = make_certs(root / name, *DEVICES)
        assert done.returncode == 0, done.stderr
    return Pki(root / "lab", root / "rogue")


# ----------------------------------------------------------------------------- configs
def _set(conf: zenoh.Config, key: str, value: object) -> None:
    conf.insert_json5(key, json.dumps(value))


def router_config(pki: Pki, port: int, *, folder: Path | None = None, dictionary: Path | None = None) -> zenoh.Config:
    """deploy/zenoh/tls/hub-router.json5 with the test's files and port."""
    d = folder or pki.lab
    conf = zenoh.Config.from_file(str(TLS_CONF / "hub-router.json5"))
    _set(conf, "listen/endpoints", [f"tls/127.0.0.1:{port}"])
    _set(conf, "transport/link/tls/root_ca_certificate", str(d / "ca.pem"))
    _set(conf, "transport/link/tls/listen_certificate", str(d / "hub.pem"))
    _set(conf, "transport/link/tls/listen_private_key", str(d / "hub.key"))
    _set(conf, "transport/auth/usrpwd/dictionary_file", str(dictionary or d / "usrpwd.txt"))
    return conf


def client_config(pki: Pki, port: int, stem: str, *, certs: Path | None = None, cert: bool = True,
                  user: str | None = None, password: str | None = None, usrpwd: bool = True) -> zenoh.Config:
    """deploy/zenoh/tls/edge-client.json5 (hub-client.json5 for the hub's own tools) as
    device ``stem`` (e.g. edge-gr2-left) would have it: its certificate from ``certs``
    (default: the lab's), its user name and password unless told otherwise."""
    template = {"hub": "hub-client.json5", "viewer": "viewer-client.json5"}.get(stem, "edge-client.json5")
    conf = zenoh.Config.from_file(str(TLS_CONF / template))
    _set(conf, "connect/endpoints", [f"tls/127.0.0.1:{port}"])
    _set(conf, "transport/link/tls/root_ca_certificate", str(pki.lab / "ca.pem"))
    c = certs or pki.lab
    _set(conf, "transport/link/tls/connect_certificate", str(c / f"{stem}.pem") if cert else None)
    _set(conf, "transport/link/tls/connect_private_key", str(c / f"{stem}.key") if cert else None)
    _set(conf, "transport/auth/usrpwd/user", (user or stem) if usrpwd else None)
    _set(conf, "transport/auth/usrpwd/password", (password or pki.password(stem)) if usrpwd else None)
    return conf


@pytest.fixture
def router(pki: Pki) -> Iterator[tuple[zenoh.Session, int]]:
    port = free_loopback_port()
    session = zenoh.open(router_config(pki, port))
    try:
        yield session, port
    finally:
        close_bounded(session)


@pytest.fixture
def connect(pki: Pki) -> Iterator[Callable[..., zenoh.Session]]:
    """Open client sessions (closed at the end of the test)."""
    opened: list[zenoh.Session] = []

    def open_client(port: int, stem: str, **kw: Any) -> zenoh.Session:
        s = zenoh.open(client_config(pki, port, stem, **kw))
        opened.append(s)
        return s

    yield open_client
    for s in reversed(opened):
        close_bounded(s)


def refused(conf: zenoh.Config) -> bool:
    try:
        s = zenoh.open(conf)
    except Exception as exc:  # zenoh.ZError: "Unable to connect to any of [...]"
        assert "Unable to connect" in str(exc), exc
        return True
    close_bounded(s)
    return False


class Seen:
    """Everything the hub (the router's own session) receives under inhand/**."""

    def __init__(self, session: zenoh.Session) -> None:
        self.samples: list[tuple[str, bytes]] = []
        self.tokens: list[tuple[str, str]] = []
        self._lock = threading.Lock()
        self._decls = [
            session.declare_subscriber("inhand/**", self._on),
            session.liveliness().declare_subscriber("inhand/**", self._on_token, history=True),
        ]

    def _on(self, s: zenoh.Sample) -> None:
        with self._lock:
            self.samples.append((str(s.key_expr), s.payload.to_bytes()))

    def _on_token(self, s: zenoh.Sample) -> None:
        with self._lock:
            self.tokens.append((str(s.key_expr), "up" if s.kind == zenoh.SampleKind.PUT else "gone"))

    def received_keys(self) -> list[str]:
        with self._lock:
            return [k for k, _ in self.samples]

    def wait_for(self, key: str, payload: bytes, timeout: float = 5.0) -> None:
        deadline = time.monotonic() + timeout
        while (key, payload) not in list(self.samples):
            assert time.monotonic() < deadline, f"{key} {payload!r} never arrived; got {self.received_keys()}"
            time.sleep(0.01)

    def close(self) -> None:
        for d in self._decls:
            d.undeclare()


def frame(sensor: str, seq: int) -> bytes:
    pins = np.arange(8, dtype=np.float32).reshape(4, 2) + seq
    return wire.encode(wire.PinFrame(rig=RIG, sensor=sensor, seq=seq, epoch=0, capture_ns=10**9 + seq,
                                     width=320, height=240, pins=pins, seen=np.ones(4, np.uint8)))


def wait(cond: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.01)


# ----------------------------------------------------------------------------- the script
def test_make_certs_is_bash_n_clean_and_makes_a_ca_and_device_certificates(pki: Pki) -> None:
    assert subprocess.run(["bash", "-n", str(SCRIPT)], capture_output=True, timeout=10).returncode == 0
    ca = str(pki.lab / "ca.pem")
    for stem, cn in (("hub", "hub"), ("viewer", "viewer"), ("edge-gr2-left", "edge:gr2:left"),
                     ("edge-gr2-right", "edge:gr2:right")):
        assert openssl("verify", "-CAfile", ca, str(pki.lab / f"{stem}.pem")).strip().endswith("OK")
        assert f"CN = {cn}" in openssl("x509", "-in", str(pki.lab / f"{stem}.pem"), "-noout", "-subject")
        assert (pki.lab / f"{stem}.key").stat().st_mode & 0o077 == 0  # keys and passwords 0600
        assert (pki.lab / f"{stem}.password").stat().st_mode & 0o077 == 0
    sans = openssl("x509", "-in", str(pki.lab / "hub.pem"), "-noout", "-ext", "subjectAltName")
    assert "DNS:localhost" in sans and "IP Address:127.0.0.1" in sans
    users = dict(line.split(":", 1) for line in (pki.lab / "usrpwd.txt").read_text().split())
    assert users == {s: pki.password(s) for s in ("hub", "viewer", "edge-gr2-left", "edge-gr2-right",
                                                  "edge-gr2-overhead")}
    assert len(set(users.values())) == 5 and all(len(p) == 48 for p in users.values())
    # another run's CA signs nothing of this one
    rogue = subprocess.run(["openssl", "verify", "-CAfile", ca, str(pki.rogue / "edge-gr2-left.pem")],
                           capture_output=True, text=True, timeout=30)
    assert rogue.returncode != 0


def test_make_certs_is_idempotent_and_never_replaces_a_key_without_force(tmp_path: Path) -> None:
    out = tmp_path / "certs"
    assert make_certs(out, "hub", "gr2/left").returncode == 0
    before = digests(out)
    again = make_certs(out, "hub", "gr2/left")
    assert again.returncode == 0 and "kept" in again.stdout and "issued" not in again.stdout
    assert digests(out) == before
    # a new SAN re-issues the hub's certificate from its existing key; no key changes
    san = make_certs(out, "--san", "IP:192.168.1.10", "hub")
    assert san.returncode == 0 and "subjectAltNames changed" in san.stdout
    after = digests(out)
    assert after["hub.pem"] != before["hub.pem"]
    assert {k: v for k, v in after.items() if k not in ("hub.pem", "hub.sans")} == {
        k: v for k, v in before.items() if k != "hub.pem"}
    assert "IP Address:192.168.1.10" in openssl("x509", "-in", str(out / "hub.pem"), "-noout", "-ext", "subjectAltName")
    # the SAN is remembered: a later run without --san keeps the certificate
    assert "kept" in make_certs(out, "hub").stdout and digests(out) == after
    # re-keying one Pi needs --force and touches only that Pi
    forced = make_certs(out, "--force", "gr2/left")
    assert forced.returncode == 0, forced.stderr
    changed = {k for k, v in digests(out).items() if after[k] != v}
    assert changed == {"edge-gr2-left.key", "edge-gr2-left.pem", "edge-gr2-left.password", "usrpwd.txt"}
    # replacing the CA's key is refused without --force
    new_ca = make_certs(out, "--new-ca", "hub")
    assert new_ca.returncode != 0 and "--force" in new_ca.stderr
    # two devices that would share a file name: the second stops, naming the clash
    assert make_certs(out, "a-b/c").returncode == 0
    clash = make_certs(out, "a/b-c")
    assert clash.returncode != 0 and "CN=edge:a-b:c" in clash.stderr
    bad = make_certs(out, "gr2/le*ft")
    assert bad.returncode != 0 and "sensor name" in bad.stderr


# ----------------------------------------------------------------------------- who gets in
def test_a_client_with_a_valid_certificate_works_both_ways(
    router: tuple[zenoh.Session, int], connect: Callable[..., zenoh.Session],
) -> None:
    hub, port = router
    seen = Seen(hub)
    epochs: list[wire.Epoch] = []
    try:
        left = connect(port, "edge-gr2-left")
        sub = left.declare_subscriber(keys.hub_epoch(RIG), lambda s: epochs.append(
            wire.decode(s.payload.to_bytes(), wire.Epoch)))
        token = left.liveliness().declare_token(keys.sensor_token(RIG, "left"))
        ref = wire.encode(wire.Reference(rig=RIG, sensor="left", time_ns=1, width=320, height=240,
                                         pins=np.zeros((4, 2), np.float32)))
        q = left.declare_queryable(keys.reference(RIG, "left"),
                                   lambda query: query.reply(keys.reference(RIG, "left"), ref))
        time.sleep(0.3)
        pub = left.declare_publisher(keys.pins(RIG, "left"), congestion_control=BLOCK)
        for i in range(20):
            pub.put(frame("left", i))
        wait(lambda: sum(k == keys.pins(RIG, "left") for k in seen.received_keys()) == 20, 5.0, "left's 20 frames")
        got = [wire.decode(p, wire.PinFrame) for k, p in seen.samples if k == keys.pins(RIG, "left")]
        assert [f.seq for f in got] == list(range(20))
        hub.put(keys.hub_epoch(RIG), wire.encode(wire.Epoch(rig=RIG, epoch=5, time_ns=time.time_ns())),
                congestion_control=BLOCK)
        wait(lambda: len(epochs) == 1, 5.0, "the epoch at the edge")
        assert epochs[0].epoch == 5
        replies = list(hub.get(keys.reference(RIG, "left"), timeout=3.0))
        assert len(replies) == 1 and replies[0].ok is not None
        assert wire.decode(replies[0].ok.payload.to_bytes(), wire.Reference).sensor == "left"
        # wildcard queries reach the edges too (rig rule "receive the hub's queries")
        assert len([r for r in hub.get(f"inhand/{RIG}/sensor/*/reference", timeout=3.0) if r.ok]) == 1
        wait(lambda: (keys.sensor_token(RIG, "left"), "up") in seen.tokens, 3.0, "left's token")
        for d in (q, sub, pub, token):
            d.undeclare()
        wait(lambda: (keys.sensor_token(RIG, "left"), "gone") in seen.tokens, 3.0, "left's token withdrawn")
    finally:
        seen.close()


def test_clients_with_another_ca_no_certificate_or_a_wrong_password_are_refused(
    pki: Pki, router: tuple[zenoh.Session, int],
) -> None:
    _hub, port = router
    left = "edge-gr2-left"
    assert not refused(client_config(pki, port, left))  # the control: the right credentials get in
    assert refused(client_config(pki, port, left, certs=pki.rogue, password=pki.password(left, pki.rogue)))
    assert refused(client_config(pki, port, left, certs=pki.rogue))  # right password, wrong CA
    assert refused(client_config(pki, port, left, cert=False))
    assert refused(client_config(pki, port, left, password="0" * 48))
    assert refused(client_config(pki, port, left, usrpwd=False))
    assert refused(client_config(pki, port, left, user="edge-gr2-nobody"))


def test_an_edge_refuses_a_hub_whose_certificate_another_ca_signed(pki: Pki) -> None:
    """Mutual: the Pi authenticates the router as well (a rogue hub gets no frames)."""
    port = free_loopback_port()
    rogue_hub = zenoh.open(router_config(pki, port, folder=pki.rogue, dictionary=pki.lab / "usrpwd.txt"))
    try:
        assert refused(client_config(pki, port, "edge-gr2-left"))
    finally:
        close_bounded(rogue_hub)


def test_a_device_removed_from_the_password_file_is_refused(pki: Pki, tmp_path: Path) -> None:
    """Revocation without a new CA: delete the device's line and restart the router."""
    dictionary = tmp_path / "usrpwd.txt"
    dictionary.write_text("".join(line + "\n" for line in (pki.lab / "usrpwd.txt").read_text().split()
                                  if not line.startswith("edge-gr2-left:")))
    port = free_loopback_port()
    hub = zenoh.open(router_config(pki, port, dictionary=dictionary))
    try:
        assert refused(client_config(pki, port, "edge-gr2-left"))
        assert not refused(client_config(pki, port, "edge-gr2-right"))
    finally:
        close_bounded(hub)


# ----------------------------------------------------------------------------- what they may do
def test_an_edge_may_publish_only_under_its_own_sensor_and_never_hub_keys(
    router: tuple[zenoh.Session, int], connect: Callable[..., zenoh.Session],
) -> None:
    hub, port = router
    seen = Seen(hub)
    try:
        left = connect(port, "edge-gr2-left")
        right = connect(port, "edge-gr2-right")
        right_token = right.liveliness().declare_token(keys.sensor_token(RIG, "right"))
        # what a compromised left Pi tries, besides its own traffic
        spy: list[tuple[str, bytes]] = []  # (its own puts reach these locally: only others' count)
        for key in (keys.pins(RIG, "right"), keys.hub_state(RIG), f"inhand/{RIG}/**"):
            left.declare_subscriber(key, lambda s: spy.append((str(s.key_expr), s.payload.to_bytes())))
        fake_ref = left.declare_queryable(keys.reference(RIG, "right"),
                                          lambda q: q.reply(keys.reference(RIG, "right"), b"fake"))
        # a reply to a query it may receive, but under right's key
        own_health = left.declare_queryable(keys.health(RIG, "left"),
                                            lambda q: q.reply(keys.health(RIG, "right"), b"fake"))
        impostors = [left.liveliness().declare_token(k) for k in (keys.sensor_token(RIG, "right"),
                                                                  keys.sensor_token(RIG, "ghost"), keys.hub_token(RIG))]
        time.sleep(0.3)
        own = left.declare_publisher(keys.pins(RIG, "left"), congestion_control=BLOCK)
        forbidden = [keys.pins(RIG, "right"), keys.health(RIG, "right"), keys.hub_epoch(RIG), keys.hub_state(RIG),
                     keys.hub_jobs(RIG), keys.hub_job_status(RIG), keys.sim_world(RIG), keys.sim_contact(RIG, "right"),
                     "inhand/m2/sensor/thumb/pins"]
        for i in range(30):  # the valid traffic flows between the attempts
            own.put(frame("left", i))
            left.put(forbidden[i % len(forbidden)], frame("right", i), congestion_control=BLOCK)
            left.delete(keys.pins(RIG, "right"), congestion_control=BLOCK)
        own.put(b"marker")  # same link, same priority: everything before it has been routed
        right.put(keys.pins(RIG, "right"), frame("right", 99), congestion_control=BLOCK)
        # the hub's own: routed to subscribers it allows
        hub.put(keys.pins(RIG, "right"), frame("right", 98), congestion_control=BLOCK)
        hub.put(keys.hub_state(RIG), b"state", congestion_control=BLOCK)
        seen.wait_for(keys.pins(RIG, "left"), b"marker")
        seen.wait_for(keys.pins(RIG, "right"), frame("right", 99))
        time.sleep(0.3)
        others = {frame("right", 99), frame("right", 98), b"state"}
        from_left = [k for k, p in seen.samples if p not in others]
        assert from_left == [keys.pins(RIG, "left")] * 31, from_left  # its 30 frames and the marker
        assert [k for k, p in spy if p in others] == [], f"left read other devices' keys: {spy}"
        assert [r.ok for r in hub.get(keys.reference(RIG, "right"), timeout=1.0) if r.ok] == []
        health = [r.ok.key_expr for r in hub.get(keys.health(RIG, "left"), timeout=1.0) if r.ok]
        assert health == [], "a reply under right's key from left's queryable got through"
        wait(lambda: (keys.sensor_token(RIG, "right"), "up") in seen.tokens, 3.0, "right's token")
        time.sleep(0.2)
        assert [k for k, _ in seen.tokens] == [keys.sensor_token(RIG, "right")], seen.tokens
        # the hub's job interface answers the hub's identity only
        jobs = hub.declare_queryable(keys.hub_jobs(RIG), lambda q: q.reply(keys.hub_jobs(RIG), b"job"))
        time.sleep(0.2)
        assert [r.ok for r in left.get(keys.hub_jobs(RIG), timeout=1.0) if r.ok] == []
        jobs.undeclare()
        # right goes away while left still holds a token of right's name: the hub sees it
        # go (without the ACL Zenoh would merge the two tokens and hide right's death)
        right_token.undeclare()
        wait(lambda: (keys.sensor_token(RIG, "right"), "gone") in seen.tokens, 3.0, "right's token withdrawn")
        for token in impostors:
            token.undeclare()
        for decl in (fake_ref, own_health, own):
            decl.undeclare()
    finally:
        seen.close()


def test_the_truth_camera_may_publish_its_truth_and_nothing_else(
    router: tuple[zenoh.Session, int], connect: Callable[..., zenoh.Session],
) -> None:
    hub, port = router
    seen = Seen(hub)
    try:
        cam = connect(port, "edge-gr2-overhead")
        time.sleep(0.3)
        for i in range(10):
            cam.put(keys.pins(RIG, "left"), frame("left", i), congestion_control=BLOCK)  # a sensor's key: denied
            cam.put(keys.hub_state(RIG), b"state", congestion_control=BLOCK)
            cam.put(keys.truth(RIG, "left"), b"another camera", congestion_control=BLOCK)
        cam.put(keys.truth(RIG, "overhead"), b"pose", congestion_control=BLOCK)
        seen.wait_for(keys.truth(RIG, "overhead"), b"pose")
        time.sleep(0.2)
        assert seen.received_keys() == [keys.truth(RIG, "overhead")]
    finally:
        seen.close()


def test_the_viewer_may_watch_and_ask_the_sensors_but_never_publish_nor_ask_for_jobs(
    router: tuple[zenoh.Session, int], connect: Callable[..., zenoh.Session],
) -> None:
    """viewer-client.json5 (CN=viewer, inhand-hub view off the hub machine): pins, liveliness
    and a sensor's reference reach it; its puts and tokens reach nobody, and the hub's jobs
    queryable (where a request would move the hand) does not answer it."""
    hub, port = router
    seen = Seen(hub)
    decls: list[Any] = []
    try:
        left = connect(port, "edge-gr2-left")
        viewer = connect(port, "viewer")
        got: list[bytes] = []
        tokens: list[str] = []
        decls.append(viewer.declare_subscriber(keys.all_pins(RIG), lambda s: got.append(s.payload.to_bytes())))
        decls.append(viewer.liveliness().declare_subscriber(
            keys.all_sensor_tokens(RIG), lambda s: tokens.append(str(s.key_expr)), history=True))
        decls.append(left.liveliness().declare_token(keys.sensor_token(RIG, "left")))
        decls.append(left.declare_queryable(keys.reference(RIG, "left"),
                                            lambda q: q.reply(keys.reference(RIG, "left"), b"rest pins")))
        decls.append(hub.declare_queryable(keys.hub_jobs(RIG), lambda q: q.reply(keys.hub_jobs(RIG), b"job")))
        time.sleep(0.3)
        left.put(keys.pins(RIG, "left"), frame("left", 1), congestion_control=BLOCK)
        wait(lambda: len(got) == 1, 3.0, "the edge's frame at the viewer")
        wait(lambda: keys.sensor_token(RIG, "left") in tokens, 3.0, "the edge's token at the viewer")
        assert [r.ok.payload.to_bytes() for r in viewer.get(keys.reference(RIG, "left"), timeout=2.0)
                if r.ok] == [b"rest pins"]
        assert [r for r in viewer.get(keys.hub_jobs(RIG), timeout=1.0) if r.ok] == []
        for i in range(5):
            viewer.put(keys.hub_epoch(RIG), b"from the viewer", congestion_control=BLOCK)
            viewer.put(keys.pins(RIG, "right"), frame("right", i), congestion_control=BLOCK)
        decls.append(viewer.liveliness().declare_token(keys.sensor_token(RIG, "ghost")))
        left.put(keys.pins(RIG, "left"), b"marker", congestion_control=BLOCK)
        seen.wait_for(keys.pins(RIG, "left"), b"marker")
        time.sleep(0.3)
        assert seen.received_keys() == [keys.pins(RIG, "left")] * 2  # the edge's two, none of the viewer's
        assert not [k for k, _ in seen.tokens if "ghost" in k]
    finally:
        for d in reversed(decls):
            d.undeclare()
        seen.close()


def test_one_devices_certificate_with_anothers_password_may_do_nothing(
    pki: Pki, router: tuple[zenoh.Session, int], connect: Callable[..., zenoh.Session],
) -> None:
    """The session is admitted (both credentials are valid) but matches no subject."""
    hub, port = router
    seen = Seen(hub)
    try:
        mixed = connect(port, "edge-gr2-left", user="edge-gr2-right", password=pki.password("edge-gr2-right"))
        left = connect(port, "edge-gr2-left")
        time.sleep(0.3)
        mixed.put(keys.pins(RIG, "left"), frame("left", 1), congestion_control=BLOCK)
        mixed.put(keys.pins(RIG, "right"), frame("right", 1), congestion_control=BLOCK)
        left.put(keys.pins(RIG, "left"), b"marker", congestion_control=BLOCK)
        seen.wait_for(keys.pins(RIG, "left"), b"marker")
        time.sleep(0.3)
        assert seen.samples == [(keys.pins(RIG, "left"), b"marker")]
    finally:
        seen.close()


def test_only_the_hub_may_publish_hub_keys(
    router: tuple[zenoh.Session, int], connect: Callable[..., zenoh.Session],
) -> None:
    """A hub-side tool (hub-client.json5, the hub's certificate) publishes the epoch and the
    state; the edge receives the epoch; an edge's attempt at the same keys is dropped."""
    hub, port = router
    seen = Seen(hub)
    try:
        tool = connect(port, "hub")
        left = connect(port, "edge-gr2-left")
        epochs: list[bytes] = []
        left.declare_subscriber(keys.hub_epoch(RIG), lambda s: epochs.append(s.payload.to_bytes()))
        time.sleep(0.3)
        left.put(keys.hub_epoch(RIG), b"from left", congestion_control=BLOCK)
        left.put(keys.hub_state(RIG), b"from left", congestion_control=BLOCK)
        tool.put(keys.hub_state(RIG), b"from the hub", congestion_control=BLOCK)
        tool.put(keys.hub_epoch(RIG), b"from the hub", congestion_control=BLOCK)
        seen.wait_for(keys.hub_epoch(RIG), b"from the hub")
        wait(lambda: b"from the hub" in epochs, 3.0, "the hub's epoch at the edge")
        time.sleep(0.3)
        assert sorted(seen.samples) == [(keys.hub_epoch(RIG), b"from the hub"), (keys.hub_state(RIG), b"from the hub")]
        assert epochs.count(b"from the hub") == 1
        # the hub's tools reach the daemon's job queryable through the router (inhand-hub job)
        jobs = hub.declare_queryable(keys.hub_jobs(RIG), lambda q: q.reply(keys.hub_jobs(RIG), b"job"))
        time.sleep(0.2)
        assert [r.ok.payload.to_bytes() for r in tool.get(keys.hub_jobs(RIG), timeout=2.0) if r.ok] == [b"job"]
        jobs.undeclare()
    finally:
        seen.close()


# ----------------------------------------------------------------------------- the shipped files
def test_the_shipped_tls_configs_load_through_make_config() -> None:
    from inhand.common.config import ZenohSection
    from inhand.common.session import make_config

    for name, mode in (("hub-router", "router"), ("edge-client", "client"), ("hub-client", "client")):
        conf = make_config(ZenohSection(config_file=str(TLS_CONF / f"{name}.json5")), env={})
        assert json.loads(conf.get_json("mode")) == mode
        assert json.loads(conf.get_json("transport/link/protocols")) == ["tls"]
        assert json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True
        endpoints = json.loads(conf.get_json("listen/endpoints" if mode == "router" else "connect/endpoints"))
        assert endpoints and all(e.startswith("tls/") for e in endpoints)


def test_every_edge_policy_of_the_shipped_acl_is_confined_to_its_own_sensor() -> None:
    """Guards the copy-and-edit of a sensor's rules: an edge's ingress rules may only name
    its own inhand/RIG/sensor/SENSOR/**, its rig's epoch and its own twin contact; its
    subject is its CN and user name; nothing else is allowed by default."""
    conf = zenoh.Config.from_file(str(TLS_CONF / "hub-router.json5"))
    acl = json.loads(conf.get_json("access_control"))
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert all(r["permission"] == "allow" for r in rules.values())
    edges = 0
    for policy in acl["policies"]:
        (subject,) = policy["subjects"]
        if subject == "hub":
            hub = {k: v for k, v in subjects["hub"].items() if v is not None}
            assert hub == {"id": "hub", "cert_common_names": ["hub"], "usernames": ["hub"]}
            continue
        if subject == "viewer":  # watches: no put, token or queryable of its own; queries the sensors only
            viewer = {k: v for k, v in subjects["viewer"].items() if v is not None}
            assert viewer == {"id": "viewer", "cert_common_names": ["viewer"], "usernames": ["viewer"]}
            for rule in (rules[r] for r in policy["rules"]):
                if "ingress" in rule["flows"]:
                    assert rule["flows"] == ["ingress"] and not {"put", "delete", "reply", "liveliness_token",
                                                                 "declare_queryable"} & set(rule["messages"]), rule
                    if "query" in rule["messages"]:
                        assert rule["messages"] == ["query"] and all("/sensor/" in k for k in rule["key_exprs"])
            continue
        rig, sensor = subject.removeprefix("edge ").split("/")
        assert {k: v for k, v in subjects[subject].items() if v is not None} == {
            "id": subject, "cert_common_names": [f"edge:{rig}:{sensor}"], "usernames": [f"edge-{rig}-{sensor}"]}
        allowed_in = {f"inhand/{rig}/sensor/{sensor}/**", f"inhand/{rig}/hub/epoch",
                      f"inhand/{rig}/sim/contact/{sensor}", f"inhand/{rig}/truth/{sensor}"}  # a truth camera's
        for rule in (rules[r] for r in policy["rules"]):
            if "ingress" in rule["flows"]:
                assert rule["flows"] == ["ingress"] and set(rule["key_exprs"]) <= allowed_in, (subject, rule)
                if "declare_subscriber" in rule["messages"]:
                    assert (rule["messages"] == ["declare_subscriber"]
                            and f"inhand/{rig}/sensor/{sensor}/**" not in rule["key_exprs"])
            else:
                assert set(rule["messages"]) <= {"put", "query", "declare_subscriber"}, (subject, rule)
                if rule["messages"] != ["declare_subscriber"]:
                    assert all(k.startswith(f"inhand/{rig}/") for k in rule["key_exprs"]), (subject, rule)
        edges += 1
    assert edges == 5  # gr2/left, gr2/right, m2/thumb, and the truth cameras gr2/overhead, m2/overhead
