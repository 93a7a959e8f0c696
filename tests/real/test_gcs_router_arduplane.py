"""A real ArduPlane whose one companion link (SERIAL0, TELEM2 on a board) goes through a
MAVLink router to the executor and to a ground station (docs/companion-topology.md).

The plane boots, arms and takes off (10x) over its own SERIAL1 (the suite's direct link, as in
tests/real/flight_kit.py); SERIAL0 goes to MAVProxy (``--out`` to the executor and to a
pymavlink GCS, sysid 255) or mavlink-router when one is installed. The executor
(``onboard.startup.start``, what ``skylane onboard`` runs, ``--clock autopilot``) flies the
link; the GCS's heartbeats, PARAM_REQUEST_LIST, refused and accepted COMMAND_LONGs and a
stream-rate request change nothing in what it does (the companion channel ignores
stream-rate requests: MAV1_OPTIONS bit 2, as the topology page asks); the GCS's RTL hands the
aircraft back and the executor sends nothing more (that flight runs at 5x). SERIAL1 sees the
companion's HEARTBEAT that ArduPilot routes from SERIAL0: the router carried it there.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import sys
import time
from pathlib import Path
from typing import Any
from unittest import mock

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ardupilot_kit
from ardupilot_kit import ArduPilot, Gcs
from flight_kit import DATA, FLIGHT_SPEEDUP, SPEEDUP

from onboard.config import RunnerConfig
from onboard.state import Phase
from protocols import load_link
from skylane.commands.onboard import autopilot_clock
from tests.kit.mavlink_router import (
    ROUTERS,
    CommandTap,
    GroundStation,
    Heard,
    Router,
    check_rtl_hands_back,
    check_undisturbed,
    router_missing,
    start_executor,
    tlog_heartbeats,
)
from tests.kit.waiting import async_wait_for

pytestmark = [pytest.mark.real_autopilot, pytest.mark.timeout(300)]
RTL, GUIDED, NO_SUCH_MODE = 11, 15, 9
# the flight through the router: 2x (boot and arming at the suite's 10x). Any lag of the
# router on a loaded host is multiplied by the speed-up in the plane's time: at 10x, under a
# load of 26 on 2 cores, the plane once left the tube during the GCS's traffic; at 5x, on a
# CI machine, MAVProxy's pause while relaying the parameter burst left the executor 0.80 s
# (plane time) without a position, past its 0.5 s stale limit
ROUTER_SPEEDUP = 2.0
IGNORE_STREAMRATE = 4  # MAVn_OPTIONS bit 2: this channel ignores REQUEST_DATA_STREAM
COMPANION = Heard(1, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER, mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                  mavlink.MAV_AUTOPILOT_INVALID)  # fmt: skip


class HearingGcs(Gcs):
    """The kit's SERIAL1 ground station, also recording every HEARTBEAT source."""

    heard: set[Heard]

    def __post_init__(self) -> None:
        self.heard = set()
        super().__post_init__()  # starts the reader thread

    def _handle(self, m: Any, now: float) -> None:
        if m.get_type() == "HEARTBEAT":
            self.heard.add(Heard(m.get_srcSystem(), m.get_srcComponent(), int(m.type),
                                 int(m.autopilot)))  # fmt: skip
        super()._handle(m, now)


