"""A published data set's splits imported apart: train/ with its own classes, val/ and test/
into the training set's classes, reference pins and pin order (``--classes-from``), so that
``validate`` takes the pair; and a ``--classes-from`` that cannot line up is one clear line,
exit 2, before any image is read. Real frames: the 331-pin TacTip's splits, a few rows each."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from inhand.hub.cli import main as hub_main
from inhand.hub.dataset import load_dataset
from inhand.hub.import_images import ImageImportError, bin_into

ROWS = {"train": 150, "val": 40}
CLASSES = 10


def _sample(split: Path, out: Path, rows: int) -> Path:
    """A seeded random ``rows`` rows of a split's targets.csv (its rows are in depth order)."""
    with open(split / "targets.csv", newline="") as f:
        header, *lines = list(csv.reader(f))
    keep = sorted(np.random.default_rng(7).choice(len(lines), rows, replace=False))
    with open(out, "w", newline="") as f:
        csv.writer(f).writerows([header, *(lines[i] for i in keep)])
    return out


@pytest.fixture(scope="module")
def imported(franka_data: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("splits")
    out = {}
    for split in ("train", "val"):
        labels = _sample(franka_data / split, tmp / f"{split}.csv", ROWS[split])
        args = ["import-images", "--images", str(franka_data / split / "images"), "--labels", str(labels),
                "--label-column", "pose_z", "--units", "mm", "--out", str(tmp / f"{split}.npz")]
        own = ["--classes", str(CLASSES)]
        args += own if split == "train" else ["--classes-from", str(tmp / "train.npz"), "--clip-labels"]
        assert hub_main(args) == 0
        out[split] = tmp / f"{split}.npz"
        out[f"{split}.csv"] = labels
    return out


def test_a_split_imported_into_the_training_classes_lines_up_with_it(imported: dict[str, Path], tmp_path: Path) -> None:
    train, val = load_dataset(imported["train"]), load_dataset(imported["val"])
    assert np.array_equal(train.class_values, val.class_values)
    assert np.array_equal(train.reference, val.reference) and train.sensors == val.sensors
    assert val.extra["classes_from"] == train.sha256 and val.n_frames == ROWS["val"]
    # every label in the class whose bin holds it (or clipped into an end class, counted)
    v = train.class_values
    inside = (val.labels >= v[0] - (v[1] - v[0]) / 2) & (val.labels <= v[-1] + (v[-1] - v[-2]) / 2)
    assert int((~inside).sum()) == val.extra["clipped_labels"]
    nearest = np.abs(val.labels[inside, None] - v[None]).argmin(axis=1)
    assert np.array_equal(val.classes[inside], nearest)
    # and validate takes the pair (it refused the two of separate imports: other class values)
    assert hub_main(["validate", "--train", str(imported["train"]), "--test", str(imported["val"]),
                     "--iterations", "50", "--out", str(tmp_path / "v"), "--no-figures"]) == 0


def test_labels_outside_the_training_range_are_refused_unless_clipped() -> None:
    values = np.linspace(0.0, 3.9, 40)  # 0.1 wide
    classes, clipped = bin_into(np.array([0.0, 0.049, 0.051, 3.9, 3.95]), values)
    assert classes.tolist() == [0, 0, 1, 39, 39] and clipped == 0
    with pytest.raises(ImageImportError, match=r"2 of 3 labels lie outside .*-0.05..3.95 .*row 2, -1"):
        bin_into(np.array([-1.0, 1.0, 9.0]), values)
    classes, clipped = bin_into(np.array([-1.0, 1.0, 9.0]), values, clip=True)
    assert classes.tolist() == [0, 10, 39] and clipped == 2


@pytest.mark.parametrize(("change", "message"), [
    (["--units", "deg"], "its labels are in mm, --units says deg"),
    (["--label-column", "pose_Rx"], "its label is 'pose_z', --label-column says 'pose_Rx'"),
    (["--pins", "127"], "--pins says 127"),
    (["--damaged"], "--classes-from"),
])
def test_a_classes_from_that_cannot_line_up_is_one_line_and_exit_2_before_any_image(
        imported: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str], change: list[str],
        message: str) -> None:
    train = imported["train"]
    if change == ["--damaged"]:
        broken = tmp_path / "broken.npz"
        broken.write_bytes(train.read_bytes()[:5000])
        train, change = broken, []
    args = {"--images": str(tmp_path / "no-such-folder"), "--labels": str(imported["val.csv"]),
            "--label-column": "pose_z", "--units": "mm", "--out": str(tmp_path / "x.npz"), "--classes-from": str(train)}
    for k, v in zip(change[::2], change[1::2], strict=True):
        args[k] = v
    code = hub_main(["import-images", *[x for kv in args.items() for x in kv]])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and message in err[0], err
    assert "no-such-folder" not in err[0]  # refused before the images were looked at
    assert not (tmp_path / "x.npz").exists()
