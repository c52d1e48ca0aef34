"""Config and dataset files that are truncated, of the wrong type or from another rig (issue #8).

For every file the system reads (hub, edge, twin and gripper TOML; reference pins JSON; dataset
``.npz``) and every kind of damage, the loader must raise an :class:`~inhand.common.errors.InhandError`
whose message names the file, never a traceback from deep inside a parser; the command-line
programs turn that into one ``error:`` line and exit status 2. Datasets of the GR2 given to the
M2's hub (manipulate on the command line, validate and manipulate jobs of the daemon) are
refused naming the file, before any servo or sensor is touched.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from inhand.common.errors import InhandError
from inhand.edge.agent import load_initial_reference
from inhand.edge.config import load_edge_config
from inhand.hub.config import load_hub_config, load_rig_gripper
from inhand.hub.dataset import Dataset, Sensor, load_dataset, save_dataset
from inhand.hub.gripper.base import load_gripper_config
from inhand.twin.config import load_twin_config

REPO = Path(__file__).resolve().parents[2]
RIGS = REPO / "deploy" / "rigs"
M2, GR2 = RIGS / "m2", RIGS / "gr2"

pytestmark = [pytest.mark.system, pytest.mark.timeout(60)]


# ----------------------------------------------------------------------------- good files
def reference_doc(rig: str, sensor: str, n: int = 12) -> dict[str, object]:
    pins = np.stack(np.meshgrid(np.arange(4) * 30.0 + 100, np.arange(3) * 30.0 + 100), -1).reshape(-1, 2)[:n]
    return {"format": "inhand-reference", "version": 1, "rig": rig, "sensor": sensor, "time_ns": 1,
            "width": 640, "height": 480, "frames": 20, "pins": pins.tolist()}


def dataset(hand: str, sensors: tuple[tuple[str, int], ...], units: str, seed: int = 0) -> Dataset:
    rng = np.random.default_rng(seed)
    p = sum(n for _, n in sensors)
    classes = np.repeat(np.arange(40), 2)
    values = np.linspace(0.0, 19.5, 40) if units == "mm" else np.linspace(-34.4, 32.3, 40)
    pins = rng.normal(200.0, 20.0, (classes.size, p, 2))
    return Dataset.create(pins, pins[0], values[classes], classes, values,
                          tuple(Sensor(s, n) for s, n in sensors), units, hand=hand, rig=hand,
                          object="cylinder", frames_per_move=2)


M2_SET = (("thumb", 12),)
GR2_SET = (("left", 12), ("right", 12))


# ----------------------------------------------------------------------------- damage
def truncate_in_a_string(text: str) -> str:
    """Cut the file inside the first string value past its middle (not in a comment): what a
    write interrupted there leaves. (A file cut exactly at a line end is valid TOML: it loads,
    with the defaults of the keys it lost; only the required keys are missed.)"""
    half = len(text) // 2
    pos = 0
    for line in text.splitlines(keepends=True):
        if pos >= half and not line.lstrip().startswith("#") and '= "' in line:
            return text[:pos + line.index('= "') + 3]
        pos += len(line)
    raise AssertionError("no string value in the second half of the file")


def copy_shipped(tmp: Path, src: Path) -> Path:
    dst = tmp / src.name
    dst.write_bytes(src.read_bytes())
    return dst


# writes a bad file into the folder, returns its path (and the file the message must name,
# when that is another one: the file of another rig that the given one points at)
Make = Callable[[Path], Path | tuple[Path, Path]]


def toml_cases(src: Path, bad_value: tuple[str, str]) -> dict[str, Make]:
    """Generic damage to one shipped TOML file; ``bad_value`` = (a line's text, its bad version)."""

    def half(tmp: Path) -> Path:
        p = copy_shipped(tmp, src)
        p.write_text(truncate_in_a_string(p.read_text()))
        return p

    def empty(tmp: Path) -> Path:
        p = tmp / src.name
        p.write_bytes(b"")
        return p

    def binary(tmp: Path) -> Path:  # e.g. a dataset or an image given as the config
        p = tmp / src.name
        save_dataset(dataset("m2", M2_SET, "mm"), tmp / "x.npz")
        p.write_bytes((tmp / "x.npz").read_bytes())
        return p

    def json_file(tmp: Path) -> Path:  # a reference JSON given as the config
        p = tmp / src.name
        p.write_text(json.dumps(reference_doc("m2", "thumb")))
        return p

    def wrong_value(tmp: Path) -> Path:
        p = copy_shipped(tmp, src)
        text = p.read_text()
        assert bad_value[0] in text, (src, bad_value[0])
        p.write_text(text.replace(bad_value[0], bad_value[1], 1))
        return p

    def missing(tmp: Path) -> Path:
        return tmp / "nowhere" / src.name

    return {"truncated": half, "empty": empty, "binary": binary, "json": json_file,
            "wrong-value-type": wrong_value, "missing": missing}


def other_kind(src: Path) -> Make:
    """Another inhand config (of another program) given in this one's place."""
    def make(tmp: Path) -> Path:
        p = tmp / "given.toml"
        p.write_bytes(src.read_bytes())
        return p
    return make


CASES: dict[str, tuple[Callable[[Path], object], dict[str, Make]]] = {}

CASES["hub"] = (load_hub_config, {
    **toml_cases(M2 / "hub.toml", ("frames_per_class = 15", 'frames_per_class = "fifteen"')),
    "edge-config-instead": other_kind(M2 / "edge-thumb.toml"),
    "unknown-policy": lambda tmp: _replace(tmp, M2 / "hub.toml", 'on_sensor_lost = "abort"',
                                           'on_sensor_lost = "carry-on"'),
})
CASES["hub+gripper"] = (lambda p: load_rig_gripper(load_hub_config(p)), {
    # another rig: the M2 hub pointing at the GR2's gripper file (named in the message)
    "gripper-of-another-rig": lambda tmp: (_replace(tmp, M2 / "hub.toml", 'gripper = "gripper.toml"',
                                                    f'gripper = "{GR2 / "gripper.toml"}"'), GR2 / "gripper.toml"),
    "gripper-truncated": lambda tmp: _hub_with_gripper(tmp, truncate_in_a_string(
        (M2 / "gripper.toml").read_text())),
})
CASES["edge"] = (load_edge_config, {
    **toml_cases(M2 / "edge-thumb.toml", ("frame_timeout_s = 2.0", "frame_timeout_s = [2.0]")),
    "hub-config-instead": other_kind(M2 / "hub.toml"),
})
CASES["edge+reference"] = (lambda p: load_initial_reference(load_edge_config(p)), {
    "reference-of-another-rig": lambda tmp: _edge_with_reference(tmp, json.dumps(reference_doc("gr2", "left"))),
    "reference-truncated": lambda tmp: _edge_with_reference(tmp, json.dumps(reference_doc("m2", "thumb"))[:150]),
    "reference-missing": lambda tmp: (_edge_with_reference(tmp, None), tmp / "thumb-ref.json"),
})
CASES["twin"] = (load_twin_config, {
    **toml_cases(M2 / "twin.toml", ('hand = "m2"', "hand = 2")),
    "gripper-config-instead": other_kind(M2 / "gripper.toml"),
    "gr2-sensors-on-an-m2": lambda tmp: _replace(tmp, M2 / "twin.toml", 'hand = "m2"', 'hand = "gr2"'),
})
CASES["gripper"] = (load_gripper_config, {
    **toml_cases(M2 / "gripper.toml", ("retries = 2", "retries = 2.5")),
    "twin-config-instead": other_kind(M2 / "twin.toml"),
})


def _replace(tmp: Path, src: Path, old: str, new: str) -> Path:
    p = copy_shipped(tmp, src)
    text = p.read_text()
    assert old in text, (src, old)
    p.write_text(text.replace(old, new, 1))
    return p


def _hub_with_gripper(tmp: Path, gripper_text: str) -> Path:
    (tmp / "gripper.toml").write_text(gripper_text)
    return copy_shipped(tmp, M2 / "hub.toml")  # it names gripper.toml beside it


def _edge_with_reference(tmp: Path, text: str | None) -> Path:
    ref = tmp / "thumb-ref.json"
    if text is not None:
        ref.write_text(text)
    return _replace(tmp, M2 / "edge-thumb.toml", 'reference_file = ""', f'reference_file = "{ref}"')


def _npz(tmp: Path, hand: str = "m2") -> Path:
    p = tmp / "set_01.npz"
    save_dataset(dataset(hand, M2_SET if hand == "m2" else GR2_SET, "mm" if hand == "m2" else "deg"), p)
    return p


def _ds_truncated(tmp: Path) -> Path:
    p = _npz(tmp)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    return p


def _ds_flipped(tmp: Path) -> Path:
    p = _npz(tmp)
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["pins"][0, 0, 0] += 1.0  # one pixel of one frame, rewritten as a valid zip
    np.savez(p, **arrays)
    return p


def _ds_text(tmp: Path) -> Path:
    p = tmp / "set_01.npz"
    p.write_bytes((M2 / "hub.toml").read_bytes())
    return p


def _ds_npy(tmp: Path) -> Path:
    p = tmp / "set_01.npz"
    with p.open("wb") as f:
        np.save(f, np.zeros((3, 2)))
    return p


def _ds_foreign_npz(tmp: Path) -> Path:
    p = tmp / "set_01.npz"
    np.savez(p, X=np.zeros((3, 2)), y=np.arange(3))
    return p


def _ds_empty(tmp: Path) -> Path:
    p = tmp / "set_01.npz"
    p.write_bytes(b"")
    return p


def _ds_future(tmp: Path) -> Path:
    p = _npz(tmp)
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    header = json.loads(bytes(arrays["header"]))
    header["format_version"] = 99
    arrays["header"] = np.frombuffer(json.dumps(header, sort_keys=True).encode(), np.uint8)
    np.savez(p, **arrays)
    return p


CASES["dataset"] = (load_dataset, {
    "truncated": _ds_truncated, "empty": _ds_empty, "altered": _ds_flipped, "toml-instead": _ds_text,
    "plain-npy": _ds_npy, "foreign-npz": _ds_foreign_npz, "future-version": _ds_future,
    "missing": lambda tmp: tmp / "set_09.npz",
})

# what the message must say besides the file's name, where a vague one was seen or is likely
EXPECT = {
    "hub-truncated": "invalid TOML", "hub-binary": "not a text (UTF-8) file", "hub-empty": "missing required key 'rig'",
    "hub-wrong-value-type": "'collect.frames_per_class' must be an integer",
    "hub-edge-config-instead": "unknown key 'calibrate'", "hub-unknown-policy": "'abort', 'resume'",
    "hub+gripper-gripper-of-another-rig": "hand 'gr2' does not match rig hand 'm2'",
    "edge+reference-reference-of-another-rig": "taken for gr2/left, not m2/thumb",
    "twin-gr2-sensors-on-an-m2": "[plant.m2] is not this rig's hand (gr2)",
    "dataset-truncated": "truncated", "dataset-empty": "empty (0 bytes)", "dataset-altered": "checksum mismatch",
    "dataset-toml-instead": "not an .npz (zip) file", "dataset-plain-npy": "single numpy array (.npy)",
    "dataset-future-version": "version 99 is not supported",
}
PARAMS = [pytest.param(loader, make, EXPECT.get(f"{what}-{kind}", ""), id=f"{what}-{kind}")
          for what, (loader, kinds) in CASES.items() for kind, make in kinds.items()]


@pytest.mark.parametrize(("loader", "make", "says"), PARAMS)
def test_a_bad_file_raises_an_inhand_error_naming_the_file(
        tmp_path: Path, loader: Callable[[Path], object], make: Make, says: str) -> None:
    made = make(tmp_path)
    bad, culprit = made if isinstance(made, tuple) else (made, None)
    with pytest.raises(InhandError) as info:
        loader(bad)
    msg = str(info.value)
    if culprit is not None:
        assert str(culprit) in msg, f"the message does not name {culprit}: {msg!r}"
    else:  # the file given, or the one beside it that it names (a hub file's gripper file)
        assert any(str(p) in msg for p in (bad, *tmp_path.iterdir())), f"the file is not named: {msg!r}"
    assert says in msg, msg
    assert len(msg) < 600 and "\n" not in msg.strip(), msg  # one readable line, not a dump
    assert not isinstance(info.value, KeyError | AttributeError | IndexError)


# ----------------------------------------------------------------------------- the programs
def run_cli(args: list[str], tmp: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=45,
                          env={"PATH": "/usr/bin:/bin", "ZENOH_CONFIG": "", "HOME": str(tmp)})


@pytest.mark.parametrize("program", ["hub-collect", "hub-run", "edge-run", "twin"])
def test_the_programs_exit_2_with_one_line_naming_a_truncated_config(tmp_path: Path, program: str) -> None:
    src = {"edge-run": M2 / "edge-thumb.toml", "twin": M2 / "twin.toml"}.get(program, M2 / "hub.toml")
    bad = copy_shipped(tmp_path, src)
    bad.write_text(truncate_in_a_string(bad.read_text()))
    copy_shipped(tmp_path, M2 / "gripper.toml")  # what the hub file names beside it
    argv = {
        "hub-collect": ["-m", "inhand.hub.cli", "collect", "--config", str(bad), "--out", str(tmp_path / "o")],
        "hub-run": ["-m", "inhand.hub.cli", "run", "--config", str(bad), "--data-root", str(tmp_path / "d")],
        "edge-run": ["-m", "inhand.edge.cli", "run", "--config", str(bad)],
        "twin": ["-m", "inhand.hub.cli", "twin", "--config", str(bad)],
    }[program]
    r = run_cli(argv, tmp_path)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and str(bad) in r.stderr and "invalid TOML" in r.stderr, r.stderr


def test_gr2_sets_given_to_the_m2_hub_manipulate_are_refused_naming_the_file(tmp_path: Path) -> None:
    gr2 = _npz(tmp_path, "gr2")
    r = run_cli(["-m", "inhand.hub.cli", "manipulate", "--config", str(M2 / "hub.toml"), "--train", str(gr2),
                 "--out", str(tmp_path / "out"), "--port", "/dev/null/no-servo-here"], tmp_path)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and f"{gr2}: a dataset of another rig" in r.stderr, r.stderr
    assert "'gr2' hand" in r.stderr and "['left', 'right']" in r.stderr
    assert "no-servo-here" not in r.stderr  # refused before the servo bus was opened
    assert not (tmp_path / "out" / "results.json").exists()


def test_offline_manipulate_refuses_a_test_set_of_another_rig_and_a_missing_test(tmp_path: Path) -> None:
    m2 = tmp_path / "m2"
    gr2 = tmp_path / "gr2"
    m2.mkdir(), gr2.mkdir()
    train, test = _npz(m2, "m2"), _npz(gr2, "gr2")
    base = ["-m", "inhand.hub.cli", "manipulate", "--offline", "--config", str(M2 / "hub.toml"),
            "--train", str(train), "--out", str(tmp_path / "out")]
    r = run_cli([*base, "--test", str(test)], tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert str(test) in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    r = run_cli(base, tmp_path)
    assert r.returncode == 2 and "--offline needs --test" in r.stderr, r.stderr
    assert not (tmp_path / "out" / "results.json").exists()


@pytest.mark.parametrize("kind", ["validate", "manipulate"])
def test_gr2_sets_given_to_the_m2_daemon_jobs_fail_naming_the_file(tmp_path: Path, kind: str) -> None:
    from inhand.common import wire
    from inhand.hub.job_runner import JobSite, run_job
    from inhand.hub.jobs import DataRoot, Job, plan_job
    from inhand.hub.rig import Rig

    cfg = load_hub_config(M2 / "hub.toml")
    root = DataRoot(tmp_path / "data")
    (root.path / "gr2-sets").mkdir()
    _npz(root.path / "gr2-sets", "gr2")
    kw: dict[str, object] = {"train": ("gr2-sets",), "out": "res"}
    if kind == "validate":
        kw["test"] = ("gr2-sets",)
    req = wire.JobRequest(rig="m2", kind=kind, client="test", **kw)  # type: ignore[arg-type]
    job = Job("j1", kind, plan_job(req, root, cfg, "j1"))
    # validate never touches the hand; manipulate must refuse the sets before it does
    run_job(job, JobSite(Rig(cfg, gripper=None, fusion=None, truth=None, references={}), root=root),  # type: ignore[arg-type]
            lambda _j: None)
    assert job.state == "failed"
    assert f"{root.path / 'gr2-sets' / 'set_01.npz'}: a dataset of another rig" in job.message, job.message
    assert not (root.path / "res").exists()
