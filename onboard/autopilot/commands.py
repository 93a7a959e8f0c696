"""Typed MAVLink commands the autopilot adapters produce (``onboard.autopilot.adapters``), and
their numbers.

Pure data: ``mavlink_io`` packs each dataclass into its message (design.md §5).
"""

from __future__ import annotations

from dataclasses import dataclass

MAV_CMD_DO_SET_MODE = 176
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_GUIDED_CHANGE_SPEED = 43000
MAV_CMD_GUIDED_CHANGE_ALTITUDE = 43001
MAV_CMD_GUIDED_CHANGE_HEADING = 43002
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_FRAME_GLOBAL = 0
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_GLOBAL_INT = 5
SPEED_TYPE_AIRSPEED = 0
HEADING_TYPE_COURSE_OVER_GROUND = 0
MAV_PARAM_TYPE_REAL32 = 9

# POSITION_TARGET_TYPEMASK bits
IGNORE_POSITION = 1 | 2 | 4
IGNORE_VELOCITY = 8 | 16 | 32
IGNORE_ACCEL = 64 | 128 | 256
FORCE_SET = 512
IGNORE_YAW = 1024
IGNORE_YAW_RATE = 2048
#: velocity + acceleration, no position, no yaw (ArduCopter, PX4 multicopter)
TYPE_MASK_VEL_ACCEL = IGNORE_POSITION | IGNORE_YAW | IGNORE_YAW_RATE  # 3079
#: position + velocity, no acceleration, no yaw (PX4 fixed-wing carrot)
TYPE_MASK_POS_VEL = IGNORE_ACCEL | IGNORE_YAW | IGNORE_YAW_RATE  # 3520
#: ATTITUDE_TARGET_TYPEMASK: body roll, pitch and yaw rates ignored (attitude + thrust)
ATTITUDE_IGNORE_BODY_RATES = 1 | 2 | 4

#: commands the executor issues and whose COMMAND_ACK it must check
EXECUTOR_COMMANDS = frozenset(
    {
        MAV_CMD_DO_SET_MODE,
        MAV_CMD_GUIDED_CHANGE_SPEED,
        MAV_CMD_GUIDED_CHANGE_ALTITUDE,
        MAV_CMD_GUIDED_CHANGE_HEADING,
    }
)


@dataclass(frozen=True)
class CommandInt:
    command: int
    frame: int = MAV_FRAME_GLOBAL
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
    frame: int = MAV_FRAME_LOCAL_NED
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
    frame: int = MAV_FRAME_GLOBAL_INT
    yaw_rad: float = 0.0
    yaw_rate_rps: float = 0.0


@dataclass(frozen=True)
class ParamSet:
    name: str
    value: float
    param_type: int = MAV_PARAM_TYPE_REAL32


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
