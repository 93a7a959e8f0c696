"""onboard.autopilot.adapters and onboard.autopilot.modes: the right MAVLink commands, masks and
mode numbers."""

from __future__ import annotations

import math

import numpy as np
import pymap3d
import pytest
from numpy.testing import assert_allclose

from onboard.autopilot.adapters import Adapter, AdapterMemo, envelope_from_params, stream_requests
from onboard.autopilot.commands import (
    TYPE_MASK_POS_VEL,
    TYPE_MASK_VEL_ACCEL,
    AttitudeTarget,
    CommandInt,
    ParamSet,
    PositionTargetGlobalInt,
    PositionTargetLocalNed,
)
from onboard.autopilot.modes import custom_mode, detect, mode_name
from onboard.types import AutopilotKind, Guidance, ModeRequest, OwnTelemetry, SpeedEnvelope
from protocols.wire.mavlink_ids import Cmd

G = Guidance(
    t_s=100.0,
    link_id="L1",
    accel_ned_mps2=(0.1, -0.2, 0.05),
    vel_ned_mps=(1.0, 11.0, -0.5),
    speed_mps=12.0,
    course_deg=84.8,
    turn_rate_rps=-0.05,
    climb_mps=0.5,
    alt_m=230.5,
    lat_deg=40.4237,
    lon_deg=-86.9212,
    lead_s=1.0,
)


def test_type_masks_are_the_documented_bits() -> None:
    # velocity + acceleration: position, yaw, yaw rate ignored; never FORCE_SET (bit 9)
    assert TYPE_MASK_VEL_ACCEL == 0b1100_0000_0111 == 3079
    # position + velocity: acceleration, yaw, yaw rate ignored
    assert TYPE_MASK_POS_VEL == 0b1101_1100_0000 == 3520


def test_arduplane_sends_speed_altitude_heading_with_lateral_accel() -> None:
    adapter = Adapter(AutopilotKind.ARDUPLANE, SpeedEnvelope(10.0, 30.0))
    cmds, _ = adapter.setpoints(G, None, AdapterMemo())
    by_cmd = {c.command: c for c in cmds if isinstance(c, CommandInt)}
    assert set(by_cmd) == {
        Cmd.GUIDED_CHANGE_SPEED,
        Cmd.GUIDED_CHANGE_ALTITUDE,
        Cmd.GUIDED_CHANGE_HEADING,
    }
    assert by_cmd[Cmd.GUIDED_CHANGE_SPEED].param2 == pytest.approx(12.0)
    assert by_cmd[Cmd.GUIDED_CHANGE_ALTITUDE].z == pytest.approx(230.5)
    assert by_cmd[Cmd.GUIDED_CHANGE_ALTITUDE].param3 == 0.0  # fastest: TECS holds it
    heading = by_cmd[Cmd.GUIDED_CHANGE_HEADING]
    assert heading.param2 == pytest.approx(84.8)
    assert heading.param3 == pytest.approx(12.0 * 0.05)  # a_lat = v |turn rate|


def test_arduplane_speed_is_clamped_and_wind_corrected() -> None:
    adapter = Adapter(AutopilotKind.ARDUPLANE, SpeedEnvelope(10.0, 30.0))
    slow = Guidance(**{**G.__dict__, "speed_mps": 6.0})
    cmds, _ = adapter.setpoints(slow, None, AdapterMemo())
    assert cmds[0].param2 == 10.0  # type: ignore[union-attr]
    # 2 m/s of head wind: airspeed 14 at 12 ground speed -> ask for 2 more
    tel = OwnTelemetry(0.0, 40.0, -86.0, 200.0, (12.0, 0.0, 0.0), airspeed_mps=14.0)
    cmds, _ = adapter.setpoints(G, tel, AdapterMemo())
    assert cmds[0].param2 == pytest.approx(14.0)  # type: ignore[union-attr]


def test_heading_stays_in_0_360_and_zero_turn_keeps_a_floor() -> None:
    adapter = Adapter(AutopilotKind.ARDUPLANE, min_lat_accel_mps2=0.5)
    g = Guidance(**{**G.__dict__, "course_deg": -1e-17 % 360.0, "turn_rate_rps": 0.0})
    cmds, _ = adapter.setpoints(g, None, AdapterMemo())
    heading = cmds[2]
    assert isinstance(heading, CommandInt)
    assert 0.0 <= heading.param2 < 360.0 and heading.param3 == 0.5


@pytest.mark.parametrize("kind", [AutopilotKind.ARDUCOPTER, AutopilotKind.PX4_MC])
def test_multicopters_get_velocity_and_acceleration(kind: AutopilotKind) -> None:
    cmds, _ = Adapter(kind).setpoints(G, None, AdapterMemo())
    (target,) = cmds
    assert isinstance(target, PositionTargetLocalNed)
    assert target.type_mask == TYPE_MASK_VEL_ACCEL and target.frame == 1
    assert target.vel_ned_mps == G.vel_ned_mps
    if kind is AutopilotKind.ARDUCOPTER:
        assert target.accel_ned_mps2 == G.accel_ned_mps2
    else:  # PX4: plus the drag feed-forward on the horizontal axes (real PX4, docs)
        k = Adapter(kind).px4_mc_drag_ff_per_s
        expected = (
            G.accel_ned_mps2[0] + k * G.vel_ned_mps[0],
            G.accel_ned_mps2[1] + k * G.vel_ned_mps[1],
            G.accel_ned_mps2[2],
        )
        np.testing.assert_allclose(target.accel_ned_mps2, expected)


