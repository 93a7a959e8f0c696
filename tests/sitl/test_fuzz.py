"""10^4 random and mutated frames at a running vehicle; afterwards it still talks MAVLink.

The frames: random bytes; well-formed messages the SITL decodes, with random, NaN, infinite
or absurd fields and random targets; and mutations of well-formed frames (bit flips,
truncation, a wrong CRC, an unknown message id, a wrong length).
"""

from __future__ import annotations

import logging
import os
import socket
import time

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from protocols.wire.mavlink_ids import Cmd, Result
from sitl.config import SitlConfig, VehicleSpec
from sitl.firmware.autopilot import AutopilotConfig
from sitl.firmware.flavours import FLAVOURS
from sitl.mavlink_io import Geodesy
from sitl.serve_io import BackgroundSitl
from sitl.udp_io import free_udp_port_base

# `make fuzz` (SKYLANE_FUZZ=long) sends 10^5 frames; the normal test run 10^4.
LONG = os.environ.get("SKYLANE_FUZZ") == "long"
N_FRAMES = 100_000 if LONG else 10_000
pytestmark = pytest.mark.timeout(1200 if LONG else 120)
WILD = [0.0, 1.0, -1.0, np.nan, np.inf, -np.inf, 1e30, -1e30, 21196.0, 360.0, 400.0, 1e6]


def _f(rng: np.random.Generator) -> float:
    return float(WILD[rng.integers(len(WILD))]) if rng.random() < 0.5 else float(rng.normal(0, 1e3))


def _i(rng: np.random.Generator, bits: int, signed: bool = False) -> int:
    lo, hi = (-(2 ** (bits - 1)), 2 ** (bits - 1)) if signed else (0, 2**bits)
    return int(rng.integers(lo, hi))


def well_formed(rng: np.random.Generator, flavour: str) -> object:
    target = int(rng.choice([0, 1, 1, 1, 2, 255]))
    kind = int(rng.integers(9))
    commands = [int(c) for c in Cmd] + [int(rng.integers(0, 65536))]
    cmd = commands[int(rng.integers(len(commands)))]
    if kind == 0:
        return mav.MAVLink_command_long_message(
            target, int(rng.integers(3)), cmd, 0, *[_f(rng) for _ in range(7)]
        )
    if kind == 1:
        return mav.MAVLink_command_int_message(
            target,
            1,
            int(rng.integers(0, 22)),
            cmd,
            0,
            0,
            *[_f(rng) for _ in range(4)],
            _i(rng, 32, True),
            _i(rng, 32, True),
            _f(rng),
        )
    if kind == 2:
        return mav.MAVLink_set_mode_message(target, _i(rng, 8), _i(rng, 32))
    if kind == 3:
        return mav.MAVLink_set_position_target_local_ned_message(
            0, target, 1, int(rng.integers(0, 22)), _i(rng, 16), *[_f(rng) for _ in range(11)]
        )
    if kind == 4:
        return mav.MAVLink_set_position_target_global_int_message(
            0,
            target,
            1,
            int(rng.integers(0, 22)),
            _i(rng, 16),
            _i(rng, 32, True),
            _i(rng, 32, True),
            *[_f(rng) for _ in range(9)],
        )
    if kind == 5:
        names = [p.name for p in FLAVOURS[flavour].params] + ["X" * 16, ""]
        name = names[int(rng.integers(len(names)))].encode()
        return mav.MAVLink_param_set_message(target, 1, name, _f(rng), int(rng.integers(0, 12)))
    if kind == 6:
        return mav.MAVLink_param_request_read_message(
            target, 1, b"MAV_SYSID", int(rng.integers(-2, 100))
        )
    if kind == 7:
        return mav.MAVLink_request_data_stream_message(
            target, 1, _i(rng, 8), _i(rng, 16), _i(rng, 8)
        )
    return mav.MAVLink_mission_request_list_message(target, 1, _i(rng, 8))


def mutate(frame: bytes, rng: np.random.Generator) -> bytes:
    b = bytearray(frame)
    how = int(rng.integers(5))
    if how == 0:  # bit flips
        for _ in range(int(rng.integers(1, 4))):
            k = int(rng.integers(len(b)))
            b[k] ^= 1 << int(rng.integers(8))
    elif how == 1:  # truncated
        b = b[: int(rng.integers(1, len(b)))]
    elif how == 2:  # wrong CRC
        b[-1] ^= 0xFF
    elif how == 3 and len(b) > 9:  # an unknown message id
        b[7:10] = bytes([0xEE, 0xEE, 0x0E])
    else:  # a lying length byte
        b[1] = int(rng.integers(256))
    return bytes(b)


@pytest.mark.parametrize("flavour", sorted(FLAVOURS))
def test_ten_thousand_bad_frames_do_not_stop_the_vehicle(
    flavour: str, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.ERROR, logger="sitl")
    rng = np.random.default_rng(2024)
    gcs = mav.MAVLink(None, 254, 190)  # the fuzzer's ACKs go to 254, the check's to 255
    datagrams = []
    for k in range(N_FRAMES):
        mode = k % 3
        if mode == 0:
            datagrams.append(rng.bytes(int(rng.integers(1, 300))))
        else:
            frame = well_formed(rng, flavour).pack(gcs)  # type: ignore[attr-defined]
            datagrams.append(frame if mode == 1 else mutate(frame, rng))

    port = free_udp_port_base(1)
    client = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    f = FLAVOURS[flavour]  # flying, so that setpoints and guidance are exercised too
    spec = VehicleSpec(
        f,
        1,
        pos_enu_m=(0.0, 0.0, 100.0),
        vel_enu_mps=(0.0, 18.0 if f.fixed_wing else 0.0, 0.0),
        on_ground=False,
    )
    config = SitlConfig(
        Geodesy(40.4144, -86.9290, 180.0), (spec,), autopilot=AutopilotConfig(prearm_delay_s=0.0)
    )
    try:
        with BackgroundSitl(config, f"udpout://127.0.0.1:{port}", 5.0) as server:
            assert client.wait_heartbeat(timeout=10) is not None
            sitl_addr = next(
                iter(client.clients)
            )  # the vehicle answers on the socket it sends from
            core = server.sitl
            deadline = time.monotonic() + 60.0
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for k, d in enumerate(datagrams):
                    s.sendto(d, sitl_addr)
                    while k - core.datagrams_in > 200:  # pace: let the vehicle keep up
                        assert time.monotonic() < deadline, "the vehicle stopped reading"
                        client.recv_match(blocking=True, timeout=0.005)
            link = core.links[0]
            heartbeats = 0
            while heartbeats < 3:  # fresh heartbeats after the storm
                assert time.monotonic() < deadline, "no heartbeats after the fuzz"
                m = client.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
                heartbeats += m is not None and m.get_srcSystem() == 1
            ack = None
            while ack is None:  # and it still answers a command
                assert time.monotonic() < deadline, "no COMMAND_ACK after the fuzz"
                client.mav.command_long_send(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)
                ack = client.recv_match(
                    type="COMMAND_ACK",
                    condition="COMMAND_ACK.command==512 and COMMAND_ACK.target_system==255",
                    blocking=True,
                    timeout=1.0,
                )
            assert ack.result == Result.ACCEPTED
            assert core.datagrams_in >= 0.95 * N_FRAMES  # (UDP may drop a few)
            assert link.bad_frames > N_FRAMES / 3  # the garbage was seen and dropped
            assert core.telemetry_errors == 0
    finally:
        client.close()
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert errors == [], [r.getMessage() for r in errors[:5]]
