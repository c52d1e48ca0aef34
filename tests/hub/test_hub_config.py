"""The shipped hub configs load, point at their gripper files, and refuse nonsense."""

from __future__ import annotations

from pathlib import Path

import pytest

from inhand.common.errors import ConfigError
from inhand.hub.config import load_hub_config, load_rig_gripper

DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "rigs"


@pytest.mark.parametrize(("rig", "sensors", "units"), [("m2", ("thumb",), "mm"), ("gr2", ("left", "right"), "deg")])
def test_shipped_hub_configs(rig: str, sensors: tuple[str, ...], units: str) -> None:
    cfg = load_hub_config(DEPLOY / rig / "hub.toml")
    assert cfg.rig.name == rig and cfg.sensors == sensors and cfg.object.units == units
    g = load_rig_gripper(cfg)
    assert g.hand == rig
    values = cfg.class_values(40)
    assert values[0] == cfg.object.label_lo and values[-1] == cfg.object.label_hi
    if rig == "m2":
        assert abs((values[1] - values[0]) - 0.5) < 1e-9  # seed 000: 0.5 mm per class


def test_hub_config_errors(tmp_path: Path) -> None:
    p = tmp_path / "hub.toml"
    p.write_text('sensors = ["a", "a"]\n[rig]\nname = "x"\nhand = "m2"\n')
    with pytest.raises(ConfigError, match="duplicate"):
        load_hub_config(p)
    p.write_text('sensors = ["a"]\n[rig]\nname = "x"\nhand = "m2"\n[object]\nlabel_lo = 5\nlabel_hi = 1\n')
    with pytest.raises(ConfigError, match="label_hi"):
        load_hub_config(p)
    p.write_text(f'sensors = ["a"]\ngripper = "{DEPLOY / "gr2" / "gripper.toml"}"\n[rig]\nname = "x"\nhand = "m2"\n')
    with pytest.raises(ConfigError, match="does not match rig hand"):
        load_rig_gripper(load_hub_config(p))


def test_manipulate_evidence_is_checked_and_reaches_the_filter(tmp_path: Path) -> None:
    from inhand.hub.manipulation.online import filter_config

    p = tmp_path / "hub.toml"
    base = 'sensors = ["a"]\n[rig]\nname = "x"\nhand = "m2"\n[manipulate]\n'
    p.write_text(base + 'evidence = "median"\n')
    with pytest.raises(ConfigError, match="evidence"):
        load_hub_config(p)
    assert load_hub_config(DEPLOY / "gr2" / "hub.toml").manipulate.evidence == "auto"
    p.write_text(base + 'evidence = "sum"\n')
    assert filter_config(load_hub_config(p)).evidence == "sum"
