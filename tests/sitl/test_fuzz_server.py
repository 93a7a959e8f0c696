"""Hypothesis fuzzing of the SITL server: structured client requests and bytes, between ticks.

:meth:`sitl.core.Sitl.receive` (the core the UDP server calls per datagram) gets, for each
flavour, COMMAND_LONG / COMMAND_INT for every command the autopilots handle and random ones,
setpoints with random type masks and frames, SET_ATTITUDE_TARGET, SET_MODE, PARAM_*,
MISSION_*, REQUEST_DATA_STREAM, MESSAGE_INTERVAL, all fields over their C ranges (NaN,
infinities, huge), from any sender, MAVLink 1 and 2, plus broken frames and random bytes,
interleaved with :meth:`Sitl.tick`. Properties: nothing raises and nothing is logged as an
error; the physics stays finite; armed is a bool and the mode one of the flavour's; the
vehicle keeps sending HEARTBEATs and still answers a PARAM_REQUEST_READ and a
SET_MESSAGE_INTERVAL. One more test floods the real UDP server (BackgroundSitl) with
hypothesis bytes and then talks to it with pymavlink. ``SKYLANE_FUZZ=long`` feeds >= 5 x 10^4
frames here (the executor's fuzz, tests/onboard/test_fuzz_mavlink.py, the other half).
"""

from __future__ import annotations

import dataclasses
import logging
import socket
import time
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from mavlink_fuzz_kit import (
    FRAMES,
    LONG,
    WILD_FLOATS,
    fuzz_settings,
    garbage,
    mav,
    message,
    pack,
)
from pymavlink import mavutil

from protocols.wire.mavlink_ids import Cmd, Msg, Result
from sitl.config import SitlConfig, VehicleSpec
from sitl.core import Sitl
from sitl.firmware.autopilot import AutopilotConfig
from sitl.firmware.flavours import FLAVOURS
from sitl.mavlink_io import Geodesy
from sitl.serve_io import BackgroundSitl
from sitl.udp_io import free_udp_port_base

SHARE = 50_000
EXAMPLES = 500 if LONG else 8
EVENTS = 40  # per example: 20..40
pytestmark = pytest.mark.timeout(3600 if LONG else 120)
HOME = Geodesy(40.4144, -86.9290, 180.0)
HOME_LAT, HOME_LON = round(HOME.lat_deg * 1e7), round(HOME.lon_deg * 1e7)

# ------------------------------------------------------------------ strategies
TARGET_SYS = st.sampled_from([1, 1, 1, 0, 2, 255])
TARGET_COMP = st.sampled_from([1, 1, 0, 190])
SENDERS = st.sampled_from([(255, 190), (255, 190), (1, 191), (7, 1), (0, 0)])
COMMANDS = st.one_of(st.sampled_from([int(c) for c in Cmd]), st.integers(0, 2**16 - 1))
PARAMS = st.one_of(
    WILD_FLOATS,
    st.sampled_from([0.0, 1.0, -1.0, 2.0, 4.0, 5.0, 6.0, 10.0, 15.0, 21196.0, 1e6, 33.0, 30.0]),
    st.floats(-1e4, 1e4, width=32),
)
NEAR_LAT = st.integers(HOME_LAT - 100_000, HOME_LAT + 100_000)
NEAR_LON = st.integers(HOME_LON - 100_000, HOME_LON + 100_000)
INT32 = st.integers(-(2**31), 2**31 - 1)
FRAME_IDS = st.one_of(st.sampled_from([0, 1, 3, 5, 6, 7, 8, 9, 10, 11, 12]), st.integers(0, 255))
TYPE_MASKS = st.one_of(
    st.sampled_from([3079, 3520, 3527, 0, 511, 2559, 4095]), st.integers(0, 2**16 - 1)
)


