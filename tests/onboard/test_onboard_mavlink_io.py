"""onboard.autopilot.mavlink_io: endpoints, decoding, companion manners, garbage, over real UDP."""

from __future__ import annotations

import asyncio
import os
import socket
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from onboard.autopilot.commands import CommandInt, PositionTargetLocalNed
from onboard.autopilot.mavlink_io import MavlinkLink
from onboard.autopilot.telemetry import TelemetryDecoder, TelemetryStore
from onboard.types import AutopilotKind
from protocols.wire.endpoints import EndpointError, parse_endpoint


def test_parse_endpoints() -> None:
    assert parse_endpoint("udpin://0.0.0.0:14550").port == 14550
    assert parse_endpoint("udpin://:14550").host == "0.0.0.0"
    out = parse_endpoint("udpout://127.0.0.1:14551")
    assert (out.kind, out.host, out.port) == ("udpout", "127.0.0.1", 14551)
    ser = parse_endpoint("serial:///dev/ttyAMA0:921600")
    assert (ser.kind, ser.device, ser.baud) == ("serial", "/dev/ttyAMA0", 921600)
    for bad in ("tcp://x:1", "udpin://host", "udpout://:14550", "udpin://h:70000", "x"):
        with pytest.raises(EndpointError):
            parse_endpoint(bad)


def test_missing_serial_device_is_one_clear_error() -> None:
    async def go() -> None:
        async with MavlinkLink(parse_endpoint("serial:///dev/does-not-exist:57600")):
            pass

    with pytest.raises(EndpointError, match="does-not-exist"):
        asyncio.run(go())


def _autopilot(sysid: int = 7, compid: int = 1) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return mav


def _bytes(mav: mavlink.MAVLink, msg: mavlink.MAVLink_message) -> bytes:
    return bytes(msg.pack(mav))


def test_decoder_turns_messages_into_typed_telemetry() -> None:
    store = TelemetryStore()
    now = [100.0]
    dec = TelemetryDecoder(store, lambda: now[0])
    ap = _autopilot()
    parser = mavlink.MAVLink(None)

    def feed(msg: mavlink.MAVLink_message) -> None:
        for m in parser.parse_buffer(_bytes(ap, msg)) or []:
            dec.handle(m)

    feed(
        ap.global_position_int_encode(
            0, 404237000, -869212000, 230_000, 30_000, 100, 1000, -50, 9000
        )
    )
    assert store.telemetry is None  # nothing counts before the autopilot's HEARTBEAT
    armed = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    feed(
        ap.heartbeat_encode(
            mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, armed, 15, 4
        )
    )
    assert store.target == (7, 1) and store.kind is AutopilotKind.ARDUPLANE
    assert store.status is not None and store.status.mode == "GUIDED" and store.status.armed
    feed(ap.vfr_hud_encode(13.5, 10.0, 90, 50, 230.0, 0.5))
    feed(
        ap.global_position_int_encode(
            0, 404237000, -869212000, 230_000, 30_000, 100, 1000, -50, 9000
        )
    )
    t = store.telemetry
    assert t is not None
    assert (t.lat_deg, t.lon_deg, t.alt_m) == pytest.approx((40.4237, -86.9212, 230.0))
    assert t.vel_ned_mps == pytest.approx((1.0, 10.0, -0.5)) and t.airspeed_mps == 13.5
    feed(ap.command_ack_encode(43000, 4))
    adsb_flags = (
        mavlink.ADSB_FLAGS_VALID_COORDS
        | mavlink.ADSB_FLAGS_VALID_ALTITUDE
        | mavlink.ADSB_FLAGS_VALID_HEADING
        | mavlink.ADSB_FLAGS_VALID_VELOCITY
    )
    feed(
        ap.adsb_vehicle_encode(
            0xABCDEF, 404238000, -869212000, 0, 231_000, 9000, 1000, 0, b"X", 0, 0, adsb_flags, 0
        )
    )
    feed(ap.attitude_encode(0, 0.0, 0.0, 1.5707963, 0, 0, 0))
    feed(ap.obstacle_distance_3d_encode(0, 0, 12, 3, 5.0, 0.0, 0.0, 0.0, 50.0))
    neighbours, acks = store.drain()
    assert [(a.command, a.result, a.accepted) for a in acks] == [(43000, 4, False)]
    adsb, obstacle = neighbours
    assert adsb.key == "adsb:ABCDEF" and adsb.vel_ned_mps == pytest.approx(
        (0.0, 10.0, 0.0), abs=1e-9
    )
    # 5 m ahead of a vehicle heading east is 5 m east
    assert obstacle.key == "obstacle:3" and obstacle.rel_ned_m == pytest.approx(
        (0.0, 5.0, 0.0), abs=1e-6
    )
    assert store.drain() == ([], [])


def test_other_systems_and_gcs_heartbeats_are_ignored() -> None:
    store = TelemetryStore()
    dec = TelemetryDecoder(store, lambda: 0.0)
    gcs = _autopilot(255, 190)
    parser = mavlink.MAVLink(None)
    msg = gcs.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    for m in parser.parse_buffer(_bytes(gcs, msg)) or []:
        dec.handle(m)
    assert store.target is None and store.status is None


