"""What each emulated firmware looks like on the wire: ids, modes, stream rates, identity.

Four flavours: ArduPlane and ArduCopter (ArduPilot 4.8-dev, the version built in
../shared/firmware), PX4 v1.16 fixed-wing and multicopter. Numbers come from the firmware
sources named beside them and from runs of the real SITL binaries here (docs/sitl.md lists
both). Their parameter tables are in :mod:`sitl.firmware.param_tables`; MAVLink's numbers
come from :mod:`protocols.wire.mavlink_ids`, so the emulation needs no pymavlink (only
``*_io.py`` modules translate them to frames).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import Enum

from protocols.wire.mavlink_ids import (
    Autopilot,
    Cmd,
    DataStream,
    ModeFlag,
    Msg,
    Result,
    SystemState,
    VehicleType,
)
from sitl.firmware.param_tables import (
    ARDUCOPTER_PARAMS,
    ARDUPLANE_PARAMS,
    PX4_FW_PARAMS,
    PX4_MC_PARAMS,
)
from sitl.firmware.params import ParamSpec

# MAVLINK_MSG_ID_SET_MODE: ArduPilot acks the SET_MODE message with this as the command
# (protocols.wire.mavlink_ids.Msg lists only the messages the SITL sends)
SET_MODE_MSG_ID = 11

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
    Msg.EKF_STATUS_REPORT,  # ArduPilot only (Flavour.lacks)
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


PX4_MAIN_AUTO, PX4_AUTO_MISSION = 4, 4  # px4_custom_mode.h: main mode AUTO, its sub mode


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
    replace(m, nav=Nav.CRUISE) if m.nav == Nav.DESCEND else m for m in PX4_MODES_COMMON
)


# which messages an ArduPilot stream group carries (GCS_MAVLink: STREAM_* entries; only the
# messages this SITL emits)
ARDUPILOT_STREAM_GROUPS: dict[str, tuple[Msg, ...]] = {
    "EXT_STAT": (Msg.SYS_STATUS, Msg.GPS_RAW_INT),
    "POSITION": (Msg.GLOBAL_POSITION_INT, Msg.LOCAL_POSITION_NED),
    "EXTRA1": (Msg.ATTITUDE,),
    "EXTRA2": (Msg.VFR_HUD,),
    "EXTRA3": (Msg.BATTERY_STATUS, Msg.SYSTEM_TIME, Msg.EKF_STATUS_REPORT),
}
# REQUEST_DATA_STREAM's MAV_DATA_STREAM ids -> ArduPilot groups (GCS_Common.cpp)
DATA_STREAM_GROUPS: dict[int, tuple[str, ...]] = {
    DataStream.ALL: tuple(ARDUPILOT_STREAM_GROUPS),
    DataStream.RAW_SENSORS: ("RAW_SENS",),
    DataStream.EXTENDED_STATUS: ("EXT_STAT",),
    DataStream.RC_CHANNELS: ("RC_CHAN",),
    DataStream.RAW_CONTROLLER: ("RAW_CTRL",),
    DataStream.POSITION: ("POSITION",),
    DataStream.EXTRA1: ("EXTRA1",),
    DataStream.EXTRA2: ("EXTRA2",),
    DataStream.EXTRA3: ("EXTRA3",),
}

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
    # the boot sequence a client sees (docs/sitl.md "Boot and health"), as fractions of the
    # pre-arm delay after boot_s: GPS healthy (SYS_STATUS GPS bit, GPS_RAW_INT 3-D fix) and
    # home known (HOME_POSITION sent); arming, the PREARM_CHECK bit (and for PX4 STANDBY)
    # at the end of the delay. Measured (record_boot.py): ArduCopter gyro 2.6 s, GPS 9.8,
    # home 19.8, armable 41.6; ArduPlane gyro 1.8, GPS 9.3, home 10.1; PX4 SIH home first,
    # then gyro, then GPS + armable together, STANDBY 0.2-0.8 s later.
    # messages of STREAMABLE this firmware does not have (SET_MESSAGE_INTERVAL refuses them)
    lacks: frozenset[Msg] = frozenset()
    gps_fraction: float = 0.3
    home_fraction: float = 0.5
    standby_when_ready: bool = False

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

    def sends(self, msg_id: int) -> bool:
        """Whether this firmware streams (and REQUEST_MESSAGE can ask for) ``msg_id``."""
        return msg_id in REQUESTABLE and msg_id not in self.lacks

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
    name="arduplane",
    family="arduplane",
    kind="fixedwing",
    autopilot=Autopilot.ARDUPILOTMEGA,
    vehicle_type=VehicleType.FIXED_WING,
    modes=ARDUPLANE_MODES,
    boot_mode="INITIALISING",
    initial_mode="MANUAL",
    guided_mode="GUIDED",
    params=ARDUPLANE_PARAMS,
    sysid_param="MAV_SYSID",
    boot_s=0.7,
    boot_state=SystemState.CALIBRATING,
    flight_sw_version=_AP_VERSION,
    capabilities=62319,
    custom_version=_AP_HASH,
    bytewise_params=False,
    arm_refused=Result.FAILED,
    unknown_interval=Result.DENIED,
    ack_set_mode_msg_as=SET_MODE_MSG_ID,
)
# ArduCopter: ArduPlane's identity and protocol answers, its own frame, modes and boot
ARDUCOPTER = replace(
    ARDUPLANE,
    name="arducopter",
    family="arducopter",
    kind="multicopter",
    vehicle_type=VehicleType.QUADROTOR,
    modes=ARDUCOPTER_MODES,
    boot_mode="STABILIZE",
    initial_mode="STABILIZE",
    params=ARDUCOPTER_PARAMS,
    boot_s=2.0,
    boot_state=SystemState.BOOT,
    capabilities=64495,
)
PX4_FIXEDWING = Flavour(
    name="px4-fixedwing",
    family="px4",
    kind="fixedwing",
    autopilot=Autopilot.PX4,
    vehicle_type=VehicleType.FIXED_WING,
    modes=PX4_MODES_FW,
    boot_mode="AUTO_LOITER",
    initial_mode="AUTO_LOITER",
    guided_mode="OFFBOARD",
    params=PX4_FW_PARAMS,
    sysid_param="MAV_SYS_ID",
    boot_s=3.0,
    boot_state=SystemState.UNINIT,
    flight_sw_version=_PX4_VERSION,
    capabilities=59647,
    custom_version=_PX4_HASH,
    bytewise_params=True,
    arm_refused=Result.TEMPORARILY_REJECTED,
    unknown_interval=Result.FAILED,
    ack_set_mode_msg_as=int(Cmd.DO_SET_MODE),
    stream_rates=dict(PX4_ONBOARD_RATES),
    lacks=frozenset({Msg.EKF_STATUS_REPORT}),
    gps_fraction=1.0,
    home_fraction=0.0,
    standby_when_ready=True,
)
# the PX4 multicopter answers as the fixed-wing does (same build)
PX4_MULTICOPTER = replace(
    PX4_FIXEDWING,
    name="px4-multicopter",
    kind="multicopter",
    vehicle_type=VehicleType.QUADROTOR,
    modes=PX4_MODES_COMMON,
    params=PX4_MC_PARAMS,
    stream_rates=dict(PX4_ONBOARD_RATES),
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
