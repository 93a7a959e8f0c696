"""MAVSDK 4 (the ctypes binding) connects to the SITL as to PX4 and ArduPilot, unchanged.

MAVSDK listens on udpin://127.0.0.1:PORT (a loopback bind) and the SITL sends there, the PX4
SITL convention. Waits are polls with deadlines on conditions.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Awaitable, Callable
from typing import Any

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.telemetry import FlightMode

from sitl.config import SitlConfig, VehicleSpec
from sitl.firmware.flavours import FLAVOURS
from sitl.mavlink_io import Geodesy
from sitl.serve_io import BackgroundSitl
from sitl.udp_io import free_udp_port_base
from tests.kit.waiting import first

HOME = Geodesy(40.4144, -86.9290, 180.0)
pytestmark = pytest.mark.timeout(90)


async def retry(action: Callable[[], Awaitable[Any]], timeout_s: float) -> None:
    """Repeat ``action`` until it does not raise (arming is refused while sensors settle)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            await action()
            return
        except Exception:
            if time.monotonic() > deadline:
                raise


async def connect(port: int) -> tuple[Mavsdk, Any]:
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = await sdk.first_autopilot(timeout_s=15.0)
    assert system is not None
    return sdk, system


def run_sitl(
    flavour_name: str, speedup: float, params: dict[str, float] | None = None
) -> tuple[BackgroundSitl, int]:
    port = free_udp_port_base(1)
    spec = VehicleSpec(FLAVOURS[flavour_name], 1, params=dict(params or {}))
    config = SitlConfig(HOME, (spec,))
    return BackgroundSitl(config, f"udpout://127.0.0.1:{port}", speedup), port


def test_px4_multicopter_connect_arm_takeoff_and_offboard_velocity() -> None:
    # COM_OF_LOSS_T (1 s of PX4 time by default) times the speed-up: MAVSDK streams its
    # offboard setpoints on its own wall clock, and at 5x its 0.2 s of wall time ran out under
    # 26-42 % CPU steal (stop 24): PX4 left OFFBOARD for POSCTL and came back, and the
    # velocity never settled within the wait. Scaled, MAVSDK keeps the 1 s it has at 1x
    speedup = 5.0
    server, port = run_sitl("px4-multicopter", speedup, {"COM_OF_LOSS_T": 1.0 * speedup})

    async def scenario() -> None:
        sdk, system = await connect(port)
        async with sdk:
            assert await system.is_connected()
            telemetry, action, offboard = (
                TelemetryAsync(system),
                ActionAsync(system),
                OffboardAsync(system),
            )
            pos = await first(telemetry.subscribe_position(), lambda p: True, 10.0)
            assert math.isclose(pos.latitude_deg, HOME.lat_deg, abs_tol=1e-6)
            await retry(action.arm, 15.0)
            await first(telemetry.subscribe_armed(), bool, 5.0)
            await action.takeoff()
            await first(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 2.0, 15.0)
            await offboard.set_velocity_ned(VelocityNedYaw(3.0, -1.0, 0.0, 0.0))
            await offboard.start()
            await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 5.0)
            v = await first(
                telemetry.subscribe_velocity_ned(),
                lambda v: abs(v.north_m_s - 3.0) < 0.05 and abs(v.east_m_s + 1.0) < 0.05,
                10.0,
            )
            assert abs(v.down_m_s) < 0.05
            await offboard.stop()

    with server:
        asyncio.run(scenario())


def test_arduplane_connect_position_and_arm() -> None:
    server, port = run_sitl("arduplane", 10.0)

    async def scenario() -> None:
        sdk, system = await connect(port)
        async with sdk:
            telemetry, action = TelemetryAsync(system), ActionAsync(system)
            pos = await first(telemetry.subscribe_position(), lambda p: True, 10.0)
            assert math.isclose(pos.absolute_altitude_m, HOME.alt_m, abs_tol=0.1)
            await retry(action.arm, 15.0)
            await first(telemetry.subscribe_armed(), bool, 5.0)
            mode = await first(
                telemetry.subscribe_flight_mode(), lambda m: m != FlightMode.UNKNOWN, 5.0
            )
            assert mode == FlightMode.MANUAL

    with server:
        asyncio.run(scenario())
