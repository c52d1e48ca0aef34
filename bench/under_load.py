"""The main job on a busy machine: the demo while busy-loop processes occupy every core.

Runs ``inhand-hub demo --quick`` ``--runs`` times with ``--burners`` busy-loop processes
(default: one per core) beside it, and the full demo ``--full`` times the same way; first, the
baseline: one quick demo on the machine as it is (no burners), in the same process. Each run
is a fresh output folder under ``--out``. Prints per run: whether both hands finished, its
wall time, the steps redone after transient faults (results.json ``retries``) and each hand's
online error; then the totals. The last line is one JSON object with every figure.

    .venv/bin/python -m bench.under_load [--runs 5] [--full 1] [--burners N] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _burn() -> None:  # a process that wants a whole core
    while True:
        pass


def run_demo(out: Path, quick: bool, burners: int) -> dict[str, object]:
    """One demo in a subprocess with ``burners`` busy loops beside it; its figures."""
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_burn, daemon=True) for _ in range(burners)]
    for p in procs:
        p.start()
    cmd = [sys.executable, "-m", "inhand.hub.cli", "demo", "--out", str(out)] + (["--quick"] if quick else [])
    t0 = time.monotonic()
    try:
        with (out.parent / f"{out.name}.log").open("wb") as log:
            code = subprocess.call(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.join(5)
    wall = time.monotonic() - t0
    res: dict[str, object] = {"quick": quick, "burners": burners, "exit": code, "wall_s": round(wall, 1)}
    path = out / "results.json"
    runs = json.loads(path.read_text())["runs"] if path.exists() else []
    hands = sorted({r["hand"] for r in runs})
    res["hands_finished"] = hands
    res["both"] = code == 0 and hands == ["gr2", "m2"]
    retries = {}
    for r in runs:
        retries[r["hand"]] = r.get("retries", {})
    res["retries"] = retries
    res["retries_total"] = sum(sum(v.values()) for v in retries.values())
    res["online_error"] = {f"{r['hand']}/{r['method']}": r["active_mean_error"] for r in runs}
    return res


def _line(label: str, r: dict[str, object]) -> str:
    errs = ", ".join(f"{k} {v:.2f}" for k, v in r["online_error"].items())  # type: ignore[union-attr]
    return (f"{label:<18} {'both hands' if r['both'] else 'INCOMPLETE':<11} {r['wall_s']:>7.1f} s  "
            f"redone {r['retries_total']:>2}  online: {errs}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=5, help="quick demos under load (default 5)")
    ap.add_argument("--full", type=int, default=1, help="full demos under load (default 1)")
    ap.add_argument("--burners", type=int, default=os.cpu_count() or 2,
                    help="busy-loop processes beside each loaded run (default: one per core)")
    ap.add_argument("--out", default="out/bench/under_load", help="folder for the runs' outputs")
    ap.add_argument("--no-baseline", action="store_true", help="skip the unloaded quick demo")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, object] = {"bench": "under_load", "cores": os.cpu_count(), "burners": args.burners}
    if not args.no_baseline:
        base = run_demo(out / "baseline", quick=True, burners=0)
        print(_line("quick, unloaded", base), flush=True)
        results["baseline"] = base
    loaded = []
    for i in range(args.runs):
        r = run_demo(out / f"quick-{i + 1}", quick=True, burners=args.burners)
        print(_line(f"quick {i + 1}/{args.runs}, loaded", r), flush=True)
        loaded.append(r)
    full = []
    for i in range(args.full):
        r = run_demo(out / f"full-{i + 1}", quick=False, burners=args.burners)
        print(_line(f"full {i + 1}/{args.full}, loaded", r), flush=True)
        full.append(r)
    ok_q = sum(bool(r["both"]) for r in loaded)
    ok_f = sum(bool(r["both"]) for r in full)
    print(f"under load ({args.burners} busy loops on {os.cpu_count()} cores): quick demo finished both hands "
          f"in {ok_q} of {len(loaded)}, full demo in {ok_f} of {len(full)}; steps redone: "
          f"{sum(int(r['retries_total']) for r in loaded + full)}")  # type: ignore[call-overload]
    if loaded and "baseline" in results:
        mean_wall = sum(float(r["wall_s"]) for r in loaded) / len(loaded)  # type: ignore[arg-type]
        ratio = mean_wall / float(results["baseline"]["wall_s"])  # type: ignore[index]
        print(f"quick demo wall time: {mean_wall:.1f} s loaded vs {results['baseline']['wall_s']} s unloaded "  # type: ignore[index]
              f"({ratio:.2f}x)")
        results["loaded_over_unloaded_wall"] = round(ratio, 2)
    results.update({"quick_runs": loaded, "full_runs": full, "quick_both": ok_q, "full_both": ok_f})
    print(json.dumps(results))
    return 0 if ok_q == len(loaded) and ok_f == len(full) else 1


if __name__ == "__main__":
    raise SystemExit(main())
