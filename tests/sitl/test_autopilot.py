"""Autopilot emulation in lockstep: MAVLink frames in, the firmware's answers and flight out.

Every case drives the SITL core (no sockets) with frames packed by pymavlink's own dialect
and parses what comes back with it, so the codec is covered end to end.
"""

from __future__ import annotations

import collections
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from pymavlink.dialects.v20 import ardupilotmega as mav

from protocols.wire.mavlink_ids import Cmd, Msg, Result
from sitl.config import SitlConfig, VehicleSpec
from sitl.core import Sitl
from sitl.firmware.autopilot import AutopilotConfig
from sitl.firmware.flavours import FLAVOURS, px4_mode
from sitl.firmware.params import encode_bytewise
from sitl.firmware.px4_response import fw_flown_airspeed
from sitl.mavlink_io import MSG_CLASSES, PACKERS, Geodesy, VehicleLink, frame_bytes
from sitl.sensors import SensorConfig

HOME = Geodesy(40.4144, -86.9290, 180.0)
G = 9.80665
PLANE, COPTER = FLAVOURS["arduplane"], FLAVOURS["arducopter"]
PX4_FW, PX4_MC = FLAVOURS["px4-fixedwing"], FLAVOURS["px4-multicopter"]


class Gcs:
    """A ground station talking to a lockstep SITL through real MAVLink frames."""

    def __init__(self, *specs: VehicleSpec, prearm_s: float = 2.0, seed: int = 0) -> None:
        self._msgs: dict[str, list] = collections.defaultdict(list)
        self._pending: list[bytes] = []
        self._rx = mav.MAVLink(None, 255, 190)
        self._rx.robust_parsing = True
        self._tx = mav.MAVLink(None, 255, 190)
        self.raw: list[bytes] = []
        config = SitlConfig(
            HOME,
            specs,
            seed=seed,
            start_unix_s=1.7e9,
            autopilot=AutopilotConfig(prearm_delay_s=prearm_s),
        )
        self.sitl = Sitl(config, self._sink)

    def _sink(self, i: int, data: bytes) -> None:
        self.raw.append(data)
        self._pending.append(data)

    @property
    def msgs(self) -> dict[str, list]:
        """Messages received so far by type (parsed when asked for)."""
        for data in self._pending:
            for m in self._rx.parse_buffer(data) or []:
                self._msgs[m.get_type()].append(m)
        self._pending.clear()
        return self._msgs

    def send(self, msg: object, vehicle: int = 0) -> None:
        self.sitl.receive(vehicle, msg.pack(self._tx))  # type: ignore[attr-defined]

    def advance(self, dt_s: float) -> None:
        self.sitl.advance(dt_s)

    def ack(self, command: int) -> int:
        acks = [a for a in self.msgs["COMMAND_ACK"] if a.command == command]
        assert acks, f"no COMMAND_ACK for {command}"
        self.msgs["COMMAND_ACK"].clear()
        return acks[-1].result

    def cmd(self, command: int, *p: float, vehicle: int = 1) -> int:
        params = [*p] + [0.0] * (7 - len(p))
        self.send(mav.MAVLink_command_long_message(vehicle, 1, command, 0, *params), vehicle - 1)
        return self.ack(command)

    def cmd_int(
        self,
        command: int,
        p1: float,
        p2: float,
        p3: float = 0.0,
        frame: int = 0,
        z: float = 0.0,
        x: int = 0,
        y: int = 0,
    ) -> int:
        self.send(
            mav.MAVLink_command_int_message(1, 1, frame, command, 0, 0, p1, p2, p3, 0, x, y, z)
        )
        return self.ack(command)

    def set_mode(self, number: int, sub: int = 0) -> int:
        return self.cmd(Cmd.DO_SET_MODE, 1, number, sub)

    def arm(self) -> int:
        return self.cmd(Cmd.COMPONENT_ARM_DISARM, 1)

    @property
    def swarm(self):  # type: ignore[no-untyped-def]
        return self.sitl.swarm

    def heartbeat(self) -> object:
        return self.msgs["HEARTBEAT"][-1]

    def texts(self) -> list[str]:
        return [t.text for t in self.msgs["STATUSTEXT"]]


def flying(flavour, **kw) -> VehicleSpec:  # type: ignore[no-untyped-def]
    vel = (0.0, 20.0, 0.0) if flavour.fixed_wing else (0.0, 0.0, 0.0)
    return VehicleSpec(
        flavour,
        kw.pop("sysid", 1),
        pos_enu_m=kw.pop("pos", (0.0, 0.0, 100.0)),
        vel_enu_mps=kw.pop("vel", vel),
        on_ground=False,
        **kw,
    )