def test_px4_fixed_wing_carrot_is_ahead_on_the_course_and_trim_is_rate_limited() -> None:
    adapter = Adapter(AutopilotKind.PX4_FW, SpeedEnvelope(10.0, 20.0), carrot_s=4.0)
    cmds, memo = adapter.setpoints(G, None, AdapterMemo())
    carrot = cmds[0]
    assert isinstance(carrot, PositionTargetGlobalInt)
    assert carrot.type_mask == TYPE_MASK_POS_VEL and carrot.frame == 5
    e, n, _ = pymap3d.geodetic2enu(
        carrot.lat_int * 1e-7, carrot.lon_int * 1e-7, 0.0, G.lat_deg, G.lon_deg, 0.0
    )
    assert_allclose(math.hypot(e, n), 60.0, atol=0.05)  # max(12 * 4, 60)
    assert_allclose(math.degrees(math.atan2(e, n)), G.course_deg, atol=0.01)
    assert [c for c in cmds if isinstance(c, ParamSet)] == [ParamSet("FW_AIRSPD_TRIM", 12.0)]
    again, memo2 = adapter.setpoints(Guidance(**{**G.__dict__, "speed_mps": 15.0}), None, memo)
    assert not any(isinstance(c, ParamSet) for c in again)  # within the 1 s interval
    later = Guidance(**{**G.__dict__, "speed_mps": 15.0, "t_s": 101.5})
    cmds3, _ = adapter.setpoints(later, None, memo2)
    assert ParamSet("FW_AIRSPD_TRIM", 15.0) in cmds3


@pytest.mark.parametrize("course_deg", [84.8, 0.0, 200.0, 359.0])
def test_px4_fixed_wing_holds_wings_level_until_offboard_then_flies_the_carrot(
    course_deg: float,
) -> None:
    adapter = Adapter(AutopilotKind.PX4_FW, SpeedEnvelope(10.0, 20.0))
    g = Guidance(**{**G.__dict__, "course_deg": course_deg})
    (hold,), memo = adapter.setpoints(g, None, AdapterMemo(), in_mode=False)
    assert isinstance(hold, AttitudeTarget) and memo == AdapterMemo()  # no trim while holding
    assert hold.type_mask == 0b111 and hold.thrust == adapter.hold_thrust  # rates ignored
    w, x, y, z = hold.q_wxyz
    assert math.hypot(w, x, y, z) == pytest.approx(1.0)
    # ZYX Euler angles of the quaternion: wings level, the hold pitch, yaw on the course
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(2 * (w * y - z * x))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    assert roll == pytest.approx(0.0, abs=1e-12)
    assert math.degrees(pitch) == pytest.approx(adapter.hold_pitch_deg)
    assert math.degrees(yaw) % 360.0 == pytest.approx(course_deg, abs=1e-9)
    cmds, _ = adapter.setpoints(g, None, AdapterMemo(), in_mode=True)
    assert isinstance(cmds[0], PositionTargetGlobalInt)
    assert not any(isinstance(c, AttitudeTarget) for c in cmds)
    # every other autopilot sends the same before and after its mode is engaged
    for kind in (AutopilotKind.ARDUPLANE, AutopilotKind.ARDUCOPTER, AutopilotKind.PX4_MC):
        a = Adapter(kind, SpeedEnvelope(10.0, 20.0))
        before = a.setpoints(G, None, AdapterMemo(), in_mode=False)
        assert before == a.setpoints(G, None, AdapterMemo(), in_mode=True)


@pytest.mark.parametrize(
    ("kind", "request_", "expected"),
    [
        (AutopilotKind.ARDUPLANE, ModeRequest.ENGAGE, (15, 0)),
        (AutopilotKind.ARDUPLANE, ModeRequest.LOITER, (12, 0)),
        (AutopilotKind.ARDUPLANE, ModeRequest.RTL, (11, 0)),
        (AutopilotKind.ARDUCOPTER, ModeRequest.ENGAGE, (4, 0)),
        (AutopilotKind.ARDUCOPTER, ModeRequest.HOLD, (17, 0)),
        (AutopilotKind.PX4_MC, ModeRequest.ENGAGE, (6, 0)),
        (AutopilotKind.PX4_FW, ModeRequest.LOITER, (4, 3)),
        (AutopilotKind.PX4_FW, ModeRequest.RTL, (4, 5)),
    ],
)
def test_mode_commands(
    kind: AutopilotKind, request_: ModeRequest, expected: tuple[int, int]
) -> None:
    cmd = Adapter(kind).mode_command(request_)
    assert cmd.command == Cmd.DO_SET_MODE
    assert cmd.params[0] == 1.0 and (cmd.params[1], cmd.params[2]) == expected


