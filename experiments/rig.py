"""One twin session of an experiment: the rig as separate processes, this process the hub.

:class:`RigSession` brings up :class:`inhand.twin.rig.TwinRig` (the twin's servo bus and world,
one edge agent per sensor), opens the hub's Zenoh session and the real gripper driver on the
emulated bus, and attaches the sensors. It then collects training/test sets (a new grasp per
set, as the papers' sets were separate runs) and runs online manipulation, measuring against
the twin's true pose: each run from a new grasp, or (``regrasp=False``) from the grasp the
previous run left, the hand first bringing the object back to the start class (seed 001's
"five successive runs of the experiment", :data:`OnlineGrasp`).

Twin configs that differ from the shipped ones (another placement, another seed) are written
next to the results by :func:`inhand.twin.rig.write_twin_config`, so every run can be repeated from the files.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Literal, TypeVar

import numpy as np

from inhand.common.errors import InhandError
from inhand.common.progress import Progress
from inhand.common.session import StopFlag
from inhand.hub import transient
from inhand.hub.config import HubConfig, load_hub_config, load_rig_gripper
from inhand.hub.fusion import SensorLostError
from inhand.hub.gripper import make_gripper
from inhand.hub.gripper.calibrate import calibrate
from inhand.hub.gripper.calibration import save_calibration
from inhand.hub.manipulation.loop import FilterConfig, ManipulationRun
from inhand.hub.perception.improved import LocationMethod
from inhand.hub.rig import Rig, open_rig
from inhand.hub.tasks import collect_task, steer
from inhand.twin.rig import REPO, TwinRig

log = logging.getLogger(__name__)

T = TypeVar("T")

#: How an experiment's online runs of one condition are grasped: "successive" grasps once per
#: condition and runs every run (and every pipeline) from that grasp, the hand returning the
#: object to the start between runs (seed 001 Fig. 10: "five successive runs of the
#: experiment"); "each" regrasps before every run (a new placement each time).
OnlineGrasp = Literal["successive", "each"]

#: What a loaded shared machine does to a twin session now and then (a process starved for a
#: second: a missed status packet, a sensor's liveliness lapsing). A set or run that hits one is
#: redone from a new grasp, at most this many times; anything else is raised at once.
TRANSIENT: tuple[type[Exception], ...] = (*transient.TRANSIENT, SensorLostError)
ATTEMPTS = transient.ATTEMPTS

RIGS = REPO / "deploy" / "rigs"
EDGES: dict[str, tuple[Path, ...]] = {
    "m2": (RIGS / "m2" / "edge-thumb.toml",),
    "gr2": (RIGS / "gr2" / "edge-left.toml", RIGS / "gr2" / "edge-right.toml"),
}


class ExperimentError(InhandError, RuntimeError):
    """An experiment cannot go on; the message says which session and what to do."""


class Interrupted(InhandError):
    """Ctrl-C / SIGTERM during an experiment: what finished is still written."""


def hub_config(path: Path, *, frames: int | None = None, moves: int | None = None,
               object_name: str | None = None, diameter_mm: float | None = None,
               direction: Literal["up", "alternate"] | None = None) -> HubConfig:
    """A hub config with the experiment's overrides: frames per class (and per decision), the
    trajectory length (sinusoid moves / stepped hold), the training sets' direction ("up", or
    "alternate" up and down) and, for the M2 whose classes do not depend on the cylinder, the
    object's name and diameter."""
    cfg = load_hub_config(path)
    if direction is not None:
        cfg = dataclasses.replace(cfg, collect=dataclasses.replace(cfg.collect, direction=direction))
    if frames is not None:
        cfg = dataclasses.replace(cfg, collect=dataclasses.replace(cfg.collect, frames_per_class=frames))
    if moves is not None:
        m = cfg.manipulate
        m = (dataclasses.replace(m, hold=moves) if m.trajectory == "stepped"
             else dataclasses.replace(m, moves=moves))
        cfg = dataclasses.replace(cfg, manipulate=m)
    if object_name is not None or diameter_mm is not None:
        o = cfg.object
        cfg = dataclasses.replace(cfg, object=dataclasses.replace(
            o, name=object_name or o.name, diameter_mm=o.diameter_mm if diameter_mm is None else diameter_mm))
    return cfg


def attach_hub(rig: TwinRig, cfg: HubConfig, stack: contextlib.ExitStack, calibration: Path | None = None) -> Rig:
    """The hub's side of a running ``rig``: its Zenoh session, the real gripper driver on the
    emulated bus and the sensors (and the twin's truth), all closed by ``stack``. The hand's
    calibration: the file ``calibration`` (see :func:`calibrate_twin_hand`), else the config's
    (a calibration saved for a real hand is not the twin's)."""
    gcfg = rig.gripper_config(load_rig_gripper(cfg))
    if calibration is None:
        return stack.enter_context(open_rig(cfg, rig.zenoh_config(), gcfg, calibration=None))
    gcfg = dataclasses.replace(gcfg, calibration=str(calibration))
    return stack.enter_context(open_rig(cfg, rig.zenoh_config(), gcfg))  # the saved file


def calibrate_twin_hand(rig: TwinRig, cfg: HubConfig, path: Path) -> Path:
    """What a lab does before its first run (``inhand-hub gripper calibrate``): find the hand's
    limits, directions and grasp on its bus, save them to ``path``, and open the hand again."""
    gcfg = rig.gripper_config(load_rig_gripper(cfg))
    with make_gripper(gcfg, None) as g:
        cal = calibrate(g)
        g.release()
    save_calibration(cal, path)
    return path