def course_deg(v: np.ndarray) -> float:
    return float((90.0 - math.degrees(math.atan2(v[1], v[0]))) % 360.0)


# ---------------------------------------------------------------------- codec
@pytest.mark.parametrize("msg", list(MSG_CLASSES))
def test_packer_frames_are_byte_identical_to_pymavlink(msg: Msg) -> None:
    cls = MSG_CLASSES[msg]
    rng = np.random.default_rng(int(msg))
    values = []
    lengths = [cls.array_lengths[cls.orders[k]] for k in range(len(cls.fieldnames))]
    for ftype, n in zip(cls.fieldtypes, lengths, strict=True):
        if ftype == "char":
            values.append(b"abc"[: max(1, n)])
            continue
        lo, hi = (0, 200) if ftype.startswith("uint") else (-100, 100)

        def one(ftype: str = ftype, lo: int = lo, hi: int = hi) -> float | int:
            return (
                float(rng.normal()) if ftype in ("float", "double") else int(rng.integers(lo, hi))
            )

        values.append([one() for _ in range(n)] if n else one())
    ours = frame_bytes(PACKERS[msg], PACKERS[msg].payload(values), 7, 1, 42)
    m = mav.MAVLink(None, 7, 1)
    m.seq = 42
    theirs = cls(*values).pack(m)
    assert ours == theirs


