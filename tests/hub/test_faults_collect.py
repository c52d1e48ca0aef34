"""The hub killed, stopped or out of disk in the middle of ``inhand-hub collect`` (issue #8).

The collect command runs as its own process (``python -m inhand.hub.cli collect``) against the twin
(:class:`inhand.twin.rig.TwinRig`: twin and edge agent processes, the real dynamixel-sdk on the
emulated bus, real Zenoh on 127.0.0.1), with one frame per class so that a set takes seconds.
After SIGKILL or SIGTERM every ``set_NN.npz`` in the output folder verifies (sha256) or is
absent, nothing else there looks like a set, and ``collect --resume`` completes the run
without redoing complete sets. A full disk (a real 64 KiB tmpfs) ends the command with a
clear error naming the file and leaves no partial file.
"""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from inhand.hub.dataset import (
    PARTIAL_SUFFIX,
    DatasetError,
    DiskFullError,
    load_dataset,
    save_dataset,
)
from inhand.hub.recording.replay import read_recording
from inhand.twin.rig import TwinRig
from tests.conftest import m2_twin_hub_config

REPO = Path(__file__).resolve().parents[2]
M2 = REPO / "deploy" / "rigs" / "m2"
SETS = 2

pytestmark = [pytest.mark.system, pytest.mark.timeout(60)]


class Collect:
    """Runs ``inhand-hub collect`` processes against one twin rig."""

    def __init__(self, rig: TwinRig, hub_toml: Path, logdir: Path) -> None:
        self.rig, self.hub_toml, self.logdir = rig, hub_toml, logdir
        self.n = 0

    def start(self, out: Path, *extra: str) -> tuple[subprocess.Popen[bytes], Path]:
        self.n += 1
        log = self.logdir / f"collect-{self.n}.log"
        with log.open("wb") as f:
            p = subprocess.Popen(
                [sys.executable, "-m", "inhand.hub.cli", "collect", "--config", str(self.hub_toml),
                 "--sets", str(SETS), "--out", str(out), "--port", self.rig.port,
                 "--mode", "client", "--connect", self.rig.endpoint, *extra],
                cwd=REPO, stdout=f, stderr=subprocess.STDOUT,
                env={"PATH": "/usr/bin:/bin", "ZENOH_CONFIG": "", "PYTHONUNBUFFERED": "1"})
        return p, log

    def run(self, out: Path, *extra: str, timeout: float = 90.0) -> tuple[int, str]:
        p, log = self.start(out, *extra)
        try:
            code = p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            raise AssertionError(f"collect did not finish within {timeout} s:\n{log.read_text()[-3000:]}") from None
        return code, log.read_text(errors="replace")


@pytest.fixture(scope="module")
def collect(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Collect]:
    tmp = tmp_path_factory.mktemp("faults-collect")
    hub_toml = m2_twin_hub_config(tmp, frames_per_class=1)
    with TwinRig(M2 / "twin.toml", [M2 / "edge-thumb.toml"], tmp / "logs") as rig:
        yield Collect(rig, hub_toml, tmp / "logs")


def check_folder(out: Path) -> dict[str, str]:
    """Every ``set_NN.npz`` verifies; every run's recording (``collect*.mcap``, a log) reads
    up to its last complete chunk; anything else is a hidden ``.partial`` leftover that
    refuses to load. Returns {set name: sha256}."""
    sets = {}
    for p in sorted(out.iterdir()):
        if p.name.startswith("set_") and p.suffix == ".npz":
            sets[p.name] = load_dataset(p).sha256  # raises if incomplete or altered
        elif p.name.startswith("collect") and p.suffix == ".mcap":
            read_recording(p)  # raises if it is not one
        else:
            assert p.name.startswith(".") and p.name.endswith(PARTIAL_SUFFIX), f"unexpected {p}"
            with pytest.raises(DatasetError):
                load_dataset(p)
    return sets


