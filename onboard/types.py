"""Typed messages between the executor's pure core and its edges (MAVLink, Zenoh).

Everything here is a frozen dataclass in SI units. The ``*_io`` modules build the inputs from
MAVLink and Zenoh and turn the outputs back into messages; the executor never sees either.
Times ``t_s`` are on the executor's injected clock (Unix seconds in production, simulated in
tests): the receive time of the message, not the autopilot's boot time.

The sensed inputs (:class:`OwnTelemetry`, :class:`NeighbourObservation`) refuse, with
:class:`ImpossibleValue`, numbers no aircraft can have: NaN, infinities, a latitude beyond
90 deg, an altitude outside ``ALT_RANGE_M``. The decoders drop (and count) such a message
instead of clipping it, so a corrupted frame never becomes a setpoint (design.md §3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Literal

from protocols.wire.mavlink_ids import Result

Vec3 = tuple[float, float, float]

#: altitudes (m AMSL) an aircraft can report: below the Dead Sea shore to the Karman line
ALT_RANGE_M = (-1_000.0, 100_000.0)
#: airspeeds (m/s) a UAS can report (none flies supersonic)
AIRSPEED_RANGE_MPS = (0.0, 343.0)


class ImpossibleValue(ValueError):
    """A sensed value no aircraft can have (the message carrying it is dropped)."""


def _check_position(what: str, lat_deg: float, lon_deg: float, alt_m: float) -> None:
    if not (abs(lat_deg) <= 90.0 and abs(lon_deg) <= 180.0):  # False for NaN too
        raise ImpossibleValue(f"{what}: latitude {lat_deg} / longitude {lon_deg} deg")
    if not ALT_RANGE_M[0] <= alt_m <= ALT_RANGE_M[1]:
        raise ImpossibleValue(f"{what}: altitude {alt_m} m AMSL")


def _check_finite(what: str, *values: float) -> None:
    if not all(map(math.isfinite, values)):  # (map: every own position is checked)
        raise ImpossibleValue(f"{what}: not finite {values}")


class AutopilotKind(StrEnum):
    """Which autopilot the executor drives; decides the adapter and the mode names."""

    ARDUPLANE = "arduplane"
    ARDUCOPTER = "arducopter"
    PX4_MC = "px4-mc"
    PX4_FW = "px4-fw"

    @property
    def is_fixed_wing(self) -> bool:
        return self in (AutopilotKind.ARDUPLANE, AutopilotKind.PX4_FW)


@dataclass(frozen=True)
class SpeedEnvelope:
    """Speeds the airframe can fly (ArduPlane AIRSPEED_MIN/MAX, PX4 FW_AIRSPD_MIN/MAX), m/s."""

    v_min_mps: float
    v_max_mps: float


@dataclass(frozen=True)
class OwnTelemetry:
    """The autopilot's position solution (GLOBAL_POSITION_INT) plus the latest VFR_HUD."""

    t_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float  # above mean sea level
    vel_ned_mps: Vec3
    airspeed_mps: float | None = None
    heading_deg: float | None = None

    def __post_init__(self) -> None:
        _check_finite("own telemetry", self.t_s, *self.vel_ned_mps)
        _check_position("own telemetry", self.lat_deg, self.lon_deg, self.alt_m)
        a = self.airspeed_mps
        if a is not None and not AIRSPEED_RANGE_MPS[0] <= a <= AIRSPEED_RANGE_MPS[1]:
            raise ImpossibleValue(f"own telemetry: airspeed {a} m/s")
        if self.heading_deg is not None:
            _check_finite("own telemetry heading", self.heading_deg)


@dataclass(frozen=True)
class AutopilotStatus:
    """What the autopilot's HEARTBEAT says."""

    t_s: float
    mode: str  # decoded name, e.g. "GUIDED"; "MODE(123)" when unknown
    armed: bool
    kind: AutopilotKind | None = None  # autodetected from autopilot + type, None if unknown


@dataclass(frozen=True)
class CommandAck:
    """A COMMAND_ACK from the autopilot. ``result`` is MAV_RESULT (0 = ACCEPTED)."""

    t_s: float
    command: int
    result: int

    @property
    def accepted(self) -> bool:
        return self.result in (Result.ACCEPTED, Result.IN_PROGRESS)