def test_parser_survives_garbage_and_keeps_decoding() -> None:
    link = VehicleLink(1, 1, HOME)
    rng = np.random.default_rng(3)
    link.feed(rng.bytes(5000))  # whatever garbage decodes to, it must not raise
    assert link.bad_frames > 0
    frame = mav.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(
        mav.MAVLink(None, 255, 0)
    )
    assert link.feed(frame[:7]) == []  # a truncated frame, then a whole one right after
    assert [r.command for r in link.feed(frame)] == [400]
    other = mav.MAVLink_command_long_message(9, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(
        mav.MAVLink(None, 255, 0)
    )
    assert link.feed(other) == []  # another vehicle's command is not ours


# ---------------------------------------------------------------------- heartbeat and modes
@pytest.mark.parametrize(
    ("flavour", "autopilot", "vtype", "boot", "initial"),
    [
        (PLANE, 3, 1, 16, 0),
        (COPTER, 3, 2, 0, 0),
        (PX4_FW, 12, 1, px4_mode(4, 3), px4_mode(4, 3)),
        (PX4_MC, 12, 2, px4_mode(4, 3), px4_mode(4, 3)),
    ],
)
def test_heartbeat_identifies_the_firmware(
    flavour, autopilot: int, vtype: int, boot: int, initial: int
) -> None:  # type: ignore[no-untyped-def]
    g = Gcs(VehicleSpec(flavour, 1))
    g.advance(0.1)
    hb = g.heartbeat()
    assert (hb.autopilot, hb.type, hb.custom_mode) == (autopilot, vtype, boot)
    assert hb.base_mode & 1 and not hb.base_mode & 128
    g.advance(flavour.boot_s + 1.0)
    assert g.heartbeat().custom_mode == initial
    # ArduPilot: STANDBY once booted; PX4: UNINIT until it can arm (measured, docs/sitl.md)
    assert g.heartbeat().system_status == (3 if autopilot == 3 else 0)
    g.advance(2.0)  # the pre-arm delay
    assert g.heartbeat().system_status == 3  # STANDBY
    assert g.arm() == Result.ACCEPTED
    g.advance(1.1)  # the next 1 Hz heartbeat
    assert g.heartbeat().base_mode & 128 and g.heartbeat().system_status == 4  # ARMED, ACTIVE


def test_arduplane_refuses_arming_while_settling_and_disarm_in_flight() -> None:
    g = Gcs(VehicleSpec(PLANE, 1), prearm_s=20.0)
    g.advance(1.0)
    assert g.arm() == Result.FAILED
    assert any(t.startswith("Arm:") for t in g.texts())
    g.advance(20.0)
    assert g.arm() == Result.ACCEPTED
    g2 = Gcs(flying(PLANE))
    g2.advance(1.0)
    assert g2.cmd(Cmd.COMPONENT_ARM_DISARM, 0) == Result.FAILED  # flying: refused without force
    assert g2.cmd(Cmd.COMPONENT_ARM_DISARM, 0, 21196) == Result.ACCEPTED


def test_px4_refusals_are_temporarily_rejected() -> None:
    g = Gcs(VehicleSpec(PX4_MC, 1))
    g.advance(0.5)
    assert g.arm() == Result.TEMPORARILY_REJECTED
    g2 = Gcs(flying(PX4_MC))
    g2.advance(0.5)
    assert g2.cmd(Cmd.COMPONENT_ARM_DISARM, 0) == Result.TEMPORARILY_REJECTED


@pytest.mark.parametrize(
    ("flavour", "mode", "expected"),
    [
        (PLANE, 77, Result.FAILED),
        (PLANE, 16, Result.FAILED),
        (PLANE, 12, Result.ACCEPTED),
        (COPTER, 3, Result.FAILED),
        (COPTER, 5, Result.ACCEPTED),
        (COPTER, 99, Result.FAILED),
    ],
)
# type: ignore[no-untyped-def]
def test_ardupilot_mode_changes(flavour, mode: int, expected: Result) -> None:
    g = Gcs(flying(flavour))
    g.advance(0.5)
    assert g.set_mode(mode) == expected
    g.advance(1.0)
    assert (g.heartbeat().custom_mode == mode) == (expected == Result.ACCEPTED)


def test_set_mode_message_is_acked_like_ardupilot() -> None:
    g = Gcs(flying(PLANE))
    g.advance(0.5)
    g.send(mav.MAVLink_set_mode_message(1, 1, 12))
    assert g.ack(11) == Result.ACCEPTED  # ArduPilot ACKs SET_MODE with command = 11
    g.advance(1.0)
    assert g.heartbeat().custom_mode == 12


# ---------------------------------------------------------------------- ArduPlane GUIDED
@pytest.mark.parametrize(
    ("command", "p1", "p2", "p3", "frame", "z", "expected"),
    [
        (43002, 0, 400.0, 5.0, 0, 0.0, Result.DENIED),
        (43002, 0, 360.0, 5.0, 0, 0.0, Result.DENIED),
        (43002, 7, 90.0, 5.0, 0, 0.0, Result.DENIED),
        (43000, 0, 30.5, 0.0, 0, 0.0, Result.FAILED),
        (43000, 0, 9.5, 0.0, 0, 0.0, Result.FAILED),
        (43000, 1, 20.0, 0.0, 0, 0.0, Result.DENIED),
        (43001, 0, 0.0, 0.0, 6, 0.0, Result.DENIED),
        (43001, 0, 0.0, 0.0, 6, -1.0, Result.DENIED),
        (43001, 0, 0.0, 0.0, 1, 80.0, Result.DENIED),
        (43002, 0, 90.0, 5.0, 0, 0.0, Result.ACCEPTED),
        (43000, 0, 15.0, 0.0, 0, 0.0, Result.ACCEPTED),
        (43001, 0, 0.0, 0.0, 6, 80.0, Result.ACCEPTED),
        (31999, 0, 0.0, 0.0, 0, 0.0, Result.UNSUPPORTED),
    ],
)
def test_arduplane_guided_command_answers(
    command: int, p1: float, p2: float, p3: float, frame: int, z: float, expected: Result
) -> None:
    g = Gcs(flying(PLANE))  # spawned flying: GUIDED
    assert g.set_mode(12) == Result.ACCEPTED  # LOITER
    assert g.cmd_int(command, p1, p2, p3, frame, z) == (
        Result.FAILED if command != 31999 else Result.UNSUPPORTED
    )
    g.set_mode(15)
    assert g.cmd_int(command, p1, p2, p3, frame, z) == expected


@pytest.mark.parametrize("accel_mps2", [2.0, 5.0, 50.0])
def test_guided_change_heading_turns_with_the_bank_limit_and_never_times_out(
    accel_mps2: float,
) -> None:
    g = Gcs(flying(PLANE))
    g.set_mode(15)
    assert g.cmd_int(Cmd.GUIDED_CHANGE_HEADING, 0, 90.0, accel_mps2) == Result.ACCEPTED
    banks = []
    for _ in range(300):
        g.advance(0.1)
        banks.append(abs(float(g.swarm.bank_rad[0])))
    limit = min(
        math.atan(accel_mps2 / G), math.radians(g.sitl.autopilots[0].params["ROLL_LIMIT_DEG"])
    )
    assert max(banks) <= limit + 1e-9
    # bank limited unless the course loop asks for less (the real ArduPlane's course PID,
    # fitted in sitl.core.ARDUPLANE_RESPONSE, banks ~34 deg for a 90 deg change at 20 m/s)
    demand = math.atan(20.0 * g.sitl.swarm.fw.heading_kp * (math.pi / 2) / G)
    assert max(banks) >= 0.8 * min(limit, demand)  # the bank lags (tau_bank_s)
    g.advance(60.0)  # ArduPlane has no GUIDED timeout: the heading is still held
    assert_allclose(course_deg(g.swarm.vel_enu_mps[0]), 90.0, atol=0.5)
    assert g.heartbeat().custom_mode == 15


def test_guided_change_speed_and_altitude_converge_within_limits() -> None:
    g = Gcs(flying(PLANE))
    g.set_mode(15)
    assert g.cmd_int(Cmd.GUIDED_CHANGE_SPEED, 0, 15.0) == Result.ACCEPTED
    assert (
        g.cmd_int(Cmd.GUIDED_CHANGE_ALTITUDE, 0, 0, 1.0, 6, 130.0) == Result.ACCEPTED
    )  # creep at 1 m/s
    climbs = []
    for _ in range(200):
        g.advance(0.1)
        climbs.append(float(g.swarm.vel_enu_mps[0][2]))
    assert max(climbs) <= 1.0 + 1e-6
    assert_allclose(float(g.swarm.airspeed_mps[0]), 15.0, atol=0.05)
    assert (
        g.cmd_int(Cmd.GUIDED_CHANGE_ALTITUDE, 0, 0, 0.0, 6, 300.0) == Result.ACCEPTED
    )  # 0: the fastest climb
    g.advance(12.0)  # the climb rate's lag: tau_climb_s 1.9 s (fitted to the real ArduPlane)
    assert_allclose(float(g.swarm.vel_enu_mps[0][2]), g.swarm.fw.climb_max_mps, rtol=0.01)
    g.advance(60.0)
    assert_allclose(float(g.swarm.pos_enu_m[0][2]), 300.0, atol=0.5)


def test_arduplane_takeoff_mode_climbs_to_tkoff_alt_then_loiters() -> None:
    g = Gcs(VehicleSpec(PLANE, 1))
    g.advance(3.0)
    assert (
        g.cmd(Cmd.NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 30) == Result.FAILED
    )  # NAV_TAKEOFF: quadplanes only
    assert g.set_mode(13) == Result.ACCEPTED
    assert g.arm() == Result.ACCEPTED
    g.advance(40.0)
    alt = float(g.sitl.autopilots[0].params["TKOFF_ALT"])
    assert_allclose(float(g.swarm.pos_enu_m[0][2]), alt, atol=1.0)
    g.advance(60.0)  # now circling: bounded distance from the loiter centre
    radius = float(g.sitl.autopilots[0].params["WP_LOITER_RAD"])
    centre = np.array([0.0, float(g.sitl.autopilots[0].params["TKOFF_DIST"])])
    d = np.linalg.norm(g.swarm.pos_enu_m[0][:2] - centre)
    assert 0.7 * radius < d < 1.5 * radius


def test_arduplane_rtl_returns_home_and_circles() -> None:
    g = Gcs(flying(PLANE, pos=(1500.0, 800.0, 60.0)))
    assert g.cmd(Cmd.NAV_RETURN_TO_LAUNCH) == Result.ACCEPTED
    g.advance(150.0)
    ap = g.sitl.autopilots[0]
    d = np.linalg.norm(g.swarm.pos_enu_m[0][:2] - np.array(ap.home_enu_m[:2]))
    assert d < 1.5 * ap.params["WP_LOITER_RAD"]
    assert_allclose(float(g.swarm.pos_enu_m[0][2]), ap.params["RTL_ALTITUDE"], atol=1.0)
    assert g.cmd(Cmd.NAV_LAND) == Result.UNSUPPORTED  # ArduPlane has no NAV_LAND outside missions


# ---------------------------------------------------------------------- ArduCopter GUIDED
def test_arducopter_takeoff_velocity_and_the_3s_guided_timeout() -> None:
    g = Gcs(VehicleSpec(COPTER, 1))
    g.advance(COPTER.boot_s + 2.5)
    assert g.cmd(Cmd.NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == Result.FAILED  # not armed
    assert g.set_mode(4) == Result.ACCEPTED
    assert g.arm() == Result.ACCEPTED
    assert g.cmd(Cmd.NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == Result.ACCEPTED
    g.advance(15.0)
    assert_allclose(float(g.swarm.pos_enu_m[0][2]), 10.0, atol=0.3)
    mask = 0b110111000111  # velocity only
    for _ in range(50):  # 5 s of 10 Hz velocity setpoints: 3 m/s north
        g.send(
            mav.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, 1, mask, 0, 0, 0, 3.0, 0, 0, 0, 0, 0, 0, 0
            )
        )
        g.advance(0.1)
    assert_allclose(g.swarm.vel_enu_mps[0], [0.0, 3.0, 0.0], atol=0.05)
    g.advance(2.8)  # still inside GUID_TIMEOUT = 3 s
    assert_allclose(g.swarm.vel_enu_mps[0][1], 3.0, atol=0.05)
    g.advance(3.0 / g.swarm.mc.accel_max_mps2 + 2.0)  # timeout, then braking at the limit
    assert_allclose(g.swarm.vel_enu_mps[0], [0.0, 0.0, 0.0], atol=0.1)


def test_arducopter_streams_only_heartbeat_until_asked() -> None:
    g = Gcs(VehicleSpec(COPTER, 1))
    g.advance(5.0)
    # and HOME_POSITION once, when home is set (GCS::send_home_position to every link)
    assert set(g.msgs) <= {"HEARTBEAT", "STATUSTEXT", "HOME_POSITION"}
    g.send(mav.MAVLink_request_data_stream_message(1, 1, 6, 4, 1))  # POSITION at 4 Hz
    g.advance(5.0)
    t = [m.time_boot_ms for m in g.msgs["GLOBAL_POSITION_INT"]]
    assert_allclose(np.diff(t).mean(), 250.0, atol=10.0)
    assert g.sitl.autopilots[0].params["MAV1_POSITION"] == 4


def test_arducopter_rtl_lands_home_and_disarms() -> None:
    g = Gcs(flying(COPTER, pos=(60.0, -40.0, 20.0)))
    g.sitl.autopilots[0].home_enu_m = (0.0, 0.0, 0.0)  # as if set at the origin before the flight
    assert g.set_mode(6) == Result.ACCEPTED
    g.advance(90.0)
    assert bool(g.swarm.on_ground[0])
    assert (
        np.linalg.norm(g.swarm.pos_enu_m[0][:2] - np.array(g.sitl.autopilots[0].home_enu_m[:2]))
        < 2.5
    )
    assert not g.sitl.autopilots[0].armed


# ---------------------------------------------------------------------- PX4 OFFBOARD
def _sp_vel(g: Gcs, vn: float, ve: float = 0.0, vd: float = 0.0) -> None:
    g.send(
        mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, 0b110111000111, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0
        )
    )


def test_px4_offboard_needs_a_recent_setpoint_and_falls_back_after_com_of_loss_t() -> None:
    g = Gcs(flying(PX4_MC))
    g.advance(1.0)
    assert g.set_mode(6) == Result.ACCEPTED  # measured on v1.16: ACCEPTED, but no change
    g.advance(0.5)
    assert g.heartbeat().custom_mode == px4_mode(4, 3)
    _sp_vel(g, 2.0)
    assert g.set_mode(6) == Result.ACCEPTED
    for _ in range(40):
        _sp_vel(g, 2.0)
        g.advance(0.05)
    assert g.heartbeat().custom_mode == px4_mode(6)
    # 2 s in: PX4's velocity loop holds ~75-85 % of the command (real SITL, px4_response.py)
    assert 0.7 * 2.0 < g.swarm.vel_enu_mps[0][1] < 0.9 * 2.0
    loss_t = g.sitl.autopilots[0].params["COM_OF_LOSS_T"]
    g.advance(loss_t - 0.15)
    assert g.sitl.autopilots[0].mode.name == "OFFBOARD"
    g.advance(0.3)
    assert g.sitl.autopilots[0].mode.name == "POSCTL"  # COM_OBL_RC_ACT 0: position mode
    _sp_vel(g, 2.0)
    g.advance(0.2)
    assert g.sitl.autopilots[0].mode.name == "OFFBOARD"  # the fallback clears (measured)


def test_px4_offboard_loss_action_parameter() -> None:
    g = Gcs(flying(PX4_MC))
    g.send(mav.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", encode_bytewise(5, 6), 6))
    assert g.msgs["PARAM_VALUE"][-1].param_value == encode_bytewise(5, 6)
    _sp_vel(g, 1.0)
    g.set_mode(6)
    g.advance(2.0)
    assert g.sitl.autopilots[0].mode.name == "AUTO_LOITER"


def _carrots_east(g: Gcs, mask: int, steps: int) -> None:
    """Position + velocity carrots 50 m ahead along east through north 300 m, every 0.05 s."""
    for _ in range(steps):
        x = float(g.swarm.pos_enu_m[0][0])
        g.send(
            mav.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, 1, mask, 300.0, x + 50.0, -100.0, 0, 18.0, 0, 0, 0, 0, 0, 0
            )
        )
        g.advance(0.05)


def test_px4_fixed_wing_follows_carrots_at_trim_and_ignores_velocity_only() -> None:
    g = Gcs(flying(PX4_FW, vel=(0.0, 15.0, 0.0)))
    ap = g.sitl.autopilots[0]
    for _ in range(40):  # velocity-only: east at 18 m/s, not followed
        _sp_vel(g, 0.0, 18.0)
        g.advance(0.05)
    g.set_mode(6)
    _sp_vel(g, 0.0, 18.0)
    g.advance(2.0)
    entry_course = course_deg(g.swarm.vel_enu_mps[0])
    for _ in range(200):
        _sp_vel(g, 0.0, 18.0)
        g.advance(0.05)
    assert ap.mode.name == "OFFBOARD"
    assert_allclose(course_deg(g.swarm.vel_enu_mps[0]), entry_course, atol=1.0)  # straight on
    assert abs(entry_course - 90.0) > 20.0
    # position + velocity carrots along east through (0, 300): flies the line at trim
    mask = 0b110111000000
    _carrots_east(g, mask, 800)
    assert_allclose(course_deg(g.swarm.vel_enu_mps[0]), 90.0, atol=2.0)
    assert_allclose(float(g.swarm.pos_enu_m[0][1]), 300.0, atol=3.0)
    # at the speed the real SIH airframe reaches for the trim (sitl/firmware/px4_response.py)
    flown = fw_flown_airspeed(ap.params["FW_AIRSPD_TRIM"])
    assert flown < ap.params["FW_AIRSPD_TRIM"]
    assert_allclose(float(g.swarm.airspeed_mps[0]), flown, atol=0.1)
    assert (
        g.cmd(Cmd.DO_CHANGE_SPEED, 0, 18.0, -1) == Result.ACCEPTED
    )  # accepted, and ignored in OFFBOARD
    g.send(mav.MAVLink_param_set_message(1, 1, b"FW_AIRSPD_TRIM", 18.0, 9))
    _carrots_east(g, mask, 300)
    # TECS filters the speed (tau 4 s, as the real one): 15 s get within 0.2 m/s
    assert_allclose(float(g.swarm.airspeed_mps[0]), fw_flown_airspeed(18.0), atol=0.2)


def test_px4_fixed_wing_engages_offboard_on_an_attitude_stream_and_flies_level() -> None:
    """The executor's switch into OFFBOARD (onboard.autopilot.adapters): a wings-level attitude
    stream
    is an offboard stream (offboardCheck), flown straight and level; the carrots after it."""
    g = Gcs(flying(PX4_FW, vel=(0.0, 15.0, 0.0)))
    ap = g.sitl.autopilots[0]

    def level() -> None:  # wings level, yaw east, thrust 0.7; body rates ignored
        c, s = math.cos(math.radians(45.0)), math.sin(math.radians(45.0))
        g.send(mav.MAVLink_set_attitude_target_message(0, 1, 1, 0b111, [c, 0, 0, s], 0, 0, 0, 0.7))

    g.send(mav.MAVLink_set_attitude_target_message(0, 1, 1, 0b10000111, [1, 0, 0, 0], 0, 0, 0, 0))
    assert g.set_mode(6) == Result.ACCEPTED  # attitude ignored: no stream, no OFFBOARD
    g.advance(0.5)
    assert ap.mode.name != "OFFBOARD"
    for _ in range(20):
        level()
        g.advance(0.05)
    assert g.set_mode(6) == Result.ACCEPTED
    course = course_deg(g.swarm.vel_enu_mps[0])
    for _ in range(60):
        level()
        g.advance(0.05)
    assert ap.mode.name == "OFFBOARD"
    assert_allclose(course_deg(g.swarm.vel_enu_mps[0]), course, atol=3.0)  # rolled out, on
    alt = float(g.swarm.pos_enu_m[0][2])
    for _ in range(40):
        level()
        g.advance(0.05)
    assert_allclose(float(g.swarm.pos_enu_m[0][2]), alt, atol=0.5)  # and level
    mask = 0b110111000000  # then position + velocity carrots east through (0, 300)
    for _ in range(600):
        x = float(g.swarm.pos_enu_m[0][0])
        g.send(
            mav.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, 1, mask, 300.0, x + 50.0, -100.0, 0, 18.0, 0, 0, 0, 0, 0, 0
            )
        )
        g.advance(0.05)
    assert ap.mode.name == "OFFBOARD"
    assert_allclose(course_deg(g.swarm.vel_enu_mps[0]), 90.0, atol=2.0)


