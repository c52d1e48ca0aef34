"""``seed000-tracking``: seed 000 Figs. 9-11, offline vs online tracking, three cylinders.

For each of the 20, 25 and 30 mm cylinders on the M2 with its TacThumb (twin configs
``deploy/rigs/m2/twin{-20mm,,-30mm}.toml``; the hub config is the same for all, the classes being
0.5 mm rolling steps whatever the diameter): one twin session collects the training and test
sets over Zenoh (a new grasp per set), then the hand follows seed 000's stepped trajectory
online ``runs`` times per pipeline ("paper", "improved"), by default from one grasp per cylinder
(``online_grasp``). After the session: passive validation (Monte Carlo on the test set) and the
papers' offline tracking on the test set (Fig. 9). Figures: per cylinder, target vs offline and
online actual (Figs. 9-10), and the three cylinders' online runs together (Fig. 11).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inhand.experiments.end_to_end import filter_configs, models_for, start_class
from inhand.experiments.paper_values import M2_TRACKING, SEED000, with_source
from inhand.experiments.rig import RIGS, hub_config
from inhand.experiments.runner import Experiment, PlanBase, fmt, ideal_error, pm, run_entry, table
from inhand.hub.dataset import load_feature_sets
from inhand.hub.gripper.hand import get_hand
from inhand.hub.manipulation.loop import ManipulationRun
from inhand.hub.manipulation.online import make_targets
from inhand.hub.manipulation.plots import plot_trajectories
from inhand.hub.perception.validate import monte_carlo
from inhand.hub.tasks import steer_offline

NAME = "seed000-tracking"
HELP = "seed 000 Figs. 9-11: offline vs online tracking, M2, 20/25/30 mm cylinders"
DEFAULT_RUNS = 1  # seed 000 shows one online run per cylinder

TWINS = {20.0: RIGS / "m2" / "twin-20mm.toml", 25.0: RIGS / "m2" / "twin.toml", 30.0: RIGS / "m2" / "twin-30mm.toml"}


@dataclass(frozen=True)
class Plan(PlanBase):
    cylinders: tuple[float, ...] = (20.0, 25.0, 30.0)
    train_sets: int = 2  # the improved model calibrates on held-out sets (as the demo)
    test_sets: int = 1
    frames: int | None = None  # None: the hub config's 15 (seed 000)
    hold: int | None = None  # None: the config's 8 moves per level of the stepped trajectory
    runs: int = DEFAULT_RUNS
    iterations: int = 1000


def plan(quick: bool, runs: int | None) -> Plan:
    if quick:
        return Plan(frames=5, hold=4, iterations=200, runs=runs or DEFAULT_RUNS)
    return Plan(runs=runs or DEFAULT_RUNS)


def settled_error(run: ManipulationRun, after: int = 2) -> float:
    """Mean |target - actual| over the moves whose target has not changed for ``after`` moves.

    A 5 mm step is 10 classes; with a per-move bound (``manipulate.max_step``) below that, a new
    level takes more than one move to reach. The papers' "0 mm deviation" (Fig. 9) reads the
    levels once reached; this is that reading. The mean error counts the transitions too.
    """
    t = np.asarray(run.targets)
    keep = np.ones(t.size, bool)
    for k in range(1, after + 1):
        keep[k:] &= t[k:] == t[:-k]
    keep[:after] = False
    return float(np.mean(run.errors[keep])) if keep.any() else float("nan")


def run(ex: Experiment, p: Plan) -> None:
    ex.title = "seed 000, Figs. 9-11: offline and online tracking of three cylinders (M2, TacThumb)"
    ex.intro = ("Per cylinder: training and test sets collected over Zenoh (a new grasp per set), the "
                "papers' offline tracking on the test set (Fig. 9) and the hand following the stepped "
                "trajectory online (Figs. 10-11), with the papers' pipeline and the improved one; "
                f"{p.grasp_text('cylinder')}.")
    onlines: dict[float, dict[str, list[ManipulationRun]]] = {}
    rows = []
    for d in p.cylinders:
        name = f"cylinder-{d:g}mm"
        cfg = hub_config(RIGS / "m2" / "hub.toml", frames=p.frames, moves=p.hold, object_name=name, diameter_mm=d,
                         direction=p.direction)
        out = ex.out / f"m2-{d:g}mm"
        ex.say(f"{name}: {p.train_sets} training + {p.test_sets} test set(s) over Zenoh, then "
               f"{p.runs} online run(s) per method")
        online: dict[str, list[ManipulationRun]] = {m: [] for m in p.methods}
        onlines[d] = online
        with ex.session(cfg, TWINS[d], out / "logs") as rs:
            with ex.timed("collect_s"):
                train_files = rs.collect(out / "train", p.train_sets, f"{name} train")
                test_files = rs.collect(out / "test", p.test_sets, f"{name} test")
            train, _ = load_feature_sets(train_files)
            models = models_for(train)
            filters = filter_configs(cfg, train)
            targets = make_targets(cfg)
            with ex.timed("online_s"):
                for r in range(p.runs):
                    for i, m in enumerate(p.methods):
                        online[m].append(rs.online(models[m], filters[m], targets, train.class_values,
                                                   start_class(cfg, train.n_classes), f"{name} {m} run {r + 1}",
                                                   regrasp=p.regrasp(r == 0 and i == 0)))
                        ex.say(f"{name} {m} run {r + 1}: online {online[m][-1].summary()['mean_error']:.2f} mm")
        test, _ = load_feature_sets(test_files)
        offline: dict[str, ManipulationRun] = {}
        with ex.timed("validate_s"):
            for m in p.methods:
                passive = monte_carlo(models[m], test, iterations=p.iterations, seed=1, regions=get_hand("m2").regions)
                offline[m] = steer_offline(models[m], test, targets, test.class_values, filters[m],
                                           start=start_class(cfg, test.n_classes), seed=2)
                paper = with_source(M2_TRACKING.get(d), SEED000) if m == "paper" else {}
                row = run_entry(hand="m2", obj=name, method=m, training_sets=p.train_sets, units="mm",
                                passive=passive, online=online[m], paper=paper, diameter_mm=d,
                                test_sets=p.test_sets, frames_per_class=cfg.collect.frames_per_class,
                                active_ideal_error=ideal_error(targets, test.class_values,
                                                               start_class(cfg, test.n_classes),
                                                               cfg.manipulate.max_step),
                                offline_mean_error=offline[m].summary()["mean_error"],
                                offline_settled_error=settled_error(offline[m]),
                                active_settled_error=float(np.mean([settled_error(x) for x in online[m]]))
                                if online[m] else None)
                ex.runs.append(row)
                rows.append(row)
        series = {f"offline {m}": offline[m] for m in p.methods}
        series.update({f"online {m}": online[m][0] for m in p.methods if online[m]})
        fig = plot_trajectories(series, out / "tracking.png", units="mm",
                                title=f"M2, {d:g} mm cylinder: offline (test set) and online (twin) tracking")
        ex.figure(f"tracking_{d:g}mm", fig)
    fig11 = plot_trajectories({f"{d:g} mm": onlines[d]["paper"][0] for d in p.cylinders if onlines[d].get("paper")},
                              ex.out / "fig11_online_cylinders.png", units="mm",
                              title="Online tracking of three cylinders, papers' pipeline (seed 000 Fig. 11)")
    ex.figure("fig11", fig11)
    ex.sections += [
        "## Tracking errors (mm)", "",
        "*passive*: Monte Carlo on the test set (5-20 mm region in brackets, the paper's ~0.1 mm); "
        "*offline*: the papers' virtual environment on the test set (Fig. 9, paper: 0 mm); *online*: "
        "mean |target - true| on the twin (Figs. 10-11, paper: typically < 1 mm, ~1 mm for all cylinders), "
        "mean ± spread over runs.", "",
        table(["cylinder", "method", "passive (5-20 mm)", "offline", "offline settled", "online",
               "online settled", "first 30", "last 30", "ideal", "runs"],
              [[r["object"], r["method"],
                f"{fmt(r['passive_mean_error'])} ({fmt(r['passive_regions'].get('5-20 mm'))})",
                fmt(r["offline_mean_error"]), fmt(r["offline_settled_error"]), pm(r, "active_mean_error", 2),
                fmt(r["active_settled_error"]), pm(r, "active_first30_error", 2),
                pm(r, "active_last30_error", 2), fmt(r["active_ideal_error"]), str(r.get("n_runs", 0))] for r in rows]),
        "", "*settled*: only the moves whose target has not changed for two moves (the levels once reached, "
        "as the papers read their Figs. 9-11). *ideal*: "
        "the error of a hand that always knows the true class (the same controller: its lag and the "
        "quantisation to 0.5 mm classes); no perception can do better on this trajectory.",
        "", "## Figures", "",
        *[f"![{d:g} mm]({ex.figures[f'tracking_{d:g}mm']})\n" for d in p.cylinders
          if f"tracking_{d:g}mm" in ex.figures],
        f"![Fig. 11]({ex.figures['fig11']})", "",
    ]
