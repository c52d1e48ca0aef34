"""Detection that counts every real pin and nothing else, with the import's defaults.

A seeded sample of the 331-pin TacTip's published frames (all three splits in one import, so
the reference comes from taps of every split): the import (no flags: ``[detect]`` and
``--tracking`` as shipped, no rest image) must find exactly the sensor's 331 pins, none of the
glare on the rim (5-40 px² fragments against ~127 px² pins: rejected by their size against
their own frame's pins, so the test holds with no pin count given), and see them in the
frames. The 127-pin set's import with the same defaults: tests/hub/test_real_data.py (127
pins, over 99.5 % seen).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from inhand.hub.import_images import import_images

FRAMES = 24  # a split, seeded


def test_the_331_pin_import_finds_every_pin_and_no_glare(franka_data: Path, tmp_path: Path) -> None:
    rng = np.random.default_rng(22)
    rows: list[dict[str, str]] = []
    for split in ("train", "val", "test"):
        with open(franka_data / split / "targets.csv", newline="") as f:
            split_rows = list(csv.DictReader(f))
        for i in rng.choice(len(split_rows), FRAMES, replace=False):
            rows.append({**split_rows[i], "sensor_image": f"{split}/images/{split_rows[i]['sensor_image']}"})
    labels = tmp_path / "targets.csv"
    with open(labels, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    ds = import_images(franka_data, labels, "pose_z", "mm", n_classes=10)
    assert ds.pin_counts == (331,)
    seen = ds.seen.mean(axis=1)
    depth = ds.labels
    shallow = depth < 3.0
    # Measured when written: 98.5 % over the sample; taps under 3 mm 99.7 %, the deeper ones 97.7 %
    # (pins pushed out of view or merged, and deep taps the tracking does not follow).
    assert seen[shallow].mean() >= 0.99, seen[shallow].mean()
    assert seen.mean() >= 0.975, seen.mean()