def test_px4_takeoff_climbs_to_mis_takeoff_alt_then_holds() -> None:
    g = Gcs(VehicleSpec(PX4_MC, 1))
    g.advance(6.0)
    assert (
        g.cmd(Cmd.NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan) == Result.ACCEPTED
    )
    assert g.arm() == Result.ACCEPTED
    g.advance(15.0)
    assert g.sitl.autopilots[0].mode.name == "AUTO_LOITER"
    assert_allclose(float(g.swarm.pos_enu_m[0][2]), 2.5, atol=0.2)


# ---------------------------------------------------------------------- params and streams
def test_param_protocol_and_range_refusal() -> None:
    g = Gcs(VehicleSpec(PLANE, 1))
    g.send(mav.MAVLink_param_request_list_message(1, 1))
    values = g.msgs["PARAM_VALUE"]
    assert len(values) == len(PLANE.params) == values[0].param_count
    assert sorted(v.param_index for v in values) == list(range(len(PLANE.params)))
    g.msgs.clear()
    g.send(mav.MAVLink_param_set_message(1, 1, b"AIRSPEED_MIN", 1000.0, 4))
    assert g.msgs["PARAM_VALUE"][-1].param_value == 10.0  # refused: the echo keeps 10
    g.send(mav.MAVLink_param_set_message(1, 1, b"AIRSPEED_MIN", math.nan, 4))
    g.send(mav.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, 9))
    g.send(mav.MAVLink_param_request_read_message(1, 1, b"", 3))
    assert [v.param_id for v in g.msgs["PARAM_VALUE"]] == ["AIRSPEED_MIN", PLANE.params[3].name]
    g.send(mav.MAVLink_param_set_message(1, 1, b"AIRSPEED_CRUISE", 18.0, 9))
    assert g.msgs["PARAM_VALUE"][-1].param_value == 18.0


