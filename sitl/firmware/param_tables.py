"""The parameter tables of the emulated firmwares: name, default, type and documented range.

ArduPlane and ArduCopter 4.8-dev (the MAV1_* stream-rate groups included) and PX4 v1.16
fixed-wing and multicopter: the parameters the emulation reads or a client commonly asks
for, with the defaults measured from the real SITL binaries (ArduPilot's plane.parm and
copter.parm, PX4 SIH). :mod:`sitl.firmware.flavours` puts each table in its flavour.
"""

from __future__ import annotations

from sitl.firmware.params import ParamSpec
from sitl.firmware.params import ParamType as T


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
