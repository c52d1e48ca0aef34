"""One end-to-end experiment on the twin: collect, validate, manipulate offline and online.

For one hand: the twin and the edge agents run as separate processes (:class:`TwinRig`); this
process is the hub: it grasps through the real gripper driver on the emulated bus, collects
training and test sets over Zenoh, validates the papers' method and the improved one by
Monte Carlo, runs the papers' virtual environment (offline manipulation on the test sets),
then, in a second twin session (the object at the plan's online placement), manipulates online
along the paper's trajectory with the papers' filter and then the improved one, both from one
grasp (paired, as the experiments' successive runs), measuring the error against the twin's
true pose.

The "paper" pipeline is exactly the seed papers' (histogram likelihood, MAP decision, shifted
prior with uniform fill, each move's log likelihood averaged over its frames and features). The
"improved" one uses the best calibrated method of :mod:`inhand.hub.perception.improved`, a continuous
estimate and a motion-noise prediction step learnt from the training runs' true landing
positions.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from inhand.common.session import StopFlag
from inhand.experiments.rig import attach_hub, calibrate_twin_hand
from inhand.experiments.runner import training_placement_mm
from inhand.hub.config import HubConfig, load_hub_config
from inhand.hub.dataset import load_feature_sets
from inhand.hub.gripper.hand import get_hand
from inhand.hub.manipulation.loop import (
    FilterConfig,
    ManipulationRun,
)
from inhand.hub.manipulation.online import make_targets, motion_kernel
from inhand.hub.manipulation.plots import plot_class_errors, plot_trajectories
from inhand.hub.perception.features import FeatureSet
from inhand.hub.perception.improved import LocationMethod, make_method
from inhand.hub.perception.validate import monte_carlo
from inhand.hub.recording.recorder import open_recording
from inhand.hub.tasks import collect_task, grasp, steer, steer_offline
from inhand.hub.transient import redo
from inhand.twin.config import load_twin_config
from inhand.twin.rig import TwinRig, write_twin_config

log = logging.getLogger(__name__)

IMPROVED_METHOD = "improved"


@dataclass(frozen=True)
class HandPlan:
    """What to run for one hand."""

    hand: str
    twin: str
    edges: tuple[str, ...]
    hub: str
    train_sets: int
    test_sets: int
    frames: int | None = None  # override frames per class (None: the config's)
    moves: int | None = None  # override trajectory length (sinusoid) / hold (stepped)
    run_moves: int | None = None  # follow only the first N targets (the trajectory's pace kept)
    iterations: int = 1000
    paper: dict[str, float] = field(default_factory=dict)
    # how the report quotes ``paper``: a str.format template over its keys
    paper_note: str = ""
    # Training sets step up and down in turn: manipulation rolls the object both ways, and the
    # rolling friction's shear differs with direction; trained one way only, both pipelines
    # misread the other (on the GR2 twin by 2.6-3.7 deg; see docs/manipulation.md). Both train on the
    # same sets.
    direction: Literal["up", "alternate"] = "alternate"
    # Where the online grasps sit relative to the training placement (mm along the twin's
    # placement axis); the online runs are a second session on the hand. See
    # GR2_ONLINE_PLACEMENT_MM.
    online_placement_mm: float = 0.0
    # How tightly each online grasp is placed (rms, mm; None: as the twin's training grasps);
    # see GR2_ONLINE_PLACEMENT_SIGMA_MM.
    online_placement_sigma_mm: float | None = None
    # Where the ground truth comes from: "world", the twin's exact pose; "camera", the truth
    # camera of ``truth_config`` (the twin renders its overhead camera, inhand-edge truth reads
    # the marker), scored against the exact pose.
    truth: Literal["world", "camera"] = "world"
    truth_config: str = ""


#: The GR2's online grasps sit this far (mm, + away from the palm) from where its training
#: grasps sat on average. Seed 001's online errors (3.4-5.7 deg with 10 training sets, +-0.2 deg
#: between five runs) are ten times its passive error (0.2 deg) on test sets collected like the
#: training sets, so its online runs differed from its training in a way that persisted over
#: the runs; its Table III shows that a placement offset along the palm axis gives exactly such
#: steady errors. This value is the twin's calibration to seed 001's online figures with the
#: papers' pipeline (docs/twin-calibration.md, *Online*: the online grasps placed within
#: GR2_ONLINE_PLACEMENT_SIGMA_MM of it), as the noise knobs are to its passive ones; 0 runs
#: online where the training was. It is the 20 mm cylinder's (the demo's, seed 001 Fig. 9);
#: :func:`gr2_online_placement_mm` scales it to others.
GR2_ONLINE_PLACEMENT_MM = -1.3

#: How closely (rms, mm) the GR2's online grasps are placed at their offset from where the
#: training grasps sat. Seed 001 placed its online object "relative to the training data"
#: (Table III; its palm axis "easier to control experimentally") and measured the 20 mm
#: cylinder with 10 sets three times: 3.4 (Fig. 9), 3.9 (Table II) and 5.7 deg (Table III, 0 mm),
#: 1.2 deg rms between them. On the twin's error curve near the online offset (7-15 deg/mm,
#: docs/twin-calibration.md) that allows 0.08-0.17 mm rms between sessions' offsets. Measured
#: from the training grasps' mean (as :func:`online_twin` is given it), only the online
#: placement moves that offset: ~0.1 mm (a jig), not the 0.45 mm of the twin's training grasps.
#: Derived from those three figures' spread, not fitted to their values.
GR2_ONLINE_PLACEMENT_SIGMA_MM = 0.1

#: The cylinder :data:`GR2_ONLINE_PLACEMENT_MM` was fitted on (seed 001 Fig. 9: 20 mm).
GR2_ONLINE_REFERENCE_MM = 20.0


def gr2_online_placement_mm(diameter_mm: float, at_reference_mm: float = GR2_ONLINE_PLACEMENT_MM) -> float:
    """The online offset (mm) for a ``diameter_mm`` cylinder: ``at_reference_mm`` (the 20 mm
    cylinder's) scaled with the radius, the same fraction of it for every cylinder (-0.13 r at
    -1.3 mm). Why the radius: in mm, the one offset fitted on the 20 mm cylinder leaves the 30
    and 35 mm ones 55-63 % easier than Table II, where scaled it puts all four within ±50 %
    of its full-range row; a choice made after seeing that, not a derivation, and one rule
    rather than four knobs (docs/twin-calibration.md, *Online*)."""
    if not diameter_mm > 0:
        raise ValueError(f"cylinder diameter must be > 0 mm, got {diameter_mm}")
    return at_reference_mm * diameter_mm / GR2_ONLINE_REFERENCE_MM


def plans(quick: bool, online_placement_mm: float | None = None,
          truth: Literal["world", "camera"] = "world") -> list[HandPlan]:
    """The demo's two experiments: seed 000 (M2/TacThumb) and seed 001 (GR2/TacTips); the GR2's
    online grasps at ``online_placement_mm`` from its training placement (None: the calibrated
    :data:`GR2_ONLINE_PLACEMENT_MM`); ``truth`` as :attr:`HandPlan.truth`."""
    m2 = HandPlan(
        hand="m2", twin="deploy/rigs/m2/twin.toml", edges=("deploy/rigs/m2/edge-thumb.toml",),
        # two training sets: the improved model's calibration needs held-out sets
        hub="deploy/rigs/m2/hub.toml", train_sets=2, test_sets=1,
        frames=3 if quick else None, moves=4 if quick else None,
        iterations=200 if quick else 1000,
        # seed 000: e ~ 0.1 mm over 5-20 mm, online errors typically below 1 mm
        paper={"passive_5_20mm": 0.1, "active_online": 1.0},
        paper_note="passive ~{passive_5_20mm} mm (5-20 mm), online < {active_online} mm",
        truth=truth, truth_config="deploy/rigs/m2/truth-twin.toml",
    )
    gr2 = HandPlan(
        hand="gr2", twin="deploy/rigs/gr2/twin.toml",
        edges=("deploy/rigs/gr2/edge-left.toml", "deploy/rigs/gr2/edge-right.toml"),
        hub="deploy/rigs/gr2/hub.toml", train_sets=2 if quick else 5, test_sets=1,
        # quick: the first 40 moves of the paper's 200-move sinusoid, at its pace (a shorter
        # sinusoid would be faster than the per-move bound and measure only that bound)
        frames=3 if quick else None, run_moves=40 if quick else None,
        iterations=200 if quick else 1000,
        # seed 001, 20 mm cylinder: passive 2.1 / 0.7 / 0.2 deg and active 5.0 / 3.8 / 3.4 deg
        # for 1 / 5 / 10 training sets
        paper={"passive_1": 2.1, "passive_5": 0.7, "passive_10": 0.2,
               "active_1": 5.0, "active_5": 3.8, "active_10": 3.4},
        paper_note="passive {passive_5}°, online {active_5}° (5 sets); {passive_10}° / {active_10}° (10 sets)",
        online_placement_mm=GR2_ONLINE_PLACEMENT_MM if online_placement_mm is None else online_placement_mm,
        online_placement_sigma_mm=GR2_ONLINE_PLACEMENT_SIGMA_MM,
        truth=truth, truth_config="deploy/rigs/gr2/truth-twin.toml",
    )
    return [m2, gr2]


def _configure(plan: HandPlan) -> HubConfig:
    cfg = load_hub_config(plan.hub)
    cfg = dataclasses.replace(cfg, collect=dataclasses.replace(cfg.collect, direction=plan.direction))
    if plan.frames is not None:
        cfg = dataclasses.replace(cfg, collect=dataclasses.replace(cfg.collect, frames_per_class=plan.frames))
    if plan.moves is not None:
        m = cfg.manipulate
        m = (dataclasses.replace(m, hold=plan.moves) if m.trajectory == "stepped"
             else dataclasses.replace(m, moves=plan.moves))
        cfg = dataclasses.replace(cfg, manipulate=m)
    if plan.truth != cfg.truth.source:
        cfg = dataclasses.replace(cfg, truth=dataclasses.replace(cfg.truth, source=plan.truth))
    return cfg


def truth_error(run: ManipulationRun) -> dict[str, float] | None:
    """Mean and max |truth - exact| over a run's moves, where a truth camera's reading has the
    twin's exact pose beside it (``run.extras["exact"]``); None otherwise."""
    exact = run.extras.get("exact")
    if not isinstance(exact, list):
        return None
    d = [abs(float(c) - e) for c, e in zip(run.true, exact, strict=False) if e is not None and np.isfinite(c)]
    return {"mean": float(np.mean(d)), "max": float(np.max(d)), "moves": len(d)} if d else None


