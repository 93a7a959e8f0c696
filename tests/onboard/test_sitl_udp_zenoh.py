"""The executor against the SITL over real UDP, with a Zenoh peer on tcp/127.0.0.1 as ground.

Real time (speed-up 1): the SITL serves one ArduPlane spawned flying in the paper's link; the
executor (``onboard.startup.start``, exactly what ``skylane onboard`` runs) gets its route and
the protocol from the ground peer as a late joiner, flies, publishes its state at 10 Hz,
adopts a newer protocol version, ignores a tampered one, and yields to a pilot's mode change
sent by a ground station sharing its MAVLink link. Every wait is a deadline on a condition.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import threading
from typing import Any

import numpy as np
import pytest
import zenoh
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from onboard.config import RunnerConfig
from onboard.startup import start
from onboard.state import Phase
from protocols.wire.mavlink_ids import Cmd
from sitl.serve_io import BackgroundSitl
from sitl.udp_io import free_udp_port_base
from tests.kit.waiting import async_wait_for

NET = "purdue-demo"


@pytest.mark.timeout(120)
def test_flies_over_udp_with_a_zenoh_ground(  # type: ignore[no-untyped-def]
    make_doc, free_port, ground_config, arduplane_sitl
) -> None:
    doc = make_doc()
    sitl_cfg = arduplane_sitl(doc)
    mport = free_udp_port_base(1)
    zport = free_port()

    ground = zenoh.open(ground_config(zport))
    lock = threading.Lock()
    states: list[dict[str, Any]] = []
    alerts: list[dict[str, Any]] = []
    current = {"doc": doc}

    def on_state(sample: Any) -> None:
        with lock:
            states.append(json.loads(sample.payload.to_bytes()))

    def on_alert(sample: Any) -> None:
        with lock:
            alerts.append(json.loads(sample.payload.to_bytes()))

    def protocol(query: Any) -> None:
        query.reply(f"skylane/{NET}/link/L1/protocol", json.dumps(current["doc"]))

    def route(query: Any) -> None:
        body = {
            "schema": "skylane.route/1",
            "network": NET,
            "vehicle": "uav1",
            "version": 1,
            "links": ["L1"],
        }
        query.reply(f"skylane/{NET}/route/uav1", json.dumps(body))

    entities = [
        ground.declare_queryable(f"skylane/{NET}/link/L1/protocol", protocol),
        ground.declare_queryable(f"skylane/{NET}/route/uav1", route),
        ground.declare_subscriber(f"skylane/{NET}/vehicle/uav1/state", on_state),
        ground.declare_subscriber(f"skylane/{NET}/alert/**", on_alert),
    ]
    cfg = RunnerConfig(
        mavlink=f"udpin://127.0.0.1:{mport}",
        vehicle="uav1",
        network=NET,
        zenoh_connect=(f"tcp/127.0.0.1:{zport}",),
    )

    async def scenario() -> None:
        stop = asyncio.Event()
        async with contextlib.AsyncExitStack() as stack:
            runner = await start(cfg, stack)
            assert runner.adapter.envelope is not None  # AIRSPEED_MIN/MAX read from the SITL
            running = asyncio.create_task(runner.run(stop))
            try:
                await async_wait_for(
                    lambda: any(
                        s["state"] == "FOLLOWING" and s["mode"] == "GUIDED" for s in list(states)
                    ),
                    20,
                    "following",
                )
                # the state stream's cadence in the executor's own time (its stamps), which a
                # loaded host does not change: 10 Hz, consecutive sequence numbers
                n0 = len(states)
                await async_wait_for(lambda: len(states) >= n0 + 21, 30, "21 more states")
                window = list(states)[n0 : n0 + 21]
                spacing = np.diff([w["t_unix_s"] for w in window])
                assert 0.08 <= float(np.median(spacing)) <= 0.15, spacing
                assert np.all(np.diff([w["seq"] for w in window]) == 1)
                tokens = [
                    r.ok
                    for r in ground.liveliness().get(f"skylane/{NET}/alive/*", timeout=5)
                    if r.ok is not None
                ]
                assert [str(t.key_expr) for t in tokens] == [f"skylane/{NET}/alive/uav1"]

                # a newer version replaces the old one; a tampered one is ignored and reported
                current["doc"] = {**doc, "version": 2, "K_per_s": 0.2}
                ground.put(f"skylane/{NET}/link/L1/protocol", json.dumps(current["doc"]))
                await async_wait_for(
                    lambda: runner.state.cache.version("L1") == 2, 10, "v2 adopted"
                )
                tampered = {**doc, "version": 3, "v_hat_mps": [10, 4, 0]}
                ground.put(f"skylane/{NET}/link/L1/protocol", json.dumps(tampered))
                await async_wait_for(
                    lambda: any(a["kind"] == "protocol" for a in list(alerts)), 10, "protocol alert"
                )
                assert runner.state.cache.version("L1") == 2
                assert runner.state.phase is Phase.FOLLOWING

                # a ground station on the same link switches to FBWA: the executor yields
                gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
                msg = gcs.command_long_encode(1, 1, Cmd.DO_SET_MODE, 0, 1, 5, 0, 0, 0, 0, 0)
                assert runner.mav._transport is not None and runner.mav.peer is not None
                runner.mav._transport.sendto(bytes(msg.pack(gcs)), runner.mav.peer)
                await async_wait_for(
                    lambda: any(a["kind"] == "pilot" for a in list(alerts)), 10, "pilot alert"
                )
                assert runner.state.phase is Phase.FAILSAFE
                sent = runner.mav.sent
                await asyncio.sleep(0.5)  # bounded window: only HEARTBEATs may go out now
                assert runner.mav.sent - sent <= 1
            finally:
                stop.set()
                await running

    try:
        with BackgroundSitl(sitl_cfg, f"udpout://127.0.0.1:{mport}", 1.0):
            asyncio.run(scenario())
    finally:
        for ent in entities:
            ent.undeclare()
        ground.close()
    pilot = next(a for a in alerts if a["kind"] == "pilot")
    assert pilot["schema"] == "skylane.alert/1" and "FBWA" in pilot["reason"]
    assert pilot["link"] == "L1" and pilot["vehicle"] == "uav1"