def test_px4_params_are_bytewise_encoded() -> None:
    g = Gcs(VehicleSpec(PX4_MC, 7))
    g.send(mav.MAVLink_param_request_read_message(7, 1, b"MAV_SYS_ID", -1), 0)
    v = g.msgs["PARAM_VALUE"][-1]
    assert v.param_type == 6 and v.param_value == encode_bytewise(7, 6)


@pytest.mark.parametrize(("flavour", "bad"), [(PLANE, Result.DENIED), (PX4_MC, Result.FAILED)])
def test_set_message_interval(flavour, bad: Result) -> None:  # type: ignore[no-untyped-def]
    g = Gcs(VehicleSpec(flavour, 1))
    assert g.cmd(Cmd.SET_MESSAGE_INTERVAL, 9999, 100000) == bad
    assert g.cmd(Cmd.SET_MESSAGE_INTERVAL, 33, 200000) == Result.ACCEPTED
    g.msgs.clear()
    g.advance(4.0)
    t = [m.time_boot_ms for m in g.msgs["GLOBAL_POSITION_INT"]]
    assert_allclose(np.diff(t).mean(), 200.0, atol=5.0)
    assert g.cmd(Cmd.GET_MESSAGE_INTERVAL, 33) == Result.ACCEPTED
    assert g.msgs["MESSAGE_INTERVAL"][-1].interval_us == 200000
    assert g.cmd(Cmd.SET_MESSAGE_INTERVAL, 33, -1) == Result.ACCEPTED
    g.msgs.clear()
    g.advance(3.0)
    assert not g.msgs["GLOBAL_POSITION_INT"]


