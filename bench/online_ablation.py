"""Which part of the "improved" pipeline helps or hurts online: model vs filter, one rig.

On the GR2 twin (the twin and both edge agents as separate processes, real Zenoh, the real
gripper driver on the emulated bus): one grasp, N training sets collected over Zenoh, then the
same sinusoid followed online with each combination of location model (papers' histograms or
the improved model) and filter (papers': MAP, uniform fill; + motion kernel; + local
estimate). Prints per variant the online error |target - true| and the belief error
|estimate - true| (degrees, against the twin's true pose); the last line is one JSON object.

    .venv/bin/python -m bench.online_ablation [--sets 3] [--frames 5] [--moves 60]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
from pathlib import Path

from inhand.common.logs import setup_logging
from inhand.common.session import open_session
from inhand.experiments.end_to_end import fit
from inhand.hub.collect import run_collect
from inhand.hub.config import load_hub_config, load_rig_gripper
from inhand.hub.dataset import load_feature_sets
from inhand.hub.gripper import make_gripper
from inhand.hub.manipulation.loop import FilterConfig, manipulate
from inhand.hub.manipulation.online import (
    RigEnvironment,
    make_targets,
    motion_kernel,
)
from inhand.hub.rig import attach_sensors
from inhand.twin.rig import TwinRig

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sets", type=int, default=3)
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--moves", type=int, default=60)
    ap.add_argument("--out", default="out/online-ablation")
    a = ap.parse_args()
    setup_logging("WARNING")
    out = Path(a.out)
    shutil.rmtree(out, ignore_errors=True)
    cfg = load_hub_config(REPO / "deploy/rigs/gr2/hub.toml")
    cfg = dataclasses.replace(
        cfg, collect=dataclasses.replace(cfg.collect, frames_per_class=a.frames),
        manipulate=dataclasses.replace(cfg.manipulate, moves=a.moves))
    edges = [REPO / "deploy/rigs/gr2/edge-left.toml", REPO / "deploy/rigs/gr2/edge-right.toml"]
    figures: dict[str, dict[str, float]] = {}
    with TwinRig(REPO / "deploy/rigs/gr2/twin.toml", edges, out / "logs") as rig:
        g = rig.gripper_config(load_rig_gripper(cfg))
        conf = rig.zenoh_config()
        with open_session(conf) as s, make_gripper(g) as grip:
            ctx = attach_sensors(cfg, s, grip)
            try:
                grip.grasp()
                train, _ = load_feature_sets(run_collect(ctx, out / "train", a.sets))
                models = {"paper": fit("paper", train), "improved": fit("improved", train)}
                k = motion_kernel(train)
                variants = {
                    "paper model, paper filter": ("paper", FilterConfig()),
                    "paper model, motion kernel": ("paper", FilterConfig(kernel=k)),
                    "improved model, paper filter": ("improved", FilterConfig()),
                    "improved model, local estimate": ("improved", FilterConfig(estimator="local")),
                    "improved model, kernel + local": ("improved", FilterConfig(kernel=k, estimator="local")),
                }
                targets = make_targets(cfg)
                for name, (m, fc) in variants.items():
                    grip.move_to_class(train.n_classes // 2)
                    run = manipulate(RigEnvironment(ctx, a.frames), models[m], targets,
                                     train.class_values, fc, units="deg")
                    sm = run.summary()
                    figures[name] = {"online_error": sm["mean_error"], "belief_error": sm["estimate_error"]}
                    print(f"{name:32s} online {sm['mean_error']:.2f} deg, belief {sm['estimate_error']:.2f} deg",
                          flush=True)
            finally:
                ctx.fusion.close()
    base = figures["paper model, paper filter"]["online_error"]
    print(json.dumps({"bench": "online_ablation", "hand": "gr2", "sets": a.sets, "frames": a.frames,
                      "moves": a.moves, "variants": figures,
                      "ratio_to_paper": {k: v["online_error"] / base for k, v in figures.items()}}))


if __name__ == "__main__":
    main()