def _requests(flavour: str) -> st.SearchStrategy[Any]:
    f = FLAVOURS[flavour]
    names = st.one_of(st.sampled_from([p.name.encode() for p in f.params]), st.binary(max_size=16))
    modes = st.one_of(st.sampled_from([m.number for m in f.modes]), st.integers(0, 2**32 - 1))
    command = {"command": COMMANDS, "target_system": TARGET_SYS, "target_component": TARGET_COMP}
    long_params = {f"param{k}": PARAMS for k in range(1, 8)}
    int_params = {f"param{k}": PARAMS for k in range(1, 5)}
    targets = {"target_system": TARGET_SYS, "target_component": TARGET_COMP}
    setpoint = {**targets, "type_mask": TYPE_MASKS, "coordinate_frame": FRAME_IDS}
    return st.one_of(
        message(mav.MAVLink_command_long_message, **command, **long_params),
        message(mav.MAVLink_command_long_message),
        message(mav.MAVLink_command_int_message, **command, **int_params, frame=FRAME_IDS,
                x=st.one_of(NEAR_LAT, INT32), y=st.one_of(NEAR_LON, INT32), z=PARAMS),
        message(mav.MAVLink_command_int_message),
        message(mav.MAVLink_set_position_target_local_ned_message, **setpoint),
        message(mav.MAVLink_set_position_target_global_int_message, **setpoint,
                lat_int=st.one_of(NEAR_LAT, INT32), lon_int=st.one_of(NEAR_LON, INT32)),
        message(mav.MAVLink_set_attitude_target_message, **targets),
        message(mav.MAVLink_set_mode_message, target_system=TARGET_SYS, custom_mode=modes,
                base_mode=st.one_of(st.just(1), st.integers(0, 255))),
        message(mav.MAVLink_param_set_message, **targets, param_id=names,
                param_value=PARAMS),
        message(mav.MAVLink_param_request_read_message, **targets, param_id=names),
        message(mav.MAVLink_param_request_list_message, **targets),
        message(mav.MAVLink_mission_request_list_message, **targets),
        message(mav.MAVLink_mission_count_message, **targets),
        message(mav.MAVLink_mission_item_int_message, **targets),
        message(mav.MAVLink_mission_request_int_message, **targets),
        message(mav.MAVLink_mission_clear_all_message, **targets),
        message(mav.MAVLink_mission_set_current_message, **targets),
        message(mav.MAVLink_request_data_stream_message, **targets),
        message(mav.MAVLink_message_interval_message),
        message(mav.MAVLink_heartbeat_message),
    )  # fmt: skip


def _frames(flavour: str) -> st.SearchStrategy[bytes]:
    return st.builds(lambda m, who, v1: pack(m, *who, v1=v1), _requests(flavour), SENDERS,
                     st.booleans())  # fmt: skip


FRAME_STRATEGIES = {name: _frames(name) for name in FLAVOURS}


def _script(flavour: str, step: str) -> list[bytes]:
    """Valid requests that take the vehicle where the fuzz reaches deeper code: armed, taking
    off, in the mode an external controller flies (PX4: after a setpoint stream starts)."""
    f = FLAVOURS[flavour]
    long = mav.MAVLink_command_long_message
    if step == "arm":
        return [pack(long(1, 1, Cmd.COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0))]
    if step == "takeoff":
        return [pack(long(1, 1, Cmd.NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 30))]
    if f.family != "px4":
        return [
            pack(long(1, 1, Cmd.DO_SET_MODE, 0, 1, f.mode(f.guided_mode).number, 0, 0, 0, 0, 0))
        ]
    setpoint = mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, 3527, 0, 0, 0, 5.0, 0, 0, 0, 0, 0, 0, 0
    )
    return [pack(setpoint), pack(long(1, 1, Cmd.DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0))]


