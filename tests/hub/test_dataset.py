"""The dataset file: round trip, checksum, truncation, interrupted writes, foreign files, MATLAB."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import zipfile

import numpy as np
import pytest

from inhand.hub.dataset import (
    PARTIAL_SUFFIX,
    Dataset,
    DatasetError,
    Sensor,
    export_mat,
    load_dataset,
    load_feature_sets,
    provenance,
    save_dataset,
)
from tests.conftest import REPO


def make_dataset(rng: np.random.Generator, frames_per_move: int = 3, n_classes: int = 4,
                 extra: dict | None = None) -> Dataset:
    sensors = (Sensor("left", 5), Sensor("right", 3))
    s = frames_per_move * n_classes
    ref = rng.uniform(0, 640, size=(8, 2))
    pins = ref + rng.normal(size=(s, 8, 2))
    classes = np.repeat(np.arange(n_classes), frames_per_move)
    cv = 0.5 * np.arange(n_classes)
    true_pose = np.stack([cv[classes] + 0.01 * rng.normal(size=s), rng.normal(size=s)], axis=1)
    return Dataset.create(
        pins, ref, cv[classes], classes, cv, sensors, "mm",
        seen=rng.random((s, 8)) > 0.1, epochs=100 + classes,
        capture_ns=rng.integers(0, 2**60, size=(s, 2)),
        hand="m2", object="cylinder-25mm", rig="bench", frames_per_move=frames_per_move,
        true_pose=true_pose, true_pose_fields=("y_mm", "roll_deg"), label_field="y_mm",
        extra={"set": 3} if extra is None else extra,
    )


def test_round_trip_keeps_everything(tmp_path, rng):
    ds = make_dataset(rng)
    path = tmp_path / "set01.npz"
    digest = save_dataset(ds, path)
    assert len(digest) == 64
    back = load_dataset(path)
    assert back.sha256 == digest
    for name, a in ds.arrays().items():
        np.testing.assert_array_equal(getattr(back, name), a, err_msg=name)
    assert back.sensors == ds.sensors and back.units == "mm"
    assert (back.hand, back.object, back.rig, back.frames_per_move) == ("m2", "cylinder-25mm", "bench", 3)
    assert back.true_pose_fields == ("y_mm", "roll_deg") and back.extra == {"set": 3}
    assert back.created_utc == ds.created_utc and back.software_version == ds.software_version
    np.testing.assert_array_equal(back.deflections, ds.pins - ds.reference)
    assert back.features().shape == (12, 16)
    np.testing.assert_array_equal(back.truth(), ds.true_pose[:, 0])
    fs = back.feature_set(group=2)
    assert fs.moves.tolist() == (100 + ds.classes).tolist() and set(fs.groups) == {2}
    assert [tmp.name for tmp in tmp_path.iterdir()] == ["set01.npz"]  # no temporary left behind


def test_plain_numpy_reads_the_file_without_pickles(tmp_path, rng):
    import json

    ds = make_dataset(rng)
    save_dataset(ds, tmp_path / "a.npz")
    with np.load(tmp_path / "a.npz", allow_pickle=False) as z:
        header = json.loads(bytes(z["header"]).decode())
        assert header["format"] == "inhand-dataset" and header["sensors"][1] == {"name": "right", "n_pins": 3}
        assert z["pins"].dtype == np.float64 and z["classes"].dtype == np.int32


def test_checksum_catches_an_altered_array(tmp_path, rng):
    path = tmp_path / "set.npz"
    save_dataset(make_dataset(rng), path)
    with np.load(path, allow_pickle=False) as z:
        contents = {k: z[k] for k in z.files}
    contents["labels"] = contents["labels"].copy()
    contents["labels"][0] += 1e-9  # a consistent zip, a changed value
    np.savez(path, **contents)
    with pytest.raises(DatasetError, match="set.npz: checksum mismatch"):
        load_dataset(path)


def test_truncated_file_is_named_in_the_error(tmp_path, rng):
    path = tmp_path / "cut.npz"
    save_dataset(make_dataset(rng), path)
    data = path.read_bytes()
    for keep in (len(data) // 2, len(data) - 10, 100):
        path.write_bytes(data[:keep])
        with pytest.raises(DatasetError, match="cut.npz"):
            load_dataset(path)


def test_damaged_bytes_are_detected(tmp_path, rng):
    path = tmp_path / "flip.npz"
    save_dataset(make_dataset(rng), path)
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo("pins.npy")
    data[info.header_offset + 200] ^= 0xFF  # inside the pins array's stored bytes
    path.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match="flip.npz"):
        load_dataset(path)


@pytest.mark.parametrize("kind", ["text", "npy", "npz-without-header", "other-format", "missing"])
def test_wrong_type_files_give_a_clear_error(tmp_path, kind):
    path = tmp_path / f"{kind}.npz"
    if kind == "text":
        path.write_text("image_name,pose_6\nframe_1.png,3.0\n")
    elif kind == "npy":
        with open(path, "wb") as f:
            np.save(f, np.arange(5))
    elif kind == "npz-without-header":
        np.savez(path, pins=np.zeros((2, 2)))
    elif kind == "other-format":
        np.savez(path, header=np.frombuffer(b'{"format": "inhand-histogram-model"}', np.uint8),
                 sha256=np.frombuffer(b"0" * 64, np.uint8))
    with pytest.raises(DatasetError, match=f"{kind}.npz"):
        load_dataset(path)


def test_a_failed_write_leaves_neither_a_file_nor_a_temporary(tmp_path, rng, monkeypatch):
    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(OSError, match="disk full"):
        save_dataset(make_dataset(rng), tmp_path / "x.npz")
    assert list(tmp_path.iterdir()) == []


CRASH = textwrap.dedent("""
    import os, sys
    import numpy as np
    sys.path.insert(0, {repo!r})
    from tests.hub.test_dataset import make_dataset
    from inhand.hub.dataset import save_dataset
    ds = make_dataset(np.random.default_rng(7), frames_per_move=50)
    def crash(fd):
        os._exit(3)      # the process dies after writing, before the rename
    os.fsync = crash
    save_dataset(ds, {target!r})
