"""The field kinds of the wire messages (:mod:`inhand.common.wire`): each checks a decoded
value (type, range, length, shape, finiteness) and packs it for msgpack, raising
:class:`inhand.common.errors.WireError` with what was wrong. Also the wire's size limits."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from inhand.common.errors import WireError

MAX_PAYLOAD = 1 << 20  # bytes; a 4096-pin frame is ~37 KB, so this leaves room and bounds work
MAX_PINS = 4096
MAX_STR = 256
MAX_MAP = 64
MAX_CLASSES = 4096
MAX_LIST = 128  # entries of a list of short strings (e.g. training set names, files written)
MAX_REQUEST = 4096  # bytes: a job request is a few hundred; anything larger is refused unread


@dataclass(frozen=True)
class _Int:
    lo: int = 0
    hi: int = (1 << 63) - 1

    def check(self, name: str, value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise WireError(f"field {name!r}: expected an integer, got {type(value).__name__}")
        if not self.lo <= value <= self.hi:
            raise WireError(f"field {name!r}: {value} is outside {self.lo}..{self.hi}")
        return value

    def pack(self, value: Any) -> Any:
        return int(value)


@dataclass(frozen=True)
class _Float:
    optional: bool = False  # None allowed (e.g. "no estimate yet"); NaN/inf never

    def check(self, name: str, value: Any) -> float | None:
        if value is None and self.optional:
            return None
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise WireError(f"field {name!r}: expected a number, got {type(value).__name__}")
        value = float(value)
        if not math.isfinite(value):
            raise WireError(f"field {name!r}: non-finite value {value}")
        return value

    def pack(self, value: Any) -> Any:
        return None if value is None else float(value)


@dataclass(frozen=True)
class _Str:
    choices: tuple[str, ...] = ()
    max_len: int = MAX_STR

    def check(self, name: str, value: Any) -> str:
        if not isinstance(value, str):
            raise WireError(f"field {name!r}: expected a string, got {type(value).__name__}")
        if len(value) > self.max_len:
            raise WireError(f"field {name!r}: string of {len(value)} chars exceeds {self.max_len}")
        if self.choices and value not in self.choices:
            raise WireError(f"field {name!r}: {value!r} is not one of {', '.join(self.choices)}")
        return value

    def pack(self, value: Any) -> Any:
        return value


@dataclass(frozen=True)
class _Bool:
    def check(self, name: str, value: Any) -> bool:
        if not isinstance(value, bool):
            raise WireError(f"field {name!r}: expected true/false, got {type(value).__name__}")
        return value

    def pack(self, value: Any) -> Any:
        return bool(value)


@dataclass(frozen=True)
class _Array:
    """A 2-D (``cols`` > 0) or 1-D (``cols`` == 0) array of little-endian ``dtype``."""

    dtype: str  # numpy dtype string, little-endian
    cols: int
    max_rows: int = MAX_PINS
    finite: bool = True

    def check(self, name: str, value: Any) -> np.ndarray:
        if isinstance(value, np.ndarray):  # constructed locally
            return self._validate(name, np.ascontiguousarray(value, dtype=np.dtype(self.dtype)))
        if not isinstance(value, Mapping) or set(value) != {"shape", "data"}:
            raise WireError(f"field {name!r}: expected an array map with 'shape' and 'data'")
        shape, data = value["shape"], value["data"]
        want_dims = 2 if self.cols else 1
        if (
            not isinstance(shape, list | tuple)
            or len(shape) != want_dims
            or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape)
        ):
            raise WireError(f"field {name!r}: shape {shape!r} is not {want_dims} non-negative ints")
        if not isinstance(data, bytes):
            raise WireError(f"field {name!r}: data must be bytes, got {type(data).__name__}")
        rows = shape[0]
        if rows > self.max_rows:
            raise WireError(f"field {name!r}: {rows} rows exceed the limit of {self.max_rows}")
        if self.cols and shape[1] != self.cols:
            raise WireError(f"field {name!r}: shape {list(shape)} must have {self.cols} columns")
        dt = np.dtype(self.dtype)
        expected = rows * max(self.cols, 1) * dt.itemsize
        if len(data) != expected:
            raise WireError(
                f"field {name!r}: shape {list(shape)} needs {expected} bytes of {self.dtype}, "
                f"got {len(data)}"
            )
        arr = np.frombuffer(data, dtype=dt).reshape(tuple(shape))
        return self._validate(name, arr)

    def _validate(self, name: str, arr: np.ndarray) -> np.ndarray:
        want_dims = 2 if self.cols else 1
        if arr.ndim != want_dims or (self.cols and arr.shape[1] != self.cols):
            raise WireError(
                f"field {name!r}: array of shape {arr.shape} must be "
                + (f"(N, {self.cols})" if self.cols else "(N,)")
            )
        if arr.shape[0] > self.max_rows:
            raise WireError(f"field {name!r}: {arr.shape[0]} rows exceed the limit of {self.max_rows}")
        if self.finite and arr.dtype.kind == "f" and not np.isfinite(arr).all():
            bad = int(np.count_nonzero(~np.isfinite(arr)))
            raise WireError(f"field {name!r}: {bad} non-finite values (NaN or inf)")
        return arr

    def pack(self, value: Any) -> Any:
        arr = np.ascontiguousarray(value, dtype=np.dtype(self.dtype))
        return {"shape": list(arr.shape), "data": arr.tobytes()}


@dataclass(frozen=True)
class _StrMap:
    """A small map of names to short strings (e.g. sensor name -> state)."""

    def check(self, name: str, value: Any) -> dict[str, str]:
        if not isinstance(value, Mapping):
            raise WireError(f"field {name!r}: expected a map, got {type(value).__name__}")
        if len(value) > MAX_MAP:
            raise WireError(f"field {name!r}: {len(value)} entries exceed {MAX_MAP}")
        out: dict[str, str] = {}
        for k, v in value.items():
            out[_Str().check(f"{name}.key", k)] = _Str().check(f"{name}[{k!r}]", v)
        return out

    def pack(self, value: Any) -> Any:
        return dict(value)


@dataclass(frozen=True)
class _StrList:
    """A short list of short strings (e.g. dataset names); travels as a msgpack array."""

    max_items: int = MAX_LIST
    max_len: int = 64

    def check(self, name: str, value: Any) -> tuple[str, ...]:
        if isinstance(value, str) or not isinstance(value, list | tuple):
            raise WireError(f"field {name!r}: expected a list of strings, got {type(value).__name__}")
        if len(value) > self.max_items:
            raise WireError(f"field {name!r}: {len(value)} entries exceed {self.max_items}")
        item = _Str(max_len=self.max_len)
        return tuple(item.check(f"{name}[{i}]", v) for i, v in enumerate(value))

    def pack(self, value: Any) -> Any:
        return list(value)


def _f(kind: Any, default: Any = dataclasses.MISSING) -> Any:
    if default is dataclasses.MISSING:
        return field(metadata={"wire": kind})
    if isinstance(default, dict):
        return field(default_factory=dict, metadata={"wire": kind})
    return field(default=default, metadata={"wire": kind})


_NAME = _Str(max_len=64)
_NS = _Int(0, (1 << 64) - 1)
_COUNT = _Int(0, (1 << 63) - 1)
_SIZE = _Int(1, 16384)