@dataclass(frozen=True)
class NeighbourObservation:
    """One sighting of another aircraft.

    Exactly one of ``lat_deg/lon_deg/alt_m`` (absolute, from ADS-B or a Zenoh state) or
    ``rel_ned_m`` (relative to own position at ``t_s``, from OBSTACLE_DISTANCE_3D) is given.
    ``neighbour_id`` is unique within ``source``. ``t_s`` (executor clock) is when the
    position was valid: the arrival time for ADS-B and obstacles, and for a Zenoh state the
    sender's stamp mapped onto our clock by the smallest recent transit offset
    (``onboard.neighbours.StateOrder``), so that a delayed state is predicted from its age.
    """

    source: Literal["adsb", "obstacle", "zenoh"]
    neighbour_id: str
    t_s: float
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_m: float | None = None
    vel_ned_mps: Vec3 | None = None
    rel_ned_m: Vec3 | None = None

    def __post_init__(self) -> None:
        what = f"neighbour {self.source}:{self.neighbour_id}"
        _check_finite(what, self.t_s, *(self.vel_ned_mps or ()), *(self.rel_ned_m or ()))
        if self.lat_deg is not None or self.lon_deg is not None or self.alt_m is not None:
            if self.lat_deg is None or self.lon_deg is None or self.alt_m is None:
                raise ImpossibleValue(f"{what}: a partial position")
            _check_position(what, self.lat_deg, self.lon_deg, self.alt_m)

    @property
    def key(self) -> str:
        return f"{self.source}:{self.neighbour_id}"


@dataclass(frozen=True)
class ProtocolOffer:
    """A protocol document as received (parsed JSON object), not yet validated."""

    t_s: float
    key: str  # where it came from (Zenoh key or file path), for log lines
    document: object


@dataclass(frozen=True)
class Inputs:
    """Everything the executor learned since its last step.

    ``telemetry`` and ``status`` are the latest values (or None before the first);
    the tuples hold what arrived since the previous step. ``source_seen_s`` maps a neighbour
    source name to the last time that source showed it is alive.
    """

    telemetry: OwnTelemetry | None = None
    status: AutopilotStatus | None = None
    neighbours: tuple[NeighbourObservation, ...] = ()
    protocols: tuple[ProtocolOffer, ...] = ()
    route: tuple[str, ...] | None = None
    granted_links: frozenset[str] = frozenset()
    acks: tuple[CommandAck, ...] = ()
    source_seen_s: tuple[tuple[str, float], ...] = ()


# ----------------------------------------------------------------------------- outputs


@dataclass(frozen=True)
class Guidance:
    """What the vehicle should do next, in every form an adapter may need.

    ``accel_ned_mps2`` is the protocol's acceleration u; ``vel_ned_mps`` the velocity to hold
    after ``lead_s``. The fixed-wing fields are the feedback-linearised form (design.md §2 #7):
    speed target, course (compass, deg) and turn rate, climb rate. ``alt_m`` is the altitude to
    hold ``lead_s`` ahead (AMSL).
    """

    t_s: float
    link_id: str
    accel_ned_mps2: Vec3
    vel_ned_mps: Vec3
    speed_mps: float
    course_deg: float
    turn_rate_rps: float
    climb_mps: float
    alt_m: float
    lat_deg: float
    lon_deg: float
    lead_s: float


class ModeRequest(StrEnum):
    """Abstract mode changes; the adapter maps them to the autopilot's own modes."""

    ENGAGE = "engage"  # GUIDED / OFFBOARD
    LOITER = "loiter"
    HOLD = "hold"
    RTL = "rtl"


@dataclass(frozen=True)
class Alert:
    """Published on ``skylane/<net>/alert/<kind>/<vehicle>``."""

    t_s: float
    kind: str  # stale_telemetry, protocol, neighbours, boundary, pilot, envelope, command, ...
    reason: str
    link: str = ""


@dataclass(frozen=True)
class LogLine:
    t_s: float
    level: Literal["debug", "info", "warning", "error"]
    text: str


@dataclass(frozen=True)
class AdmissionRequest:
    """Ask the ground for an entry slot into ``link_id`` (the entry state in its frame)."""

    link_id: str
    q_m: Vec3
    p_mps: Vec3


@dataclass(frozen=True)
class Outputs:
    """One step's result. ``guidance`` is None whenever the executor must not command."""

    guidance: Guidance | None = None
    mode_request: ModeRequest | None = None
    alerts: tuple[Alert, ...] = ()
    log: tuple[LogLine, ...] = ()
    q_link_m: Vec3 | None = None
    p_link_mps: Vec3 | None = None
    admission_request: AdmissionRequest | None = None
