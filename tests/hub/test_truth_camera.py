"""Ground truth through the camera path on the twin: the twin renders its overhead camera, the
truth agent (``inhand-edge truth``, its own process) measures the marker, and the hub's
collect and online runs are scored by it; the twin's exact pose beside it says how well.

Also: the hub's truth reader survives bad messages on the truth key."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest

from inhand.common import keys, wire
from inhand.common.session import open_session
from inhand.hub.collect import collect_set
from inhand.hub.config import load_hub_config, load_rig_gripper
from inhand.hub.perception.features import FeatureSet
from inhand.hub.rig import open_rig
from inhand.hub.tasks import ensure_grasped, manipulate_task
from inhand.hub.truth import CameraTruth
from inhand.twin.rig import TwinRig
from tests.conftest import REPO

pytestmark = [pytest.mark.system, pytest.mark.slow, pytest.mark.timeout(240)]

M2 = REPO / "deploy" / "rigs" / "m2"


def test_an_online_run_scored_by_the_truth_camera_agrees_with_the_twins_exact_pose(tmp_path: Path) -> None:
    cfg = load_hub_config(M2 / "hub.toml")
    cfg = dataclasses.replace(cfg, collect=dataclasses.replace(cfg.collect, frames_per_class=2),
                              truth=dataclasses.replace(cfg.truth, source="camera"))
    with TwinRig(M2 / "twin.toml", [M2 / "edge-thumb.toml"], tmp_path / "logs",
                 truth_configs=[M2 / "truth-twin.toml"]) as twin:
        gcfg = twin.gripper_config(load_rig_gripper(cfg))
        with open_rig(cfg, twin.zenoh_config(), gcfg, calibration=None) as rig:
            assert isinstance(rig.truth, CameraTruth) and rig.exact is not None
            ensure_grasped(rig, lambda: False)
            ds = collect_set(rig)
            # the set's truth is the camera's, one reading per class taken after it settled
            assert ds.true_pose_fields == ("pose", "truth_seq") and ds.label_field == "pose"
            per_class = np.array([ds.truth()[ds.classes == c].mean() for c in range(ds.n_classes)])
            steps = np.diff(per_class)
            assert (steps > 0.2).all() and (steps < 0.8).all(), steps  # ~0.5 mm a class
            train = ds.feature_set()
            assert isinstance(train, FeatureSet)
            targets = np.array([5.0, 5.0, 10.0, 10.0, 5.0, 5.0])
            result = manipulate_task(rig, "paper", train, targets, stop=lambda: False, names=["set"])
        twin.check()
    assert result["truth"] == "camera" and len(result["exact"]) == targets.size
    err = result["truth_error"]
    assert err["moves"] == targets.size and err["mean"] < 0.01 and err["max"] < 0.02, err  # mm
    true = np.array(result["true"], dtype=float)
    assert np.allclose(true, np.array(result["exact"], dtype=float), atol=0.02)


def test_bad_messages_on_the_truth_key_are_counted_and_the_reader_goes_on(tmp_path: Path) -> None:
    from inhand.common.session import loopback_config
    from tests.conftest import free_loopback_port

    port = free_loopback_port()
    with open_session(loopback_config(listen_port=port)) as hub, \
            open_session(loopback_config(connect_ports=[port])) as cam:
        truth = CameraTruth(hub, "m2", "overhead", wait_s=0.5)
        key = keys.truth("m2", "overhead")
        good = wire.TruthPose(rig="m2", camera="overhead", seq=1, time_ns=time.time_ns() + 10**9, pose=4.5,
                              units="mm", marker_id=7, centre_x_px=300.0, centre_y_px=240.0, angle_deg=1.0,
                              side_px=120.0)
        other = dataclasses.replace(good, camera="side")
        deadline = time.monotonic() + 10
        while truth.latest() is None or truth.refused < 2:  # the first puts may precede the link
            for payload in (b"\x00garbage", wire.encode(other), wire.encode(good)):
                cam.put(key, payload)
            assert time.monotonic() < deadline, "nothing arrived"
            time.sleep(0.05)
        assert truth.refused >= 2 and truth.latest() is not None and truth.latest().pose == 4.5  # type: ignore[union-attr]
        assert truth.settled_pose() == 4.5  # captured "after now" (stamped a second ahead)
        truth.close()