def test_over_udp_companion_manners_commands_and_garbage() -> None:
    """A fake autopilot on a UDP socket: our HEARTBEAT, addressing, decoding, garbage."""
    ap_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap_sock.bind(("127.0.0.1", 0))
    ap_sock.setblocking(False)
    port = ap_sock.getsockname()[1]
    ap = _autopilot(sysid=42, compid=1)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True

    async def go() -> list[mavlink.MAVLink_message]:
        received: list[mavlink.MAVLink_message] = []
        async with MavlinkLink(parse_endpoint(f"udpout://127.0.0.1:{port}")) as link:
            loop = asyncio.get_running_loop()
            link.send_heartbeat()
            data, addr = await asyncio.wait_for(loop.sock_recvfrom(ap_sock, 4096), 5)
            received += parser.parse_buffer(data) or []
            hb = ap.heartbeat_encode(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 4, 4
            )
            ap_sock.sendto(os.urandom(300), addr)  # garbage first: must be survived
            ap_sock.sendto(b"\xfd\x09garbage\xfe\x00", addr)
            ap_sock.sendto(_bytes(ap, hb), addr)
            deadline = time.monotonic() + 5
            while link.store.status is None and time.monotonic() < deadline:
                await asyncio.sleep(0.01)
            assert link.store.status is not None and link.store.status.mode == "GUIDED"
            link.send_command(CommandInt(43000, param2=12.0))
            link.send_command(PositionTargetLocalNed(3079, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3)))
            link.send_heartbeat()
            while len(received) < 4 and time.monotonic() < deadline:
                try:
                    data = await asyncio.wait_for(loop.sock_recv(ap_sock, 4096), 1)
                except TimeoutError:
                    break
                received += parser.parse_buffer(data) or []
        return received

    try:
        msgs = asyncio.run(go())
    finally:
        ap_sock.close()
    hb = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    assert hb and all(m.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER for m in hb)
    assert all(m.get_srcComponent() == mavlink.MAV_COMP_ID_ONBOARD_COMPUTER for m in msgs)
    assert hb[-1].get_srcSystem() == 42  # took the autopilot's sysid once known
    cmd = next(m for m in msgs if m.get_type() == "COMMAND_INT")
    assert (cmd.target_system, cmd.target_component, cmd.command, cmd.param2) == (
        42,
        1,
        43000,
        12.0,
    )
    sp = next(m for m in msgs if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED")
    assert (sp.target_system, sp.type_mask, sp.vx, sp.afz) == (42, 3079, 1.0, pytest.approx(0.3))


def test_duplicated_and_overtaken_positions_are_dropped_a_reboot_is_not() -> None:
    store = TelemetryStore()
    dec = TelemetryDecoder(store, lambda: 0.0)
    ap = _autopilot()
    parser = mavlink.MAVLink(None)

    def feed(msg: mavlink.MAVLink_message) -> None:
        for m in parser.parse_buffer(_bytes(ap, msg)) or []:
            dec.handle(m)

    def position(boot_ms: int, north_mps: float) -> mavlink.MAVLink_message:
        return ap.global_position_int_encode(
            boot_ms, 404237000, -869212000, 230_000, 30_000, int(north_mps * 100), 0, 0, 0
        )

    feed(ap.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                             mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 4))  # fmt: skip
    feed(position(10_000, 1.0))
    feed(position(10_050, 2.0))
    feed(position(10_000, 1.0))  # overtaken by the 10 050 ms sample: dropped
    feed(position(10_050, 2.0))  # a duplicate: dropped
    assert store.telemetry is not None and store.telemetry.vel_ned_mps[0] == 2.0
    assert (store.position_count, store.stale_positions) == (2, 2)
    feed(position(100, 3.0))  # 10 s back: the autopilot rebooted, a new sample
    assert store.telemetry.vel_ned_mps[0] == 3.0 and store.position_count == 3
    for _ in range(2):  # an autopilot that never fills time_boot_ms is not ordered
        feed(position(0, 4.0))
    assert store.position_count == 5


def test_positions_queued_while_the_loop_was_busy_are_taken_in_at_once() -> None:
    """asyncio's datagram transport reads one datagram per loop iteration; a loop busy
    stepping many executors then fell behind a 20 Hz stream and timer steps found the
    telemetry stale with positions waiting in the socket (issue 18). Forty positions sent
    while the loop is blocked are all in the store after the first datagram is handled."""
    ap = _autopilot()
    ap_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap_sock.bind(("127.0.0.1", 0))

    port = ap_sock.getsockname()[1]

    async def go() -> tuple[int, int]:
        async with MavlinkLink(parse_endpoint(f"udpout://127.0.0.1:{port}")) as link:
            link.send_heartbeat()
            _, addr = ap_sock.recvfrom(4096)  # where the link sends from
            hb = ap.heartbeat_encode(mavlink.MAV_TYPE_FIXED_WING,
                                     mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 15, 4)  # fmt: skip
            ap_sock.sendto(_bytes(ap, hb), addr)
            for k in range(40):  # the loop is not running: all of them queue in the socket
                pos = ap.global_position_int_encode(
                    1_000 + 50 * k, 404237000, -869212000, 230_000, 30_000, 1000, 0, 0, 0
                )
                ap_sock.sendto(_bytes(ap, pos), addr)
            deadline = time.monotonic() + 5
            while link.store.position_count == 0 and time.monotonic() < deadline:
                await asyncio.sleep(0)  # one loop iteration at a time
            first = link.store.position_count
            return first, link.store.position_count

    try:
        first, _ = asyncio.run(go())
    finally:
        ap_sock.close()
    assert first == 40
