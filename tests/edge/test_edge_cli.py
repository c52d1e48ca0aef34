"""``inhand-edge detect``, ``show`` and ``autotune`` on image files, and their config errors."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from inhand.common.errors import ConfigError
from inhand.edge.cli import main
from inhand.edge.detect_config import load_detection_config, read_image
from inhand.edge.track import reference_from_frames
from inhand.twin.render import TACTIP_640, FrameRenderer
from tests.edge.test_detect import layout_for, match_truth


@pytest.fixture
def frames(tmp_path: Path, rng: np.random.Generator) -> tuple[list[str], list[np.ndarray]]:
    """Three rendered 127-pin frames written as PNG: at rest, pressed a little, pressed more.
    Returns (paths as given on the command line, true pin centres in layout order)."""
    rest = layout_for(TACTIP_640, 127)
    renderer = FrameRenderer(TACTIP_640, seed=9)
    paths, truths = [], []
    for k in range(3):
        pins = rest + np.array([2.0 * k, -1.0 * k])
        frame = renderer.render(pins)
        path = tmp_path / f"frame_{k}.png"
        cv2.imwrite(str(path), frame.image)
        paths.append(str(path))
        truths.append(frame.truth)
    return paths, truths


def run_json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict:
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1, "--json prints one line: one JSON object"
    return json.loads(out)


def test_detect_json_is_one_object_keyed_by_the_paths_given(frames, capsys, monkeypatch, tmp_path: Path) -> None:
    paths, truths = frames
    monkeypatch.chdir(tmp_path)
    given = [paths[0], "frame_1.png"]  # absolute and relative, reported as given
    result = run_json(capsys, ["detect", *given, "--json"])
    assert list(result) == given
    for path, truth in zip(given, truths[:2], strict=True):
        assert set(result[path]) == {"pins"}
        pins = np.asarray(result[path]["pins"])
        assert pins.shape == (127, 2)
        recall, precision, err = match_truth(truth, pins)
        assert recall == precision == 1.0 and err.max() < 0.3


def test_detect_tracks_against_the_configured_reference(frames, capsys, tmp_path: Path) -> None:
    paths, truths = frames
    from inhand.edge.detect import PinDetector

    ref = reference_from_frames([PinDetector().detect(read_image(paths[0]))])
    (tmp_path / "ref.json").write_text(json.dumps({"pins": ref.tolist()}))
    config = tmp_path / "detect.toml"
    config.write_text('reference_file = "ref.json"\n[detect]\nroi = "auto"\n[track]\ngate_pitch = 0.6\n')
    for extra in ([], ["--sequence"]):
        result = run_json(capsys, ["detect", *paths, "--config", str(config), "--json", *extra])
        for path, truth in zip(paths, truths, strict=True):
            pins = np.asarray(result[path]["pins"])
            assert result[path]["seen"] == [True] * 127
            # Row i of every frame is the same pin: reference order.
            order = np.argmin(np.linalg.norm(ref[:, None] - truths[0][None], axis=2), axis=1)
            np.testing.assert_allclose(pins, truth[order], atol=0.3)
    assert main(["detect", paths[0], "--config", str(config)]) == 0
    assert "127/127 pins tracked" in capsys.readouterr().out


def test_show_writes_the_drawing(frames, capsys, tmp_path: Path) -> None:
    paths, _ = frames
    out = tmp_path / "drawn.png"
    assert main(["show", paths[1], "--out", str(out)]) == 0
    assert "127 pins detected" in capsys.readouterr().out
    drawing = read_image(out)
    assert drawing.shape == (480, 640, 3)
    # Green circles were drawn: some pixels are green now.
    assert ((drawing[:, :, 1] > 200) & (drawing[:, :, 2] < 100)).any()


def test_autotune_writes_a_config_the_commands_read(frames, capsys, tmp_path: Path) -> None:
    paths, truths = frames
    out = tmp_path / "tuned.toml"
    assert main(["autotune", *paths, "--pins", "127", "--out", str(out)]) == 0
    assert "127 pins x3" in capsys.readouterr().out
    cfg = load_detection_config(out)
    assert cfg.detect.max_area > cfg.detect.min_area
    result = run_json(capsys, ["detect", paths[2], "--config", str(out), "--json"])
    recall, precision, err = match_truth(truths[2], np.asarray(result[paths[2]]["pins"]))
    assert recall == precision == 1.0 and np.median(err) < 0.1


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("[detect]\nmin_area = 0\n", "detect.min_area"),
        ("[detect]\nflaten = 'open'\n", "detect.flaten"),
        ("[track]\ngate_pitch = 'wide'\n", "track.gate_pitch"),
        ("[detect]\nthreshold = 'adaptive'\n", "detect.threshold"),
        ("[detect\n", "invalid TOML"),
    ],
)
def test_config_errors_name_file_and_key(tmp_path: Path, capsys, frames, text: str, key: str) -> None:
    config = tmp_path / "bad.toml"
    config.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_detection_config(config)
    assert str(config) in str(err.value) and key in str(err.value)
    # On the command line: one clear line, exit status 2, no traceback.
    assert main(["detect", frames[0][0], "--config", str(config)]) == 2
    message = capsys.readouterr().err
    assert str(config) in message and key in message and "Traceback" not in message


def test_an_agent_config_is_read_whole(tmp_path: Path) -> None:
    config = tmp_path / "edge.toml"
    config.write_text('rig = "gr2"\nsensor = "left"\nreference_file = "ref.json"\n'
                      '[detect]\nmin_area = 9\n[track]\ngate_pitch = 0.5\n')
    cfg = load_detection_config(config)
    assert cfg.detect.min_area == 9 and cfg.track.gate_pitch == 0.5
    assert cfg.reference_file == str(tmp_path / "ref.json")
    config.write_text('rig = "gr2"\nsensor = "left"\n[detect]\nmin_area = 9\n[camera]\nx = 1\n')
    with pytest.raises(ConfigError, match="camera"):
        load_detection_config(config)


def test_missing_image_is_a_clear_error(tmp_path: Path, capsys) -> None:
    assert main(["detect", str(tmp_path / "nope.png")]) == 2
    assert "nope.png: image file not found" in capsys.readouterr().err
    junk = tmp_path / "junk.png"
    junk.write_text("not an image")
    assert main(["show", str(junk)]) == 2
    assert "not an image" in capsys.readouterr().err
