"""The executor beside a ground control station, both behind a MAVLink router (MAVProxy with
``--out``, the field topology of docs/companion-topology.md, or mavlink-router where it is
installed), on the emulated ArduPlane.

The SITL (one ArduPlane flying in the paper's link, speed-up 2) sends to the router, which
forwards to the executor (``onboard.startup.start``, exactly what ``skylane onboard`` runs,
on the autopilot's clock) and to a pymavlink GCS (sysid 255, compid 190). Checked: the
router carries the executor's companion HEARTBEAT and commands to the autopilot and its
replies back; the GCS's own traffic (heartbeats, PARAM_REQUEST_LIST, refused and accepted
COMMAND_LONGs, whose ACKs MAVProxy also brings to the executor, a 4 Hz stream-rate request)
changes nothing in what the executor does; and a mode change from the GCS hands the
aircraft back: no command after it, said in the log and the state."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from onboard.autopilot.telemetry import TelemetryDecoder, TelemetryStore
from onboard.config import RunnerConfig
from onboard.state import Phase
from sitl.serve_io import BackgroundSitl
from skylane.commands.onboard import autopilot_clock
from tests.kit.mavlink_router import (
    GCS_COMPID,
    GCS_SYSID,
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

# 2x: the router is one more process between the autopilot and the executor, and any lag
# of it on a loaded host is multiplied by the speed-up in the plane's time (at 5x, under a
# load of 26 on 2 cores, the plane once left the tube during the GCS's traffic)
SPEEDUP = 2.0
RTL, GUIDED, NO_SUCH_MODE = 11, 15, 9  # ArduPlane custom modes (9 is none)
COMPANION = Heard(1, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER, mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                  mavlink.MAV_AUTOPILOT_INVALID)  # fmt: skip


def _ack(target: tuple[int, int], result: int = 0) -> Any:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msg = mav.command_ack_encode(mavlink.MAV_CMD_DO_SET_MODE, result, 0, 0, *target)
    return mav.decode(bytearray(msg.pack(mav)))


def test_only_acks_addressed_to_the_executor_are_its_own() -> None:
    """A router brings the autopilot's ACKs to every client: those addressed to the GCS
    (255/190) or to another component of ours are not the executor's; target 0 (MAVLink 1,
    firmware that does not fill it) cannot be told apart and is taken."""
    store = TelemetryStore()
    dec = TelemetryDecoder(store, lambda: 0.0, own_ids=lambda: (1, 191))
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mav.heartbeat_encode(1, 3, 0, 15, 4)
    dec.handle(mav.decode(bytearray(hb.pack(mav))))
    for target in [(255, 190), (1, 190), (1, 191), (1, 0), (0, 0)]:
        dec.handle(_ack(target, 4))
    assert store.foreign_acks == 2
    assert len(store.drain()[1]) == 3


@pytest.mark.timeout(120)
@pytest.mark.parametrize("kind", ROUTERS)
def test_beside_a_gcs_behind_a_router(
    kind: str, make_doc: Any, arduplane_sitl: Any, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    missing = router_missing(kind)
    if missing:
        pytest.skip(missing)
    caplog.set_level(logging.INFO, logger="skylane")
    doc = make_doc()
    protocol = tmp_path / "L1.json"
    protocol.write_text(json.dumps(doc))
    t_start = time.monotonic()

    def cfg_at(port: int) -> RunnerConfig:
        return RunnerConfig(mavlink=f"udpin://127.0.0.1:{port}", vehicle="uav1",
                            network=doc["network"], route=("L1",), zenoh=False,
                            protocol_files=(str(protocol),), connect_timeout_s=30.0)  # fmt: skip

    async def scenario(gcs: GroundStation, router: Router) -> None:
        ap_clock, clock = autopilot_clock(SPEEDUP, 10.0)
        stop = asyncio.Event()
        async with contextlib.AsyncExitStack() as stack:
            starting, port = await start_executor(cfg_at, stack, clock=clock,
                                                  autopilot_clock=ap_clock)  # fmt: skip
            router.out_ports = [port, gcs.port]
            await asyncio.to_thread(router.__enter__)
            stack.callback(router.stop)
            sitl = BackgroundSitl(arduplane_sitl(doc), f"udpout://127.0.0.1:{router.master_port}",
                                  SPEEDUP)  # fmt: skip
            await asyncio.to_thread(sitl.__enter__)
            stack.callback(sitl.stop)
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

            try:
                await async_wait_for(
                    lambda: runner.state.phase is Phase.FOLLOWING and gcs.mode == GUIDED,
                    30, phase)  # fmt: skip
                # (b) the GCS's own traffic while the executor flies the link
                t_gcs = time.monotonic()
                n_params = await asyncio.to_thread(gcs.request_parameters)
                for _ in range(3):  # three refusals would be the executor's failsafe
                    result = await asyncio.to_thread(
                        gcs.command_acked, mavlink.MAV_CMD_DO_SET_MODE, 1, NO_SUCH_MODE
                    )
                    assert result == mavlink.MAV_RESULT_FAILED
                result = await asyncio.to_thread(
                    gcs.command_acked, mavlink.MAV_CMD_REQUEST_MESSAGE,
                    mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)  # fmt: skip
                assert result == mavlink.MAV_RESULT_ACCEPTED
                asked = runner.stream_requests_sent
                # the GCS's stream rates (4 Hz: MAVProxy's default --streamrate) apply to the
                # whole channel it shares with the executor: 4 Hz positions
                gcs.request_streams(4)
                # the executor asks for its 20 Hz again and flies on
                await async_wait_for(lambda: runner.stream_requests_sent > asked, 10, phase)
                await async_wait_for(positions(40), 10, "2 s of 20 Hz positions again")
                check_undisturbed(runner, gcs, tap, kind, t_gcs, GUIDED, phase)

                # (c) the GCS switches to RTL: the executor hands the aircraft back
                await check_rtl_hands_back(runner, gcs, tap, RTL, 10, phase)
            finally:
                stop.set()
                await running
        n_cmds = len(tap.commanding())
        print(
            f"{kind}: {n_params} params, {n_cmds} executor commands, "
            f"{store.foreign_acks} foreign ACKs ignored, wall {time.monotonic() - t_start:.1f} s"
        )

    with GroundStation() as gcs:
        router = Router(kind, tmp_path / "router", [])
        asyncio.run(scenario(gcs, router))
        heard_by_gcs = set(gcs.heard)
    text = caplog.text
    line = (
        "FAILSAFE pilot: mode changed to RTL (not by skylane); "
        "the pilot has the aircraft: no more commands"
    )
    assert line in text, text[-2000:]
    assert any(h.sysid == 1 and h.compid == 1 for h in heard_by_gcs), heard_by_gcs
    # (a) the executor's companion HEARTBEAT, as a GCS expects it (1/191, ONBOARD_CONTROLLER,
    # AUTOPILOT_INVALID), and the GCS's own went through the router to the autopilot
    if kind == "mavlink-router":  # it routes between every pair of endpoints
        assert COMPANION in heard_by_gcs, heard_by_gcs
        return
    # MAVProxy forwards an output's frames to its master only, never to its other outputs,
    # and an autopilot does not send a frame back on the link it came from: the GCS behind
    # MAVProxy sees the aircraft but not the companion (docs/companion-topology.md). Its
    # tlog holds what it forwarded to the autopilot.
    assert COMPANION not in heard_by_gcs, heard_by_gcs
    forwarded = tlog_heartbeats(tmp_path / "router" / "mav.tlog")
    assert COMPANION in forwarded, forwarded
    gcs_beat = Heard(GCS_SYSID, GCS_COMPID, mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID)
    assert gcs_beat in forwarded, forwarded
