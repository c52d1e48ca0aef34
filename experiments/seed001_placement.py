"""``seed001-placement``: seed 001 Table III, and training over several placements (beyond it).

GR2 with the 20 mm cylinder. The object's placement along the axis from the palm is the twin's
``[object] placement_mm`` (negative: towards the palm); a twin config per placement is written
to ``OUT/twin/``. Each test placement is Table III's plus the plan's ``online_placement_mm``
(the offset of the papers' online runs from their training, docs/twin-calibration.md), from
where the 0 mm training grasps sat on average, each test grasp within the plan's
``online_placement_sigma_mm`` of it. Two training regimes, the same number of training sets each:

- **placement 0** (the paper): every set collected at 0 mm;
- **pooled** (what seed 001 Sec. V proposes): the sets spread over several placements
  (e.g. -3, 0, +3 mm) and pooled into one model.

Pass 1 collects the training sets (one twin session per training placement); pass 2 runs, at
each test placement, one test set (passive error there) and ``runs`` online runs per regime and
pipeline along the sinusoid (by default all from one grasp per placement, ``online_grasp``).
Table III: mean ± spread over runs per placement, both regimes side by side.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from inhand.experiments.end_to_end import (
    GR2_ONLINE_PLACEMENT_MM,
    GR2_ONLINE_PLACEMENT_SIGMA_MM,
    filter_configs,
    models_for,
    start_class,
)
from inhand.experiments.figures import plot_errors_by, plot_mean_trajectories
from inhand.experiments.paper_values import GR2_TABLE_III, TABLE_III_SOURCE, with_source
from inhand.experiments.placement_curve import fit_v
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
from inhand.hub.manipulation.loop import ManipulationRun
from inhand.hub.manipulation.online import make_targets
from inhand.hub.perception.validate import monte_carlo
from inhand.twin.rig import write_twin_config

NAME = "seed001-placement"
DEFAULT_RUNS = 5  # seed 001: "the experiment is run 5 times at each initial placement"
REGIMES = ("placement 0", "pooled")


@dataclass(frozen=True)
class Plan(PlanBase):
    placements: tuple[float, ...] = (-3.0, -1.5, 0.0, 1.5, 3.0)
    training_sets: int = 10  # per regime
    pooled_from: tuple[float, ...] = (-3.0, 0.0, 3.0)
    test_sets: int = 1  # per test placement
    frames: int | None = None
    moves: int | None = None
    run_moves: int | None = None  # only the first N targets of the sinusoid, at its pace
    runs: int = DEFAULT_RUNS
    iterations: int = 1000
    # Table III's placements are the paper's, whose "0 mm" online runs erred like its other online
    # runs (5.7 deg): each test placement's twin session holds the object this much further on
    online_placement_mm: float = GR2_ONLINE_PLACEMENT_MM
    # each test session's grasps within this rms of it (inhand.experiments.end_to_end.GR2_ONLINE_PLACEMENT_SIGMA_MM)
    online_placement_sigma_mm: float | None = GR2_ONLINE_PLACEMENT_SIGMA_MM

    def pooled_counts(self) -> dict[float, int]:
        """Sets per training placement of the pooled regime: ``training_sets`` split as evenly
        as possible, the remainder to placement 0 (the one both regimes share)."""
        k = len(self.pooled_from)
        base, extra = divmod(self.training_sets, k)
        counts = {pl: base for pl in self.pooled_from}
        first = 0.0 if 0.0 in counts else self.pooled_from[0]
        counts[first] += extra
        return counts


def plan(quick: bool, runs: int | None) -> Plan:
    if quick:
        return Plan(placements=(-3.0, 0.0, 3.0), training_sets=3, frames=3, run_moves=60, iterations=200,
                    runs=runs or 1, methods=("paper",))
    return Plan(runs=runs or DEFAULT_RUNS)


def _twin(ex: Experiment, placement: float, seed: int, role: str, at_mm: float = 0.0,
          sigma_mm: float | None = None) -> Path:
    """Session twin config: the object ``placement`` mm from ``at_mm``, grasps within ``sigma_mm``."""
    return write_twin_config(RIGS / "gr2" / "twin.toml", ex.out / "twin" / f"twin-{role}{placement:+g}mm.toml",
                             placement_mm=at_mm + placement, seed=seed, placement_sigma_mm=sigma_mm)


def run(ex: Experiment, p: Plan) -> None:
    ex.title = "seed 001, Table III: placement offset, and training over several placements (GR2)"
    pooled = p.pooled_counts()
    ex.intro = (f"20 mm cylinder. *placement 0*: {p.training_sets} training sets at 0 mm (the paper); *pooled*: "
                f"the same number spread over {', '.join(f'{k:+g} mm ({v})' for k, v in pooled.items())}. "
                f"{p.runs} online run(s) per placement, regime and pipeline, {p.grasp_text('placement')}. Degrees. "
                f"Each placement is Table III's, from where the 0 mm training grasps sat on average; its twin "
                f"session holds the object {p.online_placement_mm:+g} mm further on (where the paper's online runs "
                "sat relative to its training, docs/twin-calibration.md), each grasp within "
                + ("the training grasps' scatter" if p.online_placement_sigma_mm is None
                   else f"{p.online_placement_sigma_mm:g} mm rms") + " of it.")
    cfg = hub_config(RIGS / "gr2" / "hub.toml", frames=p.frames, moves=p.moves, direction=p.direction)
    need = {pl: max(pooled.get(pl, 0), p.training_sets if pl == 0.0 else 0) for pl in {0.0, *pooled}}
    files: dict[float, list] = {}
    # Each twin session gets its own seed: no two sessions draw the same grasp placements.
    seeds = iter(range(100, 1000))
    # every session's twin config written first: a placement the twin refuses fails at once
    train_twins = {pl: _twin(ex, pl, next(seeds), "train") for pl in sorted(need)}
    test_seeds = {pl: next(seeds) for pl in p.placements}
    for pl in p.placements:  # rewritten below, from where the training grasps sat
        _twin(ex, pl + p.online_placement_mm, test_seeds[pl], "test", sigma_mm=p.online_placement_sigma_mm)
    for pl in sorted(need):
        ex.say(f"training at {pl:+g} mm: {need[pl]} set(s) over Zenoh")
        out = ex.out / f"train{pl:+g}mm"
        with ex.session(cfg, train_twins[pl], out / "logs") as rs, ex.timed("collect_s"):
            files[pl] = rs.collect(out / "sets", need[pl], f"train {pl:+g} mm")
    regimes = {"placement 0": files[0.0][:p.training_sets],
               "pooled": [f for pl, n in pooled.items() for f in files[pl][:n]]}
    fitted = {}
    trained_at = {}
    for reg, fl in regimes.items():
        train, datasets = load_feature_sets(fl)
        fitted[reg] = (train, models_for(train), filter_configs(cfg, train))
        trained_at[reg] = training_placement_mm(datasets)
    # Table III's placements are "relative to the training data": the 0 mm training grasps' mean
    at = trained_at["placement 0"]
    test_twins = {pl: _twin(ex, pl + p.online_placement_mm, test_seeds[pl], "test", at_mm=at or 0.0,
                            sigma_mm=p.online_placement_sigma_mm) for pl in p.placements}
    targets = make_targets(cfg)[:p.run_moves]
    runs_by: dict[tuple[float, str, str], list[ManipulationRun]] = {}
    rows = []
    for pl in p.placements:
        out = ex.out / f"test{pl:+g}mm"
        ex.say(f"placement {pl:+g} mm: {p.test_sets} test set(s), then {p.runs} run(s) per regime and method")
        with ex.session(cfg, test_twins[pl], out / "logs") as rs:
            with ex.timed("collect_s"):
                test_files = rs.collect(out / "test", p.test_sets, f"test {pl:+g} mm")
            with ex.timed("online_s"):
                for r in range(p.runs):
                    for j, reg in enumerate(REGIMES):
                        train, models, filters = fitted[reg]
                        for i, m in enumerate(p.methods):
                            # one condition per placement: its regimes and pipelines share the grasp
                            run_ = rs.online(models[m], filters[m], targets, train.class_values,
                                             start_class(cfg, train.n_classes), f"{pl:+g} mm {reg} {m} run {r + 1}",
                                             regrasp=p.regrasp(r == 0 and j == 0 and i == 0))
                            runs_by.setdefault((pl, reg, m), []).append(run_)
                            ex.say(f"placement {pl:+g} mm, {reg}, {m}, run {r + 1}: "
                                   f"{run_.summary()['mean_error']:.2f} deg")
        test, _ = load_feature_sets(test_files)
        with ex.timed("validate_s"):
            for reg in REGIMES:
                train, models, _f = fitted[reg]
                for m in p.methods:
                    passive = monte_carlo(models[m], test, iterations=p.iterations, seed=1)
                    paper = (with_source(GR2_TABLE_III.get(pl), TABLE_III_SOURCE)
                             if m == "paper" and reg == "placement 0" else {})
                    row = run_entry(hand="gr2", obj=cfg.object.name, method=m, training_sets=p.training_sets,
                                    units="deg", passive=passive, online=runs_by.get((pl, reg, m), []),
                                    paper=paper, placement_mm=pl, training=reg,
                                    online_placement_mm=pl + p.online_placement_mm,
                                    online_placement_sigma_mm=p.online_placement_sigma_mm,
                                    training_placements_mm=[0.0] if reg == "placement 0" else sorted(pooled),
                                    training_placement_mm=trained_at[reg],
                                    condition={"placement_mm": pl, "training": reg},
                                    frames_per_class=cfg.collect.frames_per_class, test_sets=p.test_sets,
                                    active_ideal_error=ideal_error(targets, test.class_values,
                                                                   start_class(cfg, test.n_classes),
                                                                   cfg.manipulate.max_step))
                    row["grasp_offset_mm"] = grasp_offset_mm(row)
                    ex.runs.append(row)
                    rows.append(row)
    _report(ex, p, rows, runs_by)


def _report(ex: Experiment, p: Plan, rows: list[dict], runs_by: dict) -> None:
    series = {}
    for reg in REGIMES:
        for m in p.methods:
            sel = [next((r for r in rows if r["placement_mm"] == pl and r["training"] == reg and r["method"] == m),
                        None) for pl in p.placements]
            if all(s is not None and s["active_mean_error"] is not None for s in sel):
                series[f"{reg}, {m}"] = ([s["active_mean_error"] for s in sel],  # type: ignore[index]
                                         [s["active_mean_error_spread"] for s in sel])  # type: ignore[index]
    paper_pl = [pl for pl in p.placements if pl in GR2_TABLE_III]
    if paper_pl and len(paper_pl) == len(p.placements):
        series["paper (Table III)"] = ([GR2_TABLE_III[pl]["active_mean_error"] for pl in paper_pl],
                                       [GR2_TABLE_III[pl]["active_mean_error_spread"] for pl in paper_pl])
    fig = plot_errors_by(p.placements, series, ex.out / "table3_placement.png", units="deg",
                         xlabel="placement along the axis from the palm (mm)",
                         title="GR2 20 mm: online error vs placement (seed 001 Table III)")
    trajs = plot_mean_trajectories(
        {f"{pl:+g} mm, {reg}, paper": runs_by[(pl, reg, "paper")] for pl in (0.0, 3.0) for reg in REGIMES
         if (pl, reg, "paper") in runs_by},
        ex.out / "fig11_placement.png", units="deg",
        title="GR2 20 mm at 0 and +3 mm placement, papers' pipeline (seed 001 Fig. 11)")
    f1, f2 = ex.figure("table3", fig), ex.figure("fig11", trajs)
    fits = _v_fits(p.placements, series)
    ex.extra["placement_fit"] = {name: f.as_dict() for name, f in fits.items()}
    ex.sections += [
        "## Table III: online error by placement", "",
        table(["placement", "training", "method", "online", "first 30", "last 30", "passive there", "paper"],
              [[f"{r['placement_mm']:+g} mm", r["training"], r["method"], pm(r, "active_mean_error"),
                pm(r, "active_first30_error"), pm(r, "active_last30_error"), fmt(r["passive_mean_error"]),
                paper_pm(r, "active_mean_error")] for r in rows]),
        "", "*passive there*: Monte Carlo on a test set collected at that placement.", "",
        "*ideal* (the error of a hand that always knows the true class, with the same controller: "
        "its lag where the target moves faster than 5 classes per move, and the quantisation to classes): "
        + ", ".join(sorted({f"{r['object']} {fmt(r['active_ideal_error'])}" for r in rows})) + ".",
        f"![Table III]({f1})", "", f"![Fig. 11]({f2})", "",
    ]
    if fits:
        ex.sections += [
            "### Where each curve is lowest", "",
            "A V fitted to each row of online errors, `e = floor + slope * |placement - at|` "
            "(least squares, floor and slope >= 0; `experiments/placement_curve.py`): *at* is the "
            "placement at which the online object sat closest to where it was trained, *floor* the "
            "error left there, the part that does not come from the placement; a large rms residual "
            "says the curve is no V, *flat* that no placement is best.", "",
            table(["curve", "at", "floor", "slope", "rms residual"],
                  [[name, "- (flat)" if f.at_mm is None else f"{f.at_mm:+.2f} mm", fmt(f.floor),
                    f"{fmt(f.slope)}/mm", fmt(f.rms_residual)]
                   for name, f in fits.items()]),
            "",
        ]


def _v_fits(placements: tuple[float, ...], series: dict) -> dict:
    """``{curve name: VFit}`` for every curve measured at 3 or more placements."""
    if len(set(placements)) < 3:
        return {}
    return {name: fit_v(list(placements), list(means)) for name, (means, _) in series.items()}
