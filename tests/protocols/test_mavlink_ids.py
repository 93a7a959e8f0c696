"""protocols.wire.mavlink_ids: every mirrored number equals pymavlink's generated dialect."""

from __future__ import annotations

import enum

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from protocols.wire import mavlink_ids as ids

# mirror -> the dialect's constant prefix (``None``: the message ids, MAVLINK_MSG_ID_*)
PREFIX = {
    ids.Autopilot: "MAV_AUTOPILOT_",
    ids.VehicleType: "MAV_TYPE_",
    ids.ModeFlag: "MAV_MODE_FLAG_",
    ids.SystemState: "MAV_STATE_",
    ids.Result: "MAV_RESULT_",
    ids.LandedState: "MAV_LANDED_STATE_",
    ids.Severity: "MAV_SEVERITY_",
    ids.Cmd: "MAV_CMD_",
    ids.Msg: "MAVLINK_MSG_ID_",
    ids.Frame: "MAV_FRAME_",
    ids.SpeedType: "SPEED_TYPE_",
    ids.HeadingType: "HEADING_TYPE_",
    ids.ParamType: "MAV_PARAM_TYPE_",
    ids.AdsbFlags: "ADSB_FLAGS_",
    ids.PositionTargetTypemask: "POSITION_TARGET_TYPEMASK_",
    ids.AttitudeTargetTypemask: "ATTITUDE_TARGET_TYPEMASK_",
    ids.DataStream: "MAV_DATA_STREAM_",
}
MIRRORS = [
    obj
    for obj in vars(ids).values()
    if isinstance(obj, type) and issubclass(obj, enum.Enum) and obj.__module__ == ids.__name__
]
CASES = [(m, member) for m in MIRRORS if m in PREFIX for member in m]


def test_every_mirror_is_checked() -> None:
    assert set(MIRRORS) <= set(PREFIX) | set(ids.UNCHECKED)


@pytest.mark.parametrize(
    ("mirror", "member"), CASES, ids=[f"{m.__name__}.{e.name}" for m, e in CASES]
)
def test_value_matches_pymavlink(mirror: type[enum.Enum], member: enum.Enum) -> None:
    name = PREFIX[mirror] + member.name
    assert getattr(mav, name) == member.value, name


def test_a_wrong_mirror_is_caught() -> None:
    class Wrong(enum.IntEnum):
        SET_MESSAGE_INTERVAL = 512

    assert getattr(mav, "MAV_CMD_" + Wrong.SET_MESSAGE_INTERVAL.name) != Wrong.SET_MESSAGE_INTERVAL
