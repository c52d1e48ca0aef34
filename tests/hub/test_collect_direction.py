"""The training run's order through the classes: up (the papers) or alternating per set."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import inhand.hub.collect as collect
from inhand.common.config import ConfigError
from inhand.hub.config import load_hub_config
from inhand.hub.rig import Rig

REPO = Path(__file__).resolve().parents[2]


class _Gripper:
    """Records where the run sends the hand; four classes."""

    def __init__(self) -> None:
        self.visits: list[int] = []

    def state(self) -> SimpleNamespace:
        return SimpleNamespace(n_classes=4)

    def move_to_class(self, c: int) -> None:
        self.visits.append(c)

    def feed(self) -> None:
        pass

    def hold(self) -> None:
        self.visits.append(-1)  # -1: held


def _run(direction: str, sets: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[_Gripper, list]:
    cfg = load_hub_config(REPO / "deploy/rigs/gr2/hub.toml")
    cfg = dataclasses.replace(cfg, collect=dataclasses.replace(cfg.collect, frames_per_class=2, direction=direction))
    pins = 254  # two 127-pin sensors
    gripper = _Gripper()
    moves: list[float] = []

    def fake_observe(ctx: object, k: int, move: float = 0.0) -> tuple:
        moves.append(move)
        c = gripper.visits[-1]
        return (np.full((k, pins, 2), float(c)), np.ones((k, pins), bool),
                np.full((k, 2), len(moves), np.int64), len(moves))

    monkeypatch.setattr(collect, "observe", fake_observe)
    ref = {"left": np.zeros((127, 2)), "right": np.zeros((127, 2))}
    ctx = Rig(cfg, gripper, None, None, ref)  # type: ignore[arg-type]
    files = collect.run_collect(ctx, tmp_path, sets, progress=collect.Progress(sets * 4, "t", enabled=False))
    return gripper, [(collect.load_dataset(f), moves) for f in files]


def test_up_steps_every_set_from_the_first_class(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    gripper, sets = _run("up", 2, tmp_path, monkeypatch)
    assert gripper.visits == [0, 0, 1, 2, 3, -1] * 2  # each set ends with the hand held
    for ds, _ in sets:
        assert ds.extra["direction"] == "up"
        assert np.array_equal(ds.classes, np.repeat(np.arange(4), 2))


def test_alternate_steps_every_second_set_down_in_capture_order(tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    gripper, sets = _run("alternate", 3, tmp_path, monkeypatch)
    assert gripper.visits == [0, 0, 1, 2, 3, -1] + [3, 3, 2, 1, 0, -1] + [0, 0, 1, 2, 3, -1]
    assert [ds.extra["direction"] for ds, _ in sets] == ["up", "down", "up"]
    down = sets[1][0]
    assert np.array_equal(down.classes, np.repeat(np.arange(4)[::-1], 2))
    # each row's pins are those observed at its class, rows kept in the order they were taken
    assert np.array_equal(down.pins[:, 0, 0], down.classes.astype(float))
    assert np.all(np.diff(down.epochs) >= 0)
    # the epoch announces the move's direction: none for the first class, -1 going down
    moves = sets[1][1][4:8]
    assert moves == [0.0, -1.0, -1.0, -1.0]


def test_an_unknown_direction_is_a_config_error(tmp_path: Path) -> None:
    text = (REPO / "deploy/rigs/gr2/hub.toml").read_text().replace(
        "[collect]\n", '[collect]\ndirection = "sideways"\n')
    bad = tmp_path / "hub.toml"
    bad.write_text(text.replace('gripper = "gripper.toml"', f'gripper = "{REPO}/deploy/rigs/gr2/gripper.toml"'))
    with pytest.raises(ConfigError, match="direction"):
        load_hub_config(bad)


def test_a_settle_longer_than_the_watchdog_does_not_make_it_hold_the_hand() -> None:
    """observe() feeds the gripper's watchdog while the move settles (settle_s 0.6 s > 0.25 s)."""
    from inhand.hub.gripper.safety import Watchdog

    stalls: list[float] = []
    dog = Watchdog(0.25, stalls.append).start()
    try:
        cfg = load_hub_config(REPO / "deploy/rigs/m2/hub.toml")
        cfg = dataclasses.replace(cfg, collect=dataclasses.replace(cfg.collect, settle_s=0.6))
        k, n = 2, 5
        got = SimpleNamespace(pins={s: np.zeros((k, n, 2)) for s in cfg.sensors},
                              seen={s: np.ones((k, n), bool) for s in cfg.sensors},
                              capture_ns={s: np.zeros(k, np.int64) for s in cfg.sensors})
        fusion = SimpleNamespace(publish_epoch=lambda move=0.0: 7, gather=lambda k, timeout, on_wait: got)
        gripper = SimpleNamespace(feed=dog.feed)
        ctx = Rig(cfg, gripper, fusion, None, {})  # type: ignore[arg-type]
        dog.feed()  # armed, as after a move
        pins, _seen, _cap, epoch = collect.observe(ctx, k)
        assert epoch == 7 and pins.shape == (k, n * len(cfg.sensors), 2)
    finally:
        dog.stop()
    assert stalls == []


@pytest.mark.parametrize(("ways", "warned"), [(("up", "up"), True), (("up", "down"), False), ((None, None), False)])
def test_training_for_manipulation_warns_when_every_set_went_one_way(tmp_path, rng, caplog, ways, warned):
    from inhand.hub.dataset import load_feature_sets, save_dataset
    from inhand.hub.manipulation.online import warn_one_way
    from inhand.hub.perception.improved import make_method
    from tests.hub.test_dataset import make_dataset

    files = []
    for i, way in enumerate(ways):
        p = tmp_path / f"set_{i}.npz"
        save_dataset(make_dataset(rng, n_classes=6, extra={} if way is None else {"direction": way}), p)
        files.append(str(p))
    with caplog.at_level("WARNING", logger="inhand.hub.manipulation.online"):
        fs, _ = load_feature_sets(files)
        warn_one_way(fs)
        method = make_method("paper").fit_set(fs)
    assert fs.X.shape[0] == 2 * 18 and method.class_values.size == 6
    assert ('direction = "alternate"' in caplog.text) is warned