def test_requested_messages() -> None:
    g = Gcs(VehicleSpec(PX4_MC, 1))
    assert g.cmd(Cmd.REQUEST_MESSAGE, 148) == Result.ACCEPTED
    av = g.msgs["AUTOPILOT_VERSION"][-1]
    assert av.capabilities & 16  # PARAM_ENCODE_BYTEWISE
    # before home is known (the end of boot for PX4) the request is taken and not answered
    assert g.cmd(Cmd.REQUEST_MESSAGE, 242) == Result.ACCEPTED
    assert "HOME_POSITION" not in g.msgs
    g.advance(PX4_MC.boot_s)
    assert g.cmd(Cmd.REQUEST_MESSAGE, 242) == Result.ACCEPTED
    home = g.msgs["HOME_POSITION"][-1]
    assert_allclose(
        [home.latitude * 1e-7, home.longitude * 1e-7, home.altitude * 1e-3],
        [HOME.lat_deg, HOME.lon_deg, HOME.alt_m],
        atol=1e-6,
    )
    assert g.cmd(Cmd.REQUEST_MESSAGE, 12345) == Result.FAILED


def test_telemetry_frames_agree_with_the_model() -> None:
    g = Gcs(flying(PLANE, pos=(300.0, -200.0, 120.0), vel=(10.0, 20.0, 0.0)))
    g.advance(1.0)
    m = g.msgs["GLOBAL_POSITION_INT"][-1]
    e, n, u = HOME.to_enu(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)
    assert_allclose([e, n, u], g.swarm.pos_enu_m[0], atol=0.3)  # one tick of travel at most
    v = g.swarm.vel_enu_mps[0]
    assert_allclose([m.vx, m.vy, m.vz], np.rint([v[1] * 100, v[0] * 100, -v[2] * 100]), atol=60)
    hud = g.msgs["VFR_HUD"][-1]
    assert_allclose(hud.heading, (90 - math.degrees(g.swarm.theta_enu_rad[0])) % 360, atol=1.0)


