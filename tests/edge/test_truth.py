"""The truth camera: the object's pose from the marker's corners against a naive reference,
the shipped configs, and the twin's overhead camera measured back to the pose it drew."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from inhand.common.errors import ConfigError
from inhand.edge.truth_agent import TruthAgent
from inhand.edge.truth_config import HandFrame, Intrinsics, MarkerSection, load_truth_config, pose_in_hand
from inhand.twin.overhead import OverheadSection, marker_view
from tests.conftest import REPO
from tests.edge.test_marker import angle_error, square


def test_angle_pose_is_the_marker_angle_from_its_zero_with_its_sign(rng: np.random.Generator) -> None:
    marker = MarkerSection(size_mm=14.0)
    for _ in range(100):
        a, zero = float(rng.uniform(-180, 180)), float(rng.uniform(-180, 180))
        sign = int(rng.choice([-1, 1]))
        pose, _, angle, _ = pose_in_hand(square((300.0, 200.0), a, 90.0), marker,
                                         HandFrame(measure="angle", zero_deg=zero, sign=sign))
        naive = sign * ((a - zero + 180.0) % 360.0 - 180.0)
        assert angle_error(pose, naive) < 1e-9 and angle_error(angle, a) < 1e-9


def test_position_pose_is_the_centre_along_the_axis_in_mm_from_the_markers_size(rng: np.random.Generator) -> None:
    for _ in range(100):
        side, size = float(rng.uniform(40, 200)), float(rng.uniform(5, 40))
        origin = (float(rng.uniform(0, 640)), float(rng.uniform(0, 480)))
        axis = float(rng.uniform(-180, 180))
        d_mm = float(rng.uniform(-20, 20))
        th = math.radians(axis)
        centre = (origin[0] + d_mm * side / size * math.cos(th), origin[1] - d_mm * side / size * math.sin(th))
        corners = square(centre, float(rng.uniform(-180, 180)), side)  # its own rotation does not matter
        pose, c, _, s = pose_in_hand(corners, MarkerSection(size_mm=size),
                                     HandFrame(measure="position", origin_px=origin, axis_deg=axis))
        assert pose == pytest.approx(d_mm, abs=1e-9) and s == pytest.approx(side) and np.allclose(c, centre)


def test_lens_distortion_is_taken_out_before_the_pose() -> None:
    intr = Intrinsics(fx=700.0, fy=700.0, cx=320.0, cy=240.0, distortion=(-0.3, 0.1, 0.001, -0.001, 0.0))
    k = np.array([[700.0, 0, 320.0], [0, 700.0, 240.0], [0, 0, 1]])
    ideal = square((420.0, 300.0), 25.0, 120.0)
    # the same points as the lens bends them: project their rays with the distortion
    rays = np.c_[(ideal - [320.0, 240.0]) / 700.0, np.ones(4)]
    bent, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), k, np.array(intr.distortion))
    hand = HandFrame(measure="position", origin_px=(320.0, 240.0), axis_deg=0.0)
    marker = MarkerSection(size_mm=12.0)
    truth, _, _, _ = pose_in_hand(ideal, marker, hand)
    with_lens, _, _, _ = pose_in_hand(bent.reshape(4, 2), marker, hand, intr)
    without, _, _, _ = pose_in_hand(bent.reshape(4, 2), marker, hand)
    assert truth == pytest.approx(10.0)  # 100 px at 120 px per 12 mm
    assert abs(with_lens - truth) < 1e-3 < 0.05 < abs(without - truth)


@pytest.mark.parametrize("rig", ["m2", "gr2"])
def test_the_shipped_twin_configs_load_and_their_calibration_is_the_scenes(rig: str) -> None:
    cfg = load_truth_config(REPO / f"deploy/rigs/{rig}/truth-twin.toml")
    scene = OverheadSection(**{k: v for k, v in cfg.source.overhead.items() if k != "look"})
    assert cfg.source.kind == "overhead" and cfg.hand.measure == scene.measure
    assert cfg.marker.size_mm == scene.marker_mm and cfg.hand.units == ("mm" if rig == "m2" else "deg")
    assert cfg.intrinsics is not None and cfg.intrinsics.fx == scene.fx


@pytest.mark.parametrize("rig", ["m2", "gr2"])
def test_the_shipped_hardware_configs_load(rig: str) -> None:
    cfg = load_truth_config(REPO / f"deploy/rigs/{rig}/truth-camera.toml")
    assert cfg.source.kind == "opencv" and cfg.intrinsics is not None and cfg.marker.id == 7
    assert cfg.hand.measure == ("position" if rig == "m2" else "angle")
    assert cfg.zenoh.mode == "client" and cfg.zenoh.connect == ("tcp/127.0.0.1:7447",)


@pytest.mark.parametrize(("rig", "poses"), [("gr2", np.linspace(-34.4, 32.3, 25)), ("m2", np.linspace(0, 19.5, 25))])
def test_the_twins_overhead_camera_is_measured_back_to_the_pose_it_drew(rig: str, poses: np.ndarray) -> None:
    """The camera path on its own: frames the twin's overhead camera renders (blur, noise,
    JPEG, vignetting as shipped) at known poses, read by the truth agent's measurement."""
    cfg = load_truth_config(REPO / f"deploy/rigs/{rig}/truth-twin.toml")
    from inhand.common.config import from_dict
    from inhand.twin.marker_scene import render_marker

    scene = from_dict(OverheadSection, cfg.source.overhead)
    agent = TruthAgent.__new__(TruthAgent)  # measure() alone: no session, no source
    agent.cfg, agent.seq = cfg, 0
    rng = np.random.default_rng(99)
    errors = []
    for pose in poses:
        msg = agent.measure(render_marker(marker_view(scene, float(pose), 25.0), rng), capture_ns=1)
        assert msg is not None and msg.units == cfg.hand.units
        errors.append(abs(msg.pose - pose))
    tol = 0.01 if rig == "m2" else 0.05  # mm, deg: the marker's accuracy at ~105-120 px
    assert max(errors) < tol, errors


