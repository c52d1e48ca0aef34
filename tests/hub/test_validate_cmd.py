"""``inhand-hub validate`` end to end on a small twin run, its outputs, its refusals; ``export --mat``."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from inhand.hub.cli import main
from inhand.hub.dataset import load_dataset, save_dataset
from inhand.hub.tasks import ValidationInputError, check_compatible, load_inputs, measured_class_values
from inhand.hub.validate_cmd import compare_training_sets, set_groups
from inhand.twin.config import load_twin_config
from inhand.twin.synth import SynthPlan, config_with, write_sets

pytestmark = pytest.mark.slow  # in-process twin sessions or a whole CLI run: not in make test-fast

REPO = Path(__file__).resolve().parents[2]
PLAN = SynthPlan(classes=10, frames_per_class=3, reference_frames=5)
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def gr2_files(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Four sets of a 10-class GR2 twin run (3 training, 1 test)."""
    return write_sets(load_twin_config(REPO / "deploy/rigs/gr2/twin.toml"), 4,
                      tmp_path_factory.mktemp("gr2"), PLAN)


@pytest.fixture(scope="module")
def m2_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_sets(load_twin_config(REPO / "deploy/rigs/m2/twin.toml"), 1,
                      tmp_path_factory.mktemp("m2"), replace(PLAN, frames_per_class=2))[0]