def fit(name: str, train: FeatureSet) -> LocationMethod:
    return make_method(name).fit_set(train)


def filter_configs(cfg: HubConfig, train: FeatureSet) -> dict[str, FilterConfig]:
    """The manipulation filter of each pipeline ("paper", "improved") for a training run."""
    return {
        "paper": FilterConfig(evidence="mean", max_step=cfg.manipulate.max_step,
                              turn_classes=cfg.manipulate.turn_classes),
        "improved": FilterConfig(kernel=motion_kernel(train), estimator="local", evidence="sum",
                                 max_step=cfg.manipulate.max_step, turn_classes=cfg.manipulate.turn_classes),
    }


def models_for(train: FeatureSet) -> dict[str, LocationMethod]:
    """The location model of each pipeline ("paper", "improved"), fitted on ``train``."""
    return {"paper": fit("paper", train), "improved": fit(IMPROVED_METHOD, train)}


def start_class(cfg: HubConfig, n: int) -> int:
    """The class of ``n`` where a grasp puts the object, for runs that do not read it from the
    hand (:meth:`Hand.grasp_class`): seed 000 starts at the grasp (class 0) and first goes to
    the centre; the GR2 grasps the object in the centre of its range."""
    return get_hand(cfg.rig.hand).grasp_class(n)


