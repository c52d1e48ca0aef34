"""The TOML loader: errors name the file and the key."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from inhand.common.config import RigSection, ZenohSection, from_dict, load, setting
from inhand.common.errors import ConfigError


@dataclass(frozen=True)
class Servo:
    id: int = setting(1, lo=0, hi=252)
    limits: tuple[float, float] = (0.05, 0.6)

    def __post_init__(self) -> None:
        if self.limits[0] >= self.limits[1]:
            raise ValueError(f"limits {self.limits} must be increasing")


@dataclass(frozen=True)
class Example:
    rig: RigSection
    zenoh: ZenohSection = field(default_factory=ZenohSection)
    rate: float = setting(30.0, lo=0.1, hi=500.0)
    names: tuple[str, ...] = ()
    mode: Literal["hold", "release"] = "hold"
    note: str | None = None
    servos: dict[str, Servo] = field(default_factory=dict)


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "rig.toml"
    p.write_text(text)
    return p


def test_loads_nested_sections(tmp_path: Path) -> None:
    p = write(tmp_path, """
rate = 60
names = ["left", "right"]
[rig]
name = "gr2"
hand = "gr2"
[zenoh]
mode = "client"
connect = ["tcp/127.0.0.1:7447"]
[servos.left]
id = 1
[servos.right]
id = 2
limits = [0.1, 0.7]
""")
    cfg = load(Example, p)
    assert cfg.rate == 60.0 and isinstance(cfg.rate, float)
    assert cfg.names == ("left", "right")
    assert cfg.zenoh.mode == "client" and cfg.zenoh.connect == ("tcp/127.0.0.1:7447",)
    assert cfg.servos["right"].limits == (0.1, 0.7)
    assert cfg.zenoh.lease_ms == 2000
    with pytest.raises(TypeError):
        cfg.servos["x"] = Servo()  # type: ignore[index]  # frozen all the way down


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ('rat = 3\n[rig]\nname="a"\nhand="m2"', "unknown key 'rat'"),
        ('[rig]\nname="a"\nhand="m2"\n[zenoh]\nleese_ms = 3', "unknown key 'zenoh.leese_ms'"),
        ('rate = "fast"\n[rig]\nname="a"\nhand="m2"', "key 'rate' must be a number"),
        ('rate = 1000.0\n[rig]\nname="a"\nhand="m2"', "key 'rate' = 1000.0 is out of range 0.1..500.0"),
        ('[rig]\nname="a"\nhand="m 3"', "hand 'm 3' is not a valid name"),
        ('[rig]\nname="a/b"\nhand="m2"', "rig name 'a/b' is not a valid name"),
        ('rate = 3', "missing required key 'rig'"),
        ('[rig]\nname="a"\nhand="m2"\n[servos.x]\nid = 300', "key 'servos.x.id' = 300 is out of range"),
        ('[rig]\nname="a"\nhand="m2"\n[servos.x]\nlimits = [0.7, 0.1]', "must be increasing"),
        ('[rig]\nname="a"\nhand="m2"\n[servos.x]\nlimits = [0.7]', "must have 2 items"),
        ('[rig]\nname="a"\nhand="m2"\n[zenoh]\nmulticast_scouting = 1', "must be true or false"),
        ('[rig\nname="a"', "invalid TOML"),
    ],
)
def test_errors_name_file_and_key(tmp_path: Path, text: str, needle: str) -> None:
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load(Example, p)
    assert str(p) in str(info.value)
    assert needle in str(info.value)


def test_missing_and_binary_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="config file not found"):
        load(Example, tmp_path / "nope.toml")
    p = tmp_path / "bin.toml"
    p.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    with pytest.raises(ConfigError, match="not a text"):
        load(Example, p)


def test_from_dict_source_label() -> None:
    with pytest.raises(ConfigError, match=r"^cli: unknown key 'x'"):
        from_dict(Example, {"rig": {"name": "a", "hand": "m2"}, "x": 1}, source="cli")