def test_a_frame_without_the_marker_or_with_two_gives_no_pose() -> None:
    cfg = load_truth_config(REPO / "deploy/rigs/gr2/truth-twin.toml")
    agent = TruthAgent.__new__(TruthAgent)
    agent.cfg, agent.seq = cfg, 0
    assert agent.measure(np.full((480, 640), 90, np.uint8), capture_ns=1) is None
    from inhand.common.config import from_dict
    from inhand.twin.marker_scene import render_marker

    scene = from_dict(OverheadSection, cfg.source.overhead)
    left = render_marker(marker_view(dataclasses.replace(scene, origin_px=(160.0, 240.0)), 0.0, 20.0))
    right = render_marker(marker_view(dataclasses.replace(scene, origin_px=(480.0, 240.0)), 0.0, 20.0))
    assert agent.measure(np.minimum(left, right), capture_ns=1) is None  # two of the same id


def test_bad_truth_configs_name_the_problem(tmp_path: Path) -> None:
    good = (REPO / "deploy/rigs/gr2/truth-twin.toml").read_text()
    for change, message in (
        (('kind = "overhead"', 'kind = "synthetic"'), "a truth camera on the twin is kind = 'overhead'"),
        (('dictionary = "4X4_50"\nid = 7', 'dictionary = "3X3_9"\nid = 7'), "unknown ArUco dictionary"),
        (("[hand]\nmeasure = \"angle\"", "[hand]\nmeasure = \"tilt\""), "measure"),
        (("distortion = []", "distortion = [0.1, 0.2]"), "distortion must have"),
        (('dictionary = "4X4_50"\nid = 7', 'dictionary = "4X4_50"\nid = 50'), "has ids 0..49"),
    ):
        assert change[0] in good, change
        p = tmp_path / "truth.toml"
        p.write_text(good.replace(*change))
        with pytest.raises(ConfigError, match=message):
            load_truth_config(p)


def test_capture_takes_a_truth_cameras_config() -> None:
    from inhand.edge.capture import load_capture_config

    cfg = load_capture_config(REPO / "deploy/rigs/gr2/truth-camera.toml")
    assert (cfg.rig, cfg.sensor, cfg.source.kind) == ("gr2", "overhead", "opencv")
    assert load_capture_config(REPO / "deploy/rigs/gr2/edge-left.toml").sensor == "left"
