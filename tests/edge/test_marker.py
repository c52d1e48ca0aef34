"""ArUco markers: the pose from four corners against a naive reference, accuracy on rendered
frames at many angles, sizes, blur, noise and compression (seeds the detector was never looked
at with), and ``inhand-edge marker``'s output and errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from inhand.edge.cli import main as edge_main
from inhand.edge.marker import find_markers, pose_from_corners, top_edge_angle
from inhand.twin.marker_scene import MarkerLook, MarkerView, render_marker

SHARP = MarkerLook(blur_sigma=0.0, noise_sigma=0.0, jpeg_quality=0, vignetting=0.0)


def square(centre: tuple[float, float], angle_deg: float, side: float) -> np.ndarray:
    """The four corners (ArUco order) of a square turned counter-clockwise on screen, naively."""
    th = math.radians(angle_deg)
    ux, uy = math.cos(th), -math.sin(th)  # the x axis on screen (y down)
    vx, vy = -uy, ux                      # the marker's y axis: the x axis turned clockwise on screen
    h = side / 2
    cx, cy = centre
    return np.array([[cx + h * (-ux - vx), cy + h * (-uy - vy)], [cx + h * (ux - vx), cy + h * (uy - vy)],
                     [cx + h * (ux + vx), cy + h * (uy + vy)], [cx + h * (-ux + vx), cy + h * (-uy + vy)]])


def angle_error(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def test_pose_from_corners_matches_the_square_it_came_from(rng: np.random.Generator) -> None:
    for _ in range(200):
        c, a, s = (float(rng.uniform(0, 640)), float(rng.uniform(0, 480))), float(rng.uniform(-180, 180)), \
            float(rng.uniform(10, 300))
        corners = square(c, a, s)
        centre, angle, side = pose_from_corners(corners)
        assert np.allclose(centre, c, atol=1e-9) and angle_error(angle, a) < 1e-9 and side == pytest.approx(s)
        assert angle_error(top_edge_angle(corners), a) < 1e-9
        assert -180.0 < angle <= 180.0
    # the convention: turned a quarter counter-clockwise on screen, the top edge points up
    _, up, _ = pose_from_corners(np.array([[0, 10], [0, 0], [10, 0], [10, 10]], float))
    assert up == pytest.approx(90.0)
    _, flipped, _ = pose_from_corners(np.array([[10, 10], [0, 10], [0, 0], [10, 0]], float))
    assert flipped == 180.0  # (-180, 180]


def _errors(rng: np.random.Generator, look: MarkerLook, side: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    angles, centres = [], []
    for a in np.concatenate([[0.0, 90.0, -90.0, 180.0, 45.0], rng.uniform(-180, 180, n - 5)]):
        c = (float(rng.uniform(200, 440)), float(rng.uniform(160, 320)))
        found = find_markers(render_marker(MarkerView(c, float(a), side, look), rng))
        assert [m.id for m in found] == [look.marker_id], (a, c)
        angles.append(angle_error(found[0].angle_deg, float(a)))
        centres.append(math.dist(found[0].centre_px, c))
    return np.array(angles), np.array(centres)


def test_a_sharp_100_px_marker_is_placed_to_hundredths_of_a_degree() -> None:
    angles, centres = _errors(np.random.default_rng(20261222), SHARP, 100.0, 30)
    assert angles.max() < 0.05 and np.median(angles) < 0.01, angles
    assert centres.max() < 0.05, centres


@pytest.mark.parametrize(("side", "blur", "noise", "jpeg"), [
    (100.0, 0.8, 2.0, 90),    # a webcam's frame
    (100.0, 2.0, 6.0, 70),    # defocused, noisy, compressed
    (60.0, 1.0, 3.0, 85),     # smaller
    (200.0, 1.5, 3.0, 85),    # nearer
])
def test_accuracy_holds_through_blur_noise_compression_and_size(side: float, blur: float, noise: float,
                                                                jpeg: int) -> None:
    look = MarkerLook(blur_sigma=blur, noise_sigma=noise, jpeg_quality=jpeg, vignetting=0.3)
    angles, centres = _errors(np.random.default_rng(int(side * 10 + blur * 100 + noise)), look, side, 20)
    assert np.median(angles) < 0.05 and angles.max() < 0.2, angles
    assert np.median(centres) < 0.1, centres


def test_refined_corners_beat_the_detectors_raw_corners_on_the_same_frames() -> None:
    rng = np.random.default_rng(5)
    refined, raw = [], []
    for a in rng.uniform(-180, 180, 15):
        img = render_marker(MarkerView((320.0, 240.0), float(a), 100.0), rng)
        refined.append(angle_error(find_markers(img)[0].angle_deg, float(a)))
        raw.append(angle_error(top_edge_angle(find_markers(img, refine=False)[0].corners), float(a)))
    assert np.median(refined) * 5 < np.median(raw), (refined, raw)


def test_no_marker_gives_an_empty_list_and_bad_images_are_refused() -> None:
    assert find_markers(np.full((120, 160), 128, np.uint8)) == []
    with pytest.raises(ValueError, match="uint8"):
        find_markers(np.zeros((10, 10), np.float32))
    with pytest.raises(ValueError, match="unknown ArUco dictionary"):
        find_markers(np.zeros((10, 10), np.uint8), "3X3_1")


def test_the_command_prints_each_path_and_exits_2_after_the_rest_for_an_unreadable_one(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    marked, empty, broken = tmp_path / "marked.png", tmp_path / "empty.png", tmp_path / "broken.png"
    cv2.imwrite(str(marked), render_marker(MarkerView((300.25, 200.75), 33.3, 100.0), np.random.default_rng(1)))
    cv2.imwrite(str(empty), np.full((100, 100), 128, np.uint8))
    broken.write_bytes(b"not a png")
    assert edge_main(["marker", "--json", str(marked), str(empty)]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert list(out) == [str(marked), str(empty)] and out[str(empty)] == []
    (m,) = out[str(marked)]
    assert m["id"] == 7 and set(m) == {"id", "centre_px", "angle_deg"}
    assert angle_error(m["angle_deg"], 33.3) < 0.05 and math.dist(m["centre_px"], (300.25, 200.75)) < 0.05
    assert edge_main(["marker", "--json", str(broken), str(marked), str(tmp_path / "missing.png")]) == 2
    cap = capsys.readouterr()
    assert list(json.loads(cap.out.strip().splitlines()[-1])) == [str(marked)]
    assert "broken.png: not an image" in cap.err and "missing.png: image file not found" in cap.err
    assert edge_main(["marker", "--dictionary", "9X9", str(marked)]) == 2
    assert "unknown ArUco dictionary" in capsys.readouterr().err
