"""Flight-mode names <-> custom_mode numbers, and autopilot autodetection from HEARTBEAT.

Numbers are ArduPilot's (ArduPlane/ArduCopter ``mode.h``) and PX4's custom_mode layout
``(main << 16) | (sub << 24)`` (design.md §8). Pure tables, no pymavlink import.
"""

from __future__ import annotations

from onboard.types import AutopilotKind, ModeRequest
from protocols.wire.mavlink_ids import Autopilot

ARDUPLANE_MODES = {
    0: "MANUAL", 1: "CIRCLE", 2: "STABILIZE", 3: "TRAINING", 4: "ACRO", 5: "FBWA", 6: "FBWB",
    7: "CRUISE", 8: "AUTOTUNE", 10: "AUTO", 11: "RTL", 12: "LOITER", 13: "TAKEOFF",
    14: "AVOID_ADSB", 15: "GUIDED", 16: "INITIALISING", 17: "QSTABILIZE", 18: "QHOVER",
    19: "QLOITER", 20: "QLAND", 21: "QRTL", 22: "QAUTOTUNE", 23: "QACRO", 24: "THERMAL",
    25: "LOITER_ALT_QLAND",
}  # fmt: skip
ARDUCOPTER_MODES = {
    0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
    7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE",
    16: "POSHOLD", 17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS",
    21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID",
    26: "AUTOROTATE", 27: "AUTO_RTL",
}  # fmt: skip
PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
            7: "STABILIZED", 8: "RATTITUDE"}  # fmt: skip
PX4_AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND",
                7: "RTGS", 8: "FOLLOW_TARGET", 9: "PRECLAND"}  # fmt: skip

# MAV_TYPEs of fixed-wing-like airframes (VTOLs fly their links in plane mode), multicopters
_FIXED_WING_TYPES = {1, 16, 19, 20, 21, 22, 23, 24, 25}
_MULTICOPTER_TYPES = {2, 3, 4, 13, 14, 15, 29, 35}

# mode requests -> mode names per autopilot
_REQUESTS: dict[AutopilotKind, dict[ModeRequest, str]] = {
    AutopilotKind.ARDUPLANE: {
        ModeRequest.ENGAGE: "GUIDED",
        ModeRequest.LOITER: "LOITER",
        ModeRequest.HOLD: "LOITER",
        ModeRequest.RTL: "RTL",
    },
    AutopilotKind.ARDUCOPTER: {
        ModeRequest.ENGAGE: "GUIDED",
        ModeRequest.LOITER: "LOITER",
        ModeRequest.HOLD: "BRAKE",
        ModeRequest.RTL: "RTL",
    },
    AutopilotKind.PX4_MC: {
        ModeRequest.ENGAGE: "OFFBOARD",
        ModeRequest.LOITER: "AUTO.LOITER",
        ModeRequest.HOLD: "AUTO.LOITER",
        ModeRequest.RTL: "AUTO.RTL",
    },
}
_REQUESTS[AutopilotKind.PX4_FW] = _REQUESTS[AutopilotKind.PX4_MC]


def detect(autopilot: int, mav_type: int) -> AutopilotKind | None:
    """The autopilot kind from HEARTBEAT.autopilot and .type, None when not one we drive."""
    if autopilot == Autopilot.ARDUPILOTMEGA:
        if mav_type in _FIXED_WING_TYPES:
            return AutopilotKind.ARDUPLANE
        if mav_type in _MULTICOPTER_TYPES:
            return AutopilotKind.ARDUCOPTER
    elif autopilot == Autopilot.PX4:
        if mav_type in _FIXED_WING_TYPES:
            return AutopilotKind.PX4_FW
        if mav_type in _MULTICOPTER_TYPES:
            return AutopilotKind.PX4_MC
    return None


def mode_name(kind: AutopilotKind, custom_mode: int) -> str:
    """Decode HEARTBEAT.custom_mode into a name; ``MODE(n)`` when unknown."""
    if kind is AutopilotKind.ARDUPLANE:
        return ARDUPLANE_MODES.get(custom_mode, f"MODE({custom_mode})")
    if kind is AutopilotKind.ARDUCOPTER:
        return ARDUCOPTER_MODES.get(custom_mode, f"MODE({custom_mode})")
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    name = PX4_MAIN.get(main)
    if name is None:
        return f"MODE({custom_mode})"
    if main == 4:
        return f"AUTO.{PX4_AUTO_SUB.get(sub, str(sub))}"
    return name


def custom_mode(kind: AutopilotKind, name: str) -> tuple[int, int]:
    """(param2, param3) of MAV_CMD_DO_SET_MODE for a mode name.

    ArduPilot: (custom_mode, 0); PX4: (main_mode, sub_mode). Raises KeyError if unknown.
    """
    if kind is AutopilotKind.ARDUPLANE:
        table = {v: k for k, v in ARDUPLANE_MODES.items()}
        return table[name], 0
    if kind is AutopilotKind.ARDUCOPTER:
        table = {v: k for k, v in ARDUCOPTER_MODES.items()}
        return table[name], 0
    main_table = {v: k for k, v in PX4_MAIN.items()}
    if name.startswith("AUTO."):
        sub_table = {v: k for k, v in PX4_AUTO_SUB.items()}
        return 4, sub_table[name.removeprefix("AUTO.")]
    return main_table[name], 0


def requested_mode(kind: AutopilotKind, request: ModeRequest) -> str:
    """The mode name a request means on this autopilot (ENGAGE -> GUIDED or OFFBOARD)."""
    return _REQUESTS[kind][request]