@pytest.mark.parametrize("kind", ROUTERS)
def test_arduplane_beside_a_gcs_behind_a_router(
    kind: str, ardupilot_firmware: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    missing = router_missing(kind)
    if missing:
        pytest.skip(missing)
    caplog.set_level(logging.INFO, logger="skylane")
    t_start = time.monotonic()
    link_file = DATA / "arduplane-link.json"
    link = load_link(link_file)
    home = (link.origin.lat_deg, link.origin.lon_deg, link.origin.alt_m - 50.0, 90.0)
    timings: dict[str, float] = {}

    def cfg_at(port: int) -> RunnerConfig:
        return RunnerConfig(mavlink=f"udpin://127.0.0.1:{port}", vehicle="v1",
                            network=link.network, route=(link.link_id,), zenoh=False,
                            protocol_files=(str(link_file),), rate_hz=50.0,
                            connect_timeout_s=60.0)  # fmt: skip

    async def scenario(gcs: GroundStation, router: Router) -> dict[str, Any]:
        ap_clock, clock = autopilot_clock(FLIGHT_SPEEDUP, 50.0)
        stop = asyncio.Event()
        async with contextlib.AsyncExitStack() as stack:
            starting, port = await start_executor(cfg_at, stack, clock=clock,
                                                  autopilot_clock=ap_clock)  # fmt: skip
            router.out_ports = [port, gcs.port]
            await asyncio.to_thread(router.__enter__)
            stack.callback(router.stop)
            ap = ArduPilot(ardupilot_firmware, "plane", tmp_path / "ap", 4, home, speedup=SPEEDUP,
                           serial0_port=router.master_port)  # fmt: skip
            with mock.patch.object(ardupilot_kit, "Gcs", HearingGcs):  # start() makes its Gcs
                ap.start()
            stack.callback(ap.stop)
            direct = ap.g
            assert isinstance(direct, HearingGcs)

            def boot_and_take_off() -> None:  # the suite's pattern (flight_kit._fly)
                ap.connect()
                direct.set_param("MAV1_OPTIONS", IGNORE_STREAMRATE)  # SERIAL0: the companion
                direct.set_param("TKOFF_DIST", 3000.0)  # climb out straight along the link
                direct.set_mode(0)  # MANUAL, parked: until the firmware lets it arm
                timings["arm_wall_s"] = ap.arm(120)
                ap.disarm()
                ap.set_speedup(FLIGHT_SPEEDUP)
                ap.takeoff(50.0, 120)
                ap.set_speedup(ROUTER_SPEEDUP)

            await asyncio.to_thread(boot_and_take_off)
            timings["airborne_wall_s"] = time.monotonic() - t_start
            runner = await starting
            tap = CommandTap(runner)
            running = asyncio.create_task(runner.run(stop))
            store = runner.mav.store

            def phase() -> str:
                s = runner.state
                return f"{s.phase} {s.failsafe_kind} {s.failsafe_reason}; {router.output()[-300:]}"

            def positions(n: int) -> Any:  # n more positions: n / 20 s of the autopilot's time
                goal = store.position_count + n
                return lambda: store.position_count >= goal

            out: dict[str, Any] = {}
            try:
                await async_wait_for(
                    lambda: runner.state.phase is Phase.FOLLOWING and gcs.mode == GUIDED,
                    120, phase)  # fmt: skip
                timings["following_wall_s"] = time.monotonic() - t_start
                # (b) the GCS's own traffic while the executor flies the link
                t_gcs = time.monotonic()
                asked = runner.stream_requests_sent
                gcs.request_streams(2)  # ignored on SERIAL0 (MAV1_OPTIONS): 20 Hz goes on
                await async_wait_for(positions(60), 30, "3 s of 20 Hz positions")
                assert runner.stream_requests_sent == asked  # never fell below half of 20 Hz
                # a parameter download: MAVProxy loses most of ArduPilot's burst on a UDP
                # master at 10x (its socket overflows; the GCS asks again by index), so
                # behind MAVProxy only its first 100 are waited for
                t_params = time.monotonic()
                out["params"] = await asyncio.to_thread(
                    gcs.request_parameters, 60.0, complete=kind != "mavproxy"
                )
                timings["param_list_wall_s"] = time.monotonic() - t_params
                out["param_count"] = gcs.param_count
                refused = [
                    await asyncio.to_thread(
                        gcs.command_acked, mavlink.MAV_CMD_DO_SET_MODE, 1, NO_SUCH_MODE
                    )
                    for _ in range(3)
                ]
                assert mavlink.MAV_RESULT_ACCEPTED not in refused, refused
                out["refused_with"] = refused
                result = await asyncio.to_thread(
                    gcs.command_acked, mavlink.MAV_CMD_REQUEST_MESSAGE,
                    mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)  # fmt: skip
                assert result == mavlink.MAV_RESULT_ACCEPTED
                await async_wait_for(positions(20), 30, "1 s more of positions")
                out["foreign_acks"] = store.foreign_acks
                check_undisturbed(runner, gcs, tap, kind, t_gcs, GUIDED, phase)

                # (c) the GCS switches to RTL: the executor hands the aircraft back
                await check_rtl_hands_back(runner, gcs, tap, RTL, 20, phase)
                out["commands"] = len(tap.commanding())
                out["params_at_end"] = len(gcs.param_indices)  # of the one burst (+ <= 20)
                out["heard_direct"] = set(direct.heard)
            finally:
                stop.set()
                await running
        return out

    with GroundStation() as gcs:
        router = Router(kind, tmp_path / "router", [])
        out = asyncio.run(scenario(gcs, router))
        heard_by_gcs = set(gcs.heard)
    timings["total_wall_s"] = time.monotonic() - t_start
    print(f"{kind}: {out} { ({k: round(v, 1) for k, v in timings.items()}) }")
    text = caplog.text
    line = (
        "FAILSAFE pilot: mode changed to RTL (not by skylane); "
        "the pilot has the aircraft: no more commands"
    )
    assert line in text, text[-2000:]
    # (a) the router carried the executor's companion HEARTBEAT to the autopilot, which
    # routes it to its other link (SERIAL1)
    assert COMPANION in out["heard_direct"], out["heard_direct"]
    assert any(h.sysid == 1 and h.compid == 1 for h in heard_by_gcs), heard_by_gcs
    if kind == "mavlink-router":  # it routes between every pair of endpoints
        assert COMPANION in heard_by_gcs, heard_by_gcs
        return
    # MAVProxy sends an output's frames to its master only, and ArduPilot never sends a
    # frame back on the link it came in on: the GCS behind MAVProxy does not see the
    # companion (docs/companion-topology.md); MAVProxy's tlog shows what it forwarded
    assert COMPANION not in heard_by_gcs, heard_by_gcs
    assert COMPANION in tlog_heartbeats(tmp_path / "router" / "mav.tlog")
