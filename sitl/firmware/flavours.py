"""What each emulated firmware looks like on the wire: ids, modes, parameters, stream rates.

Four flavours: ArduPlane and ArduCopter (ArduPilot 4.8-dev, the version built in
../shared/firmware), PX4 v1.16 fixed-wing and multicopter. Numbers come from the firmware
sources named beside them and from runs of the real SITL binaries here (docs/sitl.md lists
both). The enums mirror MAVLink's values so that the emulation needs no pymavlink; only
``*_io.py`` modules translate them to frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

from protocols.wire.mavlink_ids import (
    Autopilot,
    Cmd,
    ModeFlag,
    Msg,
    Result,
    SystemState,
    VehicleType,
)
from sitl.firmware.params import ParamSpec
from sitl.firmware.params import ParamType as T

# telemetry the stream scheduler may send periodically (the others are replies)
STREAMABLE = (
    Msg.HEARTBEAT,
    Msg.SYS_STATUS,
    Msg.SYSTEM_TIME,
    Msg.GPS_RAW_INT,
    Msg.ATTITUDE,
    Msg.LOCAL_POSITION_NED,
    Msg.GLOBAL_POSITION_INT,
    Msg.VFR_HUD,
    Msg.BATTERY_STATUS,
    Msg.AUTOPILOT_VERSION,
    Msg.HOME_POSITION,
    Msg.EXTENDED_SYS_STATE,
)
# what REQUEST_MESSAGE may ask for
REQUESTABLE = STREAMABLE


class Nav(Enum):
    """What a flight mode makes the emulated vehicle do."""

    INIT = "initialising"  # ArduPlane's boot mode: nothing, cannot arm
    GLIDE = "glide"  # stick modes without throttle (no RC): wings level, sinking
    CRUISE = "cruise"  # FBWB/CRUISE, PX4 FW POSCTL: wings level, holds altitude
    CIRCLE = "circle"  # ArduPlane CIRCLE: a gentle turn
    AUTO = "auto"  # a mission (none is stored: ArduPlane falls back to RTL)
    RTL = "rtl"
    LOITER = "loiter"  # fixed-wing orbit / multicopter position hold
    TAKEOFF = "takeoff"
    GUIDED = "guided"
    OFFBOARD = "offboard"
    LAND = "land"
    DESCEND = "descend"  # PX4 MC stick modes without sticks: descend and land


@dataclass(frozen=True)
class Mode:
    """A flight mode: name, HEARTBEAT custom_mode, base_mode flags, what it does."""

    name: str
    number: int
    nav: Nav
    flags: ModeFlag
    armable: bool = True
    # PX4: needs a stream of offboard setpoints / a mission / manual control to run
    needs: str = ""


def px4_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode: main mode in byte 2, sub mode in byte 3 (px4_custom_mode.h)."""
    return (main << 16) | (sub << 24)


_C = ModeFlag.CUSTOM_MODE_ENABLED
_S = ModeFlag.STABILIZE_ENABLED
_G = ModeFlag.GUIDED_ENABLED
_A = ModeFlag.AUTO_ENABLED
_M = ModeFlag.MANUAL_INPUT_ENABLED