def wait_for_text(log: Path, text: str, proc: subprocess.Popen[bytes], timeout: float) -> None:
    t_end = time.monotonic() + timeout
    while text not in log.read_text(errors="replace"):
        assert proc.poll() is None, f"collect exited early:\n{log.read_text()[-3000:]}"
        assert time.monotonic() < t_end, f"no {text!r} within {timeout} s:\n{log.read_text()[-3000:]}"
        time.sleep(0.05)


def wait_for_file(path: Path, proc: subprocess.Popen[bytes], log: Path, timeout: float) -> None:
    t_end = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, f"collect exited early:\n{log.read_text()[-3000:]}"
        assert time.monotonic() < t_end, f"{path.name} not written within {timeout} s:\n{log.read_text()[-3000:]}"
        time.sleep(0.05)


# a genuine interrupted write of a set (the process dies before the rename), as a killed hub leaves
CRASH = textwrap.dedent("""
    import os, sys
    import numpy as np
    sys.path.insert(0, {repo!r})
    from inhand.hub.dataset import load_dataset, save_dataset
    ds = load_dataset({source!r})
    os.fsync = lambda fd: os._exit(3)
    save_dataset(ds, {target!r})
""")


def _stop_during_set_2(collect: Collect, out: Path, sig: signal.Signals, *extra: str) -> str:
    """Start a collect of SETS sets, stop it with ``sig`` well into set 2; returns its log."""
    proc, log = collect.start(out, *extra)
    if extra:  # resuming: set 1 is there already, set 2 starts at once
        wait_for_text(log, "resuming: 1 of 2 sets already complete", proc, 60.0)
        time.sleep(2.0)
    else:
        wait_for_file(out / "set_01.npz", proc, log, 60.0)
        time.sleep(1.0)
    assert proc.poll() is None, log.read_text()[-2000:]
    proc.send_signal(sig)
    code = proc.wait(30)
    text = log.read_text(errors="replace")
    if sig == signal.SIGKILL:
        assert code == -signal.SIGKILL
    else:
        assert code == 2, text[-2000:]
        assert "collection interrupted; rerun with --resume to continue" in text
        assert "Traceback" not in text
    return text


def test_hub_stopped_mid_collect_leaves_only_verified_sets_and_resume_finishes(
        collect: Collect, tmp_path: Path) -> None:
    """Killed (SIGKILL) in set 2, then resumed and stopped (SIGTERM) in set 2 again, then
    resumed to the end: every time only complete, verified sets are left."""
    out = tmp_path / "train"
    _stop_during_set_2(collect, out, signal.SIGKILL)
    first = check_folder(out)
    assert list(first) == ["set_01.npz"], first  # set 2 was under way: absent, never half there
    t_first = (out / "set_01.npz").stat().st_mtime_ns

    # what a hub killed during the write itself leaves behind: a hidden partial, not a set
    crash = CRASH.format(repo=str(REPO), source=str(out / "set_01.npz"), target=str(out / "set_02.npz"))
    assert subprocess.run([sys.executable, "-c", crash], timeout=60).returncode == 3
    assert check_folder(out) == first and len(list(out.glob(f".set_02.npz.*{PARTIAL_SUFFIX}"))) == 1

    # the clash without --resume is refused, naming the file
    code, text = collect.run(out)
    assert code == 2 and "set_01.npz exists: use --resume" in text, text[-2000:]

    _stop_during_set_2(collect, out, signal.SIGTERM, "--resume")
    assert check_folder(out) == first

    t0 = time.monotonic()
    code, text = collect.run(out, "--resume")
    assert code == 0, text[-3000:]
    print(f"resume: {time.monotonic() - t0:.1f} s for the missing set")
    assert "resuming: 1 of 2 sets already complete" in text
    sets = check_folder(out)
    assert sorted(sets) == ["set_01.npz", "set_02.npz"]
    assert sets["set_01.npz"] == first["set_01.npz"] and (out / "set_01.npz").stat().st_mtime_ns == t_first
    assert not list(out.glob(f"*{PARTIAL_SUFFIX}"))  # the leftovers of the interrupted writes are gone
    two = load_dataset(out / "set_02.npz")
    assert two.n_classes == 40 and two.frames_per_move == 1 and two.sensor_names == ("thumb",)


