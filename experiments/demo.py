"""The main job (``make demo``): both papers end to end on the digital twin.

For the M2 with a TacThumb (seed 000) and the GR2 with two TacTips (seed 001), both at once, each
in its own hub process (``--serial``: one after the other in this one): the twin (emulated
servo bus + simulated world) and every edge agent run as separate processes, exactly as the
servos and the sensors' Pis do. Each hand's hub grasps through the real
gripper driver on dynamixel-sdk, collects training and test sets over real Zenoh, validates the
papers' method and the improved one (Monte Carlo), runs the papers' offline manipulation on
the test sets, and manipulates online along the papers' trajectories (the stepped one of seed
000, the sinusoid of seed 001), measuring the error against the twin's true pose.

Writes ``OUT/report.md`` (tables beside the papers' figures, and the figures),
``OUT/results.json`` (schema: docs/results.md), the datasets, logs and MCAP recordings of every
run (docs/recording.md) under ``OUT/<hand>/``,
and prints a short summary. ``--quick`` runs smaller sets and shorter trajectories.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from inhand.common import __version__
from inhand.common.atomic import write_text_atomic
from inhand.common.session import StopFlag
from inhand.experiments.end_to_end import GR2_ONLINE_PLACEMENT_MM, plans, run_hand
from inhand.hub.collect import CollectError

log = logging.getLogger(__name__)

RESULTS_SCHEMA = "inhand.results/1"
PART_FILE = "part.json"  # one hand's runs and timings, from a child of a concurrent demo


def _fmt(v: object, nd: int = 2) -> str:
    return "-" if v is None else f"{float(v):.{nd}f}"  # type: ignore[arg-type]


def report_markdown(runs: list[dict], timings: dict[str, dict], quick: bool) -> str:
    lines = [
        "# inhand demo: both papers on the digital twin",
        "",
        f"Software {__version__}; {'quick' if quick else 'full'} run. Everything below was measured "
        "in this run: edge agents and the twin as separate processes, real Zenoh on 127.0.0.1, "
        "the real gripper driver on dynamixel-sdk talking to the emulated servo bus.",
        "",
        "Errors are mean absolute errors against the twin's true pose, in the hand's units. "
        "*passive*: one decision per test move (Monte Carlo over the test set); *offline*: the "
        "papers' virtual environment on the test sets; *online*: the hand moving the object on "
        "the twin, |target - true| per move.",
        "",
        "| hand | method | train sets | passive | offline | online | first 30 | last 30 | paper |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        ref = r.get("paper_note", "")
        u = r["units"]
        lines.append(
            f"| {r['hand'].upper()} | {r['method']} | {r['training_sets']} | {_fmt(r['passive_mean_error'])} {u} "
            f"| {_fmt(r['offline_mean_error'])} {u} | {_fmt(r['active_mean_error'])} {u} "
            f"| {_fmt(r['active_first30_error'])} | {_fmt(r['active_last30_error'])} "
            f"| {ref if r['method'] == 'paper' else ''} |"
        )
    for hand, r in {r["hand"]: r for r in runs}.items():
        offset, sigma = r.get("online_placement_mm") or 0.0, r.get("online_placement_sigma_mm")
        if offset:
            jig = "" if sigma is None else f", the grasp placed within {sigma:g} mm rms of it"
            lines += ["", f"{hand.upper()}: the online runs were a second session on the twin with the object "
                      f"{offset:+g} mm along the placement axis from where the training grasps sat{jig}: "
                      "the twin's calibration to the papers' online conditions "
                      "(docs/twin-calibration.md, *Online*; `--online-placement 0` runs it where the training was)."]
    for r in runs:
        te = r.get("truth_error")
        if r.get("truth") == "camera" and r["method"] == "paper":
            lines += ["", f"{r['hand'].upper()}: scored through the truth camera (an overhead camera, the marker on "
                      "the cylinder's end, `inhand-edge truth`)" + (
                          f"; its readings were {_fmt(te['mean'], 3)} {r['units']} from the twin's exact pose on "
                          f"average, {_fmt(te['max'], 3)} at most, over {te['moves']} moves." if te else
                          "; no reading had the exact pose beside it.")]
    lines += ["", "Passive error by region (the papers' regions):", ""]
    for r in runs:
        regs = ", ".join(f"{k}: {_fmt(v)} {r['units']}" for k, v in r["passive_regions"].items())
        lines.append(f"- {r['hand'].upper()} {r['method']}: {regs}; papers' e(y) (decided vs nominal class): "
                     f"{_fmt(r['passive_decision_error'])} {r['units']}")
    for hand in dict.fromkeys(r["hand"] for r in runs):
        lines += ["", f"## {hand.upper()}", "",
                  f"![online]({hand}/online.png)", "", f"![offline]({hand}/offline.png)", "",
                  f"![passive]({hand}/passive.png)", "",
                  "Timings (s): " + ", ".join(f"{k} {v:.1f}" for k, v in timings.get(hand, {}).items())]
    lines.append("")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true",
                        help="smaller sets, shorter trajectories (about 75 s on 2 idle cores, the full run 5 min)")
    parser.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    parser.add_argument("--hand", choices=("m2", "gr2", "both"), default="both")
    parser.add_argument("--online-placement", type=float, default=None, metavar="MM",
                        help="GR2: put the online grasps MM from the training placement along the palm "
                             f"axis (default: {GR2_ONLINE_PLACEMENT_MM:g}, the twin's calibration to seed 001's "
                             "online figures, docs/twin-calibration.md; 0: where the training was)")
    parser.add_argument("--truth", choices=("world", "camera"), default="world",
                        help="score against the twin's exact pose (default) or through the truth camera: the "
                             "twin renders an overhead camera on a marker on the cylinder's end, inhand-edge truth "
                             "measures it, and the report says how far that was from the exact pose")
    parser.add_argument("--serial", action="store_true",
                        help="run the hands one after the other in this process (default: each hand "
                             "in its own hub process, both at once)")
    parser.add_argument("--no-record", action="store_true",
                        help="do not record the runs (OUT/<hand>/*.mcap, docs/recording.md)")
    # internal: a child of a concurrent demo writes OUT/<hand>/part.json for its parent to merge
    parser.add_argument("--part", action="store_true", help=argparse.SUPPRESS)


def _run_serial(args: argparse.Namespace, out: Path, stop: StopFlag) -> tuple[list[dict], dict[str, dict]]:
    runs: list[dict] = []
    timings: dict[str, dict] = {}
    for plan in plans(args.quick, args.online_placement, args.truth):
        if args.hand not in ("both", plan.hand):
            continue
        print(f"demo: {plan.hand.upper()}: {plan.train_sets} training + {plan.test_sets} test set(s), "
              "collecting over Zenoh through the emulated servos ...", flush=True)
        try:
            res = run_hand(plan, out, stop, record=not args.no_record)
        except CollectError:
            if not stop.is_set():
                raise
            # the collection's own advice (--resume) is for `inhand-hub collect`, not the demo
            print(f"demo: {plan.hand.upper()} interrupted while collecting; nothing of it is kept as a "
                  "result (rerun the demo)", file=sys.stderr, flush=True)
            break
        runs += res["runs"]  # type: ignore[arg-type]
        timings[plan.hand] = res["timings_s"]  # type: ignore[assignment]
        for r in res["runs"]:  # type: ignore[attr-defined]
            print(f"demo: {r['hand'].upper()} {r['method']:<8} passive {_fmt(r['passive_mean_error'])} "
                  f"offline {_fmt(r['offline_mean_error'])} online {_fmt(r['active_mean_error'])} "
                  f"{r['units']}", flush=True)
        redone = sum(res["runs"][0]["retries"].values()) if res["runs"] else 0  # type: ignore[index]
        if redone:
            print(f"demo: {plan.hand.upper()}: {redone} step(s) redone after transient faults (the hand "
                  f"held, the servos re-read; see {out / plan.hand / 'logs'} and results.json 'retries')",
                  flush=True)
        if args.part:
            write_text_atomic(out / plan.hand / PART_FILE,
                              json.dumps({"runs": res["runs"], "timings_s": res["timings_s"]}))
        if stop.is_set():
            break
    return runs, timings


def _run_concurrent(args: argparse.Namespace, out: Path, stop: StopFlag) -> tuple[list[dict], dict[str, dict]]:
    """Each hand in its own hub process (``demo --hand H --part``), both at once.

    Each hand's rig is real time (servos move at their speed, cameras at their frame rate), so
    most of a hand's wall time is waiting; on two cores the hands overlap almost for free. The
    children are started before this process opens any Zenoh session (never fork after one).
    """
    hands = [p.hand for p in plans(args.quick)]
    children: dict[str, subprocess.Popen[bytes]] = {}
    for hand in hands:
        cmd = [sys.executable, "-m", "inhand.hub.cli"]
        if args.log_level:
            cmd += ["--log-level", args.log_level]
        cmd += ["demo", "--hand", hand, "--out", str(out), "--part", "--serial"]
        if args.quick:
            cmd.append("--quick")
        if args.online_placement is not None:
            cmd += ["--online-placement", repr(args.online_placement)]
        cmd += ["--truth", args.truth]
        if args.no_record:
            cmd.append("--no-record")
        # own session: a Ctrl-C reaches this process only, which forwards one SIGTERM (a second
        # signal would make a child abandon its clean shutdown)
        children[hand] = subprocess.Popen(cmd, start_new_session=True)
    try:
        while any(c.poll() is None for c in children.values()):
            if stop.wait(0.2):
                break
    finally:
        for c in children.values():
            if c.poll() is None:
                c.send_signal(signal.SIGTERM)  # each child winds its rig down (StopFlag)
        for hand, c in children.items():
            try:
                c.wait(timeout=60.0)
            except subprocess.TimeoutExpired:
                log.error("demo: the %s hub did not stop within 60 s; killing it", hand)
                c.kill()
                c.wait()
    return merge_parts(out, {hand: c.returncode for hand, c in children.items()})


def merge_parts(out: Path, exit_codes: dict[str, int]) -> tuple[list[dict], dict[str, dict]]:
    """The runs and timings of the hands whose hub process wrote its part and exited 0.

    A hand that failed is named on stderr with where its logs are; the others still count.
    """
    runs: list[dict] = []
    timings: dict[str, dict] = {}
    for hand, code in exit_codes.items():
        part = out / hand / PART_FILE
        if code != 0 or not part.exists():
            print(f"demo: {hand.upper()} did not finish (exit {code}); its logs are under {out / hand / 'logs'}",
                  file=sys.stderr, flush=True)
            continue
        res = json.loads(part.read_text())
        part.unlink()
        runs += res["runs"]
        timings[hand] = res["timings_s"]
    return runs, timings


def main(args: argparse.Namespace) -> int:
    out = Path(args.out)
    hands = ("m2", "gr2") if args.hand == "both" else (args.hand,)
    for hand in hands:  # a rerun replaces the previous run's sets and figures
        shutil.rmtree(out / hand, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    with StopFlag() as stop:
        if args.hand == "both" and not args.serial:
            runs, timings = _run_concurrent(args, out, stop)
        else:
            runs, timings = _run_serial(args, out, stop)
        if args.part:
            return 0 if runs and not stop.is_set() else 1
    elapsed = time.monotonic() - t0
    results = {"schema": RESULTS_SCHEMA, "software_version": __version__, "quick": bool(args.quick),
               "elapsed_s": round(elapsed, 1), "runs": runs, "timings_s": timings}
    write_text_atomic(out / "results.json", json.dumps(results, indent=2))
    write_text_atomic(out / "report.md", report_markdown(runs, timings, args.quick))
    complete = {r["hand"] for r in runs} == set(hands)
    print(f"demo: {'done' if complete else 'INCOMPLETE'} in {elapsed:.0f} s; "
          f"wrote {out / 'report.md'} and {out / 'results.json'}")
    return 0 if complete and not stop.is_set() else 1