# ArduPlane/mode.h Mode::Number; base_mode from GCS_MAVLINK_Plane::base_mode (stick mixing on)
ARDUPLANE_MODES = (
    Mode("MANUAL", 0, Nav.GLIDE, _C | _S | _M),
    Mode("CIRCLE", 1, Nav.CIRCLE, _C | _S | _G | _M),
    Mode("STABILIZE", 2, Nav.GLIDE, _C | _S | _M),
    Mode("TRAINING", 3, Nav.GLIDE, _C | _S | _M),
    Mode("ACRO", 4, Nav.GLIDE, _C | _S | _M),
    Mode("FBWA", 5, Nav.GLIDE, _C | _S | _M),
    Mode("FBWB", 6, Nav.CRUISE, _C | _S | _M),
    Mode("CRUISE", 7, Nav.CRUISE, _C | _S | _M),
    Mode("AUTO", 10, Nav.AUTO, _C | _S | _G | _M),
    Mode("RTL", 11, Nav.RTL, _C | _S | _G | _M),
    Mode("LOITER", 12, Nav.LOITER, _C | _S | _G | _M),
    Mode("TAKEOFF", 13, Nav.TAKEOFF, _C | _S | _G | _M),
    Mode("GUIDED", 15, Nav.GUIDED, _C | _S | _G | _M),
    Mode("INITIALISING", 16, Nav.INIT, _C | _S, armable=False),
)
# ArduCopter/mode.h; base_mode from GCS_MAVLINK_Copter::base_mode; arming from each mode's
# allows_arming (AUTO, RTL, LAND, CIRCLE, SMART_RTL refuse)
ARDUCOPTER_MODES = (
    Mode("STABILIZE", 0, Nav.LOITER, _C | _S | _M),
    Mode("ACRO", 1, Nav.LOITER, _C | _S | _M),
    Mode("ALT_HOLD", 2, Nav.LOITER, _C | _S | _M),
    Mode("AUTO", 3, Nav.AUTO, _C | _S | _G | _M, armable=False, needs="mission"),
    Mode("GUIDED", 4, Nav.GUIDED, _C | _S | _G | _M),
    Mode("LOITER", 5, Nav.LOITER, _C | _S | _G | _M),
    Mode("RTL", 6, Nav.RTL, _C | _S | _G | _M, armable=False),
    Mode("CIRCLE", 7, Nav.LOITER, _C | _S | _G | _M, armable=False),
    Mode("LAND", 9, Nav.LAND, _C | _S | _M, armable=False),
    Mode("DRIFT", 11, Nav.LOITER, _C | _S | _M),
    Mode("SPORT", 13, Nav.LOITER, _C | _S | _M),
    Mode("POSHOLD", 16, Nav.LOITER, _C | _S | _G | _M),
    Mode("BRAKE", 17, Nav.LOITER, _C | _S | _G | _M),
    Mode("SMART_RTL", 21, Nav.RTL, _C | _S | _G | _M, armable=False),
)
# PX4 main modes (px4_custom_mode.h) and the base_mode measured from v1.16 SITL heartbeats
_PX4_AUTO = _C | _S | _G | _A
PX4_MODES_COMMON = (
    Mode("MANUAL", px4_mode(1), Nav.DESCEND, _C | _M, needs="rc"),
    Mode("ALTCTL", px4_mode(2), Nav.DESCEND, _C | _S | _M, needs="rc"),
    Mode("POSCTL", px4_mode(3), Nav.DESCEND, _C | _S | _M, needs="rc"),
    Mode("AUTO_TAKEOFF", px4_mode(4, 2), Nav.TAKEOFF, _PX4_AUTO),
    Mode("AUTO_LOITER", px4_mode(4, 3), Nav.LOITER, _PX4_AUTO),
    Mode("AUTO_MISSION", px4_mode(4, 4), Nav.AUTO, _PX4_AUTO, needs="mission"),
    Mode("AUTO_RTL", px4_mode(4, 5), Nav.RTL, _PX4_AUTO),
    Mode("AUTO_LAND", px4_mode(4, 6), Nav.LAND, _PX4_AUTO),
    Mode("ACRO", px4_mode(5), Nav.DESCEND, _C | _M, needs="rc"),
    Mode("OFFBOARD", px4_mode(6), Nav.OFFBOARD, _C | _S, needs="offboard"),
    Mode("STABILIZED", px4_mode(7), Nav.DESCEND, _C | _S | _M, needs="rc"),
)
# a fixed-wing without stick input flies wings level and holds its altitude
PX4_MODES_FW = tuple(
    Mode(m.name, m.number, Nav.CRUISE, m.flags, m.armable, m.needs) if m.nav == Nav.DESCEND else m
    for m in PX4_MODES_COMMON
)


def _streams(prefix: str, rate: float, adsb: float, params: float) -> tuple[ParamSpec, ...]:
    # ArduPilot 4.8 names the SRx_ stream-rate groups MAVn_ (measured: MAV1_* on SERIAL0)
    names = (
        "RAW_SENS",
        "EXT_STAT",
        "RC_CHAN",
        "RAW_CTRL",
        "POSITION",
        "EXTRA1",
        "EXTRA2",
        "EXTRA3",
    )
    out = [ParamSpec(f"{prefix}{n}", rate, T.INT16, 0, 50) for n in names]
    out.append(ParamSpec(f"{prefix}PARAMS", params, T.INT16, 0, 50))
    out.append(ParamSpec(f"{prefix}ADSB", adsb, T.INT16, 0, 50))
    return tuple(out)


