"""Bring up a whole rig on the digital twin as separate processes, as on real hardware.

``TwinRig`` starts ``inhand-hub twin`` (the emulated servo bus and the world; it is also the
Zenoh router of this little network) and one ``inhand-edge run`` per sensor, each its own
process exactly as each sensor's Pi runs its own agent. The caller — the hub — then opens
its own Zenoh session to :attr:`TwinRig.endpoint` and its gripper on :attr:`TwinRig.port`.

Processes are started before the caller opens any Zenoh session (never fork after opening
one) and stopped with SIGTERM (then SIGKILL after a bound) on exit.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import zenoh

from inhand.common.config import ZenohSection
from inhand.common.errors import InhandError
from inhand.common.session import free_loopback_port, make_config
from inhand.hub.gripper.base import GripperConfig
from inhand.twin.config import load_twin_config

log = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[1]


class TwinRigError(InhandError, RuntimeError):
    """A twin or edge process failed to start; the message holds the tail of its log."""


def write_twin_config(base: Path, out: Path, *, placement_mm: float | None = None,
                      seed: int | None = None, placement_sigma_mm: float | None = None) -> Path:
    """Copy twin config ``base`` to ``out`` with another ``[object] placement_mm``, top-level
    ``seed`` and/or the hand's ``[plant.<hand>.slip] placement_sigma_mm`` (comments kept), and
    check that it loads with those values."""
    text = base.read_text()
    subs = []
    if seed is not None:
        subs.append((r"(?m)^seed\s*=\s*[^#\n]*", f"seed = {int(seed)}", "a top-level `seed =`"))
    if placement_mm is not None:
        subs.append((r"(?m)^placement_mm\s*=\s*[^#\n]*", f"placement_mm = {float(placement_mm)!r}  ",
                     "an `[object] placement_mm =`"))
    if placement_sigma_mm is not None:
        subs.append((r"(?m)^placement_sigma_mm\s*=\s*[^#\n]*", f"placement_sigma_mm = {float(placement_sigma_mm)!r}  ",
                     "a `[plant.<hand>.slip] placement_sigma_mm =`"))
    for pattern, repl, what in subs:
        text, n = re.subn(pattern, repl, text, count=1)
        if n != 1:
            raise TwinRigError(f"{base}: no line {pattern!r} to replace; give the file {what} line")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    cfg = load_twin_config(out)
    sigma = cfg.plant.slip.placement_sigma_mm
    if (placement_mm is not None and cfg.object.placement_mm != float(placement_mm)) or (
            seed is not None and cfg.seed != int(seed)) or (
            placement_sigma_mm is not None and sigma != float(placement_sigma_mm)):
        raise TwinRigError(f"{out}: written, but it loads as placement {cfg.object.placement_mm} mm, "
                           f"seed {cfg.seed}, placement sigma {sigma} mm; check {base} (is the "
                           "placement_sigma_mm line in its hand's slip table?)")
    return out


class TwinRig:
    """``with TwinRig(twin_toml, [edge_toml, ...], logdir) as rig: rig.port, rig.endpoint``."""

    def __init__(self, twin_config: str | Path, edge_configs: Sequence[str | Path], logdir: str | Path,
                 *, start_timeout_s: float = 30.0, twin_args: Sequence[str] = (),
                 truth_configs: Sequence[str | Path] = ()) -> None:
        self.twin_config = Path(twin_config)
        self.edge_configs = [Path(p) for p in edge_configs]
        self.truth_configs = [Path(p) for p in truth_configs]  # inhand-edge truth: overhead cameras
        self.logdir = Path(logdir)
        self.start_timeout_s = start_timeout_s
        self.twin_args = list(twin_args)
        self.zport = free_loopback_port()
        self.port = ""
        self.procs: list[tuple[str, subprocess.Popen[bytes], Path]] = []

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.zport}"

    def gripper_config(self, cfg: GripperConfig) -> GripperConfig:
        """``cfg`` on this rig's emulated bus, with the reply timeout, retries and call timeout
        that the twin's config says a driver on it must allow (its ``[host]`` section)."""
        host = load_twin_config(self.twin_config).host
        cfg = cfg.with_overrides(port=self.port)
        bus = dataclasses.replace(cfg.bus, timeout_ms=host.timeout_ms, retries=host.retries,
                                  call_timeout_s=host.call_timeout_s)
        return dataclasses.replace(cfg, bus=bus)

    def zenoh_config(self) -> zenoh.Config:
        """A client session of this rig's network (the twin is its router)."""
        return make_config(ZenohSection(mode="client", connect=(self.endpoint,)), env={})

    def _spawn(self, name: str, args: list[str]) -> subprocess.Popen[bytes]:
        self.logdir.mkdir(parents=True, exist_ok=True)
        logf = self.logdir / f"{name}.log"
        env = {**os.environ, "ZENOH_CONFIG": "", "PYTHONUNBUFFERED": "1"}
        with logf.open("wb") as f:
            p = subprocess.Popen([sys.executable, "-m", *args], cwd=REPO, env=env,
                                 stdout=f, stderr=subprocess.STDOUT)
        self.procs.append((name, p, logf))
        return p

    def start(self) -> TwinRig:
        port_file = self.logdir / "servo.port"
        port_file.unlink(missing_ok=True)
        self._spawn("twin", ["inhand.hub.cli", "twin", "--config", str(self.twin_config), "--mode", "router",
                             "--listen", self.endpoint, "--port-file", str(port_file), *self.twin_args])
        t_end = time.monotonic() + self.start_timeout_s
        while not port_file.exists():
            self._check_alive()
            if time.monotonic() > t_end:
                raise TwinRigError(f"the twin did not start within {self.start_timeout_s:.0f} s"
                                   + self._tail("twin"))
            time.sleep(0.05)
        self.port = port_file.read_text().strip()
        for cfg in self.edge_configs:
            self._spawn(f"edge-{cfg.stem}", ["inhand.edge.cli", "run", "--config", str(cfg),
                                             "--mode", "client", "--connect", self.endpoint])
        for cfg in self.truth_configs:
            self._spawn(f"truth-{cfg.stem}", ["inhand.edge.cli", "truth", "--config", str(cfg),
                                              "--mode", "client", "--connect", self.endpoint])
        log.info("twin rig up: servo bus %s, zenoh %s, %d edge agent(s), %d truth camera(s)", self.port,
                 self.endpoint, len(self.edge_configs), len(self.truth_configs))
        return self

    def _tail(self, name: str, lines: int = 15) -> str:
        for n, _p, logf in self.procs:
            if n == name and logf.exists():
                text = logf.read_text(errors="replace").splitlines()[-lines:]
                return "\n  " + "\n  ".join(text)
        return ""

    def _check_alive(self) -> None:
        for name, p, _ in self.procs:
            if p.poll() is not None:
                raise TwinRigError(f"{name} exited with code {p.returncode}" + self._tail(name))

    def check(self) -> None:
        """Raise :class:`TwinRigError` if any process has died."""
        self._check_alive()

    def stop(self, timeout_s: float = 10.0) -> dict[str, int | None]:
        """SIGTERM every process (edges first), SIGKILL what is left after ``timeout_s``."""
        codes: dict[str, int | None] = {}
        for _name, p, _ in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        t_end = time.monotonic() + timeout_s
        for name, p, _ in reversed(self.procs):
            try:
                codes[name] = p.wait(timeout=max(0.1, t_end - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop within %.0f s: killing it", name, timeout_s)
                p.kill()
                codes[name] = p.wait()
        self.procs.clear()
        return codes

    def __enter__(self) -> TwinRig:
        try:
            return self.start()
        except BaseException:
            self.stop()
            raise

    def __exit__(self, *exc: object) -> None:
        self.stop()
