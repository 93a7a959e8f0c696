"""A pymavlink client (mavutil, as a ground station would use it) against the SITL over UDP.

The server runs in real time with a speed-up in a background thread; every wait is a poll
with a deadline on a condition, never a sleep.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from protocols.wire.mavlink_ids import Cmd, Msg, Result
from sitl.config import SitlConfig, VehicleSpec
from sitl.firmware.autopilot import AutopilotConfig
from sitl.firmware.flavours import FLAVOURS
from sitl.mavlink_io import Geodesy
from sitl.serve_io import BackgroundSitl
from sitl.udp_io import free_udp_port_base

HOME = Geodesy(40.4144, -86.9290, 180.0)
SPEEDUP = 20.0
pytestmark = pytest.mark.timeout(120)


class Client:
    """mavutil over UDP with deadline-based waits."""

    def __init__(self, url: str, target: int = 1) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        self.mav = self.conn.mav
        self.target = target

    def close(self) -> None:
        self.conn.close()

    def wait(
        self,
        kind: str | list[str],
        cond: Callable[[Any], bool] = lambda m: True,
        timeout_s: float = 10.0,
    ) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.conn.recv_match(type=kind, blocking=True, timeout=0.2)
            if m is not None and cond(m):
                return m
        raise AssertionError(f"no {kind} satisfying the condition within {timeout_s} s")

    def command(self, command: int, *p: float, timeout_s: float = 5.0) -> int:
        params = [*p] + [0.0] * (7 - len(p))
        self.mav.command_long_send(self.target, 1, command, 0, *params)
        return self.wait("COMMAND_ACK", lambda a: a.command == command, timeout_s).result

    def command_int(
        self, command: int, p1: float, p2: float, p3: float = 0.0, frame: int = 0, z: float = 0.0
    ) -> int:
        self.mav.command_int_send(self.target, 1, frame, command, 0, 0, p1, p2, p3, 0, 0, 0, z)
        return self.wait("COMMAND_ACK", lambda a: a.command == command).result

    def interval_s(self, kind: str, count: int = 6) -> float:
        """Mean interval of a message in simulated time (from its time_boot_ms)."""
        self.wait(kind)  # drop whatever was queued before
        t = [self.wait(kind).time_boot_ms for _ in range(count)]
        return float(np.diff(t).mean()) / 1000.0


@pytest.fixture
def plane(tmp_path: Path) -> Iterator[tuple[Client, BackgroundSitl]]:
    port = free_udp_port_base(1)
    client = Client(f"udpin:127.0.0.1:{port}")  # listening before the SITL starts sending
    # 60 s of simulated pre-arm settling (the real firmware takes ~20 s): 3 s of wall time
    # at 20x, time enough to see the refusal on a loaded machine
    config = SitlConfig(
        HOME,
        (VehicleSpec(FLAVOURS["arduplane"], 1),),
        autopilot=AutopilotConfig(prearm_delay_s=60.0),
    )
    with BackgroundSitl(config, f"udpout://127.0.0.1:{port}", SPEEDUP, tlog_dir=tmp_path) as server:
        try:
            yield client, server
        finally:
            client.close()


def test_arduplane_session_takeoff_guided_params_and_streams(
    plane: tuple[Client, BackgroundSitl], tmp_path: Path
) -> None:
    c, server = plane
    hb = c.conn.wait_heartbeat(timeout=10)
    assert hb is not None and (hb.autopilot, hb.type) == (3, 1)
    assert c.conn.target_system == 1
    assert c.command(Cmd.COMPONENT_ARM_DISARM, 1) == Result.FAILED  # still settling
    assert c.command_int(43002, 0, 90.0, 5.0) == Result.FAILED  # not in GUIDED

    # SET_MESSAGE_INTERVAL changes a stream's rate (measured in simulated time)
    assert_allclose(c.interval_s("GLOBAL_POSITION_INT", 3), 1.0, atol=0.03)
    assert c.command(Cmd.SET_MESSAGE_INTERVAL, Msg.GLOBAL_POSITION_INT, 100_000) == Result.ACCEPTED
    assert_allclose(c.interval_s("GLOBAL_POSITION_INT"), 0.1, atol=0.025)
    assert c.command(Cmd.SET_MESSAGE_INTERVAL, Msg.VFR_HUD, 100_000) == Result.ACCEPTED  # VFR_HUD
    assert c.command(Cmd.SET_MESSAGE_INTERVAL, Msg.ATTITUDE, 100_000) == Result.ACCEPTED  # ATTITUDE

    # PARAM protocol: list, read by name, set (and a refused out-of-range set)
    c.mav.param_request_list_send(1, 1)
    first = c.wait("PARAM_VALUE")
    names = {first.param_id}
    while len(names) < first.param_count:
        names.add(c.wait("PARAM_VALUE").param_id)
    assert {
        "MAV_SYSID",
        "AIRSPEED_MIN",
        "AIRSPEED_MAX",
        "TKOFF_ALT",
        "ROLL_LIMIT_DEG",
        "MAV1_POSITION",
    } <= names
    c.mav.param_request_read_send(1, 1, b"TKOFF_ALT", -1)
    assert c.wait("PARAM_VALUE", lambda m: m.param_id == "TKOFF_ALT").param_value == 50.0
    c.mav.param_set_send(1, 1, b"TKOFF_ALT", 60.0, 4)
    assert c.wait("PARAM_VALUE", lambda m: m.param_id == "TKOFF_ALT").param_value == 60.0
    c.mav.param_set_send(1, 1, b"AIRSPEED_MAX", 500.0, 4)
    assert c.wait("PARAM_VALUE", lambda m: m.param_id == "AIRSPEED_MAX").param_value == 30.0

    # arm once the pre-arm delay has passed, TAKEOFF climbs to TKOFF_ALT by itself
    deadline = time.monotonic() + 10.0
    while c.command(Cmd.COMPONENT_ARM_DISARM, 1) != Result.ACCEPTED:
        assert time.monotonic() < deadline, "arming never accepted"
    assert c.command(Cmd.DO_SET_MODE, 1, 13) == Result.ACCEPTED
    c.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 57_000, timeout_s=15.0)

    # GUIDED and the refusals the firmware gives
    assert c.command(Cmd.DO_SET_MODE, 1, 15) == Result.ACCEPTED
    c.wait("HEARTBEAT", lambda m: m.custom_mode == 15 and m.base_mode & 128)
    assert c.command_int(43002, 0, 400.0, 5.0) == Result.DENIED
    assert c.command_int(43000, 0, 40.0) == Result.FAILED
    assert c.command_int(43000, 1, 20.0) == Result.DENIED
    assert c.command_int(43001, 0, 0.0, 0.0, 6, 0.0) == Result.DENIED
    assert c.command(31999) == Result.UNSUPPORTED

    # heading, speed and altitude converge within the model's limits
    accel = 4.0
    # from a bank inside the new limit: GUIDED's loiter may bank further, and on a starved
    # host (simulated time slipping) the three commands below can be answered before that
    # bank has rolled out, which is not what the limit is about (seen in a CI rehearsal)
    c.wait("ATTITUDE", lambda m: abs(m.roll) < math.atan(accel / 9.80665), timeout_s=15.0)
    assert c.command_int(Cmd.GUIDED_CHANGE_HEADING, 0, 90.0, accel) == Result.ACCEPTED
    assert c.command_int(43000, 0, 15.0) == Result.ACCEPTED
    assert c.command_int(43001, 0, 0.0, 0.0, 6, 90.0) == Result.ACCEPTED
    max_roll, max_climb = 0.0, 0.0
    deadline = time.monotonic() + 20.0
    while True:
        m = c.wait(["ATTITUDE", "VFR_HUD"])
        if m.get_type() == "ATTITUDE":
            max_roll = max(max_roll, abs(m.roll))
            continue
        max_climb = max(max_climb, m.climb)
        if (
            abs(m.heading - 90) <= 1
            and abs(m.airspeed - 15.0) < 0.1
            and abs(m.alt - (HOME.alt_m + 90.0)) < 0.5
        ):
            break
        assert time.monotonic() < deadline, f"no convergence: {m}"
    assert max_roll <= math.atan(accel / 9.80665) + 1e-3  # the bank limit atan(param3 / g)
    assert max_climb <= 5.0 + 1e-3  # TECS_CLMB_MAX

    server.stop()
    log = mavutil.mavlink_connection(str(tmp_path / "vehicle-1.tlog"))
    kinds = set()
    while (m := log.recv_match()) is not None:
        kinds.add(m.get_type())
    assert {
        "HEARTBEAT",
        "COMMAND_ACK",
        "COMMAND_LONG",
        "COMMAND_INT",
        "PARAM_VALUE",
        "VFR_HUD",
    } <= kinds


def test_udpin_answers_whoever_writes() -> None:
    port = free_udp_port_base(2)
    config = SitlConfig(
        HOME, (VehicleSpec(FLAVOURS["arducopter"], 1), VehicleSpec(FLAVOURS["arducopter"], 2))
    )
    with BackgroundSitl(config, f"udpin://127.0.0.1:{port}", SPEEDUP) as server:
        assert [line.split(": ", 1)[1] for line in server.lines] == [
            f"udpin on 127.0.0.1:{port}",
            f"udpin on 127.0.0.1:{port + 1}",
        ]
        c = Client(f"udpout:127.0.0.1:{port + 1}", target=2)
        try:
            c.mav.heartbeat_send(6, 8, 0, 0, 0)  # the SITL learns where to answer
            hb = c.wait("HEARTBEAT")
            assert hb.get_srcSystem() == 2 and hb.type == 2
            assert c.command(Cmd.REQUEST_MESSAGE, Msg.AUTOPILOT_VERSION) == Result.ACCEPTED
            assert (
                c.wait("AUTOPILOT_VERSION").flight_sw_version
                == FLAVOURS["arducopter"].flight_sw_version
            )
        finally:
            c.close()