class RigSession:
    """``with RigSession(cfg, twin_toml, logdir, stop) as rs: rs.collect(...); rs.online(...)``."""

    def __init__(self, cfg: HubConfig, twin: Path, logdir: Path, stop: StopFlag | None = None,
                 on_retry: Callable[[str], None] | None = None) -> None:
        self.cfg = cfg
        self.twin = Path(twin)
        self.logdir = Path(logdir)
        self.stop = stop
        self._stack = contextlib.ExitStack()
        self.rig: TwinRig | None = None
        self.ctx: Rig | None = None
        self.retries = 0  # sets or runs redone after a transient failure
        self.on_retry = on_retry

    def __enter__(self) -> RigSession:
        try:
            self.rig = self._stack.enter_context(TwinRig(self.twin, EDGES[self.cfg.rig.hand], self.logdir))
            ctx = attach_hub(self.rig, self.cfg, self._stack)
            if ctx.truth is None:
                raise ExperimentError(f"{self.twin}: the twin publishes no ground truth; the experiments "
                                      "score against the twin's true pose")
            self.ctx = ctx
        except BaseException:
            self._stack.close()
            raise
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        rig = self.rig
        self._stack.close()  # sensors, gripper, session, then the processes
        self.ctx = None
        if exc is None and rig is not None and rig.procs:
            rig.check()

    def _context(self) -> Rig:
        if self.ctx is None:
            raise RuntimeError("RigSession used outside its with-block")
        return self.ctx

    def _check_stop(self) -> None:
        if self.stop is not None and self.stop.is_set():
            raise Interrupted("interrupted")

    def attempt(self, label: str, fn: Callable[[], T]) -> T:
        """``fn()``, redone from a new grasp after a transient failure (:data:`TRANSIENT`)."""
        for k in range(1, ATTEMPTS + 1):
            self._check_stop()
            try:
                return fn()
            except TRANSIENT as exc:
                if k == ATTEMPTS:
                    raise ExperimentError(
                        f"{label}: failed {ATTEMPTS} times ({exc}); the machine may be overloaded: see the "
                        f"logs in {self.logdir} and rerun when it is quieter") from exc
                self.retries += 1
                if self.on_retry is not None:
                    self.on_retry(f"{label}: {exc}")
                log.warning("%s: %s; redoing it (attempt %d of %d)", label, exc, k + 1, ATTEMPTS)
                ctx = self._context()
                ctx.fusion.wait_alive(self.cfg.collect.online_timeout_s)
        raise AssertionError("unreachable")

    def regrasp(self) -> None:
        """Release and grasp again: a new placement of the object, as a new run on the hand."""
        g = self._context().gripper
        g.release()
        g.grasp()

    def attempt_run(self, label: str, start_class: int, regrasp: bool, body: Callable[[], T]) -> T:
        """An online run ``body()`` through :meth:`attempt`, readied first: a new grasp if
        ``regrasp`` (or if the hand holds nothing, or when redoing it after a transient failure:
        the hand's state is not known then), then the object to ``start_class``."""
        tries = 0

        def one() -> T:
            nonlocal tries
            tries += 1
            g = self._context().gripper
            if regrasp or tries > 1 or not g.state().grasped:
                self.regrasp()
            g.move_to_class(start_class)
            return body()

        return self.attempt(label, one)

    def collect(self, out: Path, sets: int, label: str) -> list[Path]:
        """``sets`` sets into ``out`` (set_01.npz ...), a new grasp before each."""
        ctx = self._context()
        n = ctx.gripper.state().n_classes
        progress = Progress(sets * n, label)
        files: list[Path] = []
        for i in range(sets):
            def one(i: int = i) -> list[Path]:
                self.regrasp()
                return collect_task(ctx, out, i + 1, resume=True, stop=self.stop, progress=progress,
                                    go_home=False)  # the next set regrasps

            files = self.attempt(f"{label} set {i + 1}", one)
        return files

    def online(self, model: LocationMethod, filt: FilterConfig, targets: np.ndarray,
               class_values: np.ndarray, start_class: int, label: str, *,
               regrasp: bool = True) -> ManipulationRun:
        """One online run starting at ``start_class``: from a new grasp, or with ``regrasp=False``
        from the grasp the hand holds (grasping first if it holds none), the object brought back
        to ``start_class`` by the gripper's own moves. A run redone after a transient failure
        always starts from a new grasp (the hand's state is not known then). Raises
        :class:`Interrupted` if stopped (a partial run is never scored)."""
        ctx = self._context()

        def one() -> ManipulationRun:
            progress = Progress(len(targets), label)
            run, _ = steer(ctx, model, targets, class_values, filt, on_move=lambda t, *_: progress.advance(),
                           stop=self.stop.is_set if self.stop is not None else None)
            # where this run's grasp held the object (the twin's truth): what sets the papers'
            # error of a condition (docs/twin-calibration.md, *Online*)
            truth = ctx.exact if ctx.exact is not None else ctx.truth  # the twin's world
            placement = getattr(truth.latest() if truth is not None else None, "placement_mm", None)
            if placement is not None:  # (a truth camera does not see it)
                run.extras["placement_mm"] = float(placement)
            return run

        run = self.attempt_run(label, start_class, regrasp, one)
        if run.targets.size < len(targets):
            raise Interrupted(f"interrupted after {run.targets.size} of {len(targets)} moves")
        if not np.isfinite(run.true).all():
            raise ExperimentError(f"{label}: the twin's true pose was missing for some moves; see "
                                  f"{self.logdir}/twin.log")
        return run
