"""MCAP recordings (ROS 2 encoding): every channel decodes with mcap-ros2-support, a recording cut
off mid-write reads up to its last complete chunk, an offline run replays to the same
estimates, bad files are one line and exit 2, the daemon's folder stays within its bounds."""

from __future__ import annotations

import dataclasses
import logging
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader, make_reader
from mcap_ros2.decoder import DecoderFactory

from inhand.common.config import ConfigError, from_dict
from inhand.hub.cli import main as hub_main
from inhand.hub.config import RecordSection, load_hub_config
from inhand.hub.dataset import Dataset, Sensor, save_dataset
from inhand.hub.gripper.base import GripperState, ServoState
from inhand.hub.manipulation.loop import FilterConfig, Step
from inhand.hub.recording import schemas
from inhand.hub.recording.recorder import RAD_PER_TICK, Recorder, open_recording
from inhand.hub.recording.replay import ReplayError, read_recording, replay
from inhand.hub.recording.rotation import rotate
from inhand.hub.tasks import load_offline, manipulate_offline_task
from tests.conftest import REPO


@pytest.fixture(autouse=True)
def _logging_restored() -> Iterator[None]:
    """The command line sets up logging to the stderr of its test: put it back after each."""
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)


def _decoded(path: Path) -> dict[str, list]:
    """topic -> [(schema name, log_time, decoded message)], read whole with the mcap package."""
    out: dict[str, list] = {}
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, msg in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append((schema.name, message.log_time, msg))
    return out


def _state() -> GripperState:
    servos = {"agonist": ServoState("agonist", 2, 2048, 2050, 0.5, -0.25, True, False),
              "antagonist": ServoState("antagonist", 1, 1024, 1024, 0.2, 0.1, True, False)}
    return GripperState("m2", True, True, 3.0, 3.1, 40, servos, False, (), 0)


