"""Telemetry decoding: decoded MAVLink messages into the typed :class:`TelemetryStore`.

Pure (no socket, no clock of its own): :class:`TelemetryDecoder` is handed each decoded
message by :mod:`onboard.autopilot.mavlink_io` and stamps it with the injected clocks, so it
is tested without I/O. What it keeps is the latest own telemetry and autopilot status, the
parameters read, and the neighbour sightings (ADS-B, OBSTACLE_DISTANCE_3D) and command ACKs
that arrived since the runner last drained them. A message with an impossible value is
counted in ``bad_frames`` and dropped, never raised.

Behind a MAVLink router (MAVProxy, mavlink-router: docs/companion-topology.md) the link also
carries the autopilot's replies to a ground station: a COMMAND_ACK addressed to another
system or component (ArduPilot and PX4 fill ``target_system``/``target_component`` with the
command's sender) is counted in ``foreign_acks`` and is not the executor's.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from onboard.autopilot.modes import detect, mode_name
from onboard.clock import AutopilotClock, monotonic_s
from onboard.types import (
    AIRSPEED_RANGE_MPS,
    AutopilotKind,
    AutopilotStatus,
    CommandAck,
    ImpossibleValue,
    NeighbourObservation,
    OwnTelemetry,
)
from protocols.wire.mavlink_ids import AdsbFlags, Autopilot, Frame, ModeFlag, VehicleType

log = logging.getLogger("skylane.onboard.mavlink")

ADSB_MAX_TSLC_S = 2
#: HEARTBEATs of these MAV_TYPEs are not from an autopilot (a GCS, another companion)
NOT_AUTOPILOT_TYPES = frozenset({VehicleType.GCS, VehicleType.ONBOARD_CONTROLLER})
#: autopilot messages carrying its time_boot_ms (drive the --clock autopilot estimator)
_TIMED = frozenset({"GLOBAL_POSITION_INT", "ATTITUDE", "SYSTEM_TIME"})
#: a position this much older than the one held is a reboot of the autopilot, not reordering
REBOOT_MS = 5000
#: the "unknown" value of a uint16 field (GLOBAL_POSITION_INT.hdg, obstacle_id)
UNKNOWN_U16 = 0xFFFF


def is_autopilot_heartbeat(msg: Any) -> bool:
    """Whether a HEARTBEAT comes from an autopilot (not a GCS or another companion)."""
    return msg.type not in NOT_AUTOPILOT_TYPES and msg.autopilot != Autopilot.INVALID


@dataclass
class TelemetryStore:
    """Latest telemetry and what arrived since the last drain; written by the decoder only."""

    telemetry: OwnTelemetry | None = None
    status: AutopilotStatus | None = None
    kind: AutopilotKind | None = None
    target: tuple[int, int] | None = None  # autopilot (sysid, compid)
    params: dict[str, float] = field(default_factory=dict)
    neighbours: list[NeighbourObservation] = field(default_factory=list)
    acks: list[CommandAck] = field(default_factory=list)
    attitude_rad: tuple[float, float, float] | None = None  # roll, pitch, yaw
    airspeed_mps: float | None = None
    position_wall_s: float = 0.0  # wall clock at the last GLOBAL_POSITION_INT (latency)
    position_count: int = 0
    stale_positions: int = 0  # GLOBAL_POSITION_INT older than the one held (dropped)
    bad_frames: int = 0
    foreign_acks: int = 0  # COMMAND_ACKs addressed to another client (a GCS), not ours

    def drain(self) -> tuple[list[NeighbourObservation], list[CommandAck]]:
        neighbours, acks = self.neighbours, self.acks
        self.neighbours, self.acks = [], []
        return neighbours, acks


class TelemetryDecoder:
    """Turns pymavlink messages into the typed :class:`TelemetryStore` (testable without I/O).

    ``clock`` is the executor's clock (the stamp of every sample); ``wall`` the monotonic
    clock that feeds ``autopilot_clock`` (``--clock autopilot``) and stamps each position's
    arrival for the runner's latency figure.
    """

    def __init__(
        self,
        store: TelemetryStore,
        clock: Callable[[], float],
        *,
        kind_override: AutopilotKind | None = None,
        on_position: Callable[[], None] | None = None,
        autopilot_clock: AutopilotClock | None = None,
        wall: Callable[[], float] = monotonic_s,
        own_ids: Callable[[], tuple[int, int]] | None = None,
    ) -> None:
        self.store = store
        # our (sysid, compid) as the autopilot sees them: COMMAND_ACKs addressed elsewhere
        # are another client's (None: every ACK from the autopilot is taken as ours)
        self.own_ids = own_ids
        self.clock = clock
        # --clock autopilot: messages that carry time_boot_ms drive it, and own telemetry is
        # stamped with the autopilot's time of the sample (onboard/clock.py)
        self.autopilot_clock = autopilot_clock
        self.wall = wall
        self.kind_override = kind_override
        self.on_position = on_position
        self._position_boot_ms: int | None = None  # time_boot_ms of the position we hold

    def handle(self, msg: Any) -> None:
        try:
            self._handle(msg)
        except (AttributeError, TypeError, ValueError, OverflowError) as exc:
            self.store.bad_frames += 1
            log.debug("dropped %s: %s", type(msg).__name__, exc)

    def _from_autopilot(self, msg: Any) -> bool:
        target = self.store.target
        return target is not None and msg.get_srcSystem() == target[0]

    def _handle(self, msg: Any) -> None:
        name = msg.get_type()
        now = self.clock()
        s = self.store
        if name == "BAD_DATA":
            s.bad_frames += 1
            return
        if name == "HEARTBEAT":
            if not is_autopilot_heartbeat(msg):
                return
            if s.target is None:
                s.target = (msg.get_srcSystem(), msg.get_srcComponent())
                log.info("autopilot at sysid %d compid %d", *s.target)
            if (msg.get_srcSystem(), msg.get_srcComponent()) != s.target:
                return
            detected = detect(msg.autopilot, msg.type)
            s.kind = self.kind_override or detected
            armed = bool(msg.base_mode & ModeFlag.SAFETY_ARMED)
            mode = mode_name(s.kind, msg.custom_mode) if s.kind else f"MODE({msg.custom_mode})"
            s.status = AutopilotStatus(now, mode, armed, s.kind)
            return
        if not self._from_autopilot(msg):
            return
        sample_s = now
        if self.autopilot_clock is not None and name in _TIMED:
            sample_s = self.autopilot_clock.observe(msg.time_boot_ms / 1000.0, self.wall())
        if name == "GLOBAL_POSITION_INT":
            hdg = None if msg.hdg == UNKNOWN_U16 else msg.hdg / 100.0
            telemetry = OwnTelemetry(  # an impossible value raises here: a bad frame
                t_s=sample_s,
                lat_deg=msg.lat * 1e-7,
                lon_deg=msg.lon * 1e-7,
                alt_m=msg.alt * 1e-3,
                vel_ned_mps=(msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01),
                airspeed_mps=s.airspeed_mps,
                heading_deg=hdg,
            )
            # a duplicated or overtaken sample (a lossy radio, reordering) is older than the
            # one we hold: keep the newer. A boot time far back is a reboot, taken as new;
            # an autopilot that leaves time_boot_ms 0 is not ordered at all.
            boot_ms = int(msg.time_boot_ms)
            last_ms = self._position_boot_ms
            if boot_ms > 0 and last_ms is not None and last_ms - REBOOT_MS < boot_ms <= last_ms:
                s.stale_positions += 1
                return
            self._position_boot_ms = boot_ms
            s.telemetry = telemetry
            s.position_wall_s = self.wall()
            s.position_count += 1
            if self.on_position is not None:
                self.on_position()
        elif name == "VFR_HUD":
            airspeed = float(msg.airspeed)  # NaN, negative or supersonic: unknown, counted
            lo, hi = AIRSPEED_RANGE_MPS
            s.airspeed_mps = airspeed if lo <= airspeed <= hi else None
            if s.airspeed_mps is None:
                raise ImpossibleValue(f"VFR_HUD airspeed {airspeed} m/s")
        elif name == "ATTITUDE":
            attitude = (float(msg.roll), float(msg.pitch), float(msg.yaw))
            if not all(math.isfinite(v) for v in attitude):  # would rotate obstacles to NaN
                raise ImpossibleValue(f"ATTITUDE {attitude}")
            s.attitude_rad = attitude
        elif name == "COMMAND_ACK":
            if not self._addressed_to_us(msg):
                s.foreign_acks += 1
                return
            s.acks.append(CommandAck(now, int(msg.command), int(msg.result)))
        elif name == "PARAM_VALUE":
            pid = msg.param_id
            pid = pid.decode("ascii", "replace") if isinstance(pid, bytes) else str(pid)
            s.params[pid.rstrip("\x00")] = float(msg.param_value)
        elif name == "ADSB_VEHICLE":
            self._adsb(msg, now)
        elif name == "OBSTACLE_DISTANCE_3D":
            self._obstacle(msg, now)

    def _addressed_to_us(self, msg: Any) -> bool:
        """Whether a COMMAND_ACK answers us: target_system 0 (a MAVLink 1 ACK, or firmware
        that does not fill it: it cannot be told apart, so it is taken) or our sysid, and
        target_component 0 or ours."""
        if self.own_ids is None:
            return True
        system = int(getattr(msg, "target_system", 0) or 0)
        if system == 0:
            return True
        own_system, own_component = self.own_ids()
        component = int(getattr(msg, "target_component", 0) or 0)
        return system == own_system and component in (0, own_component)

    def _adsb(self, msg: Any, now: float) -> None:
        valid = AdsbFlags.VALID_COORDS | AdsbFlags.VALID_ALTITUDE
        if msg.flags & valid != valid or msg.tslc > ADSB_MAX_TSLC_S:
            return
        vel = None
        if msg.flags & AdsbFlags.VALID_VELOCITY and msg.flags & AdsbFlags.VALID_HEADING:
            hdg = math.radians(msg.heading / 100.0)
            h = msg.hor_velocity / 100.0
            vel = (h * math.cos(hdg), h * math.sin(hdg), -msg.ver_velocity / 100.0)
        self.store.neighbours.append(
            NeighbourObservation(
                "adsb",
                f"{msg.ICAO_address:06X}",
                # tslc is whole seconds (1 for a fresh report): the position is taken as of
                # its arrival, and a report older than ADSB_MAX_TSLC_S is dropped above
                now,
                lat_deg=msg.lat * 1e-7,
                lon_deg=msg.lon * 1e-7,
                alt_m=msg.altitude * 1e-3,
                vel_ned_mps=vel,
            )
        )

    def _obstacle(self, msg: Any, now: float) -> None:
        x, y, z = float(msg.x), float(msg.y), float(msg.z)
        if not all(math.isfinite(v) for v in (x, y, z)):
            return
        if msg.frame == Frame.BODY_FRD:
            if self.store.attitude_rad is None:
                return
            x, y, z = _body_to_ned((x, y, z), self.store.attitude_rad)
        elif msg.frame != Frame.LOCAL_NED:
            return
        oid = "unknown" if msg.obstacle_id == UNKNOWN_U16 else str(msg.obstacle_id)
        self.store.neighbours.append(
            NeighbourObservation("obstacle", oid, now, rel_ned_m=(x, y, z))
        )


def _body_to_ned(
    v: tuple[float, float, float], attitude: tuple[float, float, float]
) -> tuple[float, float, float]:
    """FRD body vector to NED with the ZYX Euler angles (roll, pitch, yaw) of ATTITUDE."""
    roll, pitch, yaw = attitude
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    x, y, z = v
    n = cp * cy * x + (sr * sp * cy - cr * sy) * y + (cr * sp * cy + sr * sy) * z
    e = cp * sy * x + (sr * sp * sy + cr * cy) * y + (cr * sp * sy - sr * cy) * z
    d = -sp * x + sr * cp * y + cr * cp * z
    return n, e, d