# ---------------------------------------------------------------------- sensing and determinism
def test_adsb_and_obstacle_reports_of_neighbours() -> None:
    exact = SensorConfig(rate_hz=2.0, range_m=500.0)
    specs = [
        flying(PX4_MC, sysid=1, pos=(0.0, 0.0, 50.0), adsb=exact, obstacles=exact),
        flying(PX4_MC, sysid=2, pos=(0.0, 30.0, 50.0)),
        flying(PX4_MC, sysid=3, pos=(40.0, 0.0, 60.0)),
        flying(PX4_MC, sysid=4, pos=(2000.0, 0.0, 50.0)),
    ]
    g = Gcs(*specs)
    g.advance(1.0)
    adsb = {m.ICAO_address & 0xFF: m for m in g.msgs["ADSB_VEHICLE"]}
    assert set(adsb) == {2, 3}  # the far one is out of range; no report of itself
    e, n, u = HOME.to_enu(adsb[3].lat * 1e-7, adsb[3].lon * 1e-7, adsb[3].altitude * 1e-3)
    assert_allclose([e, n, u], [40.0, 0.0, 60.0], atol=0.05)
    obs = {m.obstacle_id: (m.x, m.y, m.z) for m in g.msgs["OBSTACLE_DISTANCE_3D"]}
    assert_allclose(obs[2], [30.0, 0.0, 0.0], atol=0.05)  # yaw north: 30 m ahead
    assert_allclose(obs[3], [0.0, 40.0, -10.0], atol=0.05)  # 40 m right, 10 m up (FRD)
    assert all(m.frame == 12 for m in g.msgs["OBSTACLE_DISTANCE_3D"])


