"""The versioned vehicle-state encoding published on ``skylane/<net>/vehicle/<id>/state``.

One compact JSON object per message (UTF-8, no whitespace, keys in a fixed order), schema
``"skylane.state/1"``; docs/wire.md is the reference for other implementations. Decoding is
strict: every malformed input raises :class:`~protocols.errors.ProtocolRejected` listing each
problem, and nothing else escapes, so a receiver can drop a bad message with one ``except``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from protocols.errors import Problem, ProtocolRejected

SCHEMA = "skylane.state/1"
MAX_MESSAGE_BYTES = 4096  # a state is ~300 B; anything much larger is not one of ours
EXECUTOR_STATES = ("WAITING", "ENTERING", "FOLLOWING", "TRANSITION", "EXITED", "FAILSAFE")
_MAX_NAME_CHARS = 64
_MAX_SEQ = 2**63 - 1

Vec3 = tuple[float, float, float]

_FIELDS = (
    "schema",
    "vehicle",
    "network",
    "link",
    "state",
    "mode",
    "t_unix_s",
    "lat_deg",
    "lon_deg",
    "alt_m",
    "vel_ned_mps",
    "q_link_m",
    "p_link_mps",
    "seq",
)
_OPTIONAL = {"q_link_m", "p_link_mps"}


@dataclass(frozen=True)
class VehicleState:
    """One vehicle's published state.

    Attributes
    ----------
    vehicle, network : str
        Ids as used in the Zenoh key (non-empty, no ``/``, ``*``, ``$``, ``?`` or ``#``).
    link : str
        Id of the link the vehicle is flying in, or ``""`` when in none.
    state : str
        Executor state, one of :data:`EXECUTOR_STATES`.
    mode : str
        The autopilot's flight-mode name as the executor decoded it (``"GUIDED"``), or ``""``.
    t_unix_s : float
        Time of the telemetry this state was computed from, Unix seconds.
    lat_deg, lon_deg, alt_m : float
        WGS-84 position; ``alt_m`` above mean sea level (MAVLink's GLOBAL_POSITION_INT.alt).
    vel_ned_mps : (3,) float
        Ground velocity north, east, down in m/s.
    q_link_m, p_link_mps : (3,) float or None
        Position (m) and velocity (m/s) in the link frame; present exactly when ``link`` is set.
    seq : int
        Per-publisher message counter, starting at 0; lets receivers drop reordered messages.
    """

    vehicle: str
    network: str
    link: str
    state: str
    mode: str
    t_unix_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_ned_mps: Vec3
    q_link_m: Vec3 | None = None
    p_link_mps: Vec3 | None = None
    seq: int = 0
    schema: str = SCHEMA

    def __post_init__(self) -> None:
        problems = _check(self)
        if problems:
            raise ProtocolRejected(problems, source="vehicle state")

    def encode(self) -> bytes:
        """Compact JSON bytes of this state (see docs/wire.md)."""
        doc: dict[str, Any] = {
            "schema": self.schema,
            "vehicle": self.vehicle,
            "network": self.network,
            "link": self.link,
            "state": self.state,
            "mode": self.mode,
            "t_unix_s": self.t_unix_s,
            "lat_deg": self.lat_deg,
            "lon_deg": self.lon_deg,
            "alt_m": self.alt_m,
            "vel_ned_mps": list(self.vel_ned_mps),
        }
        if self.q_link_m is not None and self.p_link_mps is not None:
            doc["q_link_m"] = list(self.q_link_m)
            doc["p_link_mps"] = list(self.p_link_mps)
        doc["seq"] = self.seq
        return json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()


def encode(state: VehicleState) -> bytes:
    """Compact JSON bytes of ``state``; same as ``state.encode()``."""
    return state.encode()


def decode(data: bytes | bytearray | memoryview | str) -> VehicleState:
    """Parse and validate one state message.

    Parameters
    ----------
    data : bytes or str
        The message payload as received.

    Returns
    -------
    VehicleState

    Raises
    ------
    ProtocolRejected
        With one :class:`Problem` per reason (bad UTF-8 or JSON, wrong schema, missing,
        unknown, mistyped or out-of-range fields). No other exception escapes.
    """
    source = "vehicle state"
    try:
        raw = bytes(data) if not isinstance(data, str) else data.encode("utf-8", "replace")
    except (TypeError, ValueError) as exc:
        raise ProtocolRejected([Problem("", f"not bytes: {exc}")], source) from None
    if len(raw) > MAX_MESSAGE_BYTES:
        raise ProtocolRejected(
            [Problem("", f"message is {len(raw)} bytes, more than {MAX_MESSAGE_BYTES}")], source
        )
    try:
        doc = json.loads(raw.decode("utf-8"), parse_constant=_reject_constant)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ProtocolRejected([Problem("", f"not valid UTF-8 JSON: {exc}")], source) from None
    if not isinstance(doc, Mapping):
        raise ProtocolRejected([Problem("", "not a JSON object")], source)
    return from_document(doc, source)


def from_document(doc: Mapping[str, Any], source: str = "vehicle state") -> VehicleState:
    """Build a :class:`VehicleState` from an already parsed JSON object (see :func:`decode`)."""
    problems: list[Problem] = []
    schema = doc.get("schema")
    if schema != SCHEMA:
        problems.append(Problem("schema", f"must be {SCHEMA!r}, got {schema!r}"))
        raise ProtocolRejected(problems, source)
    unknown = sorted(str(k) for k in doc if k not in _FIELDS)
    if unknown:
        problems.append(Problem("", f"unknown fields {unknown}"))
    missing = [k for k in _FIELDS if k not in doc and k not in _OPTIONAL]
    if missing:
        problems.append(Problem("", f"missing fields {missing}"))
    if problems:
        raise ProtocolRejected(problems, source)

    strings = {k: doc[k] for k in ("vehicle", "network", "link", "state", "mode")}
    for key, value in strings.items():
        if not isinstance(value, str):
            problems.append(Problem(key, f"must be a string, got {type(value).__name__}"))
    numbers: dict[str, float] = {}
    for key in ("t_unix_s", "lat_deg", "lon_deg", "alt_m"):
        number = _number(doc[key], key, problems)
        if number is not None:
            numbers[key] = number
    vectors: dict[str, Vec3 | None] = {"q_link_m": None, "p_link_mps": None}
    for key in ("vel_ned_mps", "q_link_m", "p_link_mps"):
        if key in doc:
            vectors[key] = _vec3(doc[key], key, problems)
    seq = doc["seq"]
    if isinstance(seq, bool) or not isinstance(seq, int):
        problems.append(Problem("seq", f"must be an integer, got {type(seq).__name__}"))
    if problems:
        raise ProtocolRejected(problems, source)
    vel = vectors["vel_ned_mps"]
    if vel is None:  # pragma: no cover - _vec3 appended a problem
        raise ProtocolRejected([Problem("vel_ned_mps", "missing")], source)
    return VehicleState(
        vehicle=strings["vehicle"],
        network=strings["network"],
        link=strings["link"],
        state=strings["state"],
        mode=strings["mode"],
        t_unix_s=numbers["t_unix_s"],
        lat_deg=numbers["lat_deg"],
        lon_deg=numbers["lon_deg"],
        alt_m=numbers["alt_m"],
        vel_ned_mps=vel,
        q_link_m=vectors["q_link_m"],
        p_link_mps=vectors["p_link_mps"],
        seq=seq,
    )


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a finite number")


def _number(value: Any, key: str, problems: list[Problem]) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        problems.append(Problem(key, f"must be a number, got {type(value).__name__}"))
        return None
    number = float(value)
    if not math.isfinite(number):
        problems.append(Problem(key, "must be finite"))
        return None
    return number


def _vec3(value: Any, key: str, problems: list[Problem]) -> Vec3 | None:
    if not isinstance(value, list) or len(value) != 3:
        problems.append(Problem(key, "must be a list of 3 numbers"))
        return None
    before = len(problems)
    out = [_number(v, f"{key}[{i}]", problems) for i, v in enumerate(value)]
    if len(problems) != before:
        return None
    x, y, z = (float(v) for v in out if v is not None)
    return (x, y, z)


def _name_problem(value: str, *, allow_empty: bool) -> str | None:
    if not value:
        return None if allow_empty else "must not be empty"
    if len(value) > _MAX_NAME_CHARS:
        return f"longer than {_MAX_NAME_CHARS} characters"
    bad = sorted(set(value) & set("/*$?# "))
    if bad:
        return f"must not contain {''.join(bad)!r} (it is used in a Zenoh key)"
    return None


def _check(s: VehicleState) -> list[Problem]:
    """Every reason ``s`` is not a valid state; empty when it is."""
    problems: list[Problem] = []
    if s.schema != SCHEMA:
        problems.append(Problem("schema", f"must be {SCHEMA!r}, got {s.schema!r}"))
    for key, allow_empty in (("vehicle", False), ("network", False), ("link", True)):
        value = getattr(s, key)
        if not isinstance(value, str):
            problems.append(Problem(key, "must be a string"))
            continue
        reason = _name_problem(value, allow_empty=allow_empty)
        if reason:
            problems.append(Problem(key, reason))
    if s.state not in EXECUTOR_STATES:
        problems.append(
            Problem("state", f"must be one of {list(EXECUTOR_STATES)}, got {s.state!r}")
        )
    if not isinstance(s.mode, str) or len(s.mode) > _MAX_NAME_CHARS:
        problems.append(Problem("mode", f"must be a string of at most {_MAX_NAME_CHARS} chars"))
    for key in ("t_unix_s", "lat_deg", "lon_deg", "alt_m"):
        value = getattr(s, key)
        if isinstance(value, bool) or not isinstance(value, int | float):
            problems.append(Problem(key, "must be a number"))
        elif not math.isfinite(value):
            problems.append(Problem(key, "must be finite"))
    if not problems:
        if s.t_unix_s < 0:
            problems.append(Problem("t_unix_s", f"must be >= 0, got {s.t_unix_s}"))
        if not -90.0 <= s.lat_deg <= 90.0:
            problems.append(Problem("lat_deg", f"must be in [-90, 90], got {s.lat_deg}"))
        if not -180.0 <= s.lon_deg <= 180.0:
            problems.append(Problem("lon_deg", f"must be in [-180, 180], got {s.lon_deg}"))
    for key in ("vel_ned_mps", "q_link_m", "p_link_mps"):
        value = getattr(s, key)
        if value is None and key in _OPTIONAL:
            continue
        if not isinstance(value, tuple) or len(value) != 3:
            problems.append(Problem(key, "must be a tuple of 3 numbers"))
        elif not all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            for v in value
        ):
            problems.append(Problem(key, "must hold 3 finite numbers"))
    in_link = bool(s.link) if isinstance(s.link, str) else False
    has_q = s.q_link_m is not None
    has_p = s.p_link_mps is not None
    if in_link and not (has_q and has_p):
        problems.append(Problem("q_link_m", "q_link_m and p_link_mps are required with a link"))
    if not in_link and (has_q or has_p):
        problems.append(Problem("q_link_m", "q_link_m and p_link_mps need a link"))
    if isinstance(s.seq, bool) or not isinstance(s.seq, int) or not 0 <= s.seq <= _MAX_SEQ:
        problems.append(Problem("seq", f"must be an integer in [0, 2^63 - 1], got {s.seq!r}"))
    return problems
