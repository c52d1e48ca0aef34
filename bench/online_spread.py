"""Run-to-run spread of the online error within one twin session, against each grasp's placement.

Seed 001's five online runs of a condition agree to +-0.2-0.6 deg; on the twin two runs of one
condition can differ by 5 deg (docs/notebook/2026-12-22-history-from-the-user-docs.md). This measures
why: one twin
session (``inhand.twin.synth.TwinSynth``, in process, simulated clock) collects ``--sets``
training sets (a new grasp each, stepped up and down in turn), both pipelines are fitted on
them, then ``--runs`` online runs follow the GR2 sinusoid, each from a new grasp with the
object ``--online-placement`` mm from the training placement. For each run: where that grasp
put the object relative to the training grasps' mean (``plant.placement_now``), and each
pipeline's online error (each pipeline's run from its own grasp). With ``--grasp successive``
every run of both pipelines starts from one grasp instead, the hand walking the object back to
the start between runs (the experiments' default, seed 001's "five successive runs"): what is
left is the spread that slip and the sensors' noise make between runs of one placement.

    .venv/bin/python -m bench.online_spread [--seed 0] [--sets 10] [--runs 12]
        [--online-placement=-1.2] [--grasp each|successive]
        [--online-reference nominal|training] [--online-sigma MM]

Prints each pipeline's runs sorted by the grasp's offset, their spread, the correlation of the
error with the offset and its least-squares slope over the grasps below ``--slope-below`` mm;
then one JSON object on the last line. About 7 minutes here.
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
from inhand.twin.config import load_twin_config
from inhand.twin.synth import SynthPlan, TwinSynth
from inhand.twin.synth_env import SynthEnvironment

REPO = Path(__file__).resolve().parents[1]

PIPELINES = ("paper", "improved")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0, help="twin seed (one session)")
    ap.add_argument("--sets", type=int, default=10, help="training sets (alternating up and down)")
    ap.add_argument("--frames", type=int, default=10, help="frames per class and per move (K)")
    ap.add_argument("--runs", type=int, default=12, help="online runs per pipeline")
    ap.add_argument("--grasp", choices=("each", "successive"), default="each",
                    help="each (default): every run from a new grasp; successive: all runs from one grasp")
    ap.add_argument("--online-placement", type=float, default=-1.2,
                    help="mm along the placement axis from the training placement (default -1.2)")
    ap.add_argument("--online-reference", choices=("nominal", "training"), default="nominal",
                    help="what --online-placement is measured from: the twin's configured placement "
                         "(default) or the training grasps' mean placement (as the experiments do)")
    ap.add_argument("--online-sigma", type=float, default=None, metavar="MM",
                    help="rms placement error of each online grasp (mm; default: the twin's own; the "
                         "experiments' jig: 0.1)")
    ap.add_argument("--twin", default=str(REPO / "deploy/rigs/gr2/twin.toml"), help="twin TOML")
    ap.add_argument("--hub", default=str(REPO / "deploy/rigs/gr2/hub.toml"), help="hub TOML")
    ap.add_argument("--slope-below", type=float, default=-0.8,
                    help="fit the error's slope (per mm) over the runs whose grasp sat below this offset (mm)")
    args = ap.parse_args()
    if args.sets < 1 or args.runs < 2 or args.frames < 1:
        ap.error("--sets and --frames must be >= 1 and --runs >= 2")
    if args.online_sigma is not None and not 0 <= args.online_sigma <= 10:
        ap.error(f"--online-sigma must be within 0..10 mm, got {args.online_sigma}")
    setup_logging("warning")
    t0 = time.perf_counter()
    twin = dataclasses.replace(load_twin_config(args.twin), seed=args.seed)
    hub = load_hub_config(args.hub)
    synth = TwinSynth(twin, SynthPlan(frames_per_class=args.frames, direction="alternate"))
    sets = [synth.collect_set(i) for i in range(args.sets)]
    trained_at = float(training_placement_mm(sets) or 0.0)  # the twin's truth: always there in process
    train = join_feature_sets(sets)
    models, filters = models_for(train), filter_configs(hub, train)
    targets = make_targets(hub)
    start = train.n_classes // 2
    rows: dict[str, list[tuple[float, float]]] = {n: [] for n in PIPELINES}
    base = trained_at if args.online_reference == "training" else twin.object.placement_mm
    synth.plant.placement_mm = base + args.online_placement
    if args.online_sigma is not None:
        synth.plant.placement_sigma_mm = args.online_sigma
    holding: int | None = None  # successive runs: where the previous run left the object
    for r in range(args.runs):
        for name in PIPELINES:
            # a new grasp draws a new placement error; a held one keeps it
            env = SynthEnvironment(synth, args.frames, start, holding=holding)
            offset = synth.plant.placement_now - trained_at
            run = manipulate(env, models[name], targets, train.class_values, filters[name], units=train.units)
            rows[name].append((offset, float(run.summary()["mean_error"])))
            if args.grasp == "successive":
                holding = env.position()
            print(f"  run {r + 1}/{args.runs} {name}: grasp offset {offset:+.2f} mm, error {rows[name][-1][1]:.2f}",
                  file=sys.stderr, flush=True)
    out: dict[str, object] = {"seed": args.seed, "sets": args.sets, "frames": args.frames, "runs": args.runs,
                              "grasp": args.grasp,
                              "online_placement_mm": args.online_placement, "trained_at_mm": round(trained_at, 3),
                              "online_reference": args.online_reference, "online_sigma_mm": args.online_sigma}
    for n in PIPELINES:
        pairs = sorted(rows[n]) if args.grasp == "each" else rows[n]  # successive: in run order
        off, e = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
        print(f"{n}: grasp offset from the training placement (mm) -> online error ({train.units})")
        print("  " + ", ".join(f"{o:+.2f} -> {x:.2f}" for o, x in pairs))
        # (successive runs share one offset: no correlation to speak of)
        corr = float(np.corrcoef(off, e)[0, 1]) if e.std() > 0 and np.ptp(off) > 1e-6 else None
        # least squares over the grasps past the dead zone near the training placement
        far = off < args.slope_below
        slope = float(np.polyfit(off[far], e[far], 1)[0]) if np.unique(off[far]).size >= 2 else None
        print(f"  mean {e.mean():.2f}, spread {e.std(ddof=1):.2f} (min {e.min():.2f}, max {e.max():.2f}), "
              f"correlation with the offset {'-' if corr is None else f'{corr:+.2f}'}, slope below "
              f"{args.slope_below:+g} mm {'-' if slope is None else f'{slope:+.1f} {train.units}/mm'} "
              f"({int(far.sum())} runs)")
        out[n] = {"mean_error": round(float(e.mean()), 3), "spread": round(float(e.std(ddof=1)), 3),
                  "min": round(float(e.min()), 3), "max": round(float(e.max()), 3),
                  "corr_with_offset": None if corr is None else round(corr, 3),
                  "slope_per_mm": None if slope is None else round(slope, 3), "slope_runs": int(far.sum()),
                  "runs": [[round(o, 3), round(x, 3)] for o, x in pairs]}
    out["elapsed_s"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
