"""The twin's calibration checked the long way: training runs over Zenoh through the emulated gripper.

``bench/calibration.py`` calibrates with the in-process fast path (``inhand-hub synth``).
This script checks the result as the issue asks: the twin and its edge agents as separate
processes (:class:`inhand.twin.rig.TwinRig`), a new grasp per set through the real gripper driver
on the emulated bus, K frames per class gathered over real Zenoh (``inhand.hub.collect``), then
``inhand-hub validate --compare`` on the files, beside the papers' figures.

    .venv/bin/python -m bench.calibration_zenoh --hand gr2 --train 10 --test 5 --out out/zc-gr2
    .venv/bin/python -m bench.calibration_zenoh --hand m2 --train 2 --test 5 --out out/zc-m2

One session only: figures vary between sessions (docs/twin-calibration.md gives the spread).
The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from inhand.common.logs import setup_logging
from inhand.common.session import open_session
from inhand.hub.collect import run_collect
from inhand.hub.config import load_hub_config, load_rig_gripper
from inhand.hub.gripper import make_gripper
from inhand.hub.rig import attach_sensors
from inhand.twin.rig import TwinRig

REPO = Path(__file__).resolve().parents[1]

RIGS = {
    "m2": ("deploy/rigs/m2/hub.toml", "deploy/rigs/m2/twin.toml", ["deploy/rigs/m2/edge-thumb.toml"]),
    "gr2": ("deploy/rigs/gr2/hub.toml", "deploy/rigs/gr2/twin.toml",
            ["deploy/rigs/gr2/edge-left.toml", "deploy/rigs/gr2/edge-right.toml"]),
}
PAPER = {  # the papers' method, published
    "m2": {"e_5_20mm": 0.1, "e_worst_0_5mm": 0.6},
    "gr2": {"e_1_set": 2.1, "e_5_sets": 0.7, "e_10_sets": 0.2},
}


def collect(hand: str, out: Path, n_train: int, n_test: int) -> float:
    hub_toml, twin_toml, edges = RIGS[hand]
    cfg = load_hub_config(REPO / hub_toml)
    t0 = time.monotonic()
    with TwinRig(REPO / twin_toml, [REPO / e for e in edges], out / "logs") as rig:
        g = rig.gripper_config(load_rig_gripper(cfg))
        conf = rig.zenoh_config()
        with open_session(conf) as s, make_gripper(g) as grip:
            ctx = attach_sensors(cfg, s, grip)
            try:
                for name, n in (("train", n_train), ("test", n_test)):
                    for i in range(n):
                        grip.release()  # a new grasp per set: the papers' sets were separate runs
                        grip.grasp()
                        run_collect(ctx, out / name, i + 1, resume=True)
            finally:
                ctx.fusion.close()
    return time.monotonic() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hand", choices=tuple(RIGS), default="gr2")
    ap.add_argument("--train", type=int, default=10)
    ap.add_argument("--test", type=int, default=5)
    ap.add_argument("--iterations", type=int, default=1000)
    ap.add_argument("--out", default="out/calibration-zenoh")
    a = ap.parse_args()
    setup_logging("WARNING")
    out = Path(a.out) / a.hand
    collect_s = collect(a.hand, out, a.train, a.test)
    sets = ",".join(str(n) for n in (1, 5, 10) if n <= a.train) or "1"
    cmd = [sys.executable, "-m", "inhand.hub.cli", "--log-level", "WARNING", "validate",
           "--train", *sorted(str(p) for p in (out / "train").glob("set_*.npz")),
           "--test", *sorted(str(p) for p in (out / "test").glob("set_*.npz")),
           "--method", "paper", "improved", "--iterations", str(a.iterations),
           "--out", str(out / "validate"), "--compare", "--sets", sets, "--no-figures"]
    subprocess.run(cmd, cwd=REPO, check=True)
    res = json.loads((out / "validate" / "results.json").read_text())
    figures = {"hand": a.hand, "train_sets": a.train, "test_sets": a.test, "collect_s": round(collect_s, 1),
               "paper_published": PAPER[a.hand], "methods": {}}
    for r in res["methods"]:
        name = r["method"]
        figures["methods"][name] = {
            "decision_error": r["mean_decision_error"], "estimate_error": r["mean_error"],
            "regions": {k: v["decision_error"] for k, v in (r.get("regions") or {}).items()},
        }
        print(f"{a.hand} {name:>9}: e = {r['mean_decision_error']:.3f} (papers' measure), "
              f"vs true pose {r['mean_error']:.3f} {r['units']}")
    figures["compare"] = [{"method": c["method"], "n_sets": c["n_sets"],
                           "decision_error": c["mean_decision_error"], "estimate_error": c["mean_error"]}
                          for c in res.get("compare") or []]
    for c in figures["compare"]:
        print(f"  {c['method']:>9} with {c['n_sets']:>2} set(s): e = {c['decision_error']:.3f}, "
              f"vs true pose {c['estimate_error']:.3f}")
    print(f"published (papers' method): {PAPER[a.hand]}; collected over Zenoh in {collect_s:.0f} s")
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