def test_validate_end_to_end_writes_results_report_and_figures(
        gr2_files: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "val"
    rc = main(["validate", "--train", *map(str, gr2_files[:3]), "--test", str(gr2_files[3]),
               "--method", "paper", "improved", "--iterations", "40", "--out", str(out),
               "--compare", "--sets", "1,3"])
    assert rc == 0
    printed = capsys.readouterr()
    assert "paper: e = " in printed.out and "deg" in printed.out
    assert "validate: 2/2 (100 %" in printed.err and "compare: 4/4 (100 %" in printed.err
    doc = json.loads((out / "results.json").read_text())
    # the schema: the first method at the top level, every method, inputs, the comparison
    assert doc["method"] == "paper" and doc["units"] == "deg"
    assert isinstance(doc["mean_error"], float) and isinstance(doc["mean_decision_error"], float)
    assert len(doc["per_class"]) == 10
    assert {"index", "value", "error", "decision_error", "accuracy"} <= set(doc["per_class"][0])
    assert [m["method"] for m in doc["methods"]] == ["paper", "improved"]
    assert set(doc["regions"]) == {"-34 to -6 deg", "-6 to 18 deg", "18 to 32 deg"}
    assert {"accuracy", "ece", "nll"} <= set(doc["calibration"])
    assert [f["sha256"] for f in doc["inputs"]["train"]["files"]] == [load_dataset(p).sha256 for p in gr2_files[:3]]
    assert [(r["method"], r["n_sets"]) for r in doc["compare"]] == [
        ("paper", 1), ("improved", 1), ("paper", 3), ("improved", 3)]
    assert all(len(r["per_class_decision_error"]) == 10 for r in doc["compare"])
    assert doc["settings"]["iterations"] == 40 and doc["settings"]["frames"] is None
    for r in doc["methods"]:
        pc = [c["decision_error"] for c in r["per_class"]]
        assert r["mean_decision_error"] == pytest.approx(np.mean(pc))
        assert all(0.0 <= e <= 70.0 for e in pc)  # within the range, in degrees
    # figures like seed 000 Fig. 7/8 and seed 001 Fig. 6/7/8
    assert doc["figures"] == ["training_data.png", "error_per_location.png", "training_sets.png"]
    for name in doc["figures"]:
        data = (out / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000
    report = (out / "report.md").read_text()
    assert "| paper |" in report and "| improved | 3 |" in report and "![training_sets](training_sets.png)" in report


def test_validate_m2_reports_the_papers_regions_in_mm(m2_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "m2"
    assert main(["validate", "--train", str(m2_file), "--test", str(m2_file), "--iterations", "20",
                 "--frames", "1", "--out", str(out), "--no-figures", "--class-values", "measured"]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert doc["units"] == "mm" and set(doc["regions"]) == {"0-5 mm", "5-20 mm"}
    assert doc["frames_per_decision"] == 1 and doc["figures"] == []
    assert doc["settings"]["class_values"] == "measured"


def test_compare_averages_over_disjoint_groups(gr2_files: list[Path]) -> None:
    train_sets, test, _, _ = load_inputs(gr2_files[:3], gr2_files[3:])
    assert set_groups(3, 1, "disjoint") == [(0,), (1,), (2,)]
    assert set_groups(5, 2, "disjoint") == [(0, 1), (2, 3)]
    rows, raw = compare_training_sets(["paper"], train_sets, test, (1,), groups="disjoint", iterations=10)
    (row,) = rows
    assert row.groups == ((0,), (1,), (2,)) and len(raw[("paper", 1)]) == 3
    assert row.mean_decision_error == pytest.approx(np.mean([r.mean_decision_error for r in raw[("paper", 1)]]))
    assert len(row.spread) == 3


def test_measured_class_values_are_the_mean_true_pose_per_class(gr2_files: list[Path]) -> None:
    train_sets, _, _, _ = load_inputs(gr2_files[:1], gr2_files[3:])
    fs = train_sets[0]
    mv = measured_class_values(fs)
    naive = np.array([fs.labels[fs.classes == c].mean() for c in range(fs.n_classes)])
    assert np.allclose(mv, naive) and not np.allclose(mv, fs.class_values)


def _err(capsys: pytest.CaptureFixture[str]) -> str:
    return capsys.readouterr().err


def test_bad_inputs_stop_with_one_clear_line(gr2_files: list[Path], m2_file: Path, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    out = str(tmp_path / "o")
    good = str(gr2_files[0])
    # a missing file
    assert main(["validate", "--train", str(tmp_path / "nope.npz"), "--test", good, "--out", out]) == 2
    assert "nope.npz: no such dataset file" in _err(capsys)
    # a corrupt (truncated) file
    broken = tmp_path / "broken.npz"
    broken.write_bytes(gr2_files[1].read_bytes()[:5000])
    assert main(["validate", "--train", good, "--test", str(broken), "--out", out]) == 2
    assert "broken.npz" in _err(capsys)
    # an altered file: the checksum fails
    altered = tmp_path / "altered.npz"
    data = bytearray(gr2_files[1].read_bytes())
    data[len(data) // 2] ^= 0xFF
    altered.write_bytes(bytes(data))
    assert main(["validate", "--train", good, "--test", str(altered), "--out", out]) == 2
    assert "altered.npz" in _err(capsys)
    # another rig: the GR2's two TacTips against the M2's TacThumb, degrees against mm
    assert main(["validate", "--train", good, "--test", str(m2_file), "--out", out]) == 2
    err = _err(capsys)
    assert "cannot be validated with" in err and "hand 'm2' vs 'gr2'" in err and "label units 'mm' vs 'deg'" in err
    # more training-set counts than files
    assert main(["validate", "--train", good, "--test", str(gr2_files[3]), "--out", out,
                 "--compare", "--sets", "1,5"]) == 2
    assert "only 1 training file(s)" in _err(capsys)
    assert main(["validate", "--train", good, "--test", good, "--out", out, "--iterations", "0"]) == 2
    assert "--iterations must be at least 1" in _err(capsys)
    with pytest.raises(SystemExit):
        main(["validate", "--train", good, "--test", good, "--out", out, "--method", "nonsense"])
    assert not (tmp_path / "o" / "results.json").exists()


def test_other_units_or_another_range_are_refused(gr2_files: list[Path], tmp_path: Path) -> None:
    ds = load_dataset(gr2_files[0])
    relabelled = tmp_path / "mm.npz"
    save_dataset(replace(ds, units="mm"), relabelled)
    with pytest.raises(ValidationInputError, match="label units 'mm' vs 'deg'"):
        load_inputs([gr2_files[0]], [relabelled])
    # the 25 mm cylinder has another orientation range: other class values
    other = write_sets(config_with(load_twin_config(REPO / "deploy/rigs/gr2/twin.toml"), object_mm=25.0), 1,
                       tmp_path / "25", PLAN)[0]
    with pytest.raises(ValidationInputError, match="class values"):
        check_compatible([ds], [load_dataset(other)], [gr2_files[0]], [other])


def test_export_mat_round_trips_through_scipy(gr2_files: list[Path], tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "mat"
    assert main(["export", "--mat", str(gr2_files[0]), str(gr2_files[1]), "--out", str(out)]) == 0
    written = capsys.readouterr().out.split()
    assert [Path(p).name for p in written] == ["set_01.mat", "set_02.mat"]
    ds = load_dataset(gr2_files[0])
    m = scipy.io.loadmat(out / f"{gr2_files[0].stem}.mat")
    for name in ("pins", "reference", "deflections", "true_pose"):
        assert np.array_equal(m[name], getattr(ds, name)), name
    for name in ("labels", "class_values", "classes", "epochs"):
        assert np.array_equal(m[name].ravel(), getattr(ds, name)), name
    assert np.array_equal(m["seen"].astype(bool), ds.seen)
    assert [str(s[0]) for s in m["sensor_names"].ravel()] == ["left", "right"]
    header = json.loads(str(m["header_json"][0]))
    assert header["units"] == "deg" and header["true_pose_fields"] == list(ds.true_pose_fields)
    # a bad file among good ones: refused before anything is written
    bad_out = tmp_path / "none"
    assert main(["export", "--mat", str(gr2_files[0]), str(tmp_path / "missing.npz"), "--out", str(bad_out)]) == 2
    assert "missing.npz: no such dataset file" in capsys.readouterr().err
    assert not bad_out.exists()
