"""Autopilot parameter tables: typed specifications, values, and the PARAM protocol's rules.

A :class:`ParamTable` holds one vehicle's parameters in a fixed order (the PARAM_VALUE
``param_index``). Types mirror MAVLink's MAV_PARAM_TYPE. Setting a value follows what the
firmware does with a PARAM_SET, with one deliberate difference (docs/sitl.md):

- NaN and infinities are ignored without a reply (an emulation choice);
- integer types are truncated to an integer and must fit the type;
- values outside ``[min, max]`` are refused (the table keeps its value and the echo shows
  it). ArduPilot 4.8 and PX4 1.16 store out-of-range values (measured here), but a SITL
  whose AIRSPEED_MIN is 1000 m/s would only emulate nonsense, so ``strict_ranges=False``
  restores the firmware behaviour.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from enum import IntEnum


class ParamType(IntEnum):
    """MAV_PARAM_TYPE values used by ArduPilot and PX4."""

    UINT8 = 1
    INT8 = 2
    UINT16 = 3
    INT16 = 4
    UINT32 = 5
    INT32 = 6
    REAL32 = 9


_INT_RANGE: dict[ParamType, tuple[int, int]] = {
    ParamType.UINT8: (0, 255),
    ParamType.INT8: (-128, 127),
    ParamType.UINT16: (0, 65535),
    ParamType.INT16: (-32768, 32767),
    ParamType.UINT32: (0, 2**32 - 1),
    ParamType.INT32: (-(2**31), 2**31 - 1),
}


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (<= 16 characters), default, type and the documented range."""

    name: str
    default: float
    type: ParamType = ParamType.REAL32
    min: float = -math.inf
    max: float = math.inf

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= 16 or not self.name.isascii():
            raise ValueError(f"parameter name {self.name!r} must be 1..16 ASCII characters")
        if not self.min <= self.default <= self.max:
            raise ValueError(
                f"{self.name}: default {self.default} outside [{self.min}, {self.max}]"
            )


@dataclass(frozen=True)
class ParamValue:
    """A parameter as PARAM_VALUE reports it."""

    name: str
    value: float
    type: ParamType
    count: int
    index: int


@dataclass(frozen=True)
class SetOutcome:
    """What a PARAM_SET did: ``reply`` is None when the firmware would stay silent."""

    changed: bool
    reply: ParamValue | None
    reason: str = ""


class ParamTable:
    """Ordered parameter values of one vehicle.

    Parameters
    ----------
    specs : iterable of ParamSpec
        The table, in PARAM_VALUE index order; names must be unique.
    overrides : mapping name -> value, optional
        Start values other than the defaults (e.g. MAV_SYSID of vehicle i).
    strict_ranges : bool
        Refuse values outside a spec's [min, max] (see the module docstring).
    """

    def __init__(
        self,
        specs: Iterable[ParamSpec],
        overrides: dict[str, float] | None = None,
        *,
        strict_ranges: bool = True,
    ) -> None:
        self.specs = tuple(specs)
        self._index = {s.name: k for k, s in enumerate(self.specs)}
        if len(self._index) != len(self.specs):
            raise ValueError("duplicate parameter names")
        self._values = [float(s.default) for s in self.specs]
        self.strict_ranges = strict_ranges
        self._listeners: list[Callable[[str, float], None]] = []
        for name, value in (overrides or {}).items():
            if name not in self._index:
                raise KeyError(f"unknown parameter {name}")
            self._values[self._index[name]] = float(value)

    def __len__(self) -> int:
        return len(self.specs)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def __getitem__(self, name: str) -> float:
        return self._values[self._index[name]]

    def get(self, name: str, default: float | None = None) -> float | None:
        k = self._index.get(name)
        return default if k is None else self._values[k]

    def on_change(self, callback: Callable[[str, float], None]) -> None:
        """Call ``callback(name, value)`` after every accepted change."""
        self._listeners.append(callback)

    def value_at(self, index: int) -> ParamValue | None:
        """PARAM_VALUE of the parameter at ``index`` (None if out of range)."""
        if not 0 <= index < len(self.specs):
            return None
        s = self.specs[index]
        return ParamValue(s.name, self._values[index], s.type, len(self.specs), index)

    def value_of(self, name: str) -> ParamValue | None:
        k = self._index.get(name)
        return None if k is None else self.value_at(k)

    def set(self, name: str, value: float) -> SetOutcome:
        """Apply a PARAM_SET of ``name`` to ``value`` (see the module docstring)."""
        k = self._index.get(name)
        if k is None:
            return SetOutcome(False, None, f"unknown parameter {name!r}")
        if not math.isfinite(value):
            return SetOutcome(False, None, f"{name}: non-finite value ignored")
        spec = self.specs[k]
        v = float(value)
        if spec.type in _INT_RANGE:
            v = float(math.trunc(v))
            lo, hi = _INT_RANGE[spec.type]
            if not lo <= v <= hi:
                return SetOutcome(
                    False, self.value_at(k), f"{name}: {value} overflows {spec.type.name}"
                )
        if self.strict_ranges and not spec.min <= v <= spec.max:
            reason = (
                f"{name}: {value} outside [{spec.min:g}, {spec.max:g}], kept {self._values[k]:g}"
            )
            return SetOutcome(False, self.value_at(k), reason)
        changed = v != self._values[k]
        self._values[k] = v
        if changed:
            for callback in self._listeners:
                callback(name, v)
        return SetOutcome(changed, self.value_at(k))


def encode_bytewise(value: float, ptype: ParamType) -> float:
    """PX4's MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE: integer bits carried in the float.

    ArduPilot (PARAM_ENCODE_C_CAST) sends ``float(value)``; PX4 puts the int32 bytes of an
    integer parameter into the float field unchanged.
    """
    if ptype == ParamType.REAL32:
        return value
    packed = (
        struct.pack("<i", int(value))
        if ptype != ParamType.UINT32
        else struct.pack("<I", int(value))
    )
    return float(struct.unpack("<f", packed)[0])


def decode_bytewise(raw: float, ptype: ParamType) -> float:
    """Inverse of :func:`encode_bytewise` (a PARAM_SET from a bytewise client)."""
    if ptype == ParamType.REAL32:
        return raw
    fmt = "<I" if ptype == ParamType.UINT32 else "<i"
    try:
        return float(struct.unpack(fmt, struct.pack("<f", raw))[0])
    except (OverflowError, struct.error):
        return math.nan