def test_every_channel_decodes_with_mcap_ros2_support_stamped_when_taken(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    ref = np.array([[10.0, 20.0], [30.5, 40.25]])
    pins = np.array([[[11.0, 21.0], [31.0, 41.0]], [[12.0, 22.0], [32.0, 42.0]]], np.float32)
    with Recorder(path, "online") as rec:
        rec.begin_run(method="paper", filt=FilterConfig(), targets=np.array([1.0]), class_values=np.arange(3.0),
                      units="mm", sensors=["thumb"], pin_counts=[2])
        rec.reference("thumb", ref, 5)
        rec.pins("thumb", pins, epoch=7, move=0, capture_ns=[1_000_000_123, 2_000_000_456], seqs=[40, 41],
                 seen=np.array([[True, False], [True, True]]))
        rec.joints(_state(), 3_000_000_000)
        rec.preview("thumb", b"\xff\xd8jpeg", 3_500_000_000)
        rec.step(Step(0, np.zeros((2, 4)), 1, np.array([0.2, 0.5, 0.3]), 1.1, 0.7, 1.0, 1, 3, 1.5, 4_000_000_000),
                 units="mm")
    got = _decoded(path)
    assert {t: v[0][0] for t, v in got.items()} == {
        "/thumb/reference": "inhand_msgs/msg/Reference", "/thumb/pins": "inhand_msgs/msg/PinFrame",
        "/joint_states": "sensor_msgs/msg/JointState", "/thumb/preview": "sensor_msgs/msg/CompressedImage",
        "/manipulation/move": "inhand_msgs/msg/Move"}
    frames = got["/thumb/pins"]
    assert [t for _, t, _ in frames] == [1_000_000_123, 2_000_000_456]  # the capture time, not the write time
    f0 = frames[0][2]
    assert (f0.header.stamp.sec, f0.header.stamp.nanosec, f0.header.frame_id) == (1, 123, "thumb")
    assert (f0.seq, f0.epoch, f0.move, f0.deflection) == (40, 7, 0, False)
    assert list(f0.x) == [11.0, 31.0] and list(f0.y) == [21.0, 41.0] and list(f0.seen) == [True, False]
    (_, t, js), = got["/joint_states"]
    assert t == 3_000_000_000 and list(js.name) == ["agonist", "antagonist"]
    assert list(js.position) == pytest.approx([2048 * RAD_PER_TICK, 1024 * RAD_PER_TICK])
    assert list(js.effort) == pytest.approx([-0.25, 0.1]) and list(js.velocity) == []  # a status read: no speed
    (_, _, img), = got["/thumb/preview"]
    assert img.format == "jpeg" and bytes(img.data) == b"\xff\xd8jpeg"
    (_, t, mv), = got["/manipulation/move"]
    assert t == 4_000_000_000 and (mv.move, mv.epoch, mv.command, mv.position, mv.direction) == (0, 7, 1, 3, 1)
    assert (mv.target, mv.estimate, mv.estimate_std, mv.true_location) == (1.0, 1.1, 0.7, 1.5)
    assert list(mv.posterior) == [0.2, 0.5, 0.3] and mv.units == "mm"
    with path.open("rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["inhand.recording"]["format"] == schemas.FORMAT and meta["inhand.recording"]["kind"] == "online"
    assert {"inhand", "python", "numpy", "mcap"} <= set(meta["inhand.versions"])
    assert meta["inhand.run"]["method"] == "paper"


def test_a_recording_cut_off_mid_write_reads_up_to_its_last_complete_chunk(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    rec = Recorder(path, "collect", record=RecordSection(chunk_kib=4))
    rng = np.random.default_rng(0)
    for i in range(60):  # ~60 x 2.7 kB of pins: several 4 KiB chunks
        rec.pins("left", rng.normal(size=(1, 127, 2)) * 100, epoch=i, move=-1, capture_ns=[1_000 + i])
    # no close: as a killed hub leaves it; every completed chunk is already in the file
    crashed = tmp_path / "crashed.mcap"
    shutil.copy(path, crashed)
    rec.close()
    size = crashed.stat().st_size
    with crashed.open("r+b") as f:  # and cut in the middle of its last chunk too
        f.truncate(size - 100)
    epochs = []
    with crashed.open("rb") as f:
        reader = NonSeekingReader(f, decoder_factories=[DecoderFactory()])
        with pytest.raises(EndOfFile):
            for _, _, _, msg in reader.iter_decoded_messages(log_time_order=False):
                epochs.append(msg.epoch)
    assert 10 < len(epochs) < 60 and epochs == list(range(len(epochs)))  # a prefix, every one whole
    assert read_recording(crashed).complete is False
    assert read_recording(path).complete is True


def test_a_write_that_fails_ends_the_recording_not_the_run(tmp_path: Path, caplog, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """A full disk: the recording stops with one error logged, the caller never sees it, and
    what reached the file reads up to its last complete chunk."""
    import errno

    from inhand.hub.recording import recorder as recorder_module

    path = tmp_path / "full.mcap"
    rec = Recorder(path, "collect", record=RecordSection(chunk_kib=4))
    real = recorder_module._DirectFile.write
    budget = [path.stat().st_size + 9000]  # room for about two more chunks

    def write(self, data: bytes) -> int:  # type: ignore[no-untyped-def]
        if budget[0] < len(data):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        budget[0] -= len(data)
        return real(self, data)

    monkeypatch.setattr(recorder_module._DirectFile, "write", write)
    rng = np.random.default_rng(2)
    with caplog.at_level(logging.ERROR, logger="inhand.hub.recording.recorder"):
        for i in range(40):
            rec.pins("left", rng.normal(size=(1, 127, 2)), epoch=i, move=-1, capture_ns=[i])
        rec.close()
    assert rec.failed and len(caplog.records) == 1 and "No space left" in caplog.text
    got = read_recording(path)
    assert not got.complete and 0 < len(got.frames["left"]) < 40


def _set_file(path: Path, rng: np.random.Generator, direction: str) -> Path:
    """A small M2-like set: 40 classes x 3 frames of 12 pins whose deflection follows the class."""
    c, k, n = 40, 3, 12
    ref = rng.uniform(50, 150, (n, 2))
    classes = np.repeat(np.arange(c), k)
    shape = np.sin(np.arange(n)[None, :, None] * 0.7 + classes[:, None, None] / 6.0) * 3.0
    pins = ref[None] + shape + rng.normal(0, 0.6, (c * k, n, 2))
    values = np.linspace(0.0, 19.5, c)
    ds = Dataset.create(pins=pins.astype(np.float32), reference=ref, labels=values[classes], classes=classes,
                        class_values=values, sensors=(Sensor("thumb", n),), units="mm",
                        epochs=np.repeat(np.arange(c), k), hand="m2", object="cylinder-25mm", rig="m2",
                        frames_per_move=k, extra={"direction": direction})
    save_dataset(ds, path)
    return path


def test_an_offline_run_replays_to_the_same_estimates_and_the_cli_says_so(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(4)
    train = [_set_file(tmp_path / f"set_0{i}.npz", rng, d) for i, d in ((1, "up"), (2, "down"))]
    test = [_set_file(tmp_path / "set_03.npz", rng, "up")]
    cfg = load_hub_config(REPO / "deploy" / "rigs" / "m2" / "hub.toml")
    tr, te = load_offline(train, test)
    path = tmp_path / "run.mcap"
    res = manipulate_offline_task(cfg, "paper", tr, te, names=train, test_names=test, seed=3, moves=25, record=path)
    rec = read_recording(path)
    assert rec.complete and len(rec.moves) == 25 and rec.counts["/thumb/pins"] == 25 * 3
    out = replay(rec)
    assert out.same and out.mode == "offline" and out.replayed.tolist() == res["estimates"]
    assert out.commands_replayed.tolist() == res["commands"]
    assert hub_main(["replay", str(path)]) == 0
    assert "25 offline moves with paper: the same estimates" in capsys.readouterr().out
    # cut off by a crash: the moves of its complete chunks replay alike, and replay says so
    small = dataclasses.replace(cfg, record=RecordSection(chunk_kib=4))
    chunked = tmp_path / "chunked.mcap"
    manipulate_offline_task(small, "paper", tr, te, names=train, test_names=test, seed=3, moves=25, record=chunked)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(chunked.read_bytes()[: chunked.stat().st_size - 12_000])  # in the moves' frames
    part = replay(read_recording(cut))
    assert not part.complete and 0 < part.recorded.size < 25 and part.same
    assert part.replayed.tolist() == res["estimates"][: part.recorded.size]
    assert hub_main(["replay", str(cut)]) == 0
    assert "the recording ends early" in capsys.readouterr().out
    # the command line records beside its outputs unless told not to
    m2 = str(REPO / "deploy" / "rigs" / "m2" / "hub.toml")
    for out, extra in ((tmp_path / "cli", []), (tmp_path / "bare", ["--no-record"])):
        args = ["manipulate", "--offline", "--config", m2, "--train", *map(str, train), "--test", str(test[0]),
                "--moves", "5", "--no-figure", "--out", str(out), *extra]
        assert hub_main(args) == 0
    assert read_recording(tmp_path / "cli" / "run.mcap").moves and not (tmp_path / "bare" / "run.mcap").exists()


def test_replay_of_a_foreign_or_damaged_file_is_one_line_and_exit_2(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording\n")
    foreign = tmp_path / "foreign.mcap"
    from mcap.writer import Writer
    with foreign.open("wb") as f:
        w = Writer(f)
        w.start()
        w.finish()
    good = tmp_path / "good.mcap"
    rng = np.random.default_rng(1)
    with Recorder(good, "collect", record=RecordSection(chunk_kib=4)) as rec:
        for i in range(20):
            rec.pins("left", rng.normal(size=(1, 127, 2)), epoch=i, move=-1, capture_ns=[i])
    damaged = tmp_path / "damaged.mcap"
    data = bytearray(good.read_bytes())
    data[len(data) // 2: len(data) // 2 + 64] = os.urandom(64)
    damaged.write_bytes(bytes(data))
    capsys.readouterr()  # what the set-up printed (a handler an earlier test left) is not the command's
    for path, why in ((text, "not an MCAP file"), (foreign, "not an inhand recording"), (damaged, "damaged"),
                      (good, "no manipulation to replay"), (tmp_path / "absent.mcap", "no such file")):
        assert hub_main(["replay", str(path)]) == 2, path
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and why in err and str(path) in err, err
    with pytest.raises(ReplayError):
        read_recording(damaged)


def test_the_daemons_recordings_stay_within_their_bounds_oldest_deleted_first(tmp_path: Path) -> None:
    for i in range(6):
        p = tmp_path / f"r{i}.mcap"
        p.write_bytes(b"x" * 100)
        os.utime(p, ns=(10**18 + i, 10**18 + i))
    (tmp_path / "keep.txt").write_bytes(b"y" * 10_000)  # not a recording: never counted nor deleted
    os.symlink(tmp_path / "r5.mcap", tmp_path / "link.mcap")
    assert [p.name for p in rotate(tmp_path, 4, 0, room=1)] == ["r0.mcap", "r1.mcap", "r2.mcap"]
    assert [p.name for p in rotate(tmp_path, 0, 200, keep=[tmp_path / "r3.mcap"])] == ["r4.mcap"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt", "link.mcap", "r3.mcap", "r5.mcap"]
    assert rotate(tmp_path, 0, 0) == []  # 0: no bound


def test_the_record_table_is_validated() -> None:
    assert from_dict(RecordSection, {"max_files": 5}, source="hub.toml", prefix="record.").max_files == 5
    with pytest.raises(ConfigError, match="record.chunk_kib"):
        from_dict(RecordSection, {"chunk_kib": 1}, source="hub.toml", prefix="record.")


def test_a_recording_that_cannot_be_opened_leaves_the_run_unrecorded(tmp_path: Path, caplog) -> None:  # type: ignore[no-untyped-def]
    cfg = load_hub_config(REPO / "deploy" / "rigs" / "m2" / "hub.toml")
    blocked = tmp_path / "a-file"
    blocked.write_text("not a folder")
    with caplog.at_level(logging.ERROR):
        assert open_recording(blocked / "run.mcap", "online", cfg) is None  # the run goes on
    assert "cannot record to" in caplog.text and "without a recording" in caplog.text
    assert open_recording(None, "online", cfg) is None
