"""The main job itself: ``inhand-hub demo --quick``, both hands at once in their own hub
processes, each with its twin and edge agents as separate processes over real Zenoh."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from inhand.experiments.end_to_end import GR2_ONLINE_PLACEMENT_MM
from inhand.twin.config import load_twin_config
from tests.conftest import REPO

pytestmark = pytest.mark.system  # processes, Zenoh sessions or a pty: not in make test-fast


REQUIRED = ("hand", "object", "method", "training_sets", "units", "passive_mean_error", "active_mean_error",
            "active_first30_error", "active_last30_error", "paper")


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_quick_demo_writes_both_hands_results_report_and_figures(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = subprocess.run([sys.executable, "-m", "inhand.hub.cli", "demo", "--quick", "--out", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    res = json.loads((out / "results.json").read_text())
    assert res["schema"] == "inhand.results/1" and res["quick"] is True
    assert sorted((r["hand"], r["method"]) for r in res["runs"]) == [
        ("gr2", "improved"), ("gr2", "paper"), ("m2", "improved"), ("m2", "paper")]
    for r in res["runs"]:
        assert all(k in r for k in REQUIRED), r.keys()
        for k in ("passive_mean_error", "offline_mean_error", "active_mean_error"):
            assert math.isfinite(r[k]) and r[k] >= 0.0, (r["hand"], r["method"], k, r[k])
        # a loose sanity bound, not a claim: a quarter of either hand's range for the improved
        # pipeline, half of it for the papers' (the GR2's online grasps are placed off the
        # training placement, where its histograms read it classes off)
        bound = {"m2": 5.0, "gr2": 16.5}[r["hand"]] * (2.0 if r["method"] == "paper" else 1.0)
        assert r["active_mean_error"] < bound, r
    assert set(res["timings_s"]) == {"m2", "gr2"}
    # the online runs were a second twin session, the GR2's object at the calibrated placement
    offsets = {r["hand"]: r["online_placement_mm"] for r in res["runs"]}
    assert offsets == {"m2": 0.0, "gr2": GR2_ONLINE_PLACEMENT_MM}
    for hand, offset in offsets.items():
        # placed from where the training grasps sat (the twin's truth), the GR2's within a jig
        row = next(r for r in res["runs"] if r["hand"] == hand)
        online = load_twin_config(out / hand / "twin-online.toml")
        assert online.object.placement_mm == pytest.approx(row["training_placement_mm"] + offset)
        sigma = online.plant.slip.placement_sigma_mm
        base = load_twin_config(REPO / f"deploy/rigs/{hand}/twin.toml")
        assert sigma == (row["online_placement_sigma_mm"] if hand == "gr2" else
                         base.plant.slip.placement_sigma_mm)
        assert (out / hand / "logs" / "online").is_dir()
    report = (out / "report.md").read_text()
    assert "| M2 | paper |" in report and "| GR2 | improved |" in report
    for hand in ("m2", "gr2"):
        for fig in ("online.png", "offline.png", "passive.png"):
            assert (out / hand / fig).stat().st_size > 1000
        assert not (out / hand / "part.json").exists()  # merged into results.json
        assert sorted(p.name for p in (out / hand / "train").glob("set_*.npz"))
        # the hand was calibrated on its bus first, and both sessions used that file
        assert 'source = "bus"' in (out / hand / "gripper.calibration.toml").read_text()
    assert "demo: done in" in proc.stdout
    check_recordings(out, {r["hand"]: r["moves"] for r in res["runs"]})


SENSORS = {"m2": ("thumb",), "gr2": ("left", "right")}


def check_recordings(out: Path, moves: dict[str, int]) -> None:
    """Each hand's runs left MCAP recordings that decode whole with mcap-ros2-support (a reader
    the project did not write), hold every channel, and replay to the same estimates."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from inhand.hub.recording.replay import read_recording, replay

    for hand, sensors in SENSORS.items():
        names = {p.name for p in (out / hand).glob("*.mcap")}
        assert names == {f"{k}.mcap" for k in ("collect-train", "collect-test", "online-paper", "online-improved",
                                                "offline-paper", "offline-improved")}, names
        for method in ("paper", "improved"):
            path = out / hand / f"online-{method}.mcap"
            types: dict[str, str] = {}
            joints = []
            with path.open("rb") as f:
                for schema, channel, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]
                                                           ).iter_decoded_messages():
                    types[channel.topic] = schema.name
                    if channel.topic == "/joint_states":
                        joints.append(msg)
            # position, velocity (the servos' own speed register) and load for every servo
            assert joints and all(len(j.velocity) == len(j.name) == len(j.effort) for j in joints), path
            expected = {"/joint_states": "sensor_msgs/msg/JointState", "/manipulation/move": "inhand_msgs/msg/Move"}
            for s in sensors:
                expected |= {f"/{s}/pins": "inhand_msgs/msg/PinFrame", f"/{s}/reference": "inhand_msgs/msg/Reference",
                             f"/{s}/preview": "sensor_msgs/msg/CompressedImage"}
            assert types == expected, (path, types)
            # replay refits the model on the attached training sets: the same estimates
            rec = read_recording(path)
            assert rec.complete and len(rec.moves) == moves[hand]
            result = replay(rec)
            assert result.same, (path, result.max_difference)
