"""``identify`` (beyond the papers): which cylinder is in the hand, and where, while manipulating.

Both seed papers name simultaneous object identification and localisation as future work. On
the M2 with its TacThumb, one model is trained per cylinder (20, 25, 30 mm; training sets over
Zenoh, a new grasp each). The hub is then handed an unknown cylinder: a twin session with that
cylinder follows seed 000's stepped trajectory keeping a joint posterior over (object,
location) — per object the location filter of :mod:`inhand.hub.manipulation.filter`, weighted by that
object's accumulated evidence (:mod:`inhand.hub.manipulation.identify`) — and commands the hand from
the most probable object's location estimate. Reported per run: the identified object, after
how many moves the identification became certain (p >= ``threshold`` from then on) and the
location error.

The per-object models must give comparable likelihoods, so they are fitted together as one
model over the O x C (object, class) pairs — for the papers' histograms that is each object's
histograms on shared bin edges; for the improved model one shared whitening, with the
smoothing of class means across neighbouring classes turned off (it would blend the last class
of one object with the first of the next). The M2's classes are the same rolling steps for every
cylinder, so the objects share one class grid and one controller. (The GR2's cylinders have
different ranges and gripper class maps; identification there is not done here.)
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from inhand.common.progress import Progress
from inhand.experiments.end_to_end import filter_configs, start_class
from inhand.experiments.figures import plot_object_posteriors
from inhand.experiments.rig import RIGS, Interrupted, RigSession, hub_config
from inhand.experiments.runner import Experiment, PlanBase, fmt, ideal_error, pm, run_entry, table
from inhand.experiments.seed000_tracking import TWINS
from inhand.hub.config import HubConfig
from inhand.hub.dataset import load_feature_sets
from inhand.hub.manipulation.controller import Controller
from inhand.hub.manipulation.filter import weigh_evidence
from inhand.hub.manipulation.identify import (
    certain_at,
    joint_estimate,
    joint_predict,
    joint_update,
    uniform_beliefs,
)
from inhand.hub.manipulation.loop import (
    Environment,
    FilterConfig,
    ManipulationRun,
    Travel,
    evidence_for,
)
from inhand.hub.manipulation.online import RigEnvironment, make_targets
from inhand.hub.manipulation.plots import plot_trajectories
from inhand.hub.perception.features import FeatureSet
from inhand.hub.perception.improved import LocationMethod, make_method
from inhand.twin.rig import write_twin_config

NAME = "identify"
DEFAULT_RUNS = 3  # per true cylinder


@dataclass(frozen=True)
class Plan(PlanBase):
    cylinders: tuple[float, ...] = (20.0, 25.0, 30.0)
    train_sets: int = 2
    frames: int | None = None  # None: the config's 15
    hold: int | None = None  # None: the config's 8 moves per level
    runs: int = DEFAULT_RUNS
    threshold: float = 0.95


def plan(quick: bool, runs: int | None) -> Plan:
    if quick:
        return Plan(frames=5, hold=4, runs=runs or 1, methods=("paper",))
    return Plan(runs=runs or DEFAULT_RUNS)


# --- the joint model and loop ---------------------------------------------------------------


def fit_joint(name: str, trains: Sequence[FeatureSet]) -> LocationMethod:
    """One model over the (object, class) pairs: class ``o * C + c`` is class c of object o.

    ``trains``: one training FeatureSet per object, same features and class count C. The
    fitted model's ``log_likelihood`` is (O*C,), reshape to (O, C).
    """
    c = trains[0].n_classes
    if any(t.n_classes != c or t.X.shape[1] != trains[0].X.shape[1] for t in trains):
        raise ValueError("every object's training set needs the same classes and features")
    moves, groups, off_m, off_g = [], [], 0, 0
    for t in trains:  # move and set ids stay distinct across objects
        _, m = np.unique(t.moves, return_inverse=True)
        _, g = np.unique(t.groups, return_inverse=True)
        moves.append(m + off_m)
        groups.append(g + off_g)
        off_m, off_g = off_m + int(m.max()) + 1, off_g + int(g.max()) + 1
    X = np.concatenate([t.X for t in trains])
    y = np.concatenate([t.classes + o * c for o, t in enumerate(trains)])
    values = np.concatenate([t.class_values for t in trains])
    method = make_method(name, smooth_means=0) if name == "improved" else make_method(name)
    return method.fit(X, y, len(trains) * c, class_values=values, groups=np.concatenate(groups),
                      moves=np.concatenate(moves), directions=np.concatenate([t.directions for t in trains]))


@dataclass
class IdentifyRun:
    """One run: the location part (of the most probable object) and the object posterior.

    ``object_probs`` (T, O) after each move's update; ``identified`` (T,) its argmax.
    """

    location: ManipulationRun
    object_probs: np.ndarray
    identified: np.ndarray


def identify_manipulate(env: Environment, model: LocationMethod, n_objects: int, targets: np.ndarray,
                        class_values: np.ndarray, cfg: FilterConfig = FilterConfig(), *, units: str = "",
                        on_move: Callable[[int], None] | None = None,
                        should_stop: Callable[[], bool] | None = None) -> IdentifyRun:
    """The active loop of :func:`inhand.hub.manipulation.loop.manipulate` with the joint filter.

    ``model``: from :func:`fit_joint` (O*C classes); ``class_values`` (C,) label units, shared
    by the objects; ``targets`` (T,) label units. Commands follow the most probable object's
    location estimate.
    """
    values = np.asarray(class_values, dtype=np.float64)
    c = values.size
    spacing = (values[-1] - values[0]) / (c - 1)
    ctl = Controller(c, cfg.max_step)
    kernel = cfg.kernel_array
    priors, evidence = uniform_beliefs(n_objects, c)
    rows: dict[str, list] = {k: [] for k in ("targets", "true", "estimates", "commands", "posteriors", "probs")}
    start = env.true_location()
    travel = Travel(env, cfg.turn_classes)
    weigh = evidence_for(model, cfg.evidence)
    for t, target in enumerate(np.asarray(targets, dtype=np.float64)):
        if should_stop is not None and should_stop():
            break
        frames, direction = travel.observe()
        ll = weigh_evidence(model.log_likelihood(frames, direction), np.size(frames), weigh).reshape(n_objects, c)
        post, evidence = joint_update(priors, evidence, ll)
        obj, est_cls, probs = joint_estimate(post, evidence, cfg.estimator)
        cmd = ctl.command((target - values[0]) / spacing, est_cls, env.position())
        travel.move(cmd)
        priors = joint_predict(post, cmd, kernel, cfg.fill)
        truth = env.true_location()
        rows["targets"].append(target)
        rows["true"].append(np.nan if truth is None else truth)
        rows["estimates"].append(values[0] + spacing * est_cls)
        rows["commands"].append(cmd)
        rows["posteriors"].append(post[obj])
        rows["probs"].append(probs)
        if on_move is not None:
            on_move(t)
    loc = ManipulationRun(
        targets=np.array(rows["targets"]), true=np.array(rows["true"]), estimates=np.array(rows["estimates"]),
        commands=np.array(rows["commands"], dtype=int), posteriors=np.array(rows["posteriors"]).reshape(-1, c),
        units=units, extras={"true_start": start})
    probs = np.array(rows["probs"]).reshape(-1, n_objects)
    return IdentifyRun(loc, probs, np.argmax(probs, axis=1) if probs.size else np.zeros(0, int))


# --- the experiment ---------------------------------------------------------------------------


def _twin(ex: Experiment, d: float, seed: int, role: str) -> Path:
    # A seed per session: the training and the test sessions of one cylinder must not draw the
    # same grasp placements.
    return write_twin_config(TWINS[d], ex.out / "twin" / f"twin-{d:g}mm-{role}.toml", seed=seed)


def run(ex: Experiment, p: Plan) -> None:
    ex.title = "Identification and localisation while manipulating (beyond the papers; M2, TacThumb)"
    names = [f"cylinder-{d:g}mm" for d in p.cylinders]
    ex.intro = (f"Candidates: {', '.join(names)}; one model per cylinder ({p.train_sets} training set(s) each, "
                f"over Zenoh). Then {p.runs} online run(s) per cylinder with the cylinder unknown to the hub, "
                f"along the stepped trajectory, {p.grasp_text('cylinder')}; certain = p(object) >= "
                f"{p.threshold} from that move on.")
    seeds = iter(range(200, 1000))
    trains: list[FeatureSet] = []
    cfgs = {}
    for d, name in zip(p.cylinders, names, strict=True):
        cfg = hub_config(RIGS / "m2" / "hub.toml", frames=p.frames, moves=p.hold, object_name=name, diameter_mm=d,
                         direction=p.direction)
        cfgs[d] = cfg
        out = ex.out / f"train-{d:g}mm"
        ex.say(f"{name}: {p.train_sets} training set(s) over Zenoh")
        with ex.session(cfg, _twin(ex, d, next(seeds), "train"), out / "logs") as rs, ex.timed("collect_s"):
            trains.append(load_feature_sets(rs.collect(out / "sets", p.train_sets, f"{name} train"))[0])
    pooled = FeatureSet.concat(trains)
    models = {m: fit_joint(m, trains) for m in p.methods}
    filters = filter_configs(cfgs[p.cylinders[0]], pooled)
    values = trains[0].class_values
    results: dict[tuple[float, str], list[IdentifyRun]] = {}
    for d, name in zip(p.cylinders, names, strict=True):
        cfg = cfgs[d]
        targets = make_targets(cfg)
        out = ex.out / f"online-{d:g}mm"
        ex.say(f"unknown object (truly {name}): {p.runs} run(s) per method")
        with ex.session(cfg, _twin(ex, d, next(seeds), "online"), out / "logs") as rs, ex.timed("online_s"):
            for r in range(p.runs):
                for i, m in enumerate(p.methods):
                    results.setdefault((d, m), []).append(_online(ex, rs, models[m], len(p.cylinders), targets,
                                                                  values, filters[m], cfg, f"{name} {m} run {r + 1}",
                                                                  names, p.threshold, p.regrasp(r == 0 and i == 0)))
    c0 = cfgs[p.cylinders[0]]
    ideal = ideal_error(make_targets(c0), values, start_class(c0, values.size), c0.manipulate.max_step)
    _rows(ex, p, names, results, ideal)


def _online(ex: Experiment, rs: RigSession, model: LocationMethod, n_obj: int, targets: np.ndarray,
            values: np.ndarray, filt: FilterConfig, cfg: HubConfig, label: str, names: list[str],
            threshold: float, regrasp: bool) -> IdentifyRun:
    ctx = rs.ctx
    if ctx is None:
        raise RuntimeError("the rig session is not open")

    def one() -> IdentifyRun:
        progress = Progress(len(targets), label)
        env = RigEnvironment(ctx, cfg.manipulate.frames or cfg.collect.frames_per_class)
        return identify_manipulate(env, model, n_obj, targets, values, filt, units="mm",
                                   on_move=lambda t: progress.advance(),
                                   should_stop=rs.stop.is_set if rs.stop is not None else None)

    res = rs.attempt_run(label, start_class(cfg, values.size), regrasp, one)
    if res.location.targets.size < len(targets):
        raise Interrupted(f"interrupted after {res.location.targets.size} of {len(targets)} moves")
    t = certain_at(res.object_probs, threshold)
    ex.say(f"{label}: identified {names[int(res.identified[-1])]} (certain after {t} moves), "
           f"location error {res.location.summary()['mean_error']:.2f} mm")
    return res


def _rows(ex: Experiment, p: Plan, names: list[str], results: dict[tuple[float, str], list[IdentifyRun]],
          ideal: float) -> None:
    rows = []
    overall: dict[str, list[bool]] = {}
    curves = {}
    for (d, m), runs in results.items():
        truth = p.cylinders.index(d)
        ident = [int(r.identified[-1]) for r in runs]
        certain = [certain_at(r.object_probs, p.threshold) for r in runs]
        correct = [i == truth for i in ident]
        overall.setdefault(m, []).extend(correct)
        row = run_entry(hand="m2", obj=names[truth], method=m, training_sets=p.train_sets, units="mm",
                        passive=None, online=[r.location for r in runs], paper={}, diameter_mm=d,
                        condition={"true_object": names[truth], "candidates": names},
                        identified=[names[i] for i in ident], identification_accuracy=float(np.mean(correct)),
                        certain_at_moves=certain, certain_threshold=p.threshold,
                        final_object_probability=[float(r.object_probs[-1, truth]) for r in runs],
                        active_ideal_error=ideal)
        ex.runs.append(row)
        rows.append(row)
        curves[f"{names[truth]}, {m}"] = runs[0].object_probs[:, truth]
    ex.extra["identification"] = {m: {"accuracy": float(np.mean(c)), "runs": len(c)} for m, c in overall.items()}
    f1 = ex.figure("object_posterior", plot_object_posteriors(
        curves, ex.out / "object_posterior.png", title="Probability of the true cylinder, first run of each"))
    f2 = ex.figure("trajectories", plot_trajectories(
        {k: v[0].location for (d, m), v in results.items() for k in [f"{d:g} mm, {m}"]},
        ex.out / "trajectories.png", units="mm", title="Manipulating an unknown cylinder (first run of each)"))

    def certain_txt(r: dict) -> str:
        return ", ".join("never" if c is None else str(c) for c in r["certain_at_moves"])

    ex.sections += [
        "## Identification and location", "",
        table(["true cylinder", "method", "identified", "accuracy", "certain after (moves)", "online location error",
               "belief error"],
              [[r["object"], r["method"], ", ".join(r["identified"]), fmt(r["identification_accuracy"]),
                certain_txt(r), pm(r, "active_mean_error", 2), pm(r, "active_estimate_error", 2)] for r in rows]),
        "", "Overall accuracy: " + ", ".join(f"{m} {v['accuracy']:.2f} over {v['runs']} run(s)"
                                             for m, v in ex.extra["identification"].items()), "",
        f"![posterior]({f1})", "", f"![trajectories]({f2})", "",
        "*ideal* (the error of a hand that always knows the true class, with the same controller: "
        "its lag where the target moves faster than 5 classes per move, and the quantisation to classes): "
        + ", ".join(sorted({f"{r['object']} {fmt(r['active_ideal_error'])}" for r in rows})) + ".",
    ]