# which messages an ArduPilot stream group carries (GCS_MAVLink: STREAM_* entries; only the
# messages this SITL emits)
ARDUPILOT_STREAM_GROUPS: dict[str, tuple[Msg, ...]] = {
    "EXT_STAT": (Msg.SYS_STATUS, Msg.GPS_RAW_INT),
    "POSITION": (Msg.GLOBAL_POSITION_INT, Msg.LOCAL_POSITION_NED),
    "EXTRA1": (Msg.ATTITUDE,),
    "EXTRA2": (Msg.VFR_HUD,),
    "EXTRA3": (Msg.BATTERY_STATUS, Msg.SYSTEM_TIME),
}
# REQUEST_DATA_STREAM's MAV_DATA_STREAM ids -> ArduPilot groups (GCS_Common.cpp)
DATA_STREAM_GROUPS: dict[int, tuple[str, ...]] = {
    0: tuple(ARDUPILOT_STREAM_GROUPS),  # MAV_DATA_STREAM_ALL
    1: ("RAW_SENS",),
    2: ("EXT_STAT",),
    3: ("RC_CHAN",),
    4: ("RAW_CTRL",),
    6: ("POSITION",),
    10: ("EXTRA1",),
    11: ("EXTRA2",),
    12: ("EXTRA3",),
}

_COMMON_AP = (
    ParamSpec("MAV_SYSID", 1, T.INT16, 1, 255),
    ParamSpec("MAV_GCS_SYSID", 255, T.INT16, 1, 255),
    ParamSpec("BATT_MONITOR", 4, T.INT8, 0, 50),
    ParamSpec("BATT_CAPACITY", 3300, T.INT32, 0, 1_000_000),
    ParamSpec("ARMING_SKIPCHK", 0, T.INT32, 0, 2**31 - 1),
    ParamSpec("INITIAL_MODE", 0, T.INT8, 0, 127),
)

ARDUPLANE_PARAMS = (
    *_COMMON_AP,
    *_streams("MAV1_", 1, 5, 10),
    ParamSpec("AIRSPEED_CRUISE", 22.0, T.REAL32, 5, 100),
    ParamSpec("AIRSPEED_MIN", 10, T.INT16, 5, 100),
    ParamSpec("AIRSPEED_MAX", 30, T.INT16, 5, 100),
    ParamSpec("AIRSPEED_STALL", 0.0, T.REAL32, 0, 100),
    ParamSpec("ROLL_LIMIT_DEG", 65.0, T.REAL32, 0, 90),
    ParamSpec("PTCH_LIM_MAX_DEG", 25.0, T.REAL32, 0, 90),
    ParamSpec("PTCH_LIM_MIN_DEG", -20.0, T.REAL32, -90, 0),
    ParamSpec("TECS_CLMB_MAX", 5.0, T.REAL32, 0.1, 20),
    ParamSpec("TECS_SINK_MAX", 5.0, T.REAL32, 0, 20),
    ParamSpec("TECS_SINK_MIN", 2.0, T.REAL32, 0.1, 10),
    ParamSpec("TKOFF_ALT", 50, T.INT16, 0, 200),
    ParamSpec("TKOFF_DIST", 200, T.INT16, 0, 30000),
    ParamSpec("WP_LOITER_RAD", 80, T.INT16, -32767, 32767),
    ParamSpec("WP_RADIUS", 50, T.INT16, 1, 32767),
    ParamSpec("RTL_ALTITUDE", 100.0, T.REAL32, -1, 1000),
    ParamSpec("RTL_RADIUS", 0, T.INT16, -32767, 32767),
    ParamSpec("GUIDED_TIMEOUT", 3.0, T.REAL32, 0, 120),
    ParamSpec("LAND_DISARMDELAY", 20, T.INT8, 0, 127),
    ParamSpec("FS_SHORT_ACTN", 0, T.INT8, 0, 4),
    ParamSpec("FS_LONG_ACTN", 0, T.INT8, 0, 4),
    ParamSpec("FS_LONG_TIMEOUT", 5.0, T.REAL32, 1, 300),
    ParamSpec("FS_GCS_ENABL", 0, T.INT8, 0, 2),
    ParamSpec("THR_FAILSAFE", 1, T.INT8, 0, 2),
    ParamSpec("THR_MAX", 100, T.INT8, 0, 100),
    ParamSpec("Q_ENABLE", 0, T.INT8, 0, 2),
)

