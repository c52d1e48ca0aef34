"""Passive error when the training sets step up and down in turn (the demo's protocol).

Rolling friction shears the skin along the last motion, so a class reached from below looks
unlike the same class reached from above. For each hand and seed, one in-process twin session
(``inhand.twin.synth.TwinSynth``: physics, renderer, the real detector and tracker) collects
training sets stepped up and down in turn and one more set as the test; three models are
validated on the same data:

- paper: the papers' histograms (which hold a class's two looks as two modes);
- blind: the improved model told nothing of the directions (one mean per class: between the
  two looks);
- improved: the improved model with each set's direction (one mean per class and direction,
  equal-mixture likelihood; ``inhand.hub.perception.improved``).

Errors: e(y), the papers' metric (decided vs nominal class), and against the twin's true pose
(the continuous estimate). 300 Monte Carlo decisions per class, whole test moves. Also the mean
of (true pose - nominal class value) over the training frames: what an estimate trained on
nominal labels cannot see.

    .venv/bin/python -m bench.directions [--hand m2,gr2] [--seeds 1,2,3] [--frames 15]

M2: 2 training sets, 15 frames per class (the full demo); GR2: 5 sets, 10 frames. About 2
minutes here with the defaults. Prints a table, then one JSON object on the last line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import time
from pathlib import Path

import numpy as np

from inhand.hub.dataset import join_feature_sets
from inhand.hub.perception.improved import make_method
from inhand.hub.perception.validate import validate
from inhand.twin.config import load_twin_config
from inhand.twin.synth import SynthPlan, TwinSynth, config_with

REPO = Path(__file__).resolve().parents[1]

TRAIN_SETS = {"m2": 2, "gr2": 5}
FRAMES = {"m2": 15, "gr2": 10}


def run(hand: str, seed: int, frames: int) -> dict[str, dict[str, float]]:
    cfg = config_with(load_twin_config(REPO / f"deploy/rigs/{hand}/twin.toml"), seed=seed)
    synth = TwinSynth(cfg, SynthPlan(frames_per_class=frames, reference_frames=5, direction="alternate"))
    n = TRAIN_SETS[hand]
    sets = [synth.collect_set(i) for i in range(n + 1)]
    train, test = join_feature_sets(sets[:n]), join_feature_sets(sets[n:])
    out = {}
    for name, method, data in (("paper", "paper", train),
                               ("blind", "improved", dataclasses.replace(train, directions=None)),
                               ("improved", "improved", train)):
        r = validate(make_method(method), data, test, iterations=300, seed=1)
        out[name] = {"e_y": r.mean_decision_error, "vs_truth": r.mean_error}
    out["test_direction"] = sets[n].extra["direction"]  # type: ignore[assignment]
    # how far the true pose sits from the nominal class values the models are trained on
    # (a floor for any estimate trained on them): mean of true - nominal over all frames
    offset = train.labels - train.class_values[train.classes]
    out["true_minus_nominal"] = {"mean": float(offset.mean()), "mean_abs": float(np.abs(offset).mean())}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hand", default="m2,gr2", help="comma-separated: m2, gr2")
    ap.add_argument("--seeds", default="1,2,3", help="comma-separated twin seeds (one session each)")
    ap.add_argument("--frames", type=int, default=0, help="frames per class (0: 15 on the M2, 10 on the GR2)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    hands = [h for h in args.hand.split(",") if h]
    seeds = [int(s) for s in args.seeds.split(",") if s]
    summary: dict[str, object] = {"clock": "time.monotonic", "iterations": 300}
    print(f"{'hand':5s} {'seed':>4s} {'test':>5s}  {'paper e(y)':>10s} {'blind':>7s} {'improved':>8s}   "
          f"{'paper truth':>11s} {'blind':>7s} {'improved':>8s}  true-nominal   s")
    for hand in hands:
        frames = args.frames or FRAMES[hand]
        rows = []
        for seed in seeds:
            t0 = time.monotonic()
            r = run(hand, seed, frames)
            dt = time.monotonic() - t0
            rows.append(r)
            print(f"{hand:5s} {seed:4d} {r['test_direction']!s:>5s}  {r['paper']['e_y']:10.3f} "
                  f"{r['blind']['e_y']:7.3f} {r['improved']['e_y']:8.3f}   "
                  f"{r['paper']['vs_truth']:11.3f} {r['blind']['vs_truth']:7.3f} "
                  f"{r['improved']['vs_truth']:8.3f}  {r['true_minus_nominal']['mean']:+12.3f}   {dt:.0f}")
        mean = {k: {m: sum(r[k][m] for r in rows) / len(rows) for m in ("e_y", "vs_truth")}
                for k in ("paper", "blind", "improved")}
        ratio = mean["improved"]["e_y"] / mean["paper"]["e_y"] if mean["paper"]["e_y"] > 0 else None
        print(f"{hand:5s} mean        {mean['paper']['e_y']:10.3f} {mean['blind']['e_y']:7.3f} "
              f"{mean['improved']['e_y']:8.3f}   "
              f"{mean['paper']['vs_truth']:11.3f} {mean['blind']['vs_truth']:7.3f} {mean['improved']['vs_truth']:8.3f}"
              f"   improved / paper e(y): {'n/a (paper 0)' if ratio is None else f'{ratio:.2f}'}")
        summary[hand] = {"train_sets": TRAIN_SETS[hand], "frames": frames, "seeds": seeds, "runs": rows,
                         "mean": mean, "ratio_e_y": ratio}
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
