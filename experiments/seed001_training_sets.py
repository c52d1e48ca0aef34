"""``seed001-training-sets``: seed 001 Figs. 9-10 and Table II on the GR2 with two TacTips.

20 mm cylinder: one twin session collects the largest number of training sets once (10, a new
grasp each) and the test sets; models trained on the first 1, 5 and 10 sets each follow seed
001's sinusoid ``runs`` times (5 by default, as the paper) per pipeline (Fig. 9), in a second
twin session with the object at the plan's ``online_placement_mm`` from where the training
grasps sat, each online grasp within ``online_placement_sigma_mm`` of it (a jig);
by default a condition's runs (both pipelines') start from one grasp, the paper's "five
successive runs" (``online_grasp``). Then the 25, 30 and 35 mm cylinders
(``deploy/rigs/gr2/hub-<d>mm.toml``: their Table I ranges; ``twin-<d>mm.toml``), 10 sets each,
the same runs (Fig. 10), their online offset the 20 mm one scaled with the radius
(:func:`inhand.experiments.end_to_end.gr2_online_placement_mm`; docs/twin-calibration.md). Table II: per
cylinder the error over the full trajectory, its first 30 and last 30 moves, mean ± spread
over runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from inhand.experiments.end_to_end import (
    GR2_ONLINE_PLACEMENT_MM,
    GR2_ONLINE_PLACEMENT_SIGMA_MM,
    filter_configs,
    gr2_online_placement_mm,
    models_for,
    online_twin,
    start_class,
)
from inhand.experiments.figures import plot_mean_trajectories
from inhand.experiments.paper_values import (
    GR2_TABLE_II,
    GR2_TRAINING_SETS,
    SEED001,
    TABLE_II_SOURCE,
    with_source,
)
from inhand.experiments.rig import RIGS, hub_config
from inhand.experiments.runner import (
    Experiment,
    PlanBase,
    fmt,
    grasp_offset_mm,
    ideal_error,
    paper_pm,
    pm,
    run_entry,
    table,
    training_placement_mm,
)
from inhand.hub.dataset import load_feature_sets
from inhand.hub.gripper.hand import get_hand
from inhand.hub.manipulation.loop import ManipulationRun
from inhand.hub.manipulation.online import make_targets
from inhand.hub.perception.validate import monte_carlo

NAME = "seed001-training-sets"
DEFAULT_RUNS = 5  # seed 001: "The experiment is performed 5 times for each cylinder"


def rig_files(d: float) -> tuple[Path, Path]:
    """(hub, twin) config of the GR2 with a ``d`` mm cylinder."""
    if d == 20.0:
        return RIGS / "gr2" / "hub.toml", RIGS / "gr2" / "twin.toml"
    return RIGS / "gr2" / f"hub-{d:g}mm.toml", RIGS / "gr2" / f"twin-{d:g}mm.toml"


@dataclass(frozen=True)
class Plan(PlanBase):
    training_sets: tuple[int, ...] = (1, 5, 10)  # 20 mm cylinder (Fig. 9)
    cylinders: tuple[float, ...] = (20.0, 25.0, 30.0, 35.0)  # with max(training_sets) (Fig. 10, Table II)
    test_sets: int = 5  # seed 001 Sec. IV-B: 10 training and 5 test sets
    frames: int | None = None  # None: the config's 10 (seed 001)
    moves: int | None = None  # None: the config's 200-move sinusoid
    # follow only its first N targets, at the paper's pace (a shorter sinusoid outruns the
    # per-move bound and then measures only the bound)
    run_moves: int | None = None
    runs: int = DEFAULT_RUNS
    iterations: int = 1000
    # the online runs' twin session holds the object this far from where the training grasps
    # sat, each grasp within this rms (inhand.experiments.end_to_end.GR2_ONLINE_PLACEMENT_SIGMA_MM)
    online_placement_mm: float = GR2_ONLINE_PLACEMENT_MM
    online_placement_sigma_mm: float | None = GR2_ONLINE_PLACEMENT_SIGMA_MM


def plan(quick: bool, runs: int | None) -> Plan:
    if quick:
        return Plan(training_sets=(1, 3), cylinders=(20.0, 35.0), test_sets=1, frames=3, run_moves=60,
                    iterations=200, runs=runs or 2)
    return Plan(runs=runs or DEFAULT_RUNS)


def _paper(d: float, n_sets: int, top: int) -> dict:
    vals: dict = {}
    if d == 20.0 and n_sets in GR2_TRAINING_SETS:
        vals.update(with_source(GR2_TRAINING_SETS[n_sets], SEED001))
    if n_sets == top == 10 and d in GR2_TABLE_II:
        # Table II's 20 mm row (3.9 deg; Table I: 0.4 deg passive) and the text's Figs. 9 and 7
        # (3.4 and 0.2 deg) differ; both are given.
        t2 = with_source(GR2_TABLE_II[d], TABLE_II_SOURCE)
        if vals:
            t2["active_mean_error_fig9"] = vals["active_mean_error"]
            t2["passive_mean_error_fig7"] = vals["passive_mean_error"]
            t2["source"] = f"{t2['source']}; {vals['source']}"
        vals = {**vals, **t2}
    return vals


def run(ex: Experiment, p: Plan) -> None:
    ex.title = "seed 001, Figs. 9-10 and Table II: training sets and cylinders (GR2, two TacTips)"
    top = max(p.training_sets)
    jig = ("the training grasps' scatter" if p.online_placement_sigma_mm is None
           else f"{p.online_placement_sigma_mm:g} mm rms")
    ex.intro = (f"Training sets collected over Zenoh, a new grasp each; {p.runs} online run(s) per condition "
                f"and pipeline, {p.grasp_text()}, along {f'the first {p.run_moves} moves of ' if p.run_moves else ''}"
                f"the {p.moves or 200}-move sinusoid. Errors in degrees, "
                "mean ± spread (standard deviation) over runs. The online runs are a second twin session "
                f"with the object {p.online_placement_mm:+g} mm (20 mm cylinder; "
                + ", ".join(f"{d:g} mm: {gr2_online_placement_mm(d, p.online_placement_mm):+.2g}"
                            for d in p.cylinders if d != 20.0)
                + ", the same fraction of the radius) along the palm axis from where the training "
                "grasps sat on average, each online grasp placed within "
                f"{jig} of it (the twin's calibration to the paper's online conditions, docs/twin-calibration.md).")
    runs_by: dict[tuple[float, int, str], list[ManipulationRun]] = {}
    rows: list[dict] = []
    for d in p.cylinders:
        hub_toml, twin_toml = rig_files(d)
        cfg = hub_config(hub_toml, frames=p.frames, moves=p.moves, direction=p.direction)
        name = cfg.object.name
        out = ex.out / f"gr2-{d:g}mm"
        conds = p.training_sets if d == 20.0 else (top,)
        ex.say(f"{name}: {top} training + {p.test_sets} test set(s) over Zenoh, then {p.runs} run(s) per "
               f"method for {', '.join(map(str, conds))} training set(s)")
        # written first: an online placement the twin refuses fails before anything is collected
        # the plan's offset is the 20 mm cylinder's; the others' scale with the radius
        offset = gr2_online_placement_mm(d, p.online_placement_mm)
        online_twin(twin_toml, out / "twin-online.toml", offset, placement_sigma_mm=p.online_placement_sigma_mm)
        with ex.session(cfg, twin_toml, out / "logs") as rs, ex.timed("collect_s"):
            train_files = rs.collect(out / "train", top, f"{name} train")
            test_files = rs.collect(out / "test", p.test_sets, f"{name} test")
        targets = make_targets(cfg)[:p.run_moves]
        fitted = {}
        trained_at = {}
        for n_sets in conds:
            train, datasets = load_feature_sets(train_files[:n_sets])
            fitted[n_sets] = (train, models_for(train), filter_configs(cfg, train))
            trained_at[n_sets] = training_placement_mm(datasets)
        # placed relative to all the training data (a condition's first n sets sit near it)
        online_toml = online_twin(twin_toml, out / "twin-online.toml", offset, reference_mm=trained_at[top],
                                  placement_sigma_mm=p.online_placement_sigma_mm)
        # the online runs are a second session on the hand, the object at the online placement
        with ex.session(cfg, online_toml, out / "logs" / "online") as rs, ex.timed("online_s"):
            for n_sets in conds:
                train, models, filters = fitted[n_sets]
                for r in range(p.runs):
                    for i, m in enumerate(p.methods):
                        key = (d, n_sets, m)
                        run_ = rs.online(models[m], filters[m], targets, train.class_values,
                                         start_class(cfg, train.n_classes),
                                         f"{name} {n_sets} set(s) {m} run {r + 1}",
                                         regrasp=p.regrasp(r == 0 and i == 0))
                        runs_by.setdefault(key, []).append(run_)
                        ex.say(f"{name} {n_sets} set(s) {m} run {r + 1}: {run_.summary()['mean_error']:.2f} deg")
        test, _ = load_feature_sets(test_files)
        with ex.timed("validate_s"):
            for n_sets in conds:
                train, models, _f = fitted[n_sets]
                for m in p.methods:
                    passive = monte_carlo(models[m], test, iterations=p.iterations, seed=1,
                                          regions=get_hand("gr2").regions if d == 20.0 else None)
                    row = run_entry(hand="gr2", obj=name, method=m, training_sets=n_sets, units="deg",
                                    passive=passive, online=runs_by.get((d, n_sets, m), []),
                                    paper=_paper(d, n_sets, top) if m == "paper" else {}, diameter_mm=d,
                                    test_sets=p.test_sets, frames_per_class=cfg.collect.frames_per_class,
                                    online_placement_mm=gr2_online_placement_mm(d, p.online_placement_mm),
                                    online_placement_sigma_mm=p.online_placement_sigma_mm,
                                    training_placement_mm=trained_at[n_sets],
                                    active_ideal_error=ideal_error(targets, test.class_values,
                                                                   start_class(cfg, test.n_classes),
                                                                   cfg.manipulate.max_step))
                    row["grasp_offset_mm"] = grasp_offset_mm(row)
                    ex.runs.append(row)
                    rows.append(row)
    _report(ex, p, rows, runs_by, top)


def _report(ex: Experiment, p: Plan, rows: list[dict], runs_by: dict, top: int) -> None:
    fig9 = plot_mean_trajectories(
        {f"20 mm, {n} training set(s), {m}": runs_by.get((20.0, n, m), []) for n in p.training_sets
         for m in p.methods if (20.0, n, m) in runs_by},
        ex.out / "fig9_training_sets.png", units="deg",
        title="GR2 20 mm cylinder: training sets (seed 001 Fig. 9); mean of runs, bars: spread")
    fig10 = plot_mean_trajectories(
        {f"{d:g} mm, {top} sets, {m}": runs_by.get((d, top, m), []) for d in p.cylinders for m in p.methods
         if (d, top, m) in runs_by},
        ex.out / "fig10_cylinders.png", units="deg",
        title=f"GR2, four cylinders, {top} training sets (seed 001 Fig. 10); mean of runs, bars: spread")
    f9, f10 = ex.figure("fig9", fig9), ex.figure("fig10", fig10)
    sets_rows = [r for r in rows if r["diameter_mm"] == 20.0]
    t2_rows = [r for r in rows if r["training_sets"] == top]
    ex.sections += [
        "## Training sets, 20 mm cylinder (Fig. 9)", "",
        table(["training sets", "method", "passive", "online (full)", "paper passive", "paper online",
               "grasp offset (mm)"],
              [[str(r["training_sets"]), r["method"], fmt(r["passive_mean_error"]), pm(r, "active_mean_error"),
                paper_pm(r, "passive_mean_error_fig7") or paper_pm(r, "passive_mean_error"),
                paper_pm(r, "active_mean_error_fig9") or paper_pm(r, "active_mean_error"),
                fmt(r.get("grasp_offset_mm"))] for r in sets_rows]),
        "", f"![Fig. 9]({f9})", "",
        f"## Table II: cylinders, {top} training sets", "",
        table(["cylinder", "method", "full range", "first 30", "last 30", "paper full", "paper first 30",
               "paper last 30", "passive", "paper passive (Table I)", "online offset (mm)", "grasp offset (mm)"],
              [[r["object"], r["method"], pm(r, "active_mean_error"), pm(r, "active_first30_error"),
                pm(r, "active_last30_error"), paper_pm(r, "active_mean_error"), paper_pm(r, "active_first30_error"),
                paper_pm(r, "active_last30_error"), fmt(r["passive_mean_error"]),
                paper_pm(r, "passive_mean_error"), fmt(r.get("online_placement_mm")),
                fmt(r.get("grasp_offset_mm"))] for r in t2_rows]),
        "", "The paper's column is its Table II (five runs each); with fewer training sets than ten "
        "(--quick) the paper has no matching row. *online offset*: where the online session held the "
        "object relative to the training placement (the twin's calibration, scaled with the radius); "
        "*grasp offset*: where the condition's grasp(s) actually held it relative to the training sets' "
        "mean placement (the twin's truth; each grasp adds its own error). The papers' error follows "
        "the grasp offset steeply (docs/twin-calibration.md, *Online*).", "",
        f"![Fig. 10]({f10})", "",
        "*ideal* (the error of a hand that always knows the true class, with the same controller: "
        "its lag where the target moves faster than 5 classes per move, and the quantisation to classes): "
        + ", ".join(sorted({f"{r['object']} {fmt(r['active_ideal_error'])}" for r in rows})) + ".",
    ]
