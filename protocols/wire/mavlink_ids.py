"""MAVLink's numbers in one place: MAV_CMD, message ids, frames, results, mode flags, states.

Pure IntEnums that mirror the common and ardupilotmega dialects, so that the pure cores
(``sitl.firmware``, ``onboard.autopilot``) need no pymavlink; only ``*_io.py`` modules pack
them into frames. tests/protocols/test_mavlink_ids.py checks every value against pymavlink's
generated dialect, so a mirror cannot drift from MAVLink.
"""

from __future__ import annotations

from enum import IntEnum, IntFlag


class Autopilot(IntEnum):
    """MAV_AUTOPILOT."""

    GENERIC = 0
    ARDUPILOTMEGA = 3
    INVALID = 8  # not an autopilot (a GCS, a companion computer)
    PX4 = 12


class VehicleType(IntEnum):
    """MAV_TYPE."""

    FIXED_WING = 1
    QUADROTOR = 2
    GCS = 6
    ONBOARD_CONTROLLER = 18


class ModeFlag(IntFlag):
    """MAV_MODE_FLAG (HEARTBEAT base_mode)."""

    CUSTOM_MODE_ENABLED = 1
    TEST_ENABLED = 2
    AUTO_ENABLED = 4
    GUIDED_ENABLED = 8
    STABILIZE_ENABLED = 16
    HIL_ENABLED = 32
    MANUAL_INPUT_ENABLED = 64
    SAFETY_ARMED = 128


class SystemState(IntEnum):
    """MAV_STATE (HEARTBEAT system_status)."""

    UNINIT = 0
    BOOT = 1
    CALIBRATING = 2
    STANDBY = 3
    ACTIVE = 4
    CRITICAL = 5
    EMERGENCY = 6


class Result(IntEnum):
    """MAV_RESULT (COMMAND_ACK result)."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class LandedState(IntEnum):
    """MAV_LANDED_STATE (EXTENDED_SYS_STATE)."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class Severity(IntEnum):
    """MAV_SEVERITY (STATUSTEXT)."""

    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6


class Cmd(IntEnum):
    """MAV_CMD values the emulation understands (every other one is UNSUPPORTED)."""

    NAV_WAYPOINT = 16
    NAV_LOITER_UNLIM = 17
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    DO_SET_MODE = 176
    DO_CHANGE_SPEED = 178
    DO_SET_HOME = 179
    DO_CHANGE_ALTITUDE = 186
    DO_REPOSITION = 192
    MISSION_START = 300
    COMPONENT_ARM_DISARM = 400
    GET_HOME_POSITION = 410
    GET_MESSAGE_INTERVAL = 510
    SET_MESSAGE_INTERVAL = 511
    REQUEST_MESSAGE = 512
    REQUEST_AUTOPILOT_CAPABILITIES = 520
    GUIDED_CHANGE_SPEED = 43000
    GUIDED_CHANGE_ALTITUDE = 43001
    GUIDED_CHANGE_HEADING = 43002


class Msg(IntEnum):
    """MAVLink message ids the SITL can send (OBSTACLE_DISTANCE_3D is ardupilotmega's), and
    the PX4 streams the executor turns off (``onboard.autopilot.adapters.PX4_UNUSED_STREAMS``;
    the SITL sends only its ``sitl.firmware.flavours.STREAMABLE`` and replies)."""

    HEARTBEAT = 0
    SYS_STATUS = 1
    SYSTEM_TIME = 2
    PARAM_VALUE = 22
    GPS_RAW_INT = 24
    SCALED_PRESSURE = 29
    ATTITUDE = 30
    ATTITUDE_QUATERNION = 31
    LOCAL_POSITION_NED = 32
    GLOBAL_POSITION_INT = 33
    SERVO_OUTPUT_RAW = 36
    MISSION_COUNT = 44
    VFR_HUD = 74
    COMMAND_ACK = 77
    ATTITUDE_TARGET = 83
    POSITION_TARGET_LOCAL_NED = 85
    HIGHRES_IMU = 105
    DISTANCE_SENSOR = 132
    ALTITUDE = 141
    BATTERY_STATUS = 147
    AUTOPILOT_VERSION = 148
    EKF_STATUS_REPORT = 193
    ESTIMATOR_STATUS = 230
    HOME_POSITION = 242
    MESSAGE_INTERVAL = 244
    EXTENDED_SYS_STATE = 245
    ADSB_VEHICLE = 246
    STATUSTEXT = 253
    ODOMETRY = 331
    OBSTACLE_DISTANCE_3D = 11037


class Frame(IntEnum):
    """MAV_FRAME values of setpoints and COMMAND_INT."""

    GLOBAL = 0
    LOCAL_NED = 1
    MISSION = 2
    GLOBAL_RELATIVE_ALT = 3
    LOCAL_ENU = 4
    GLOBAL_INT = 5
    GLOBAL_RELATIVE_ALT_INT = 6
    LOCAL_OFFSET_NED = 7
    BODY_NED = 8
    BODY_OFFSET_NED = 9
    GLOBAL_TERRAIN_ALT = 10
    GLOBAL_TERRAIN_ALT_INT = 11
    BODY_FRD = 12


class SpeedType(IntEnum):
    """SPEED_TYPE (GUIDED_CHANGE_SPEED param1, DO_CHANGE_SPEED param1)."""

    AIRSPEED = 0
    GROUNDSPEED = 1


class HeadingType(IntEnum):
    """HEADING_TYPE (GUIDED_CHANGE_HEADING param1)."""

    COURSE_OVER_GROUND = 0
    HEADING = 1


class ParamType(IntEnum):
    """MAV_PARAM_TYPE (PARAM_SET, PARAM_VALUE param_type)."""

    REAL32 = 9


class AdsbFlags(IntFlag):
    """ADSB_FLAGS (ADSB_VEHICLE flags): which fields are valid."""

    VALID_COORDS = 1
    VALID_ALTITUDE = 2
    VALID_HEADING = 4
    VALID_VELOCITY = 8


class PositionTargetTypemask(IntFlag):
    """POSITION_TARGET_TYPEMASK (SET_POSITION_TARGET_* type_mask): the fields to ignore."""

    X_IGNORE = 1
    Y_IGNORE = 2
    Z_IGNORE = 4
    VX_IGNORE = 8
    VY_IGNORE = 16
    VZ_IGNORE = 32
    AX_IGNORE = 64
    AY_IGNORE = 128
    AZ_IGNORE = 256
    FORCE_SET = 512
    YAW_IGNORE = 1024
    YAW_RATE_IGNORE = 2048


class AttitudeTargetTypemask(IntFlag):
    """ATTITUDE_TARGET_TYPEMASK (SET_ATTITUDE_TARGET type_mask): the fields to ignore."""

    BODY_ROLL_RATE_IGNORE = 1
    BODY_PITCH_RATE_IGNORE = 2
    BODY_YAW_RATE_IGNORE = 4
    THROTTLE_IGNORE = 64
    ATTITUDE_IGNORE = 128


#: mirrors whose names are not a dialect prefix + member (checked by their own tests)
UNCHECKED: tuple[type, ...] = ()


class DataStream(IntEnum):
    """MAV_DATA_STREAM (REQUEST_DATA_STREAM stream_id; ArduPilot's stream groups)."""

    ALL = 0
    RAW_SENSORS = 1
    EXTENDED_STATUS = 2
    RC_CHANNELS = 3
    RAW_CONTROLLER = 4
    POSITION = 6
    EXTRA1 = 10
    EXTRA2 = 11
    EXTRA3 = 12