def _events(flavour: str) -> st.SearchStrategy[list[tuple[str, Any]]]:
    frames = FRAME_STRATEGIES[flavour]
    event = st.one_of(
        st.tuples(st.just("script"), st.sampled_from(["arm", "takeoff", "engage"])),
        st.tuples(st.just("frame"), frames),
        st.tuples(st.just("frame"), frames),
        st.tuples(st.just("bytes"), garbage(frames)),
        st.tuples(st.just("tick"), st.integers(1, 10)),
    )
    return st.lists(event, min_size=EVENTS // 2, max_size=EVENTS)


# ------------------------------------------------------------------ the core, no sockets
def _sitl(flavour: str, flying: bool) -> tuple[Sitl, list[bytes]]:
    f = FLAVOURS[flavour]
    spec = VehicleSpec(
        f, 1, pos_enu_m=(0.0, 0.0, 100.0 if flying else 0.0),
        vel_enu_mps=(0.0, 18.0 if f.fixed_wing and flying else 0.0, 0.0), on_ground=not flying,
    )  # fmt: skip
    config = SitlConfig(HOME, (spec,), autopilot=AutopilotConfig(prearm_delay_s=0.0))
    out: list[bytes] = []
    return Sitl(config, sink=lambda i, data: out.append(data)), out


def check_physics(sitl: Sitl) -> None:
    s = sitl.swarm
    for name, arr in (("kin", s._kin), ("vel", s._vel), ("acc", s._acc), ("bank", s._bank)):
        assert np.all(np.isfinite(arr)), (name, arr)
    for cmds in (s.fw_cmd, s.mc_cmd):
        for fld in dataclasses.fields(cmds):
            value = np.asarray(getattr(cmds, fld.name))
            if value.dtype.kind == "f":  # NaN means "not commanded" only where documented
                assert not np.any(np.isinf(value)), (fld.name, value)
    ap = sitl.autopilots[0]
    assert isinstance(ap.armed, bool)
    assert ap.mode in ap.flavour.modes
    assert sitl.telemetry_errors == 0


def _parse(out: list[bytes]) -> list[Any]:
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    msgs = [m for d in out for m in parser.parse_buffer(d) or []]
    assert [m for m in msgs if m.get_type() == "BAD_DATA"] == []  # its own frames are sound
    out.clear()
    return msgs


def still_talking(sitl: Sitl, out: list[bytes]) -> None:
    """HEARTBEATs keep coming (unless a client turned them off), and it answers requests."""
    interval = sitl.schedule.row(0).interval(Msg.HEARTBEAT)
    _parse(out)
    if interval <= 2.0:
        sitl.run_until(sitl.time_s + interval + 0.1)
        assert any(m.get_type() == "HEARTBEAT" for m in _parse(out)), interval
    ap = sitl.autopilots[0]
    sysid_param = ap.flavour.sysid_param.encode()
    sitl.receive(0, pack(mav.MAVLink_param_request_read_message(1, 1, sysid_param, -1)))
    sitl.receive(0, pack(mav.MAVLink_command_long_message(1, 1, 511, 0, 0, 1e6, 0, 0, 0, 0, 0)))
    msgs = _parse(out)
    assert any(m.get_type() == "PARAM_VALUE" for m in msgs), msgs
    acks = [m for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == 511]
    assert acks and acks[0].result == Result.ACCEPTED
    sitl.run_until(sitl.time_s + 1.1)
    assert any(m.get_type() == "HEARTBEAT" for m in _parse(out))
    check_physics(sitl)


@pytest.mark.parametrize("flavour", sorted(FLAVOURS))
def test_fuzzed_requests_never_break_the_sitl(
    flavour: str, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.ERROR, logger="sitl")

    @fuzz_settings(EXAMPLES)
    @given(_events(flavour), st.booleans())
    def prop(events: list[tuple[str, Any]], flying: bool) -> None:
        caplog.clear()
        sitl, out = _sitl(flavour, flying)
        sitl.run_until(FLAVOURS[flavour].boot_s + 0.1)  # booted: commands are live
        for kind, value in events:
            if kind == "frame":
                sitl.receive(0, value)
                FRAMES["sitl"] += 1
            elif kind == "script":
                for frame in _script(flavour, value):
                    sitl.receive(0, frame)
                    FRAMES["sitl"] += 1
            elif kind == "bytes":
                sitl.receive(0, value[0])
                FRAMES["sitl"] += value[1]
            else:
                for _ in range(value):
                    sitl.tick()
            check_physics(sitl)
        if len(out) > 1000:
            out[:] = out[-100:]
        still_talking(sitl, out)
        errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
        assert errors == []

    prop()


# ------------------------------------------------------------------ the real UDP server
@pytest.mark.timeout(600 if LONG else 60)
def test_a_flooded_udp_server_still_answers_pymavlink() -> None:
    f = FLAVOURS["arducopter"]
    config = SitlConfig(HOME, (VehicleSpec(f, 1),), autopilot=AutopilotConfig(prearm_delay_s=0))
    port = free_udp_port_base(1)
    client = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    datagrams: list[bytes] = []

    @fuzz_settings(2000 if LONG else 150)
    @given(st.one_of(garbage(FRAME_STRATEGIES["arducopter"]), _frames("arducopter").map(
        lambda b: (b, 1))))  # fmt: skip
    def collect(d: tuple[bytes, int]) -> None:
        datagrams.append(d[0])
        FRAMES["sitl"] += d[1]

    collect()
    try:
        with BackgroundSitl(config, f"udpout://127.0.0.1:{port}", 5.0) as server:
            assert client.wait_heartbeat(timeout=10) is not None
            addr = next(iter(client.clients))
            core = server.sitl
            deadline = time.monotonic() + 40.0
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for k, d in enumerate(datagrams):
                    s.sendto(d, addr)
                    while k - core.datagrams_in > 100:  # pace: UDP drops what it cannot queue
                        assert time.monotonic() < deadline, "the server stopped reading"
                        client.recv_match(blocking=True, timeout=0.005)
            value = None
            while value is None:  # a PARAM_REQUEST_READ is still answered
                assert time.monotonic() < deadline, "no PARAM_VALUE after the flood"
                client.mav.param_request_read_send(1, 1, b"MAV_SYSID", -1)
                value = client.recv_match(
                    type="PARAM_VALUE",
                    condition='PARAM_VALUE.param_id=="MAV_SYSID"',
                    blocking=True,
                    timeout=0.5,
                )
            assert 1.0 <= value.param_value <= 255.0  # (the flood may have set it)
            hb = client.recv_match(type="HEARTBEAT", blocking=True, timeout=5.0)
            assert hb is not None and hb.get_srcSystem() == 1
            assert core.datagrams_in >= 0.9 * len(datagrams)
    finally:
        client.close()


def test_zz_long_run_fed_its_share_of_frames(capsys: pytest.CaptureFixture[str]) -> None:
    if not LONG:
        pytest.skip("SKYLANE_FUZZ=long only")
    with capsys.disabled():
        print(f"\nSITL MAVLink fuzz: {FRAMES['sitl']} frames fed")
    assert FRAMES["sitl"] >= SHARE
