"""What every experiment shares: its output folder, progress, scoring, results.json and report.md.

An experiment module fills an :class:`Experiment` (result rows, markdown sections, figures,
timings) and the runner writes ``OUT/results.json`` (schema ``inhand.results/1``, the demo's,
with the additions of docs/experiments.md) and ``OUT/report.md``. Whatever finished before a
Ctrl-C is written too, marked ``"interrupted": true``.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, is_dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from inhand.common import __version__
from inhand.common.session import StopFlag
from inhand.experiments.rig import OnlineGrasp, RigSession
from inhand.hub.config import HubConfig
from inhand.hub.dataset import Dataset
from inhand.hub.manipulation.controller import Controller
from inhand.hub.manipulation.loop import ManipulationRun
from inhand.hub.perception.validate import ValidationResult

log = logging.getLogger(__name__)

RESULTS_SCHEMA = "inhand.results/1"


@dataclass(frozen=True)
class PlanBase:
    """What every experiment's plan shares (each adds its own sizes): the pipelines compared
    and the direction the training sets are stepped in."""

    methods: tuple[str, ...] = ("paper", "improved")
    # Training sets step up and down in turn, as the demo's (experiments/end_to_end.py HandPlan): the
    # hand rolls the object both ways online, and a model trained one way misreads the other.
    direction: Literal["up", "alternate"] = "alternate"
    # A condition's online runs from one grasp, the hand returning the object to the start
    # between them (seed 001: "five successive runs"), or each from a new grasp.
    online_grasp: OnlineGrasp = "successive"

    def regrasp(self, first: bool) -> bool:
        """Whether an online run grasps afresh: always with "each"; with "successive" only the
        ``first`` run of its condition."""
        return self.online_grasp == "each" or first

    def grasp_text(self, condition: str = "condition") -> str:
        """How the online runs were grasped, for a report's introduction."""
        if self.online_grasp == "each":
            return "each online run from a new grasp"
        return (f"the online runs of a {condition} from one grasp, shared by the pipelines, the hand bringing "
                "the object back to the start between runs (seed 001: \"five successive runs\")")


@dataclass
class Experiment:
    """The state of one experiment while it runs; ``say`` reports progress on stderr."""

    name: str
    out: Path
    quick: bool
    stop: StopFlag | None = None
    plan: Any = None
    title: str = ""
    intro: str = ""
    runs: list[dict[str, Any]] = field(default_factory=list)
    sections: list[str] = field(default_factory=list)
    figures: dict[str, str] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    interrupted: bool = False
    _t0: float = field(default_factory=time.monotonic)

    def say(self, msg: str) -> None:
        print(f"{self.name}: {msg}", file=sys.stderr, flush=True)

    @contextmanager
    def timed(self, key: str) -> Iterator[None]:
        """Adds the wall time of the block to ``timings[key]`` (s)."""
        t = time.monotonic()
        try:
            yield
        finally:
            self.timings[key] = round(self.timings.get(key, 0.0) + time.monotonic() - t, 1)

    def session(self, cfg: HubConfig, twin: Path, logdir: Path) -> RigSession:
        """A twin session of this experiment (stopped by its flag; retries are recorded)."""
        return RigSession(cfg, twin, logdir, self.stop, on_retry=self._retried)

    def _retried(self, what: str) -> None:
        self.extra.setdefault("retried", []).append(what)
        self.say(f"redoing after a transient failure: {what}")

    def figure(self, key: str, path: Path) -> str:
        """Record a figure; returns its path relative to the output folder (for markdown)."""
        rel = str(Path(path).relative_to(self.out))
        self.figures[key] = rel
        return rel

    @property
    def elapsed_s(self) -> float:
        return time.monotonic() - self._t0

    def results(self) -> dict[str, Any]:
        plan = asdict(self.plan) if is_dataclass(self.plan) and not isinstance(self.plan, type) else self.plan
        return {"schema": RESULTS_SCHEMA, "experiment": self.name, "software_version": __version__,
                "quick": self.quick, "interrupted": self.interrupted, "elapsed_s": round(self.elapsed_s, 1),
                "plan": plan, "runs": self.runs, "timings_s": self.timings, "figures": self.figures,
                **self.extra}

    def write(self) -> tuple[Path, Path]:
        self.out.mkdir(parents=True, exist_ok=True)
        res = self.out / "results.json"
        res.write_text(json.dumps(_jsonable(self.results()), indent=2, allow_nan=False))
        rep = self.out / "report.md"
        head = [f"# {self.title or self.name}", "",
                f"Software {__version__}; {'quick' if self.quick else 'full'} run"
                f"{' (INTERRUPTED: partial results)' if self.interrupted else ''}; "
                f"{self.elapsed_s / 60:.1f} min on this machine. Every figure below was measured in this run "
                "on the twin: edge agents and the twin as separate processes, real Zenoh on 127.0.0.1, the "
                "real gripper driver on dynamixel-sdk talking to the emulated servo bus. Errors are against "
                "the twin's true pose.", ""]
        if self.intro:
            head += [self.intro, ""]
        timing = ["", "Timings (s): " + ", ".join(f"{k} {v:.0f}" for k, v in self.timings.items()), ""]
        rep.write_text("\n".join(head + self.sections + timing))
        return res, rep


