"""MAVSDK's own take-off sequences, run unchanged against the real firmware and the emulation.

As MAVSDK's examples do (examples/takeoff_and_land.py, offboard_velocity_ned.py): connect,
wait until telemetry health reports global and home position ok, then arm at once (no
retry: a refusal here is the disagreement of issue 21), take off, fly offboard, land. The
transcript records each step's outcome, the flight modes and armed states MAVSDK reports
and when each health flag first held (autopilot time is not visible through MAVSDK, so
health times are wall seconds since connecting; only their order is compared).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.telemetry import FlightMode

from tests.conformance.transcript import Transcript
from tests.kit.waiting import first

HEALTH = ("is_global_position_ok", "is_home_position_ok", "is_armable", "is_local_position_ok")


async def _watch(tr: Transcript, telemetry: Any, t0: float) -> None:
    async def modes() -> None:
        async for m in telemetry.subscribe_flight_mode():
            tr.mode_is(FlightMode(m).name if isinstance(m, int) else str(m).rsplit(".", 1)[-1])

    async def armed() -> None:
        async for a in telemetry.subscribe_armed():
            tr.armed_is(bool(a))

    async def health() -> None:
        async for h in telemetry.subscribe_health():
            tr.flags_are([f for f in HEALTH if getattr(h, f)], time.monotonic() - t0)

    await asyncio.gather(modes(), armed(), health())


async def _step(tr: Transcript, label: str, action: Any) -> bool:
    try:
        await action
    except Exception as exc:  # MAVSDK raises ActionError etc. with the firmware's result
        tr.steps[label] = f"refused: {getattr(exc, '_result', exc)}".split("\n")[0][:80]
        return False
    tr.steps[label] = "ok"
    return True


@dataclass(frozen=True)
class Session:
    system: Any
    telemetry: Any
    action: Any


@contextlib.asynccontextmanager
async def _session(
    tr: Transcript, url: str, timeout_s: float, rates_hz: float = 0.0
) -> AsyncIterator[Session]:
    """Connect as a ground station, ask for the health, position and in-air rates when
    ``rates_hz`` is given, and record modes, armed state and health into the transcript
    while the scenario runs."""
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await sdk.add_any_connection(url)
    system = await sdk.first_autopilot(timeout_s=timeout_s)
    assert system is not None, "no autopilot"
    async with sdk:
        telemetry = TelemetryAsync(system)
        if rates_hz:
            for rate in (telemetry.set_rate_health, telemetry.set_rate_position,
                         telemetry.set_rate_in_air):  # fmt: skip
                await _step(tr, f"{rate.__name__} {rates_hz:g} Hz", rate(rates_hz))
        watcher = asyncio.ensure_future(_watch(tr, telemetry, time.monotonic()))
        try:
            yield Session(system=system, telemetry=telemetry, action=ActionAsync(system))
        finally:
            watcher.cancel()
            await asyncio.gather(watcher, return_exceptions=True)


async def px4_multicopter(tr: Transcript, url: str, timeout_s: float) -> None:
    """Health -> arm -> takeoff -> offboard velocity (north 2 m/s) -> land -> disarmed."""
    async with _session(tr, url, timeout_s) as session:
        telemetry, action = session.telemetry, session.action
        offboard = OffboardAsync(session.system)
        await first(
            telemetry.subscribe_health(),
            lambda h: h.is_global_position_ok and h.is_home_position_ok,
            timeout_s,
        )
        tr.steps["health ok"] = "ok"
        if not await _step(tr, "arm right after health ok", action.arm()):
            return
        if not await _step(tr, "takeoff", action.takeoff()):
            return
        await first(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 2.0,
                    timeout_s)  # fmt: skip
        tr.steps["climbed past 2 m"] = "ok"
        # the take-off ends in HOLD (PX4 v1.16 AUTO_TAKEOFF -> AUTO_LOITER)
        await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD,
                    timeout_s)  # fmt: skip
        tr.steps["hold after takeoff"] = "ok"
        await offboard.set_velocity_ned(VelocityNedYaw(2.0, 0.0, 0.0, 0.0))
        if not await _step(tr, "offboard start", offboard.start()):
            return
        v = await first(telemetry.subscribe_velocity_ned(), lambda v: v.north_m_s > 1.0,
                        timeout_s)  # fmt: skip
        tr.steps["offboard velocity north > 1 m/s"] = "ok" if v.north_m_s > 1.0 else "no"
        await _step(tr, "offboard stop", offboard.stop())  # MAVSDK switches to HOLD
        await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD,
                    timeout_s)  # fmt: skip
        tr.steps["hold after offboard stop"] = "ok"
        await _step(tr, "land", action.land())
        await first(telemetry.subscribe_armed(), lambda a: not a, timeout_s)
        tr.steps["disarmed after landing"] = "ok"
        await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD,
                    timeout_s)  # fmt: skip
        tr.steps["hold after disarm"] = "ok"


async def arducopter(tr: Transcript, url: str, timeout_s: float) -> None:
    """Health (incl. is_armable) -> arm -> takeoff (GUIDED) -> climbing -> land -> disarmed."""
    # ArduCopter streams nothing by default (SRn_* 0): ask for what is awaited, as MAVSDK's
    # ArduPilot users must (SET_MESSAGE_INTERVAL underneath)
    async with _session(tr, url, timeout_s, rates_hz=4.0) as session:
        telemetry, action = session.telemetry, session.action
        await first(
            telemetry.subscribe_health(),
            lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable,
            timeout_s,
        )
        tr.steps["health ok"] = "ok"
        # ArduCopter's EKF may still lack a position estimate for GUIDED: as ArduPilot's
        # MAVSDK users do, take off again until it is taken (docs/sitl.md)
        deadline = time.monotonic() + timeout_s
        while True:
            armed = await _step(tr, "arm", action.arm())
            if armed and await _step(tr, "takeoff", action.takeoff()):
                break
            if time.monotonic() > deadline:
                return
            await asyncio.sleep(1.0)  # the retry's pace, as a user's script has
        tr.steps.pop("arm", None)
        await first(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 2.0,
                    timeout_s)  # fmt: skip
        tr.steps["climbed past 2 m"] = "ok"
        await _step(tr, "land", action.land())
        await first(telemetry.subscribe_armed(), lambda a: not a, timeout_s)
        tr.steps["disarmed after landing"] = "ok"


async def fixed_wing(tr: Transcript, url: str, timeout_s: float) -> None:
    """Health -> arm -> takeoff (mission-free) -> climbing -> hold (loiter) -> in air."""
    async with _session(tr, url, timeout_s) as session:
        telemetry, action = session.telemetry, session.action
        await first(
            telemetry.subscribe_health(),
            lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable,
            timeout_s,
        )
        tr.steps["health ok"] = "ok"
        if not await _step(tr, "arm right after health ok", action.arm()):
            return
        if not await _step(tr, "takeoff", action.takeoff()):
            return
        await first(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 10.0,
                    timeout_s)  # fmt: skip
        tr.steps["climbed past 10 m"] = "ok"
        await _step(tr, "hold (loiter)", action.hold())
        await first(telemetry.subscribe_in_air(), bool, timeout_s)
        tr.steps["in air after hold"] = "ok"
