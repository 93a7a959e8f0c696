"""Typed MAVLink commands the autopilot adapters produce (``onboard.autopilot.adapters``), and
the setpoint type masks they use (bits from :mod:`protocols.wire.mavlink_ids`).

Pure data: ``mavlink_io`` packs each dataclass into its message (design.md §5).
"""

from __future__ import annotations

from dataclasses import dataclass

from protocols.wire.mavlink_ids import AttitudeTargetTypemask as AttMask
from protocols.wire.mavlink_ids import Cmd, Frame, ParamType
from protocols.wire.mavlink_ids import PositionTargetTypemask as PosMask

IGNORE_POSITION = PosMask.X_IGNORE | PosMask.Y_IGNORE | PosMask.Z_IGNORE
IGNORE_VELOCITY = PosMask.VX_IGNORE | PosMask.VY_IGNORE | PosMask.VZ_IGNORE
IGNORE_ACCEL = PosMask.AX_IGNORE | PosMask.AY_IGNORE | PosMask.AZ_IGNORE
IGNORE_YAW = PosMask.YAW_IGNORE | PosMask.YAW_RATE_IGNORE
#: velocity + acceleration, no position, no yaw (ArduCopter, PX4 multicopter); never
#: FORCE_SET (its bit would make the acceleration a force)
TYPE_MASK_VEL_ACCEL = IGNORE_POSITION | IGNORE_YAW  # 3079
#: position + velocity, no acceleration, no yaw (PX4 fixed-wing carrot)
TYPE_MASK_POS_VEL = IGNORE_ACCEL | IGNORE_YAW  # 3520
#: SET_ATTITUDE_TARGET: body roll, pitch and yaw rates ignored (attitude + thrust)
ATTITUDE_IGNORE_BODY_RATES = (
    AttMask.BODY_ROLL_RATE_IGNORE | AttMask.BODY_PITCH_RATE_IGNORE | AttMask.BODY_YAW_RATE_IGNORE
)

#: commands the executor issues and whose COMMAND_ACK it must check
EXECUTOR_COMMANDS = frozenset(
    {
        Cmd.DO_SET_MODE,
        Cmd.GUIDED_CHANGE_SPEED,
        Cmd.GUIDED_CHANGE_ALTITUDE,
        Cmd.GUIDED_CHANGE_HEADING,
    }
)


@dataclass(frozen=True)
class CommandInt:
    command: int
    frame: int = Frame.GLOBAL
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0


@dataclass(frozen=True)
class CommandLong:
    command: int
    params: tuple[float, float, float, float, float, float, float] = (0.0,) * 7


@dataclass(frozen=True)
class PositionTargetLocalNed:
    type_mask: int
    vel_ned_mps: tuple[float, float, float]
    accel_ned_mps2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pos_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frame: int = Frame.LOCAL_NED
    yaw_rad: float = 0.0
    yaw_rate_rps: float = 0.0


@dataclass(frozen=True)
class PositionTargetGlobalInt:
    type_mask: int
    lat_int: int  # degE7
    lon_int: int  # degE7
    alt_m: float  # AMSL with MAV_FRAME_GLOBAL_INT
    vel_ned_mps: tuple[float, float, float]
    accel_ned_mps2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frame: int = Frame.GLOBAL_INT
    yaw_rad: float = 0.0
    yaw_rate_rps: float = 0.0


@dataclass(frozen=True)
class ParamSet:
    name: str
    value: float
    param_type: int = ParamType.REAL32


@dataclass(frozen=True)
class AttitudeTarget:
    """SET_ATTITUDE_TARGET: attitude quaternion (w, x, y, z; body FRD to NED), thrust 0..1."""

    q_wxyz: tuple[float, float, float, float]
    thrust: float
    type_mask: int = ATTITUDE_IGNORE_BODY_RATES


AutopilotCommand = (
    CommandInt
    | CommandLong
    | PositionTargetLocalNed
    | PositionTargetGlobalInt
    | ParamSet
    | AttitudeTarget
)