ARDUCOPTER_PARAMS = (
    *_COMMON_AP,
    *_streams("MAV1_", 0, 0, 0),
    ParamSpec("WP_SPD", 10.0, T.REAL32, 0.1, 20),
    ParamSpec("WP_SPD_UP", 2.5, T.REAL32, 0.1, 10),
    ParamSpec("WP_SPD_DN", 1.5, T.REAL32, 0.1, 5),
    ParamSpec("WP_ACC", 2.5, T.REAL32, 0.5, 5),
    ParamSpec("WP_RADIUS_M", 2.0, T.REAL32, 0.05, 10),
    ParamSpec("RTL_ALT_M", 15.0, T.REAL32, 0, 3000),
    ParamSpec("RTL_SPEED_MS", 0.0, T.REAL32, 0, 20),
    ParamSpec("RTL_LOIT_TIME", 5000, T.INT32, 0, 60000),
    ParamSpec("LAND_SPD_MS", 0.5, T.REAL32, 0.3, 2),
    ParamSpec("LAND_ALT_LOW_M", 10.0, T.REAL32, 1, 100),
    ParamSpec("DISARM_DELAY", 10, T.INT8, 0, 127),
    ParamSpec("GUID_TIMEOUT", 3.0, T.REAL32, 0.1, 5),
    ParamSpec("GUID_OPTIONS", 0, T.INT32, 0, 2**31 - 1),
    ParamSpec("FS_GCS_ENABLE", 0, T.INT8, 0, 7),
    ParamSpec("FS_GCS_TIMEOUT", 5.0, T.REAL32, 2, 120),
    ParamSpec("ATC_ANGLE_MAX", 30.0, T.REAL32, 10, 80),
    ParamSpec("LOIT_SPEED_MS", 12.5, T.REAL32, 0.2, 35),
)

_COMMON_PX4 = (
    ParamSpec("MAV_SYS_ID", 1, T.INT32, 1, 250),
    ParamSpec("MAV_COMP_ID", 1, T.INT32, 1, 250),
    ParamSpec("COM_OF_LOSS_T", 1.0, T.REAL32, 0, 60),
    ParamSpec("COM_OBL_RC_ACT", 0, T.INT32, 0, 7),
    ParamSpec("COM_FAIL_ACT_T", 5.0, T.REAL32, 0, 25),
    ParamSpec("COM_DISARM_LAND", 2.0, T.REAL32, -1, 20),
    ParamSpec("COM_RC_IN_MODE", 1, T.INT32, 0, 4),
    ParamSpec("COM_ARM_WO_GPS", 1, T.INT32, 0, 2),
    ParamSpec("NAV_RCL_ACT", 2, T.INT32, 0, 6),
    ParamSpec("NAV_DLL_ACT", 0, T.INT32, 0, 6),
    ParamSpec("NAV_LOITER_RAD", 80.0, T.REAL32, 25, 1000),
)

PX4_FW_PARAMS = (
    *_COMMON_PX4,
    ParamSpec("COM_DISARM_PRFLT", -1.0, T.REAL32, -1, 20),
    ParamSpec("NAV_ACC_RAD", 10.0, T.REAL32, 0.05, 200),
    ParamSpec("MIS_TAKEOFF_ALT", 25.0, T.REAL32, 0, 200),
    ParamSpec("RTL_RETURN_ALT", 100.0, T.REAL32, 0, 150),
    ParamSpec("RTL_DESCEND_ALT", 100.0, T.REAL32, 2, 500),
    ParamSpec("RTL_LAND_DELAY", -1.0, T.REAL32, -1, 300),
    ParamSpec("RTL_TYPE", 1, T.INT32, 0, 3),
    ParamSpec("FW_AIRSPD_MIN", 10.0, T.REAL32, 0.5, 40),
    ParamSpec("FW_AIRSPD_MAX", 20.0, T.REAL32, 0.5, 40),
    ParamSpec("FW_AIRSPD_TRIM", 15.0, T.REAL32, 0.5, 40),
    ParamSpec("FW_AIRSPD_STALL", 7.0, T.REAL32, 0.5, 40),
    ParamSpec("FW_R_LIM", 50.0, T.REAL32, 35, 65),
    ParamSpec("FW_P_LIM_MAX", 30.0, T.REAL32, 0, 60),
    ParamSpec("FW_P_LIM_MIN", -30.0, T.REAL32, -60, 0),
    ParamSpec("FW_T_CLMB_MAX", 5.0, T.REAL32, 1, 15),
    ParamSpec("FW_T_SINK_MAX", 5.0, T.REAL32, 2, 15),
    ParamSpec("FW_T_SINK_MIN", 2.0, T.REAL32, 1, 5),
)

