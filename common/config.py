"""TOML configuration files loaded into frozen, validated dataclasses.

A config class is a frozen dataclass whose fields are ``int``, ``float``, ``str``, ``bool``,
``Literal[...]``, ``tuple[X, ...]`` / fixed tuples, ``X | None``, nested config dataclasses
or ``dict[str, <config dataclass>]``. Ranges are declared with :func:`setting`; cross-field
rules go in ``__post_init__`` raising ``ValueError``. A table whose schema depends on another
key (a hand's own table, chosen by ``hand``) is a field declared with :func:`chosen_table`.
:func:`load` turns every problem (missing file, TOML syntax, unknown key, wrong type,
out-of-range value) into one :class:`inhand.common.errors.ConfigError` that names the file and
the dotted key.

Each process has its own file and class (``inhand.edge.config.EdgeConfig``,
``inhand.hub.config.HubConfig``, ...); the sections both sides share live here.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

from inhand.common.errors import ConfigError
from inhand.common.keys import check_name

T = TypeVar("T")

__all__ = ["ConfigError", "RigSection", "ZenohSection", "chosen_table", "from_dict", "load", "read_toml", "setting"]


def setting(
    default: Any = dataclasses.MISSING,
    *,
    lo: float | None = None,
    hi: float | None = None,
    doc: str = "",
) -> Any:
    """A dataclass field with an inclusive range ``lo..hi`` checked at load time."""
    meta = {"lo": lo, "hi": hi, "doc": doc}
    if isinstance(default, list | dict):
        raise TypeError("use a tuple or a default_factory for mutable defaults")
    return dataclasses.field(default=default, metadata=meta)


#: ``(table, source, prefix) -> (keys it read, value)``: see :func:`chosen_table`.
Chooser = typing.Callable[[Mapping[str, Any], str, str], tuple[frozenset[str], Any]]


def chosen_table(choose: Chooser) -> Any:
    """A field read by ``choose`` instead of by its type: given the whole table the field sits
    in (e.g. the top level of a gripper file, where ``hand`` names the hand), the source and
    the key prefix, it returns the keys it consumed and the field's value (``None`` when the
    table has nothing for it; ``__post_init__`` then fills the default). Errors it raises as
    :class:`ConfigError` should name the source and the dotted key."""
    return dataclasses.field(default=None, metadata={"choose": choose})


def read_toml(path: str | Path) -> dict[str, Any]:
    """The tables of TOML file ``path``; :class:`ConfigError` for a missing, unreadable or
    malformed file (naming it)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config file: {exc.strerror}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text (UTF-8) file; is this a TOML config?") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    return data


def load(cls: type[T], path: str | Path) -> T:
    """Read TOML file ``path`` into an instance of config dataclass ``cls``."""
    return from_dict(cls, read_toml(path), source=str(path))


def from_dict(cls: type[T], data: Mapping[str, Any], *, source: str = "<config>", prefix: str = "") -> T:
    """Build ``cls`` from a mapping, validating as :func:`load` does."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    where = prefix.rstrip(".") or "top level"
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: [{where}] must be a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    kwargs: dict[str, Any] = {}
    chosen: set[str] = set()
    for name, f in list(fields.items()):
        if "choose" in f.metadata:
            keys, value = f.metadata["choose"](data, source, prefix)
            chosen |= keys
            kwargs[name] = value
            del fields[name]
    unknown = sorted(set(data) - set(fields) - chosen)
    if unknown:
        known = ", ".join(sorted(set(fields) | chosen))
        raise ConfigError(
            f"{source}: unknown key {prefix + unknown[0]!r} (known keys here: {known})"
        )
    for name, f in fields.items():
        key = f"{prefix}{name}"
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{source}: missing required key {key!r}")
            continue
        value = _convert(hints[name], data[name], source, key)
        lo, hi = f.metadata.get("lo"), f.metadata.get("hi")
        if lo is not None or hi is not None:
            _check_range(value, lo, hi, source, key)
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{source}: [{where}] {exc}") from None


def _check_range(value: Any, lo: float | None, hi: float | None, source: str, key: str) -> None:
    items = value if isinstance(value, tuple) else (value,)
    for v in items:
        numeric = isinstance(v, int | float) and not isinstance(v, bool)
        if numeric and ((lo is not None and v < lo) or (hi is not None and v > hi)):
            rng = f"{'-inf' if lo is None else lo}..{'inf' if hi is None else hi}"
            raise ConfigError(f"{source}: key {key!r} = {v} is out of range {rng}")


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _convert(tp: Any, value: Any, source: str, key: str) -> Any:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None or (isinstance(value, str) and value == "" and type(None) in args and str not in args):
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, source, key)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{source}: key {key!r}: bad value")
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            raise ConfigError(
                f"{source}: key {key!r} = {value!r} is not one of {', '.join(map(repr, choices))}"
            )
        return value
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{source}: key {key!r} must be an array, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, source, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{source}: key {key!r} must have {len(args)} items, got {len(value)}")
        return tuple(_convert(a, v, source, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if origin is dict:
        kt, vt = get_args(tp)
        if not isinstance(value, Mapping):
            raise ConfigError(f"{source}: [{key}] must be a table, got {type(value).__name__}")
        out = {}
        for k, v in value.items():
            if kt is str:
                try:
                    check_name(k, "name")
                except ValueError as exc:
                    raise ConfigError(f"{source}: key {key}.{k}: {exc}") from None
            out[k] = _convert(vt, v, source, f"{key}.{k}")
        return types.MappingProxyType(out)
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, source=source, prefix=f"{key}.")  # type: ignore[arg-type]
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{source}: key {key!r} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{source}: key {key!r} must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{source}: key {key!r} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{source}: key {key!r} must be finite, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{source}: key {key!r} must be a string, got {value!r}")
        return value
    if tp is Any:
        return value
    raise TypeError(f"config field {key!r} has unsupported type {_type_name(tp)}")


# ----------------------------------------------------------------------------- shared sections
@dataclass(frozen=True)
class ZenohSection:
    """How a process joins the Zenoh network.

    ``config_file``: a Zenoh json5 file (TLS, access control, ...); ``mode``/``connect``/
    ``listen`` override it. ``lease_ms``: link lease; a frozen peer is noticed after about
    this long (the shipped configs use 2000).
    """

    mode: Literal["peer", "client", "router"] | None = None  # None: the file's, else peer
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str = ""
    multicast_scouting: bool = False
    lease_ms: int = setting(2000, lo=500, hi=60000)


@dataclass(frozen=True)
class RigSection:
    """Which rig (one hand and its sensors) a process belongs to."""

    name: str
    hand: str  # a registered hand (inhand.hub.gripper.hand); the hub and the twin check which

    def __post_init__(self) -> None:
        check_name(self.name, "rig name")
        check_name(self.hand, "hand")
