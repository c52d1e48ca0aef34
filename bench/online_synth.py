"""Online manipulation error of the papers' pipeline and the improved one, in one process.

For each seed and training direction: one twin session (``inhand.twin.synth.TwinSynth``: the
twin's physics and the real renderer, detector and tracker on every frame, simulated clock)
collects the largest number of training sets asked for, stepping every set up (the papers) or
up and down in turn (``--direction alternate``); then for each number of sets (the first N)
both pipelines follow the GR2 sinusoid (or the M2 stepped trajectory) online from a fresh
grasp (``inhand.twin.synth_env.SynthEnvironment``), and the error |target - true pose| is
measured against the twin's truth.

- paper: histogram model, MAP decision, shifted prior with uniform fill, each move's log
  likelihood averaged over its K frames and F features (the papers' form,
  ``inhand.hub.manipulation.filter.weigh_evidence``; the baseline);
- improved: ``inhand.experiments.end_to_end.models_for`` / ``filter_configs`` (the improved model, the motion
  kernel learnt from the training runs' truth, the local continuous estimate);
- paper-sum (only when asked for): the papers' pipeline with the move's log likelihood summed
  instead (independent evidence), an ablation. The decision
  of a move is the same; the posterior is near-certain after every move, so the shifted prior
  hardly counts.

No Zenoh, processes or servo bus: the over-Zenoh figures come from ``inhand-hub demo`` and
``inhand-hub experiment``; this is the quick way to compare protocols and filters.

    .venv/bin/python -m bench.online_synth [--hand gr2] [--seeds 0] [--sets 1,5]
        [--frames 5] [--moves 200] [--direction up,alternate] [--class-values measured]

The default takes about 3 minutes here. Prints a table (mean, first and last 30 moves of
|target - true|; *belief* the mean |estimate - true| before each move; *misread* the share of
moves whose estimate was more than half a class off; *turning* the share of those misreads
made less than 2 classes of travel after the hand reversed; *bias* the mean signed target - true,
its first and last 30 moves' in the JSON, and *wobble* its standard deviation over the run), then
one JSON object on the last line. ``--turn-classes 0`` scores the moves after a reversal by the
new direction's look at once, as before the improved model knew the skin's turning state.
``--online-placement=-1.3`` runs online with the object that far (mm) along the placement axis
from the twin's configured placement; with ``--online-reference training --online-sigma 0.1`` from
where the training grasps sat, each online grasp within 0.1 mm rms, as the demo and the seed001-*
experiments do (docs/twin-calibration.md, *Online*); several offsets
(``--online-placement=-1.5,-1.0``) run in turn on each session's training sets.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from inhand.common.logs import setup_logging
from inhand.experiments.end_to_end import filter_configs, models_for
from inhand.experiments.runner import training_placement_mm
from inhand.hub.config import load_hub_config
from inhand.hub.dataset import join_feature_sets
from inhand.hub.manipulation.loop import manipulate
from inhand.hub.manipulation.online import make_targets
from inhand.hub.perception.features import FeatureSet
from inhand.hub.perception.method import ScaledLikelihood
from inhand.hub.tasks import measured_class_values
from inhand.twin.config import load_twin_config
from inhand.twin.synth import SynthPlan, TwinSynth
from inhand.twin.synth_env import SynthEnvironment

REPO = Path(__file__).resolve().parents[1]

PIPELINES = ("paper", "improved", "paper-sum")


def ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x]


def floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x]


def run_seed(hand: str, seed: int, direction: str, sets: list[int], frames: int, moves: int,
             pipelines: tuple[str, ...] = PIPELINES, twin_file: str | None = None,
             class_values: str = "nominal", improved_estimator: str | None = None,
             improved_kernel: str = "learnt", improved_ll_scale: float = 1.0,
             turn_classes: int | None = None, online_placements: tuple[float, ...] = (0.0,),
             hub_file: str | None = None, grasp: str = "each", reference: str = "nominal",
             online_sigma_mm: float | None = None, online_walk: tuple[float, float] = (0.0, 3.0)) -> dict:
    """One twin session: ``{(n_sets, online placement offset mm): {pipeline: figures}}``.

    The online grasps sit ``offset`` mm from the twin's configured placement (``reference``
    "nominal") or from the mean placement of the collected training sets' grasps ("training"),
    each drawing its error with ``online_sigma_mm`` (None: the twin's own, as in training)."""
    twin = load_twin_config(twin_file or REPO / f"deploy/rigs/{hand}/twin.toml")
    hub = load_hub_config(hub_file or REPO / f"deploy/rigs/{hand}/hub.toml")
    m = hub.manipulate
    m = dataclasses.replace(m, moves=moves) if m.trajectory == "sinusoid" else m
    hub = dataclasses.replace(hub, manipulate=m)
    synth = TwinSynth(dataclasses.replace(twin, seed=seed),
                      SynthPlan(frames_per_class=frames, direction=direction))
    collected = [synth.collect_set(i) for i in range(max(sets))]
    trained_at = training_placement_mm(collected)  # the twin's truth: always there in process
    base = trained_at if reference == "training" and trained_at is not None else twin.object.placement_mm
    sigma0 = synth.plant.placement_sigma_mm  # the training grasps'
    out: dict[tuple[int, float], dict[str, dict[str, float]]] = {}
    for n in sets:
        train = join_feature_sets(collected[:n])
        if class_values == "measured":
            train = dataclasses.replace(train, class_values=measured_line(train))
        models, filters = models_for(train), filter_configs(hub, train)
        if turn_classes is not None:
            filters = {k: dataclasses.replace(f, turn_classes=turn_classes) for k, f in filters.items()}
        if improved_estimator is not None:
            filters["improved"] = dataclasses.replace(filters["improved"], estimator=improved_estimator)
        if improved_kernel == "none":
            filters["improved"] = dataclasses.replace(filters["improved"], kernel=None)
        if improved_ll_scale != 1.0:
            models["improved"] = ScaledLikelihood(models["improved"], improved_ll_scale)  # type: ignore[assignment]
        # the same histogram model, its move log likelihood summed over K frames and F features
        models["paper-sum"] = models["paper"]
        filters["paper-sum"] = dataclasses.replace(filters["paper"], evidence="sum")
        targets = make_targets(hub)
        start = train.n_classes // 2 if hand == "gr2" else 0
        for offset in online_placements:
            by = out.setdefault((n, offset), {})
            holding: int | None = None  # --grasp successive: the pipelines share one grasp
            for name in pipelines:
                # the online grasps sit `offset` mm from `base`; a new grasp draws its own error
                # around it (the training grasps' rms, or --online-sigma's)
                synth.plant.placement_mm = base + offset
                if online_sigma_mm is not None:
                    synth.plant.placement_sigma_mm = online_sigma_mm
                # the probe: online only, the placement wandering while the object rolls
                synth.plant.placement_walk_mm, synth.plant.placement_walk_steps = online_walk
                try:
                    env = SynthEnvironment(synth, frames, start, holding=holding)
                    run = manipulate(env, models[name], targets, train.class_values, filters[name],
                                     units=train.units)
                    if grasp == "successive":
                        holding = env.position()  # the next pipeline walks back from here
                finally:
                    synth.plant.placement_mm = twin.object.placement_mm
                    synth.plant.placement_sigma_mm = sigma0
                    synth.plant.placement_walk_mm = 0.0
                spacing = float(np.mean(np.diff(train.class_values)))
                # moves whose estimate was more than half a class off the true pose: misreads
                bad = np.abs(run.estimates - run.true_before) > 0.5 * abs(spacing)
                turning = just_reversed(run.commands)
                # signed target - true: a constant bias (an offset object read as some classes
                # off) shows as |bias| ~ mean |error| and a small wobble, in every window alike
                signed = run.targets - run.true
                by[name] = {**run.summary(), "misread": float(bad.mean()),
                            "bias": float(signed.mean()), "bias_first30": float(signed[:30].mean()),
                            "bias_last30": float(signed[-30:].mean()), "wobble": float(signed.std()),
                            # misreads per run, and those made within 2 classes after a reversal
                            "misreads": float(bad.sum()), "misreads_turning": float((bad & turning).sum())}
    return out


def just_reversed(commands: np.ndarray, within: int = 2) -> np.ndarray:
    """(T,) bool: move t's frames were taken less than ``within`` classes of travel after the
    hand reversed (the first way after the grasp is no reversal)."""
    out, last, run, reversed_ = [], 0, 0, False
    for c in np.asarray(commands, dtype=np.int64):
        out.append(reversed_ and run < within)
        if c:
            way = 1 if c > 0 else -1
            if way == last:
                run += abs(int(c))
            else:
                reversed_, last, run = last != 0, way, abs(int(c))
    return np.array(out, dtype=bool)


def measured_line(train: FeatureSet) -> np.ndarray:
    """Class values (C,) measured from the training runs' truth, as a best line fit (seed 001
    Fig. 4: orientations measured at each step, then a line; the loop assumes even spacing)."""
    k = np.arange(train.n_classes, dtype=np.float64)
    slope, offset = np.polyfit(k, measured_class_values(train), 1)
    line: np.ndarray = offset + slope * k
    return line


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hand", choices=("gr2", "m2"), default="gr2")
    ap.add_argument("--seeds", type=ints, default=[0], help="comma-separated twin seeds (one session each)")
    ap.add_argument("--sets", type=ints, default=[1, 5], help="comma-separated numbers of training sets")
    ap.add_argument("--frames", type=int, default=5, help="frames per class and per move (K)")
    ap.add_argument("--moves", type=int, default=200, help="length of the sinusoid (GR2)")
    ap.add_argument("--direction", default="up,alternate", help="'up', 'alternate' or both")
    ap.add_argument("--pipelines", default="paper,improved",
                    help="comma-separated: 'paper', 'improved', 'paper-sum' (default: the first two)")
    ap.add_argument("--twin", default=None, help="twin TOML (default: the rig's deploy/rigs/HAND/twin.toml)")
    ap.add_argument("--hub", default=None,
                    help="hub TOML (default: the rig's deploy/rigs/HAND/hub.toml; another cylinder's "
                         "range, e.g. deploy/rigs/gr2/hub-25mm.toml with --twin deploy/rigs/gr2/twin-25mm.toml)")
    ap.add_argument("--class-values", choices=("nominal", "measured"), default="nominal",
                    help="both pipelines' class values: nominal, or a line through each class's mean true "
                         "pose in training (as seed 001 measured its orientations)")
    ap.add_argument("--improved-estimator", choices=("local", "map", "mean", "median"), default=None,
                    help="the improved pipeline's estimator (default: inhand.experiments.end_to_end's)")
    ap.add_argument("--improved-kernel", choices=("learnt", "none"), default="learnt",
                    help="the improved pipeline's motion kernel: learnt from the training truth, or none")
    ap.add_argument("--improved-ll-scale", type=float, default=1.0,
                    help="multiply the improved pipeline's move log likelihoods by this (ablation)")
    ap.add_argument("--turn-classes", type=int, default=None,
                    help="both pipelines' [manipulate] turn_classes (default: the rig's hub.toml; 0: the "
                         "new direction's look at once after a reversal)")
    ap.add_argument("--online-placement", type=floats, default=[0.0], metavar="MM[,MM...]",
                    help="comma-separated offsets (mm, along the placement axis; GR2: + away from the "
                         "palm) of the online grasps from the training placement, each run on the same "
                         "training sets (default 0)")
    ap.add_argument("--grasp", choices=("each", "successive"), default="each",
                    help="each (default): every pipeline's run from its own new grasp; successive: the "
                         "pipelines of a condition share one grasp (paired), as the experiments do")
    ap.add_argument("--online-reference", choices=("nominal", "training"), default="nominal",
                    help="what --online-placement is measured from: the twin's configured placement "
                         "(default), or where the session's training grasps sat on average, as the "
                         "experiments place their online grasps")
    ap.add_argument("--online-sigma", type=float, default=None, metavar="MM",
                    help="rms placement error of each online grasp (mm; default: the twin's own, as its "
                         "training grasps'; the experiments' jig: 0.1)")
    ap.add_argument("--online-walk", default="0", metavar="MM[,STEPS]",
                    help="a probe, online only: the placement wanders while the object rolls, rms MM "
                         "with a correlation of STEPS steps of travel (default 3) about each grasp's "
                         "placement (the plant's placement_walk_mm; docs/twin-calibration.md)")
    a = ap.parse_args()
    try:
        walk = floats(a.online_walk)
        a.online_walk = (walk[0], walk[1] if len(walk) > 1 else 3.0)
    except (ValueError, IndexError):
        ap.error(f"--online-walk wants MM or MM,STEPS, got {a.online_walk!r}")
    if len(walk) > 2 or not 0 <= a.online_walk[0] <= 5 or not a.online_walk[1] > 0:
        ap.error(f"--online-walk: MM within 0..5 and STEPS > 0, got {walk}")
    if a.online_sigma is not None and not 0 <= a.online_sigma <= 10:
        ap.error(f"--online-sigma must be within 0..10 mm, got {a.online_sigma}")
    setup_logging("ERROR")
    directions = [d for d in a.direction.split(",") if d]
    t0 = time.perf_counter()
    results: dict[str, dict[tuple[int, float], dict[str, list[dict[str, float]]]]] = {}
    for d in directions:
        for seed in a.seeds:
            pipelines = tuple(p for p in a.pipelines.split(",") if p in PIPELINES)
            for n, by in run_seed(a.hand, seed, d, a.sets, a.frames, a.moves, pipelines, a.twin,
                                  a.class_values, a.improved_estimator, a.improved_kernel,
                                  a.improved_ll_scale, a.turn_classes, tuple(a.online_placement), a.hub,
                                  a.grasp, a.online_reference, a.online_sigma, a.online_walk).items():
                for name, summary in by.items():
                    results.setdefault(d, {}).setdefault(n, {}).setdefault(name, []).append(summary)
            print(f"  {d} seed {seed} done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    units = "deg" if a.hand == "gr2" else "mm"
    print(f"online error |target - true| ({units}), mean over {len(a.seeds)} seed(s); per seed in brackets")
    print(f"{'direction':10s} {'sets':>4s} {'offset':>6s} {'pipeline':9s} {'mean':>6s} "
          f"{'first30':>8s} {'last30':>7s} {'belief':>7s} "
          f"{'misread':>8s} {'turning':>8s} {'bias':>6s} {'wobble':>6s}  per seed")
    figures: dict[str, dict[str, dict[str, object]]] = {}
    for d, by_n in results.items():
        for (n, offset), by_name in by_n.items():
            row: dict[str, object] = {}
            for name, runs in by_name.items():
                mean = {k: float(np.mean([r[k] for r in runs])) for k in runs[0]}
                per = [round(r["mean_error"], 3) for r in runs]
                # share of the misreads made just after a reversal, over all runs of the row
                turning = (f"{100 * mean['misreads_turning'] / mean['misreads']:.0f}%"
                           if mean["misreads"] else "-")
                row[name] = {**{k: round(v, 4) for k, v in mean.items()}, "per_seed": per}
                print(f"{d:10s} {n:4d} {offset:+6.2f} {name:9s} {mean['mean_error']:6.2f} {mean['first30_error']:8.2f} "
                      f"{mean['last30_error']:7.2f} {mean['estimate_error']:7.2f} {100 * mean['misread']:7.1f}% "
                      f"{turning:>8s} {mean['bias']:+6.2f} {mean['wobble']:6.2f}  {per}")
            if "paper" in row and "improved" in row:
                paper = row["paper"]["mean_error"]  # type: ignore[index]
                improved = row["improved"]["mean_error"]  # type: ignore[index]
                row["ratio_improved_to_paper"] = round(improved / paper, 3) if paper else None
                print(f"{'':10s} {'':4s} {'':6s} improved / paper: {row['ratio_improved_to_paper']}")
            # keyed by the number of sets, and by the offset too where one was asked for
            key = str(n) if a.online_placement == [0.0] else f"{n}@{offset:+g}mm"
            figures.setdefault(d, {})[key] = row
    print(json.dumps({"hand": a.hand, "twin": a.twin or f"deploy/rigs/{a.hand}/twin.toml",
                      "hub": a.hub or f"deploy/rigs/{a.hand}/hub.toml", "units": units, "seeds": a.seeds,
                      "frames": a.frames, "moves": a.moves,
                      "class_values": a.class_values, "improved_estimator": a.improved_estimator,
                      "improved_kernel": a.improved_kernel, "improved_ll_scale": a.improved_ll_scale,
                      "online_placements_mm": a.online_placement, "grasp": a.grasp,
                      "online_reference": a.online_reference, "online_sigma_mm": a.online_sigma,
                      "online_walk_mm_steps": list(a.online_walk),
                      "elapsed_s": round(time.perf_counter() - t0, 1), "results": figures}))


if __name__ == "__main__":
    main()