def _jsonable(x: Any) -> Any:
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, Path):
        return str(x)
    return x


# --- scoring ---------------------------------------------------------------------------------


def spread(values: Sequence[float]) -> float:
    """The papers' "±": the standard deviation between runs (n-1); 0 for a single run."""
    v = np.asarray(values, dtype=np.float64)
    return float(v.std(ddof=1)) if v.size > 1 else 0.0


def online_summary(runs: Sequence[ManipulationRun]) -> dict[str, Any]:
    """Mean and spread over runs of each run's trajectory errors (the fields of Table II)."""
    if not runs:
        return {}
    per = [r.summary() for r in runs]
    out: dict[str, Any] = {}
    for key, field_name in (("mean_error", "active_mean_error"), ("first30_error", "active_first30_error"),
                            ("last30_error", "active_last30_error"), ("estimate_error", "active_estimate_error")):
        vals = [p[key] for p in per]
        out[field_name] = float(np.mean(vals))
        out[f"{field_name}_spread"] = spread(vals)
    out["n_runs"] = len(runs)
    out["moves"] = int(runs[0].targets.size)
    out["online_runs"] = [{k: round(v, 4) for k, v in p.items()} for p in per]
    for row, r in zip(out["online_runs"], runs, strict=True):
        placed = r.extras.get("placement_mm")
        if isinstance(placed, int | float):
            row["placement_mm"] = round(float(placed), 4)  # the twin's, where that run's grasp held it
    return out


def training_placement_mm(datasets: Sequence[Dataset]) -> float | None:
    """The mean placement (mm, the twin's truth) over the frames of training ``datasets``, or
    None if they hold no placement (collected without the twin's ground truth)."""
    vals = []
    for d in datasets:
        if d.true_pose is None or "placement_mm" not in d.true_pose_fields:
            return None
        vals.append(d.true_pose[:, d.true_pose_fields.index("placement_mm")])
    if not vals:
        return None
    v = np.concatenate(vals)
    return float(v.mean()) if v.size and np.isfinite(v).all() else None


def grasp_offset_mm(row: Mapping[str, Any]) -> float | None:
    """A row's online grasps' mean offset (mm) from its training placement, or None."""
    trained = row.get("training_placement_mm")
    placed = [r["placement_mm"] for r in row.get("online_runs", []) if "placement_mm" in r]
    if trained is None or not placed:
        return None
    return float(np.mean(placed)) - float(trained)


def ideal_error(targets: np.ndarray, class_values: np.ndarray, start_class: int, max_step: int) -> float:
    """The trajectory error of a hand that always knows where the object is: the same
    controller (``round(target - position)`` classes, at most ``max_step`` per move, inside the
    range) fed the true class. What no perception can beat on this trajectory: the quantisation
    to classes and, where the target moves faster than ``max_step`` per move, the lag."""
    v = np.asarray(class_values, dtype=np.float64)
    spacing = (v[-1] - v[0]) / (v.size - 1)
    ctl = Controller(v.size, max_step)
    pos, errs = int(start_class), []
    for target in np.asarray(targets, dtype=np.float64):
        pos += ctl.command((target - v[0]) / spacing, float(pos), pos)
        errs.append(abs(target - v[pos]))
    return float(np.mean(errs))


def passive_summary(result: ValidationResult | None) -> dict[str, Any]:
    if result is None:
        return {"passive_mean_error": None}
    return {"passive_mean_error": result.mean_error, "passive_decision_error": result.mean_decision_error,
            "passive_regions": {k: r.error for k, r in result.regions.items()}}


def run_entry(*, hand: str, obj: str, method: str, training_sets: int, units: str,
              passive: ValidationResult | None, online: Sequence[ManipulationRun],
              paper: Mapping[str, Any] | None, **extra: Any) -> dict[str, Any]:
    """One ``runs`` row: a condition (hand, object, method, training) scored over its online runs."""
    row: dict[str, Any] = {"hand": hand, "object": obj, "method": method,
                           "perception": "paper" if method == "paper" else "improved",
                           "training_sets": training_sets, "units": units}
    row.update(passive_summary(passive))
    row.update({"active_mean_error": None, "active_first30_error": None, "active_last30_error": None})
    row.update(online_summary(online))
    row.update(extra)
    row["paper"] = dict(paper or {})
    return row


# --- markdown --------------------------------------------------------------------------------


def fmt(v: Any, nd: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{float(v):.{nd}f}"


def pm(row: Mapping[str, Any], key: str, nd: int = 1) -> str:
    """``mean ± spread`` of a row's field, as the papers print it."""
    v = row.get(key)
    if v is None:
        return "-"
    s = row.get(f"{key}_spread")
    return f"{fmt(v, nd)} ± {fmt(s, nd)}" if s is not None and row.get("n_runs", 1) > 1 else fmt(v, nd)


def paper_pm(row: Mapping[str, Any], key: str, nd: int = 1) -> str:
    p = row.get("paper") or {}
    if key not in p:
        return ""
    s = p.get(f"{key}_spread")
    return f"{p[key]:.{nd}f}" + (f" ± {s:.{nd}f}" if s is not None else "")


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)