""")


@pytest.mark.system
@pytest.mark.parametrize("existing", [False, True])
def test_a_crash_mid_write_never_leaves_a_complete_looking_file(tmp_path, rng, existing):
    target = tmp_path / "set.npz"
    if existing:
        old = make_dataset(rng)
        save_dataset(old, target)
    code = CRASH.format(repo=str(REPO), target=str(target))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60)
    assert proc.returncode == 3, proc.stderr.decode()
    leftovers = [p for p in tmp_path.iterdir() if p.name != "set.npz"]
    assert len(leftovers) == 1
    leftover = leftovers[0]
    assert leftover.name.startswith(".") and leftover.name.endswith(PARTIAL_SUFFIX)
    assert list(tmp_path.glob("*.npz")) == ([target] if existing else [])
    with pytest.raises(DatasetError, match="interrupted write"):
        load_dataset(leftover)
    if existing:
        np.testing.assert_array_equal(load_dataset(target).pins, old.pins)  # the old set survives


def test_metadata_must_be_plain_json(tmp_path, rng):
    from dataclasses import replace

    ds = replace(make_dataset(rng), extra={"when": object()})
    with pytest.raises(ValueError, match="not plain JSON"):
        save_dataset(ds, tmp_path / "x.npz")
    assert list(tmp_path.iterdir()) == []


def test_inconsistent_arrays_are_refused(rng):
    ds = make_dataset(rng)
    with pytest.raises(ValueError, match="labels has shape"):
        Dataset.create(ds.pins, ds.reference, ds.labels[:-1], ds.classes, ds.class_values, ds.sensors, "mm")
    with pytest.raises(ValueError, match="units"):
        Dataset.create(ds.pins, ds.reference, ds.labels, ds.classes, ds.class_values, ds.sensors, "inch")
    with pytest.raises(ValueError, match="pins in all"):
        Dataset.create(ds.pins, ds.reference, ds.labels, ds.classes, ds.class_values, (Sensor("a", 7),), "mm")


def test_load_feature_sets_joins_files_as_groups(tmp_path, rng):
    paths = [tmp_path / f"s{i}.npz" for i in range(2)]
    for p in paths:
        save_dataset(make_dataset(rng), p)
    fs, dss = load_feature_sets(paths)
    assert fs.X.shape == (24, 16) and len(dss) == 2
    meta = provenance(dss, paths)
    assert meta["units"] == "mm" and [f["sha256"] for f in meta["files"]] == [d.sha256 for d in dss]
    assert meta["sensors"][0] == {"name": "left", "n_pins": 5}
    assert fs.groups.tolist() == [0] * 12 + [1] * 12
    assert np.unique(fs.moves).size == 8


def test_export_mat_round_trip(tmp_path, rng):
    from scipy.io import loadmat

    ds = make_dataset(rng)
    path = tmp_path / "set.mat"
    export_mat(ds, path)
    m = loadmat(path)
    np.testing.assert_array_equal(m["pins"], ds.pins)
    np.testing.assert_array_equal(m["classes"].ravel(), ds.classes)
    np.testing.assert_array_equal(m["seen"].astype(bool), ds.seen)
    np.testing.assert_array_equal(m["true_pose"], ds.true_pose)
    assert [str(x[0]) for x in m["sensor_names"].ravel()] == ["left", "right"]
    assert str(m["meta"]["units"][0, 0][0]) == "mm"
    assert '"hand": "m2"' in str(m["header_json"][0])


@pytest.mark.parametrize(("directions", "groups"), [
    (["up", "up", "up"], [0, 1, 2]),  # the papers' protocol: one group per set
    ([None, None], [0, 1]),  # files without the field
    (["up", "down"], [0, 0]),  # one pair: no honest fold (the model stays uncalibrated)
    (["up", "down", "up", "down", "up"], [0, 0, 1, 1, 2]),
    (["down", "up", "up"], [0, 0, 1]),
])
def test_alternating_sets_are_grouped_in_up_down_pairs(directions, groups):
    from inhand.hub.dataset import calibration_groups

    assert calibration_groups(directions) == groups


def test_load_feature_sets_pairs_alternating_directions(tmp_path, rng):
    paths = []
    for i, d in enumerate(["up", "down", "up"]):
        ds = make_dataset(rng, extra={"direction": d})
        paths.append(tmp_path / f"set_{i + 1:02d}.npz")
        save_dataset(ds, paths[-1])
    fs, _ = load_feature_sets(paths)
    n = len(fs.groups) // 3
    assert fs.groups.tolist() == [0] * (2 * n) + [1] * n
