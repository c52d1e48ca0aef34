"""Importing recorded images: labels CSV, binning, chain tracking, a few real frames."""

from __future__ import annotations

import numpy as np
import pytest

from inhand.hub.dataset import load_dataset
from inhand.hub.import_images import (
    ImageImportError,
    bin_labels,
    import_images,
    read_labels,
    relabel,
    track_frames,
)


def test_bin_labels_equal_width_with_centres():
    labels = np.array([-30.0, -29.0, 0.1, 29.9, 30.0])
    classes, values = bin_labels(labels, 4)
    assert classes.tolist() == [0, 0, 2, 3, 3]
    np.testing.assert_allclose(values, [-22.5, -7.5, 7.5, 22.5])
    classes, values = bin_labels(np.array([2.0, 0.5, 2.0]), None)
    assert classes.tolist() == [1, 0, 1] and values.tolist() == [0.5, 2.0]
    with pytest.raises(ValueError, match="equal"):
        bin_labels(np.ones(3), 4)


def test_read_labels_errors_name_file_row_and_columns(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text("image,pose_6,note\na.png,1.5,x\nb.png,oops,y\n")
    with pytest.raises(ImageImportError, match="row 3: label 'oops'"):
        read_labels(p, "pose_6")
    with pytest.raises(ImageImportError, match="no column 'pose_9'.*image, pose_6, note"):
        read_labels(p, "pose_9")
    with pytest.raises(ImageImportError, match="not found"):
        read_labels(tmp_path / "none.csv", "pose_6")
    p.write_text("name,x,y\nq.png,1,2\n")
    names, labels, others = read_labels(p, "y", image_column="name")
    assert names == ["q.png"] and labels.tolist() == [2.0] and list(others) == ["x"]


def bulge(ref: np.ndarray, amplitude: float, width: float) -> np.ndarray:
    """A tap: pins pushed radially away from the pad's centre, most near it (px)."""
    d = ref - ref.mean(axis=0)
    r = np.linalg.norm(d, axis=1, keepdims=True)
    return ref + amplitude * np.exp(-0.5 * (r / width) ** 2) * d / np.maximum(r, 1e-9) * np.minimum(r / 3.0, 1.0)


def test_chain_tracking_follows_taps_too_strong_for_matching_to_rest():
    pitch = 10.0
    gx, gy = np.meshgrid(np.arange(12), np.arange(12))
    ref = np.stack([gx.ravel() * pitch + 5 * (gy.ravel() % 2), gy.ravel() * pitch * 0.87], axis=1) + 100.0
    amplitudes = np.linspace(0, 1.5 * pitch, 16)  # up to 1.5 pitches, 0.1 pitch per step
    order = np.random.default_rng(3).permutation(len(amplitudes))  # not recorded in order
    truth = [bulge(ref, amplitudes[i], 2.0 * pitch) for i in order]
    frames = [t[np.random.default_rng(k).permutation(len(t))] for k, t in enumerate(truth)]
    pins, seen = track_frames(frames, ref, "chain")
    for k in range(len(order)):
        np.testing.assert_allclose(pins[k], truth[k], atol=1e-4)
    assert seen.all()
    alone, _ = track_frames(frames, ref, "independent")
    wrong = [k for k in range(len(order)) if not np.allclose(alone[k], truth[k], atol=1e-4)]
    assert len(wrong) >= 3  # matching every frame straight to rest fails on the strong taps


@pytest.fixture(scope="module")
def small_import(real_data, tmp_path_factory):
    rows = (real_data / "targets.csv").read_text().splitlines()
    csv = tmp_path_factory.mktemp("imp") / "few.csv"
    csv.write_text("\n".join(rows[:13]) + "\n")
    return csv, import_images(real_data / "frames_bw", csv, "pose_6", "deg", n_classes=3)


def test_import_of_real_frames(small_import, real_data):
    _, ds = small_import
    assert ds.n_frames == 12 and ds.pin_counts == (127,)
    assert ds.seen.mean() > 0.99
    assert ds.units == "deg" and ds.label_name == "pose_6" and ds.n_classes == 3
    assert "pose_2" in ds.true_pose_fields and ds.label_field == "pose_6"
    np.testing.assert_array_equal(ds.truth(), ds.labels)
    assert np.abs(ds.deflections).max() < 40  # px: pins move a few pitches at most
    assert ds.extra["image_names"][0] == "frame_1_0.png"
    mm = relabel(ds, "pose_2", "mm", 4)
    assert mm.units == "mm" and mm.n_classes == 4 and mm.labels.min() >= -2.0


def test_cli_writes_a_loadable_dataset(small_import, real_data, tmp_path):
    from inhand.hub.cli import main

    csv, ds = small_import
    out = tmp_path / "few.npz"
    rc = main(["import-images", "--images", str(real_data / "frames_bw"), "--labels", str(csv),
               "--label-column", "pose_6", "--units", "deg", "--classes", "3", "--out", str(out)])
    assert rc == 0
    back = load_dataset(out)
    np.testing.assert_array_equal(back.pins, ds.pins)


def test_missing_image_is_named_with_its_row(tmp_path, real_data):
    csv = tmp_path / "t.csv"
    csv.write_text("image_name,pose_6\nframe_1_0.png,1.0\nnot_there.png,2.0\n")
    with pytest.raises(ImageImportError, match="row 3: .*not_there.png"):
        import_images(real_data / "frames_bw", csv, "pose_6", "deg")


def test_reference_from_a_given_image(small_import, real_data):
    csv, _ = small_import
    ref_image = real_data / "frames_bw" / "frame_1_0.png"
    ds = import_images(real_data / "frames_bw", csv, "pose_6", "deg", n_classes=3, reference_image=ref_image)
    assert ds.extra["reference"] == f"image {ref_image}"
    # that image is the first row: its pins are the reference, so its deflections vanish
    assert np.abs(ds.deflections[0]).max() < 1e-3
