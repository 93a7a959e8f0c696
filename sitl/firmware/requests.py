"""The typed requests and replies an emulated autopilot handles (what ``mavlink_io`` decodes
from and encodes to MAVLink), the stream-control protocol it talks to, the frame and
type-mask groups of setpoints, and the helpers that read them (NED -> ENU, body -> NED,
parameter floats as integers)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from protocols.wire.mavlink_ids import AttitudeTargetTypemask, Frame, Msg, Result, Severity
from protocols.wire.mavlink_ids import PositionTargetTypemask as _Mask
from sitl.firmware.params import ParamValue

FORCE_ARM_MAGIC = 21196.0  # MAV_CMD_COMPONENT_ARM_DISARM param2: skip checks
# frames whose x, y are a latitude and longitude (ArduPilot's
# mavlink_coordinate_frame_to_location_alt_frame takes exactly these)
GLOBAL_FRAMES = frozenset(
    (
        Frame.GLOBAL,
        Frame.GLOBAL_RELATIVE_ALT,
        Frame.GLOBAL_INT,
        Frame.GLOBAL_RELATIVE_ALT_INT,
        Frame.GLOBAL_TERRAIN_ALT,
        Frame.GLOBAL_TERRAIN_ALT_INT,
    )
)


# ---------------------------------------------------------------- reading requests
def enu_from_ned(v: tuple[float, float, float]) -> tuple[float, float, float]:
    return (v[1], v[0], -v[2])


def rotate_body_to_ned(
    v: tuple[float, float, float], yaw_enu_rad: float
) -> tuple[float, float, float]:
    """Body (forward, right, down) -> NED by the yaw only (ArduCopter's rotate_body_frame_to_NE)."""
    psi = math.pi / 2.0 - yaw_enu_rad  # compass yaw
    c, s = math.cos(psi), math.sin(psi)
    return (v[0] * c - v[1] * s, v[0] * s + v[1] * c, v[2])


def all_finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def as_int(value: float, default: int = -1) -> int:
    """int(value) for a float parameter; ``default`` for NaN, infinities and huge values."""
    if not math.isfinite(value) or abs(value) > 2**31:
        return default
    return int(value)


# ---------------------------------------------------------------- requests (decoded MAVLink)
@dataclass(frozen=True)
class CommandRequest:
    """COMMAND_LONG (``frame`` None) or COMMAND_INT.

    ``params`` are param1..param4; ``x``, ``y``, ``z`` are param5..7 (COMMAND_INT: x, y as
    sent, degE7 or local). ``pos_enu_m`` is the (x, y) location in the SITL's ENU frame
    when the command carries a latitude and longitude (mavlink_io converts it).
    """

    command: int
    params: tuple[float, float, float, float]
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    frame: int | None = None
    pos_enu_m: tuple[float, float] | None = None
    source_system: int = 255
    source_component: int = 0

    def param(self, k: int) -> float:
        """param1..param7 (COMMAND_LONG numbering)."""
        return (*self.params, self.x, self.y, self.z)[k - 1]


@dataclass(frozen=True)
class SetModeRequest:
    """The SET_MODE message (deprecated, still used by MAVProxy)."""

    base_mode: int
    custom_mode: int


@dataclass(frozen=True)
class PositionTarget:
    """SET_POSITION_TARGET_LOCAL_NED or _GLOBAL_INT.

    Local frames carry ``position`` (x, y, z) as sent; global frames carry ``pos_enu_m``
    (the SITL ENU position mavlink_io computed, z from the message's altitude frame).
    Velocities and accelerations are NED (body frames: forward, right, down).
    """

    frame: int
    type_mask: int
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    acceleration: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    yaw_rate_rps: float = 0.0
    pos_enu_m: tuple[float, float, float] | None = None

    @property
    def global_frame(self) -> bool:
        return self.pos_enu_m is not None or self.frame in GLOBAL_FRAMES

    def uses(self, bits: int) -> bool:
        """True if none of ``bits`` is set in type_mask (the field is not ignored)."""
        return not (self.type_mask & bits)


POS_IGNORE = _Mask.X_IGNORE | _Mask.Y_IGNORE | _Mask.Z_IGNORE
VEL_IGNORE = _Mask.VX_IGNORE | _Mask.VY_IGNORE | _Mask.VZ_IGNORE
ACC_IGNORE = _Mask.AX_IGNORE | _Mask.AY_IGNORE | _Mask.AZ_IGNORE
FORCE_SET, YAW_IGNORE, YAW_RATE_IGNORE = _Mask.FORCE_SET, _Mask.YAW_IGNORE, _Mask.YAW_RATE_IGNORE


@dataclass(frozen=True)
class ParamRequestList:
    pass


@dataclass(frozen=True)
class ParamRequestRead:
    name: str
    index: int


@dataclass(frozen=True)
class ParamSetRequest:
    name: str
    value: float  # as received (PX4 integer parameters: bytewise)
    type: int


@dataclass(frozen=True)
class RequestDataStream:
    stream_id: int
    rate_hz: int
    start: bool


@dataclass(frozen=True)
class MissionRequestList:
    mission_type: int = 0


@dataclass(frozen=True)
class AttitudeTarget:
    """SET_ATTITUDE_TARGET: attitude quaternion (w, x, y, z), thrust 0..1, as sent."""

    type_mask: int
    q_wxyz: tuple[float, float, float, float]
    thrust: float


ATTITUDE_IGNORE = AttitudeTargetTypemask.ATTITUDE_IGNORE


Request = (
    CommandRequest
    | SetModeRequest
    | PositionTarget
    | AttitudeTarget
    | ParamRequestList
    | ParamRequestRead
    | ParamSetRequest
    | RequestDataStream
    | MissionRequestList
)


# ---------------------------------------------------------------- replies (to encode)
@dataclass(frozen=True)
class Ack:
    command: int
    result: Result
    target_system: int = 0
    target_component: int = 0


@dataclass(frozen=True)
class SendMessage:
    """Send one message of this id now (built from the vehicle's state)."""

    msg: Msg


@dataclass(frozen=True)
class MessageInterval:
    msg_id: int
    interval_us: int


@dataclass(frozen=True)
class StatusText:
    severity: Severity
    text: str


@dataclass(frozen=True)
class MissionCount:
    count: int
    mission_type: int
    target_system: int = 0
    target_component: int = 0


Reply = Ack | SendMessage | ParamValue | MessageInterval | StatusText | MissionCount


class StreamControl(Protocol):
    """Where message intervals live (the server's vectorised schedule, or a dict in tests)."""

    def set_interval(self, msg: Msg, interval_s: float) -> None:
        """Send ``msg`` every ``interval_s`` seconds (math.inf: never)."""

    def interval(self, msg: Msg) -> float: ...


class DictStreams:
    """A StreamControl in a dict (tests, single vehicles)."""

    def __init__(self) -> None:
        self.intervals: dict[Msg, float] = {}

    def set_interval(self, msg: Msg, interval_s: float) -> None:
        self.intervals[msg] = interval_s

    def interval(self, msg: Msg) -> float:
        return self.intervals.get(msg, math.inf)
