"""The experiments: one tiny plan end to end on the twin (separate twin and edge processes, real
Zenoh on loopback, the real gripper driver on the emulated bus), the identification loop on
twin-synthesised sets, and the runner's files and refusals."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from inhand.common.errors import ConfigError, UsageError
from inhand.experiments import EXPERIMENTS
from inhand.experiments.cli import plan_for, run_experiment
from inhand.experiments.end_to_end import GR2_ONLINE_PLACEMENT_MM, GR2_ONLINE_PLACEMENT_SIGMA_MM
from inhand.experiments.identification import fit_joint, identify_manipulate
from inhand.experiments.rig import ExperimentError
from inhand.experiments.runner import ideal_error
from inhand.experiments.seed000_tracking import TWINS, Plan
from inhand.hub.cli import main as hub_main
from inhand.hub.manipulation.loop import FilterConfig, TestSetEnvironment
from inhand.hub.manipulation.trajectories import stepped
from inhand.hub.perception.features import FeatureSet
from inhand.twin.config import load_twin_config
from inhand.twin.rig import TwinRigError, write_twin_config
from inhand.twin.synth import SynthPlan, config_with, synth_sets

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast


REQUIRED = ("hand", "object", "method", "training_sets", "units", "passive_mean_error", "active_mean_error",
            "active_first30_error", "active_last30_error", "paper")


@pytest.mark.slow
@pytest.mark.timeout(150)
def test_seed000_tiny_plan_end_to_end_on_the_twin(tmp_path: Path) -> None:
    """One cylinder, one training and one test set of 2 frames per class, a 14-move stepped
    trajectory, one online run per pipeline: results.json, report.md and figures written."""
    plan = Plan(cylinders=(25.0,), train_sets=1, test_sets=1, frames=2, hold=2, runs=1, iterations=50)
    out = tmp_path / "exp"
    ex = run_experiment("seed000-tracking", out, plan=plan)
    res = json.loads((out / "results.json").read_text())
    assert res["schema"] == "inhand.results/1" and res["experiment"] == "seed000-tracking"
    assert res["interrupted"] is False
    assert [r["method"] for r in res["runs"]] == ["paper", "improved"]
    for r in res["runs"]:
        for key in REQUIRED:
            assert key in r, key
        assert (r["hand"], r["object"], r["units"], r["training_sets"]) == ("m2", "cylinder-25mm", "mm", 1)
        for key in ("passive_mean_error", "active_mean_error", "active_first30_error", "active_last30_error",
                    "offline_mean_error", "active_estimate_error"):
            assert isinstance(r[key], float) and math.isfinite(r[key]) and 0.0 <= r[key] < 20.0, (key, r[key])
        assert r["n_runs"] == 1 and r["moves"] == 14 and len(r["online_runs"]) == 1
    # the paper's values are given with the papers' pipeline only, with their source
    assert res["runs"][0]["paper"]["active_mean_error"] == 1.0 and "source" in res["runs"][0]["paper"]
    assert res["runs"][1]["paper"] == {}
    report = (out / "report.md").read_text()
    assert "| cylinder-25mm | paper |" in report
    for rel in res["figures"].values():
        assert (out / rel).stat().st_size > 1000
    assert (out / "m2-25mm" / "train" / "set_01.npz").exists()
    assert ex.timings["collect_s"] > 0 and ex.timings["online_s"] > 0


def _m2_sets(diameter: float, seed: int) -> tuple[FeatureSet, FeatureSet]:
    cfg = config_with(load_twin_config(TWINS[diameter]), seed=seed)
    train, test = synth_sets(cfg, 2, SynthPlan(frames_per_class=3))
    return train.feature_set(0), test.feature_set(1)


@pytest.mark.timeout(120)
def test_identification_loop_names_the_cylinder_and_tracks_it() -> None:
    """Twin-synthesised sets of the 20 and 30 mm cylinders (real renderer, detector, tracker):
    the joint filter, driven through the papers' virtual environment on each cylinder's test
    set, identifies the cylinder and follows the stepped trajectory."""
    sets = {d: _m2_sets(d, seed) for d, seed in ((20.0, 11), (30.0, 12))}
    trains = [sets[d][0] for d in sorted(sets)]
    model = fit_joint("paper", trains)
    values = trains[0].class_values
    targets = stepped(values[0], values[-1], step=5.0, hold=4)
    for truth, d in enumerate(sorted(sets)):
        env = TestSetEnvironment(sets[d][1], start=0, seed=3)
        res = identify_manipulate(env, model, 2, targets, values, FilterConfig(max_step=5), units="mm")
        assert res.object_probs.shape == (targets.size, 2)
        np.testing.assert_allclose(res.object_probs.sum(axis=1), 1.0)
        assert int(res.identified[-1]) == truth, res.object_probs[-1]
        assert res.object_probs[-1, truth] > 0.95
        settled = res.location.errors[np.r_[False, False, targets[2:] == targets[:-2]]]
        assert settled.mean() < 1.0, settled.mean()


def test_twin_config_per_placement_and_seed(tmp_path: Path) -> None:
    base = TWINS[25.0]
    out = write_twin_config(base, tmp_path / "t.toml", placement_mm=-1.5, seed=42)
    cfg = load_twin_config(out)
    assert (cfg.object.placement_mm, cfg.seed, cfg.object.diameter_mm) == (-1.5, 42, 25.0)
    assert load_twin_config(base).object == type(cfg.object)(diameter_mm=25.0, placement_mm=0.0)
    bare = tmp_path / "bare.toml"
    bare.write_text('[rig]\nname = "m2"\nhand = "m2"\n')
    with pytest.raises(TwinRigError, match="placement_mm"):
        write_twin_config(bare, tmp_path / "x.toml", placement_mm=1.0)


def test_the_larger_cylinders_run_online_at_the_same_fraction_of_their_radius(tmp_path: Path) -> None:
    from inhand.experiments.end_to_end import (
        GR2_ONLINE_REFERENCE_MM,
        gr2_online_placement_mm,
        online_twin,
    )
    from inhand.experiments.seed001_training_sets import rig_files

    assert gr2_online_placement_mm(GR2_ONLINE_REFERENCE_MM) == GR2_ONLINE_PLACEMENT_MM
    for d in (20.0, 25.0, 30.0, 35.0):
        offset = gr2_online_placement_mm(d)
        assert offset / (d / 2) == pytest.approx(GR2_ONLINE_PLACEMENT_MM / (GR2_ONLINE_REFERENCE_MM / 2))
        assert gr2_online_placement_mm(d, 0.0) == 0.0  # --online-placement 0: every cylinder where trained
        # the twin accepts every cylinder's online session at its offset
        twin = load_twin_config(online_twin(rig_files(d)[1], tmp_path / f"{d:g}.toml", offset))
        assert (twin.object.diameter_mm, twin.object.placement_mm) == (d, pytest.approx(offset))
    with pytest.raises(ValueError, match="diameter"):
        gr2_online_placement_mm(0.0)


def test_cli_lists_the_experiments_and_refuses_a_foreign_out_folder(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        hub_main(["experiment", "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for name in EXPERIMENTS:
        assert name in text
    with pytest.raises(SystemExit):
        hub_main(["experiment", "no-such-thing"])
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    with pytest.raises(UsageError, match="holds no experiment results"):
        run_experiment("seed000-tracking", foreign, quick=True)
    assert (foreign / "notes.txt").read_text() == "keep me"


def test_ideal_error_is_the_lag_and_quantisation_of_a_hand_that_knows_where_it_is() -> None:
    values = np.arange(40) * 0.5  # the M2's classes, mm
    # start at class 0, target 10 mm = class 20, 5 classes per move: 7.5, 5, 2.5 mm off, then on target
    assert ideal_error(np.full(6, 10.0), values, 0, 5) == pytest.approx((7.5 + 5.0 + 2.5) / 6)
    # a target between two classes costs half a class however well the hand knows its place
    assert ideal_error(np.full(4, 9.75), values, 19, 5) == pytest.approx(0.25)
    assert ideal_error(np.full(4, 9.75), values, 19, 5) <= ideal_error(np.full(4, 9.75), values, 0, 5)


@pytest.mark.parametrize("name", sorted(EXPERIMENTS))
def test_every_experiment_has_a_full_and_a_quick_plan(name: str) -> None:
    """Each module loads, and --quick is a smaller plan than the full one (fewer online moves)."""
    import dataclasses
    import importlib

    module = importlib.import_module(EXPERIMENTS[name][0])
    full, quick = module.plan(False, None), module.plan(True, None)
    assert callable(module.run) and dataclasses.is_dataclass(full)
    assert quick != full and quick.runs <= full.runs
    assert module.plan(False, 7).runs == 7


def test_a_transient_failure_is_redone_a_bounded_number_of_times(tmp_path: Path) -> None:
    from types import SimpleNamespace

    from inhand.experiments.rig import ATTEMPTS, RIGS, RigSession, hub_config
    from inhand.hub.fusion import GatherError

    seen: list[str] = []
    rs = RigSession(hub_config(RIGS / "m2" / "hub.toml"), TWINS[25.0], tmp_path, on_retry=seen.append)
    waits: list[float] = []
    rs.ctx = SimpleNamespace(fusion=SimpleNamespace(wait_alive=waits.append))  # type: ignore[assignment]
    calls = iter([GatherError("thumb: 2 of 5 frames in 3 s", ["thumb"], {"thumb": 2}), "done"])

    def flaky() -> str:
        v = next(calls)
        if isinstance(v, Exception):
            raise v
        return v

    assert rs.attempt("run 1", flaky) == "done"
    assert rs.retries == 1 and len(seen) == 1 and "run 1" in seen[0] and len(waits) == 1

    def broken() -> str:
        raise GatherError("thumb: no frames", ["thumb"], {"thumb": 0})

    with pytest.raises(ExperimentError, match=f"failed {ATTEMPTS} times"):
        rs.attempt("run 2", broken)
    with pytest.raises(ValueError):  # anything else is not retried
        rs.attempt("run 3", lambda: int("x"))
    assert rs.retries == ATTEMPTS


def test_successive_online_runs_keep_the_grasp_and_a_retry_regrasps(tmp_path: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """``regrasp=False`` brings the held object back to the start class without releasing it
    (seed 001's successive runs); a hand holding nothing, or a run redone after a transient
    failure, grasps afresh first."""
    from types import SimpleNamespace

    from inhand.experiments import rig
    from inhand.hub.fusion import GatherError

    log: list[object] = []

    class Hand:
        grasped = False

        def state(self) -> SimpleNamespace:
            return SimpleNamespace(grasped=self.grasped)

        def release(self) -> None:
            log.append("release")
            self.grasped = False

        def grasp(self) -> None:
            log.append("grasp")
            self.grasped = True

        def move_to_class(self, c: int) -> None:
            log.append(("to", c))

    rs = rig.RigSession(rig.hub_config(rig.RIGS / "m2" / "hub.toml"), TWINS[25.0], tmp_path)
    world = SimpleNamespace(latest=lambda: SimpleNamespace(placement_mm=-1.3))  # the twin's truth
    rs.ctx = SimpleNamespace(gripper=Hand(), fusion=SimpleNamespace(wait_alive=lambda t: None),  # type: ignore[assignment]
                             truth=world, exact=None)
    outcomes = iter(["run", GatherError("thumb: no frames", ["thumb"], {"thumb": 0}), "run", "run", "run"])

    def fake_steer(*a: object, **k: object) -> tuple[SimpleNamespace, list[object]]:
        v = next(outcomes)
        if isinstance(v, Exception):
            raise v
        n = len(a[2])  # type: ignore[arg-type]
        return SimpleNamespace(targets=np.zeros(n), true=np.zeros(n), extras={}), []

    monkeypatch.setattr(rig, "steer", fake_steer)
    targets = np.zeros(3)

    def go(regrasp: bool) -> list[object]:
        log.clear()
        run = rs.online(None, None, targets, np.arange(4.0), 2, "run", regrasp=regrasp)  # type: ignore[arg-type]
        assert run.extras["placement_mm"] == -1.3  # where the grasp held the object, recorded
        return list(log)

    assert go(False) == ["release", "grasp", ("to", 2)]  # nothing held: a (new) grasp first
    # a transient failure: the first try keeps the grasp, the redo grasps afresh
    assert go(False) == [("to", 2), "release", "grasp", ("to", 2)]
    assert go(False) == [("to", 2)]  # held: back to the start, no release
    assert go(True) == ["release", "grasp", ("to", 2)]
    assert rs.retries == 1


def test_the_experiments_run_successive_online_runs_unless_told(tmp_path: Path) -> None:
    for name in EXPERIMENTS:
        p = plan_for(name)
        assert p.online_grasp == "successive"  # type: ignore[attr-defined]
        assert p.regrasp(True) and not p.regrasp(False)  # type: ignore[attr-defined]
        each = plan_for(name, True, None, None, "each")
        assert each.regrasp(True) and each.regrasp(False)  # type: ignore[attr-defined]
        assert "new grasp" in each.grasp_text() and "successive" in p.grasp_text()  # type: ignore[attr-defined]
    with pytest.raises(UsageError, match="online-grasp"):
        plan_for("seed000-tracking", True, None, None, "sometimes")


def test_the_seed001_experiments_run_online_at_the_calibrated_placement_unless_told(tmp_path: Path) -> None:
    for name in ("seed001-training-sets", "seed001-placement"):
        assert plan_for(name).online_placement_mm == GR2_ONLINE_PLACEMENT_MM  # type: ignore[attr-defined]
        assert plan_for(name, True, None, 0.0).online_placement_mm == 0.0  # type: ignore[attr-defined]
        assert plan_for(name).online_placement_sigma_mm == GR2_ONLINE_PLACEMENT_SIGMA_MM  # type: ignore[attr-defined]
        assert plan_for(name, True, None, None, None, 0.45).online_placement_sigma_mm == 0.45  # type: ignore[attr-defined]
        with pytest.raises(UsageError, match="online-sigma"):
            plan_for(name, True, None, None, None, -0.1)
    with pytest.raises(UsageError, match="no online placement"):
        plan_for("identify", True, None, None, None, 0.1)
    with pytest.raises(UsageError, match="no online placement"):
        run_experiment("seed000-tracking", tmp_path / "x", quick=True, online_placement_mm=1.0)
    assert not (tmp_path / "x").exists()  # refused before anything ran


@pytest.mark.parametrize("name", ["seed001-training-sets", "seed001-placement"])
def test_an_online_placement_the_twin_refuses_stops_the_experiment_before_collecting(name: str,
                                                                                   tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="placement_mm"):
        run_experiment(name, tmp_path / "x", quick=True, online_placement_mm=-20.0)
    assert not list((tmp_path / "x").rglob("*.npz"))  # nothing collected
    assert json.loads((tmp_path / "x" / "results.json").read_text())["runs"] == []


def test_each_online_run_records_where_its_grasp_held_the_object() -> None:
    """The rows carry each run's twin placement and the grasps' offset from the training sets'
    mean placement; sets without the twin's truth give None, not a made-up zero."""
    from types import SimpleNamespace

    from inhand.experiments.runner import grasp_offset_mm, online_summary, training_placement_mm
    from inhand.hub.manipulation.loop import ManipulationRun

    fields = ("pose", "grip_force", "placement_mm", "world_seq")
    sets = [SimpleNamespace(true_pose=np.column_stack([np.zeros(4), np.ones(4), np.full(4, v), np.arange(4)]),
                            true_pose_fields=fields) for v in (0.2, -0.4)]
    assert training_placement_mm(sets) == pytest.approx(-0.1)  # type: ignore[arg-type]
    assert training_placement_mm([SimpleNamespace(true_pose=None, true_pose_fields=())]) is None  # type: ignore[list-item]

    def run(placed: float | None) -> ManipulationRun:
        t = np.zeros(40)
        r = ManipulationRun(t, t + 1.0, t, t.astype(int), np.zeros((40, 2)), "deg")
        if placed is not None:
            r.extras["placement_mm"] = placed
        return r

    row = online_summary([run(-1.3), run(-1.3)])
    assert [r["placement_mm"] for r in row["online_runs"]] == [-1.3, -1.3]
    assert grasp_offset_mm({**row, "training_placement_mm": -0.1}) == pytest.approx(-1.2)
    assert grasp_offset_mm({**row, "training_placement_mm": None}) is None
    assert "placement_mm" not in online_summary([run(None)])["online_runs"][0]


def test_the_placement_report_fits_where_each_curve_is_lowest(tmp_path: Path) -> None:
    """seed001-placement's report: a V per curve (experiments/placement_curve.py), the
    paper's Table III among them, in report.md and results.json."""
    from inhand.experiments import seed001_placement as sp
    from inhand.experiments.placement_curve import fit_v
    from inhand.experiments.runner import Experiment

    p = sp.plan(False, 1)
    ex = Experiment(sp.NAME, tmp_path / "pl", quick=False, plan=p)
    ex.out.mkdir()
    rows = []
    for pl in p.placements:
        for reg in sp.REGIMES:
            for m in p.methods:
                e = 1.0 + 4.0 * abs(pl - 1.0) if (reg, m) == ("placement 0", "paper") else 0.5
                rows.append({"placement_mm": pl, "training": reg, "method": m, "object": "cylinder-20mm",
                             "active_mean_error": e, "active_mean_error_spread": 0.1, "n_runs": 1,
                             "active_first30_error": e, "active_last30_error": e,
                             "passive_mean_error": 0.2, "active_ideal_error": 0.44, "paper": None})
    sp._report(ex, p, rows, {})
    fits = ex.extra["placement_fit"]
    assert fits["placement 0, paper"]["at_mm"] == pytest.approx(1.0, abs=0.01)
    assert fits["placement 0, paper"]["floor"] == pytest.approx(1.0, abs=0.05)
    table3 = [sp.GR2_TABLE_III[pl]["active_mean_error"] for pl in p.placements]
    assert fits["paper (Table III)"] == fit_v(list(p.placements), table3).as_dict()
    assert fits["pooled, paper"]["at_mm"] is None  # the same error everywhere: flat
    path, _ = ex.write()
    assert "placement_fit" in json.loads(path.read_text())
    report = (tmp_path / "pl" / "report.md").read_text()
    assert "Where each curve is lowest" in report and "paper (Table III)" in report and "(flat)" in report