# ----------------------------------------------------------------------------- full disk
@pytest.fixture
def tiny_fs(tmp_path: Path) -> Iterator[Path]:
    """A real 64 KiB tmpfs (needs root and mount(2); skipped with the reason otherwise)."""
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    try:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)],
                           capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired) as exc:
        pytest.skip(f"cannot mount a tmpfs here: {exc}")
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {r.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True, timeout=10)


def big_dataset(rng: np.random.Generator):  # type: ignore[no-untyped-def]
    from inhand.hub.dataset import Dataset, Sensor

    pins = rng.normal(100.0, 5.0, (400, 64, 2))  # ~0.8 MB of arrays: far beyond 64 KiB
    classes = np.repeat(np.arange(40), 10)
    return Dataset.create(pins, pins[0], classes * 0.5, classes, np.arange(40) * 0.5,
                          (Sensor("thumb", 64),), "mm", hand="m2", rig="m2")


def test_a_dataset_written_to_a_full_disk_says_so_names_the_file_and_leaves_nothing(
        tiny_fs: Path) -> None:
    target = tiny_fs / "set_01.npz"
    with pytest.raises(DiskFullError) as info:
        save_dataset(big_dataset(np.random.default_rng(3)), target)
    assert info.value.errno == errno.ENOSPC
    assert str(target) in str(info.value) and "the disk is full" in str(info.value)
    assert list(tiny_fs.iterdir()) == []  # neither the file nor a temporary
    st = os.statvfs(tiny_fs)
    assert st.f_bfree * st.f_frsize == st.f_blocks * st.f_frsize  # the space is given back


def test_a_full_disk_in_the_lowest_write_is_reported_the_same_way(tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """Where no file system can be mounted: ENOSPC raised by the file's own write (what
    np.savez calls), simulated; the same error, and nothing left."""
    real_fdopen = os.fdopen

    class FullFile:
        """The dataset file as the atomic writer opens it, on a device with no space left."""

        def __init__(self, f) -> None:  # type: ignore[no-untyped-def]
            self._f = f

        def write(self, b) -> int:  # type: ignore[no-untyped-def]
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        def __getattr__(self, name: str):  # type: ignore[no-untyped-def]
            return getattr(self._f, name)

        def __enter__(self) -> FullFile:
            return self

        def __exit__(self, *exc: object) -> None:
            self._f.close()

    def fdopen(fd, mode="r", *a, **k):  # type: ignore[no-untyped-def]
        f = real_fdopen(fd, mode, *a, **k)
        return FullFile(f) if "w" in mode else f

    monkeypatch.setattr("inhand.common.atomic.os.fdopen", fdopen)
    target = tmp_path / "set_01.npz"
    with pytest.raises(DiskFullError, match="the disk is full") as info:
        save_dataset(big_dataset(np.random.default_rng(4)), target)
    assert str(target) in str(info.value)
    assert list(tmp_path.iterdir()) == []


def test_collect_to_a_full_disk_exits_2_with_a_clear_error_and_no_partial_file(
        collect: Collect, tiny_fs: Path) -> None:
    out = tiny_fs / "train"
    code, text = collect.run(out)
    assert code == 2, text[-3000:]
    assert "Traceback" not in text
    line = next(ln for ln in text.splitlines() if "error:" in ln)
    kept = check_folder(out)  # the sets that fitted verify; nothing else is there
    assert not list(out.glob(f"*{PARTIAL_SUFFIX}"))
    assert len(kept) < SETS
    failed = out / f"set_{len(kept) + 1:02d}.npz"
    assert "disk full" in line and str(failed) in line and "--resume" in line, line
    assert f"({len(kept)} complete set(s) are kept)" in line
    print(f"full disk: {line}")
