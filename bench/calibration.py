"""The twin's calibration against the seed papers: the papers' method (and the improved one) on
twin data collected as the papers collected theirs, side by side with the published figures.

Protocols (sets from :mod:`inhand.twin.synth`: the real renderer, detector and tracker on every
frame; Monte Carlo of :mod:`inhand.hub.perception.validate`, 1,000 decisions per class, each from all
frames of one random test move):

- M2 / TacThumb, 25 mm cylinder (seed 000 Sec. IV-B, Fig. 8): 1 training set and 10 test sets
  of 40 classes x 15 frames; e(y) over 0-5 mm (near the tip) and 5-20 mm.
- GR2 / two TacTips, 20 mm cylinder (seed 001 Sec. IV-B, Fig. 7): 15 sets of 40 x 10 frames,
  10 for training, 5 for testing; 1, 5 and 10 training sets (the mean over the disjoint groups
  of the 10 training files: each file alone, the two halves, all ten); the -6..18 deg mid range.
- GR2, 25, 30, 35 mm cylinders (seed 001 Table I): the same with 10 training sets
  (``deploy/rigs/gr2/twin-<d>mm.toml``).

Every figure is the mean over ``--seeds`` independent twin sessions (config seeds 0..N-1): one
session is one draw of the placement errors, and the papers' figures are single draws too.
Errors in mm / deg: "e" is the papers' decision error |class value - decided class value|;
"est" the continuous estimate against the twin's true pose. Timings: wall clock
(``time.perf_counter``) on this machine, the twin camera's clock is simulated (20 fps).

    .venv/bin/python -m bench.calibration [--seeds N] [--iterations N] [--only m2,gr2-20,...]

The last line printed is one JSON object with every figure (the papers' method is the
baseline, measured in the same run).
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from inhand.hub.gripper.hand import get_hand
from inhand.hub.perception.features import FeatureSet
from inhand.hub.validate_cmd import CompareRow, compare_training_sets
from inhand.twin.config import load_twin_config
from inhand.twin.synth import synth_sets

RIGS = Path(__file__).resolve().parents[1] / "deploy" / "rigs"

#: The published figures (seed 000 Sec. IV-B; seed 001 Sec. IV-B and Table I).
PAPER = {
    "m2": {"5-20 mm": 0.1, "0-5 mm max": 0.6},
    "gr2-20": {1: 2.1, 5: 0.7, 10: 0.2, "table_i_10": 0.4, "mid_10": 0.3},
    "gr2-25": {10: 0.1},
    "gr2-30": {10: 0.1},
    "gr2-35": {10: 0.0},
}
CASES = {
    "m2": ("m2/twin.toml", 1, 10, (1,)),
    "gr2-20": ("gr2/twin.toml", 10, 5, (1, 5, 10)),
    "gr2-25": ("gr2/twin-25mm.toml", 10, 5, (10,)),
    "gr2-30": ("gr2/twin-30mm.toml", 10, 5, (10,)),
    "gr2-35": ("gr2/twin-35mm.toml", 10, 5, (10,)),
}
METHODS = ("paper", "improved")


def run_case(name: str, seeds: int, iterations: int) -> dict[str, Any]:
    """Every (method, n sets) of one case, averaged over seeds; with the per-seed figures."""
    path, n_train, n_test, counts = CASES[name]
    base = load_twin_config(RIGS / path)
    regions = dict(get_hand(base.rig.hand).regions)
    per_seed: list[list[CompareRow]] = []
    synth_s = frames = 0.0
    fit_s = 0.0
    for seed in range(seeds):
        cfg = replace(base, seed=seed)
        t0 = time.perf_counter()
        data = [d.feature_set(group=i) for i, d in enumerate(synth_sets(cfg, n_train + n_test))]
        synth_s += time.perf_counter() - t0
        frames += sum(d.X.shape[0] for d in data)
        test = FeatureSet.concat(data[n_train:])
        t1 = time.perf_counter()
        rows, _ = compare_training_sets(METHODS, data[:n_train], test, counts, groups="disjoint",
                                        iterations=iterations, seed=seed, regions=regions)
        fit_s += time.perf_counter() - t1
        per_seed.append(rows)
        print(f"  {name} seed {seed}: " + ", ".join(
            f"{r.method}/{r.n_sets}: e {r.mean_decision_error:.3f}" for r in rows), flush=True)
    out: dict[str, Any] = {"config": f"deploy/rigs/{path}", "seeds": seeds, "train_files": n_train,
                           "test_files": n_test, "units": test.units,
                           "class_values": test.class_values.tolist(), "rows": []}
    for k, r0 in enumerate(per_seed[0]):
        rs = [rows[k] for rows in per_seed]
        pc = np.mean([r.per_class_decision for r in rs], axis=0)
        row = {
            "method": r0.method, "n_sets": r0.n_sets,
            "e": float(np.mean([r.mean_decision_error for r in rs])),
            "est": float(np.mean([r.mean_error for r in rs])),
            "e_per_seed": [round(r.mean_decision_error, 4) for r in rs],
            "regions_e": {k2: float(np.mean([r.regions[k2][1] for r in rs])) for k2 in r0.regions},
            "regions_e_max": {k2: float(pc[_in_region(test.class_values, *regions[k2])].max())
                              for k2 in r0.regions if _in_region(test.class_values, *regions[k2]).any()},
            "per_class_e": [round(float(v), 4) for v in pc],
            "accuracy": float(np.mean([r.accuracy for r in rs])),
        }
        out["rows"].append(row)
    out["synth_s"] = round(synth_s, 1)
    out["synth_frames_per_s"] = round(frames / synth_s, 1)
    out["validate_s"] = round(fit_s, 1)
    return out


def _in_region(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return (values >= lo) & (values < hi)


def _row(case: dict[str, Any], method: str, n: int) -> dict[str, Any]:
    return next(r for r in case["rows"] if r["method"] == method and r["n_sets"] == n)


def table(results: dict[str, dict[str, Any]]) -> str:
    """The reproduced figures, paper beside twin, both methods (markdown)."""
    lines = ["| case | figure | paper (published) | twin, paper's method | twin, improved | improved / paper |",
             "|---|---|---|---|---|---|"]

    def add(case: str, label: str, published: float | str, p: float, i: float, unit: str) -> None:
        ratio = f"{i / p:.2f}" if p > 0 else "-"
        lines.append(f"| {case} | {label} | {published} {unit} | {p:.3f} {unit} | {i:.3f} {unit} | {ratio} |")

    if "m2" in results:
        c = results["m2"]
        p, i = _row(c, "paper", 1), _row(c, "improved", 1)
        add("M2, 25 mm, 1 set", "e over 5-20 mm", 0.1, p["regions_e"]["5-20 mm"], i["regions_e"]["5-20 mm"], "mm")
        add("M2, 25 mm, 1 set", "e, worst location in 0-5 mm", 0.6, p["regions_e_max"]["0-5 mm"],
            i["regions_e_max"]["0-5 mm"], "mm")
        add("M2, 25 mm, 1 set", "e over 0-5 mm (mean)", "-", p["regions_e"]["0-5 mm"], i["regions_e"]["0-5 mm"], "mm")
        add("M2, 25 mm, 1 set", "e, all 40 locations", "-", p["e"], i["e"], "mm")
        add("M2, 25 mm, 1 set", "estimate vs true pose", "-", p["est"], i["est"], "mm")
    if "gr2-20" in results:
        c = results["gr2-20"]
        for n in (1, 5, 10):
            p, i = _row(c, "paper", n), _row(c, "improved", n)
            add("GR2, 20 mm", f"e, {n} training set{'s' if n > 1 else ''}", PAPER["gr2-20"][n], p["e"], i["e"], "deg")
        p, i = _row(c, "paper", 10), _row(c, "improved", 10)
        add("GR2, 20 mm", "e, -6..18 deg, 10 sets", 0.3, p["regions_e"]["-6 to 18 deg"],
            i["regions_e"]["-6 to 18 deg"], "deg")
        add("GR2, 20 mm", "estimate vs true pose, 10 sets", "-", p["est"], i["est"], "deg")
    for d in (25, 30, 35):
        key = f"gr2-{d}"
        if key in results:
            p, i = _row(results[key], "paper", 10), _row(results[key], "improved", 10)
            add(f"GR2, {d} mm", "e, 10 sets (Table I)", PAPER[key][10], p["e"], i["e"], "deg")
    if "gr2-20" in results:
        p, i = _row(results["gr2-20"], "paper", 10), _row(results["gr2-20"], "improved", 10)
        add("GR2, 20 mm", "e, 10 sets (Table I)", 0.4, p["e"], i["e"], "deg")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=4, help="twin sessions per case (default 4)")
    ap.add_argument("--iterations", type=int, default=1000, help="Monte Carlo decisions per class")
    ap.add_argument("--only", default=",".join(CASES), help=f"cases, comma separated ({','.join(CASES)})")
    ap.add_argument("--json-out", default="", help="also write the JSON figures to this file")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    logging.getLogger("inhand.hub.perception.improved").setLevel(logging.ERROR)
    t0 = time.perf_counter()
    results = {}
    for name in [n.strip() for n in args.only.split(",") if n.strip()]:
        if name not in CASES:
            ap.error(f"unknown case {name!r}; known: {', '.join(CASES)}")
        print(f"{name}: {args.seeds} seed(s) ...", flush=True)
        results[name] = run_case(name, args.seeds, args.iterations)
        c = results[name]
        print(f"{name}: synth {c['synth_s']} s ({c['synth_frames_per_s']} frames/s, all sensors, "
              f"real render+detect+track), validation {c['validate_s']} s", flush=True)
    print()
    print(table(results))
    summary: dict[str, Any] = {"clock": "time.perf_counter wall; twin camera clock simulated at 20 fps",
                               "seeds": args.seeds, "iterations": args.iterations,
                               "elapsed_s": round(time.perf_counter() - t0, 1), "published": {
                                   k: {str(kk): vv for kk, vv in v.items()} for k, v in PAPER.items()}}
    for name, c in results.items():
        summary[name] = {
            f"{r['method']}_{r['n_sets']}": {"e": round(r["e"], 4), "est": round(r["est"], 4),
                                             **{f"e[{k}]": round(v, 4) for k, v in r["regions_e"].items()},
                                             **{f"max[{k}]": round(v, 4) for k, v in r["regions_e_max"].items()}}
            for r in c["rows"]
        }
        summary[name]["synth_frames_per_s"] = c["synth_frames_per_s"]
    if args.json_out:
        Path(args.json_out).write_text(json.dumps({"summary": summary, "cases": results}, indent=1) + "\n")
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