PX4_MC_PARAMS = (
    *_COMMON_PX4,
    ParamSpec("COM_DISARM_PRFLT", 10.0, T.REAL32, -1, 20),
    ParamSpec("NAV_ACC_RAD", 2.0, T.REAL32, 0.05, 200),
    ParamSpec("MIS_TAKEOFF_ALT", 2.5, T.REAL32, 0, 200),
    ParamSpec("RTL_RETURN_ALT", 30.0, T.REAL32, 0, 150),
    ParamSpec("RTL_DESCEND_ALT", 10.0, T.REAL32, 2, 500),
    ParamSpec("RTL_LAND_DELAY", 0.0, T.REAL32, -1, 300),
    ParamSpec("RTL_TYPE", 0, T.INT32, 0, 3),
    ParamSpec("MPC_XY_VEL_MAX", 12.0, T.REAL32, 0, 20),
    ParamSpec("MPC_XY_CRUISE", 5.0, T.REAL32, 3, 20),
    ParamSpec("MPC_Z_VEL_MAX_UP", 3.0, T.REAL32, 0.5, 8),
    ParamSpec("MPC_Z_VEL_MAX_DN", 1.5, T.REAL32, 0.5, 4),
    ParamSpec("MPC_ACC_HOR", 3.0, T.REAL32, 2, 15),
    ParamSpec("MPC_LAND_SPEED", 0.7, T.REAL32, 0.6, 3),
    ParamSpec("MPC_TKO_SPEED", 1.5, T.REAL32, 1, 5),
    ParamSpec("MPC_TILTMAX_AIR", 45.0, T.REAL32, 20, 89),
)

# default telemetry per flavour, Hz (0: only on request). ArduPilot: the MAV1_* groups above
# (ArduPlane 1 Hz each: measured ~0.9 Hz; ArduCopter 0: only HEARTBEAT until a client asks).
# PX4: mavlink_main.cpp MAVLINK_MODE_ONBOARD (the API link on udp 14540), measured alike.
PX4_ONBOARD_RATES: dict[Msg, float] = {
    Msg.SYS_STATUS: 5.0,
    Msg.EXTENDED_SYS_STATE: 5.0,
    Msg.GPS_RAW_INT: 8.0,
    Msg.GLOBAL_POSITION_INT: 50.0,
    Msg.LOCAL_POSITION_NED: 30.0,
    Msg.ATTITUDE: 100.0,
    Msg.VFR_HUD: 10.0,
    Msg.BATTERY_STATUS: 0.5,
    Msg.HOME_POSITION: 0.5,
    Msg.SYSTEM_TIME: 1.0,
}


@dataclass(frozen=True)
class Flavour:
    """One firmware as the SITL emulates it."""

    name: str
    family: str  # "arduplane" | "arducopter" | "px4"
    kind: str  # "fixedwing" | "multicopter"
    autopilot: Autopilot
    vehicle_type: VehicleType
    modes: tuple[Mode, ...]
    boot_mode: str  # HEARTBEAT mode while booting
    initial_mode: str  # mode after boot
    guided_mode: str  # the mode an external controller flies in
    params: tuple[ParamSpec, ...]
    sysid_param: str
    boot_s: float  # time in boot_mode / boot system state
    boot_state: SystemState
    flight_sw_version: int  # AUTOPILOT_VERSION
    capabilities: int
    custom_version: bytes  # 8 bytes: git hash
    bytewise_params: bool  # PX4's PARAM_ENCODE_BYTEWISE
    arm_refused: Result  # COMMAND_ACK when arming is refused
    unknown_interval: Result  # SET_MESSAGE_INTERVAL for a message it cannot send
    ack_set_mode_msg_as: int  # COMMAND_ACK.command answering a SET_MODE message
    stream_rates: dict[Msg, float] = field(default_factory=dict)  # PX4 fixed rates

    def mode(self, name: str) -> Mode:
        for m in self.modes:
            if m.name == name:
                return m
        raise KeyError(f"{self.name} has no mode {name}")

    def mode_by_number(self, number: int) -> Mode | None:
        for m in self.modes:
            if m.number == number:
                return m
        return None

    @property
    def is_ardupilot(self) -> bool:
        return self.autopilot == Autopilot.ARDUPILOTMEGA

    @property
    def fixed_wing(self) -> bool:
        return self.kind == "fixedwing"


