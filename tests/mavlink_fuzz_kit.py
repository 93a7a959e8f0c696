"""Hypothesis strategies for MAVLink fuzzing (the executor's input path and the SITL server).

Messages are built from pymavlink's generated classes with every field drawn over its whole
C type (floats as float32, NaN and infinities included; char arrays as raw bytes), then
packed as MAVLink 2 or MAVLink 1 from any sysid/compid. Byte-level strategies mutate packed
frames (bit flips, truncation, a broken CRC, a lying length, an unknown id, a bad
incompat flag) or are plain random bytes. ``FRAMES`` counts what the tests fed, per suite, so
the long run (``SKYLANE_FUZZ=long``) can show it reached its count.
"""

from __future__ import annotations

import collections
import math
import os
from collections.abc import Callable
from typing import Any

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mav

LONG = os.environ.get("SKYLANE_FUZZ", "") == "long"
#: frames fed per suite ("executor", "sitl"); the long run asserts its share of 10^5
FRAMES: collections.Counter[str] = collections.Counter()

C_INT = {
    "int8_t": (-(2**7), 2**7 - 1),
    "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
}
FLOAT32 = st.floats(width=32)  # NaN, +-inf, subnormals, +-3.4e38 all included
WILD_FLOATS = st.one_of(
    FLOAT32,
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, 3.4e38, -3.4e38, 1e-45]),
)


def fuzz_settings(examples: int) -> settings:
    """Hypothesis settings of a fuzz property: no deadline, no example database."""
    return settings(
        max_examples=examples,
        deadline=None,
        database=None,
        suppress_health_check=[
            HealthCheck.too_slow,
            HealthCheck.data_too_large,
            HealthCheck.filter_too_much,
        ],
    )


def c_value(ctype: str) -> st.SearchStrategy[Any]:
    """Any value of one C field type of a MAVLink message."""
    if ctype == "float":
        return WILD_FLOATS
    if ctype == "double":
        return st.floats()
    lo, hi = C_INT[ctype]
    return st.integers(lo, hi)


def _specials(ctype: str) -> list[Any]:
    if ctype in ("float", "double"):
        return [math.nan, math.inf, -math.inf, 0.0, -0.0, 3.4e38, -3.4e38, 1e-45, 1.0, -1.0]
    lo, hi = C_INT[ctype]
    return sorted({lo, hi, 0, 1, hi - 1, lo + 1, -1 if lo < 0 else 2})


class _Layout:
    """How a message class's payload bytes map to its constructor arguments (pymavlink's own
    decode: unpack in wire order, regroup arrays, reorder to field order)."""

    def __init__(self, cls: Any) -> None:
        self.cls = cls
        self.size = cls.unpacker.size
        self.lengths, self.orders = list(cls.lengths), list(cls.orders)
        types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
        # scalar numeric fields (where a special value is put): (field position, C type)
        self.scalars = [
            (k, types[n]) for k, n in enumerate(cls.fieldnames)
            if types[n] != "char" and lengths[n] == 0
        ]  # fmt: skip
        self.position = {n: k for k, n in enumerate(cls.fieldnames)}

    def values(self, payload: bytes) -> list[Any]:
        t = self.cls.unpacker.unpack(payload)
        out = []
        for order in self.orders:
            n = self.lengths[order]
            tip = sum(self.lengths[:order])
            field = t[tip]
            out.append(field if n == 1 or isinstance(field, bytes) else list(t[tip : tip + n]))
        return out


def message(cls: Any, **overrides: st.SearchStrategy[Any]) -> st.SearchStrategy[Any]:
    """A message of ``cls`` with every field over its whole C range, except the ``overrides``.

    The payload is drawn as raw bytes (every int, every float bit pattern: NaNs, infinities,
    subnormals) and up to three scalar fields are then set to a boundary or special value
    (NaN, +-inf, 3.4e38, INT_MIN, UINT_MAX, 0, ...); one draw per message, not one per field,
    which keeps 10^5 frames affordable.
    """
    layout = _Layout(cls)
    payload = st.binary(min_size=layout.size, max_size=layout.size)
    special = (
        st.lists(
            st.sampled_from(layout.scalars).flatmap(
                lambda kt: st.tuples(st.just(kt[0]), st.sampled_from(_specials(kt[1])))
            ),
            max_size=3,
        )
        if layout.scalars
        else st.just([])
    )
    fixed = st.fixed_dictionaries(overrides)

    def build(raw: bytes, specials: list[tuple[int, Any]], chosen: dict[str, Any]) -> Any:
        values = layout.values(raw)
        for k, v in specials:
            values[k] = v
        for name, v in chosen.items():
            values[layout.position[name]] = v
        return cls(*values)

    return st.builds(build, payload, special, fixed)


_ENCODERS: dict[tuple[int, int], Any] = {}


def pack(msg: Any, sysid: int = 255, compid: int = 190, *, v1: bool = False) -> bytes:
    """``msg`` as one frame from (sysid, compid); MAVLink 1 when asked and the id fits."""
    enc = _ENCODERS.get((sysid, compid))
    if enc is None:
        enc = _ENCODERS[(sysid, compid)] = mav.MAVLink(None, sysid, compid)
    return bytes(msg.pack(enc, force_mavlink1=v1 and msg.id < 256))


def mutations(frames: st.SearchStrategy[bytes]) -> st.SearchStrategy[bytes]:
    """Valid frames broken at the byte level."""

    @st.composite
    def mutate(draw: Callable[..., Any]) -> bytes:
        b = bytearray(draw(frames))
        how = draw(st.sampled_from(["flip", "truncate", "crc", "length", "msgid", "flags"]))
        if how == "flip":
            for _ in range(draw(st.integers(1, 4))):
                k = draw(st.integers(0, len(b) - 1))
                b[k] ^= 1 << draw(st.integers(0, 7))
        elif how == "truncate":
            b = b[: draw(st.integers(0, len(b) - 1))]
        elif how == "crc":
            b[-1] ^= draw(st.integers(1, 255))
        elif how == "length":
            b[1] = draw(st.integers(0, 255))
        elif how == "msgid" and b[0] == 0xFD and len(b) > 9:
            b[7:10] = draw(st.binary(min_size=3, max_size=3))
        elif how == "flags" and b[0] == 0xFD:
            b[2] = draw(st.integers(1, 255))
        return bytes(b)

    return mutate()


def garbage(frames: st.SearchStrategy[bytes]) -> st.SearchStrategy[tuple[bytes, int]]:
    """(datagram, frames in it) of junk: random bytes, a broken frame, or 2-4 frames and junk
    run together. Each piece counts as one frame fed."""
    junk = st.binary(min_size=1, max_size=300)
    piece = st.one_of(junk, mutations(frames), frames)
    joined = st.lists(piece, min_size=2, max_size=4).map(lambda ps: (b"".join(ps), len(ps)))
    return st.one_of(st.one_of(junk, mutations(frames)).map(lambda b: (b, 1)), joined)