def test_lockstep_runs_repeat_bit_for_bit() -> None:
    def run() -> list[bytes]:
        noisy = SensorConfig(rate_hz=5.0, noise_m=2.0, dropout_p=0.3, range_m=1000.0)
        g = Gcs(
            flying(PLANE, adsb=noisy, obstacles=noisy),
            flying(PLANE, sysid=2, pos=(100.0, 0.0, 100.0)),
            seed=11,
        )
        g.set_mode(15)
        g.cmd_int(Cmd.GUIDED_CHANGE_HEADING, 0, 120.0, 3.0)
        g.advance(30.0)
        return g.raw

    assert run() == run()


def test_px4_global_position_setpoint_is_flown_to() -> None:
    g = Gcs(flying(PX4_MC, pos=(0.0, 0.0, 30.0)))
    lat, lon, _ = HOME.to_geodetic(40.0, 60.0, 0.0)
    mask = 0b110111111000  # position only

    def sp() -> None:
        g.send(
            mav.MAVLink_set_position_target_global_int_message(
                0,
                1,
                1,
                6,
                mask,
                round(float(lat) * 1e7),
                round(float(lon) * 1e7),
                35.0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )

    sp()
    assert g.set_mode(6) == Result.ACCEPTED
    for _ in range(300):
        sp()
        g.advance(0.1)
    assert g.sitl.autopilots[0].mode.name == "OFFBOARD"
    assert_allclose(g.swarm.pos_enu_m[0], [40.0, 60.0, 35.0], atol=0.2)