# AUTOPILOT_VERSION measured from the real SITL binaries (4.8.0-dev 64a9c787; PX4 v1.16.0)
_AP_VERSION = 0x04080000
_AP_HASH = b"64a9c787"
_PX4_VERSION = 17826047
_PX4_HASH = bytes([0, 0, 0, 87, 145, 83, 163, 110])

ARDUPLANE = Flavour(
    "arduplane",
    "arduplane",
    "fixedwing",
    Autopilot.ARDUPILOTMEGA,
    VehicleType.FIXED_WING,
    ARDUPLANE_MODES,
    "INITIALISING",
    "MANUAL",
    "GUIDED",
    ARDUPLANE_PARAMS,
    "MAV_SYSID",
    0.7,
    SystemState.CALIBRATING,
    _AP_VERSION,
    62319,
    _AP_HASH,
    False,
    Result.FAILED,
    Result.DENIED,
    11,
)
ARDUCOPTER = Flavour(
    "arducopter",
    "arducopter",
    "multicopter",
    Autopilot.ARDUPILOTMEGA,
    VehicleType.QUADROTOR,
    ARDUCOPTER_MODES,
    "STABILIZE",
    "STABILIZE",
    "GUIDED",
    ARDUCOPTER_PARAMS,
    "MAV_SYSID",
    2.0,
    SystemState.BOOT,
    _AP_VERSION,
    64495,
    _AP_HASH,
    False,
    Result.FAILED,
    Result.DENIED,
    11,
)
PX4_FIXEDWING = Flavour(
    "px4-fixedwing",
    "px4",
    "fixedwing",
    Autopilot.PX4,
    VehicleType.FIXED_WING,
    PX4_MODES_FW,
    "AUTO_LOITER",
    "AUTO_LOITER",
    "OFFBOARD",
    PX4_FW_PARAMS,
    "MAV_SYS_ID",
    3.0,
    SystemState.UNINIT,
    _PX4_VERSION,
    59647,
    _PX4_HASH,
    True,
    Result.TEMPORARILY_REJECTED,
    Result.FAILED,
    int(Cmd.DO_SET_MODE),
    dict(PX4_ONBOARD_RATES),
)
PX4_MULTICOPTER = Flavour(
    "px4-multicopter",
    "px4",
    "multicopter",
    Autopilot.PX4,
    VehicleType.QUADROTOR,
    PX4_MODES_COMMON,
    "AUTO_LOITER",
    "AUTO_LOITER",
    "OFFBOARD",
    PX4_MC_PARAMS,
    "MAV_SYS_ID",
    3.0,
    SystemState.UNINIT,
    _PX4_VERSION,
    59647,
    _PX4_HASH,
    True,
    Result.TEMPORARILY_REJECTED,
    Result.FAILED,
    int(Cmd.DO_SET_MODE),
    dict(PX4_ONBOARD_RATES),
)

FLAVOURS = {f.name: f for f in (ARDUPLANE, ARDUCOPTER, PX4_FIXEDWING, PX4_MULTICOPTER)}


def flavour_for(autopilot: str, frame: str | None = None) -> Flavour:
    """The flavour for ``--autopilot`` (arduplane | arducopter | px4) and, for px4, ``--frame``.

    Raises ValueError with the accepted values on anything else.
    """
    a = autopilot.lower()
    if a in ("arduplane", "arducopter"):
        expected = "fixedwing" if a == "arduplane" else "multicopter"
        if frame is not None and frame != expected:
            raise ValueError(f"--frame {frame} does not fit --autopilot {a} (a {expected})")
        return FLAVOURS[a]
    if a == "px4":
        f = frame or "multicopter"
        if f not in ("fixedwing", "multicopter"):
            raise ValueError(f"--frame must be fixedwing or multicopter, got {frame!r}")
        return FLAVOURS[f"px4-{f}"]
    raise ValueError(f"--autopilot must be arduplane, arducopter or px4, got {autopilot!r}")
