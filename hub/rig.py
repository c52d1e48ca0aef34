"""One rig on the hub: its Zenoh session, the gripper with its saved calibration, the sensors
with their reference (rest) pins, and the twin's ground truth where there is one.

Every task that moves the hand (collect, manipulate, the experiments, the demo) works on a
:class:`Rig`; :func:`open_rig` opens one and releases everything once, in order (truth, sensors,
gripper with its exit policy, session), also on an error or a signal (a ``StopFlag`` turns
SIGTERM into a stop that unwinds the ``with``)::

    with StopFlag() as stop, open_rig(cfg, zenoh_config, gripper_config, stop=stop) as rig:
        rig.gripper.grasp()
        run_collect(rig, out, sets, stop=stop)

The hub daemon keeps one session, gripper and sensor subscription for its life, and gives each
job a :class:`Rig` with the reference pins fetched then (:mod:`inhand.hub.job_runner`).
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import zenoh

from inhand.common.session import open_session
from inhand.hub.config import HubConfig
from inhand.hub.dataset import Sensor
from inhand.hub.fusion import SensorFusion
from inhand.hub.gripper import make_gripper
from inhand.hub.gripper.base import Gripper, GripperConfig
from inhand.hub.gripper.calibration import Calibration, calibration_path, load_calibration
from inhand.hub.gripper.motion import StopSignal
from inhand.hub.transient import Retries
from inhand.hub.truth import Truth, WorldTruth, open_truth

log = logging.getLogger(__name__)

__all__ = ["Rig", "attach_sensors", "open_rig", "rig_truth", "saved_calibration"]


@dataclass
class Rig:
    """What a task works with: the rig's config, gripper, sensors and (twin) ground truth."""

    cfg: HubConfig
    gripper: Gripper
    fusion: SensorFusion
    truth: Truth | None
    references: dict[str, np.ndarray]  # sensor -> (N, 2) px rest pins
    retries: Retries = field(default_factory=Retries)  # steps redone after transient faults
    exact: WorldTruth | None = None  # the twin's pose beside a truth camera, to score it

    @property
    def reference(self) -> np.ndarray:
        """(P, 2) px rest pins of all sensors in feature order."""
        return np.concatenate([self.references[s] for s in self.cfg.sensors])

    @property
    def sensor_specs(self) -> tuple[Sensor, ...]:
        return tuple(Sensor(s, int(self.references[s].shape[0])) for s in self.cfg.sensors)


def saved_calibration(gcfg: GripperConfig) -> Calibration | None:
    """The calibration ``inhand-hub gripper calibrate`` saved for this hand (the config's
    ``calibration`` file, else the state folder's), or None when there is none: then the
    driver takes everything from the config. A damaged file is an error naming it."""
    path = calibration_path(gcfg)
    if not path.is_file():
        if gcfg.calibration:
            log.warning("%s: no calibration file %s; using the config's limits", gcfg.hand, path)
        return None
    cal = load_calibration(path)
    log.info("%s: calibration from %s", gcfg.hand, path)
    return cal


def attach_sensors(cfg: HubConfig, session: zenoh.Session, gripper: Gripper) -> Rig:
    """Subscribe to the rig's sensors, wait until they are up, fetch their reference pins."""
    fusion = SensorFusion(session, cfg.rig.name, cfg.sensors)
    try:
        fusion.wait_alive(cfg.collect.online_timeout_s)
        refs = fusion.fetch_references(timeout=cfg.collect.online_timeout_s)
    except BaseException:
        fusion.close()
        raise
    truth, exact = rig_truth(cfg, session)
    return Rig(cfg, gripper, fusion, truth, {s: r.pins.astype(np.float64) for s, r in refs.items()}, exact=exact)


def rig_truth(cfg: HubConfig, session: zenoh.Session) -> tuple[Truth | None, WorldTruth | None]:
    """The configured truth (``[truth]``; none with ``collect.ground_truth = false``)."""
    if not cfg.collect.ground_truth:
        return None, None
    t = cfg.truth
    return open_truth(session, cfg.rig.name, t.source, t.camera, t.wait_s)


@contextlib.contextmanager
def open_rig(cfg: HubConfig, zenoh_config: zenoh.Config, gcfg: GripperConfig, *,
             stop: StopSignal | None = None,
             calibration: Calibration | Literal["saved"] | None = "saved") -> Iterator[Rig]:
    """Open the rig of ``cfg``: a Zenoh session from ``zenoh_config``, the gripper of ``gcfg``
    connected (with ``calibration``: by default the saved one, :func:`saved_calibration`), the
    sensors up with their reference pins; all released once when the ``with`` ends."""
    cal = saved_calibration(gcfg) if calibration == "saved" else calibration
    with contextlib.ExitStack() as stack:
        session = stack.enter_context(open_session(zenoh_config))
        gripper = stack.enter_context(make_gripper(gcfg, cal, stop=stop))
        rig = attach_sensors(cfg, session, gripper)
        stack.callback(rig.fusion.close)
        if rig.truth is not None:
            stack.callback(rig.truth.close)
        if rig.exact is not None:
            stack.callback(rig.exact.close)
        yield rig