def online_twin(twin: str | Path, out: Path, online_placement_mm: float, *, reference_mm: float | None = None,
                placement_sigma_mm: float | None = None) -> Path:
    """The twin config of an online session, written to ``out``: twin config ``twin`` with the
    object ``online_placement_mm`` from ``reference_mm`` (where the training grasps sat, mm
    along the placement axis, :func:`inhand.experiments.runner.training_placement_mm`: seed 001
    Table III places "relative to the training data"; None, as for sets without the twin's
    truth: the config's placement), each grasp placed within
    ``placement_sigma_mm`` rms of it (None: the config's), and the next seed (the online
    grasps draw their own placement errors, not a replay of the training sets')."""
    base = Path(twin)
    cfg = load_twin_config(base)
    at = cfg.object.placement_mm if reference_mm is None else reference_mm
    return write_twin_config(base, out, placement_mm=at + online_placement_mm, seed=cfg.seed + 1,
                             placement_sigma_mm=placement_sigma_mm)


def _never() -> bool:
    return False


def run_hand(plan: HandPlan, out: Path, stop: StopFlag | None = None, *, record: bool = True) -> dict[str, object]:
    """Run one hand's experiment; writes datasets, figures and returns its results; with
    ``record`` (and ``[record] enabled``), each collect and manipulation run's MCAP recording
    (``collect-train.mcap``, ``online-paper.mcap``, ``offline-improved.mcap``, ...: docs/recording.md).

    Two sessions on the twin: one collects the training and test sets, the other runs online
    with the object at the plan's online placement (:func:`online_twin`; why the GR2's is not
    0: :data:`GR2_ONLINE_PLACEMENT_MM`)."""
    cfg = _configure(plan)
    hand_out = out / plan.hand
    hand_out.mkdir(parents=True, exist_ok=True)

    def recorded(stem: str) -> Path | None:
        return hand_out / f"{stem}.mcap" if record else None
    # written first: an online placement the twin refuses fails before anything is collected
    # (rewritten once the training sets say where their grasps sat)
    online_twin(plan.twin, hand_out / "twin-online.toml", plan.online_placement_mm,
                placement_sigma_mm=plan.online_placement_sigma_mm)
    t0 = time.monotonic()
    timings: dict[str, float] = {}
    online: dict[str, ManipulationRun] = {}
    cameras = (plan.truth_config,) if plan.truth == "camera" else ()
    with TwinRig(plan.twin, plan.edges, hand_out / "logs", truth_configs=cameras) as rig:
        # the hand's calibration found on its bus, as a lab's first step; both sessions use it
        calibration = calibrate_twin_hand(rig, cfg, hand_out / "gripper.calibration.toml")
        with contextlib.ExitStack() as stack:
            ctx = attach_hub(rig, cfg, stack, calibration)
            timings["bring_up_s"] = time.monotonic() - t0
            grasp(ctx, stop.is_set if stop else _never, what="grasp")
            t = time.monotonic()
            # train, then test from where the training sets left the object (one session)
            train_files = collect_task(ctx, hand_out / "train", plan.train_sets, stop=stop, go_home=False,
                                       record=recorded("collect-train"))
            test_files = collect_task(ctx, hand_out / "test", plan.test_sets, stop=stop, go_home=False,
                                      record=recorded("collect-test"))
            timings["collect_s"] = time.monotonic() - t
            retries = {"collect": ctx.retries.count}
        rig.check()
    train, trained = load_feature_sets(train_files)
    trained_at = training_placement_mm(trained)
    online_toml = online_twin(plan.twin, hand_out / "twin-online.toml", plan.online_placement_mm,
                              reference_mm=trained_at, placement_sigma_mm=plan.online_placement_sigma_mm)
    models = models_for(train)
    filters = filter_configs(cfg, train)
    targets = make_targets(cfg)[:plan.run_moves]
    n = train.n_classes
    t = time.monotonic()
    with TwinRig(online_toml, plan.edges, hand_out / "logs" / "online", truth_configs=cameras) as rig:
        with contextlib.ExitStack() as stack:
            ctx = attach_hub(rig, cfg, stack, calibration)
            # both pipelines' runs from one grasp, one after the other (seed 001's successive
            # runs; the experiments' default): the same placement, so the two compare paired
            grasp(ctx, stop.is_set if stop else _never, what="online grasp", release=True)
            for name in ("paper", "improved"):
                start = start_class(cfg, n)
                redo(f"{name}: to the start class {start}", lambda start=start: ctx.gripper.move_to_class(start),  # type: ignore[misc]
                     gripper=ctx.gripper, retries=ctx.retries, fusion=ctx.fusion,
                     alive_timeout_s=cfg.collect.online_timeout_s, should_stop=stop.is_set if stop else None)
                with open_recording(recorded(f"online-{name}"), "online", cfg) or contextlib.nullcontext() as rec:
                    online[name], _ = steer(ctx, models[name], targets, train.class_values, filters[name],
                                            stop=stop.is_set if stop else None, recorder=rec, train_files=train_files)
            retries["online"] = ctx.retries.count
        rig.check()
    timings["online_s"] = time.monotonic() - t
    test, test_sets = load_feature_sets(test_files)
    t = time.monotonic()
    passive = {name: monte_carlo(m, test, iterations=plan.iterations, seed=1,
                                 regions=get_hand(plan.hand).regions) for name, m in models.items()}
    offline = {}
    for name in ("paper", "improved"):
        with open_recording(recorded(f"offline-{name}"), "offline", cfg) or contextlib.nullcontext() as rec:
            offline[name] = steer_offline(models[name], test, targets, test.class_values, filters[name],
                                          start=start_class(cfg, test.n_classes), seed=2, recorder=rec,
                                          train_files=train_files, sensors=cfg.sensors,
                                          pin_counts=test_sets[0].pin_counts)
    timings["validate_s"] = time.monotonic() - t
    units = cfg.object.units
    figs = {
        "online": plot_trajectories(online, hand_out / "online.png", units=units,
                                    title=f"{plan.hand.upper()} online manipulation (twin)"),
        "offline": plot_trajectories(offline, hand_out / "offline.png", units=units,
                                     title=f"{plan.hand.upper()} offline manipulation (test sets)"),
        "passive": plot_class_errors(
            {k: [(c.value, c.error) for c in r.per_class] for k, r in passive.items()},
            hand_out / "passive.png", units=units, title=f"{plan.hand.upper()} passive localisation"),
    }
    runs = []
    for name in ("paper", "improved"):
        on, off, pv = online[name].summary(), offline[name].summary(), passive[name]
        runs.append({
            "hand": plan.hand, "object": cfg.object.name, "method": name,
            "perception": "paper" if name == "paper" else IMPROVED_METHOD,
            "training_sets": plan.train_sets, "test_sets": plan.test_sets, "units": units,
            "training_direction": plan.direction,
            "online_placement_mm": plan.online_placement_mm,
            "online_placement_sigma_mm": plan.online_placement_sigma_mm,
            "training_placement_mm": trained_at,
            "frames_per_class": cfg.collect.frames_per_class,
            # error of the estimate against the twin's true pose, the same for both methods;
            # the papers' e(y) (decided class value vs the nominal class value) beside it
            "passive_mean_error": pv.mean_error,
            "passive_decision_error": pv.mean_decision_error,
            "passive_regions": {k: r.error for k, r in pv.regions.items()},
            "offline_mean_error": off["mean_error"],
            "active_mean_error": on["mean_error"], "active_first30_error": on["first30_error"],
            "active_last30_error": on["last30_error"], "active_estimate_error": on["estimate_error"],
            "moves": int(online[name].targets.size),
            # "camera": the online and passive errors are against the truth camera's readings;
            # truth_error says how far those were from the twin's exact pose
            "truth": plan.truth, "truth_error": truth_error(online[name]),
            # steps of this hand's run redone after transient faults (the same for both
            # pipelines: they share the sessions), by session
            "retries": retries,
            "paper": plan.paper,
            "paper_note": plan.paper_note.format(**plan.paper),
        })
    return {"runs": runs, "timings_s": timings, "figures": {k: str(v) for k, v in figs.items()},
            "online": online, "offline": offline}