def test_mode_names_round_trip_through_custom_mode() -> None:
    for kind in AutopilotKind:
        for name in ("GUIDED", "LOITER", "RTL") if "ardu" in kind else ("OFFBOARD", "AUTO.LOITER"):
            main, sub = custom_mode(kind, name)
            number = main if "ardu" in kind else (main << 16) | (sub << 24)
            assert mode_name(kind, number) == name
    assert mode_name(AutopilotKind.ARDUPLANE, 99) == "MODE(99)"


def test_autodetect() -> None:
    assert detect(3, 1) is AutopilotKind.ARDUPLANE
    assert detect(3, 2) is AutopilotKind.ARDUCOPTER
    assert detect(12, 2) is AutopilotKind.PX4_MC
    assert detect(12, 1) is AutopilotKind.PX4_FW
    assert detect(8, 1) is None and detect(3, 6) is None


def test_envelope_from_params() -> None:
    plane = AutopilotKind.ARDUPLANE
    assert envelope_from_params(plane, {"AIRSPEED_MIN": 10, "AIRSPEED_MAX": 30}) == SpeedEnvelope(
        10, 30
    )
    assert envelope_from_params(plane, {"ARSPD_FBW_MIN": 9, "ARSPD_FBW_MAX": 22}) == SpeedEnvelope(
        9, 22
    )
    assert envelope_from_params(plane, {"AIRSPEED_MIN": 10}) is None
    assert envelope_from_params(AutopilotKind.PX4_FW, {"FW_AIRSPD_MIN": 10, "FW_AIRSPD_MAX": 20})
    assert envelope_from_params(AutopilotKind.ARDUCOPTER, {"AIRSPEED_MIN": 10}) is None


def test_stream_requests_ask_for_position_at_20_hz() -> None:
    reqs = {int(c.params[0]): c.params[1] for c in stream_requests()}
    assert reqs[33] == pytest.approx(50_000.0)  # GLOBAL_POSITION_INT interval in us


def test_px4_streams_the_executor_never_reads_are_turned_off() -> None:
    from onboard.autopilot.adapters import PX4_UNUSED_STREAMS

    for kind in AutopilotKind:
        reqs = {int(c.params[0]): c.params[1] for c in stream_requests(kind)}
        assert reqs[33] == pytest.approx(1e6 / 20.0)  # position always asked for
        off = {m for m, interval in reqs.items() if interval == -1.0}
        px4 = kind in (AutopilotKind.PX4_MC, AutopilotKind.PX4_FW)
        assert off == (set(PX4_UNUSED_STREAMS) if px4 else set())
        assert not off & {33, 30, 74, 1, 246, 11037}  # nothing the decoder reads


def test_the_head_wind_is_low_passed_before_it_reaches_the_airspeed_command() -> None:
    """Airspeed - ground speed alternating +-1 m/s about a 2 m/s head wind (the aircraft
    pitching): the commanded airspeed stays near ground-speed target + 2 instead of
    swinging with it; a steady 2 m/s is followed exactly (closed form of the filter)."""
    adapter = Adapter(AutopilotKind.ARDUPLANE, SpeedEnvelope(10.0, 30.0))
    memo = AdapterMemo()
    commanded = []
    for k in range(200):  # 10 Hz for 20 s
        g = Guidance(**{**G.__dict__, "t_s": 0.1 * k})
        airspeed = 14.0 + (1.0 if k % 2 else -1.0)
        tel = OwnTelemetry(g.t_s, 40.0, -86.0, 200.0, (12.0, 0.0, 0.0), airspeed_mps=airspeed)
        cmds, memo = adapter.setpoints(g, tel, memo)
        commanded.append(cmds[0].param2)  # type: ignore[union-attr]
    late = np.array(commanded[100:])
    assert np.all(np.abs(np.diff(late)) < 0.05)  # raw would swing 13 <-> 15 every step
    assert abs(late[-1] - 14.0) < 0.05  # ground-speed target 12 + the 2 m/s head wind
    steady = AdapterMemo(wind_mps=2.0, wind_t_s=0.0)
    tel = OwnTelemetry(1.0, 40.0, -86.0, 200.0, (12.0, 0.0, 0.0), airspeed_mps=14.0)
    g = Guidance(**{**G.__dict__, "t_s": 1.0})
    memo2 = adapter.wind(g, tel, steady)
    assert memo2.wind_mps == pytest.approx(2.0)
    raw = 3.0  # a step: one 1 s update moves it dt / (tau + dt) of the way
    tel3 = OwnTelemetry(1.0, 40.0, -86.0, 200.0, (12.0, 0.0, 0.0), airspeed_mps=12.0 + raw)
    assert adapter.wind(g, tel3, steady).wind_mps == pytest.approx(2.0 + 1.0 / 6.0)
