"""The typed requests and replies an emulated autopilot handles (what ``mavlink_io`` decodes
from and encodes to MAVLink), its configuration and small frame helpers (split from
:mod:`sitl.firmware.autopilot`, which re-exports them)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from sitl.firmware.flavours import (
    Msg,
    Result,
    Severity,
)
from sitl.firmware.params import ParamValue

FORCE_ARM_MAGIC = 21196.0  # MAV_CMD_COMPONENT_ARM_DISARM param2: skip checks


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
        return self.pos_enu_m is not None or self.frame in (0, 3, 5, 6, 10, 11)

    def uses(self, bits: int) -> bool:
        """True if none of ``bits`` is set in type_mask (the field is not ignored)."""
        return not (self.type_mask & bits)


POS_IGNORE, VEL_IGNORE, ACC_IGNORE = 0b111, 0b111000, 0b111000000
FORCE_SET, YAW_IGNORE, YAW_RATE_IGNORE = 0b1000000000, 0b10000000000, 0b100000000000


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


ATTITUDE_IGNORE = 0b10000000  # ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE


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
