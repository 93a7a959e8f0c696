"""The runner end to end over real UDP and a Zenoh peer, against a fake autopilot double.

(test_sitl_lockstep.py and test_sitl_udp_zenoh.py fly the real emulation; this one pins the
wiring: streams requested, GUIDED asked before setpoints, state published, pilot takeover.)
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh

from onboard.config import RunnerConfig
from protocols import parse_link
from tests.kit.waiting import async_wait_for

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.timeout(90)
def test_runner_flies_a_copter_and_yields_to_the_pilot(  # type: ignore[no-untyped-def]
    make_doc, free_port, fake_autopilot, ground_config, fly_beside
) -> None:
    doc = make_doc()
    link = parse_link(doc)
    fake = fake_autopilot(mav_type=2, autopilot=3, custom_mode=5)  # ArduCopter in LOITER, armed
    fake.place(link, (100.0, 0.0, 0.0), (0.0, 10.0, 0.0))
    zport, mport = free_port(), free_port()
    ground = zenoh.open(ground_config(zport))
    states: list[dict[str, Any]] = []
    alerts: list[str] = []
    lock = threading.Lock()

    def on_state(sample: Any) -> None:
        with lock:
            states.append(json.loads(sample.payload.to_bytes()))

    def on_alert(sample: Any) -> None:
        with lock:
            alerts.append(str(sample.key_expr))

    def answer(query: Any) -> None:
        query.reply("skylane/purdue-demo/link/L1/protocol", json.dumps(doc))

    entities = [
        ground.declare_queryable("skylane/purdue-demo/link/L1/protocol", answer),
        ground.declare_subscriber("skylane/purdue-demo/vehicle/uav1/state", on_state),
        ground.declare_subscriber("skylane/purdue-demo/alert/**", on_alert),
    ]
    cfg = RunnerConfig(
        mavlink=f"udpin://127.0.0.1:{mport}",
        vehicle="uav1",
        network="purdue-demo",
        route=("L1",),
        zenoh_connect=(f"tcp/127.0.0.1:{zport}",),
        connect_timeout_s=10.0,
    )

    async def scenario() -> None:
        async with fly_beside(fake, cfg):
            await async_wait_for(
                lambda: fake.of_type("SET_POSITION_TARGET_LOCAL_NED"),
                15.0,
                'fake.of_type("SET_POSITION_TARGET_LOCAL_NED")',
            )
            await async_wait_for(
                lambda: any(s["state"] == "FOLLOWING" for s in states),
                15.0,
                'any(s["state"] == "FOLLOWING" for s in states)',
            )
            # the pilot takes it back
            fake.custom_mode = 5
            await async_wait_for(
                lambda: any("/alert/pilot/uav1" in a for a in alerts),
                15.0,
                'any("/alert/pilot/uav1" in a for a in alerts)',
            )
            n = len(fake.of_type("SET_POSITION_TARGET_LOCAL_NED"))
            await asyncio.sleep(0.5)  # nothing more may come (a bounded wait, not a settle)
            assert len(fake.of_type("SET_POSITION_TARGET_LOCAL_NED")) == n

    try:
        asyncio.run(scenario())
    finally:
        for e in entities:
            e.undeclare()
        ground.close()
        fake.close()
    msgs = fake.received
    names = [m.get_type() for m in msgs]
    hb = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    assert hb and all(m.type == 18 and m.get_srcComponent() == 191 for m in hb)
    intervals = {int(m.param1) for m in msgs if m.get_type() == "COMMAND_LONG" and m.command == 511}
    assert 33 in intervals  # GLOBAL_POSITION_INT requested with SET_MESSAGE_INTERVAL
    set_mode = next(
        i for i, m in enumerate(msgs) if m.get_type() == "COMMAND_LONG" and m.command == 176
    )
    assert msgs[set_mode].param2 == 4  # GUIDED
    first_sp = names.index("SET_POSITION_TARGET_LOCAL_NED")
    assert set_mode < first_sp  # ArduCopter: GUIDED first, then setpoints
    sp = msgs[first_sp]
    assert sp.type_mask == 3079 and sp.target_system == 1 and sp.target_component == 1
    assert sp.vy == pytest.approx(10.0, abs=0.5)  # east at |v_hat| in NED
    seqs = [s["seq"] for s in states]
    assert seqs == sorted(seqs) and len(seqs) >= 2


@pytest.mark.timeout(60)
def test_watchdog_hands_back_when_the_step_loop_stalls(  # type: ignore[no-untyped-def]
    make_doc, free_port, fake_autopilot, fly_beside
) -> None:
    """ArduPlane has no GUIDED timeout: if nothing steps the executor (no telemetry drives it
    and the timer step is far away), the runner's watchdog must hand back (LOITER) and stop
    commanding, without any step running."""
    doc = make_doc()
    link = parse_link(doc)
    fake = fake_autopilot(
        mav_type=1, autopilot=3, custom_mode=15, params={"AIRSPEED_MIN": 5, "AIRSPEED_MAX": 30}
    )  # an ArduPlane in GUIDED, armed
    fake.place(link, (100.0, 0.0, 0.0), (0.0, 10.0, 0.0))
    mport = free_port()
    cfg = RunnerConfig(
        mavlink=f"udpin://127.0.0.1:{mport}",
        vehicle="uav1",
        network="purdue-demo",
        route=("L1",),
        zenoh=False,
        protocol_files=(str(ROOT / "examples" / "paper-link.json"),),
        rate_hz=0.01,  # the timer step would come only after 100 s
        watchdog_s=0.5,
    )
    positions = threading.Event()
    positions.set()

    def guided_changes() -> list[Any]:
        return [m for m in fake.of_type("COMMAND_INT") if m.command in (43000, 43001, 43002)]

    async def scenario() -> tuple[str, float, int]:
        async with fly_beside(fake, cfg, position=positions.is_set) as runner:
            await async_wait_for(
                lambda: runner.state.phase.value == "FOLLOWING" and guided_changes(),
                15.0,
                'runner.state.phase.value == "FOLLOWING" and guided_changes()',
            )
            positions.clear()  # telemetry stops: nothing steps the executor any more
            await async_wait_for(
                lambda: runner.state.phase.value == "FAILSAFE",
                timeout_s=5.0,
                what='runner.state.phase.value == "FAILSAFE"',
            )
            gap = runner.clock() - runner.last_tick_s  # since the last step that ran
            kind = runner.state.failsafe_kind  # set only by the step's own failsafes
            await async_wait_for(
                lambda: fake.custom_mode == 12, timeout_s=5.0, what="fake.custom_mode == 12"
            )  # LOITER reached it
            n = len(guided_changes())
            return kind, gap, n

    try:
        kind, gap_s, n_commands = asyncio.run(scenario())
        fake.pump(position=False)
    finally:
        fake.close()
    assert kind == ""  # no step ran into a failsafe: the watchdog acted
    assert cfg.watchdog_s < gap_s < cfg.watchdog_s + 1.0  # within its period (0.5 s / 2)
    assert len(guided_changes()) == n_commands  # nothing commanded after the hand-back
    set_modes = [m for m in fake.of_type("COMMAND_LONG") if m.command == 176]
    assert set_modes and set_modes[-1].param2 == 12  # DO_SET_MODE LOITER


@pytest.mark.timeout(60)
def test_streams_asked_again_while_positions_are_slow(  # type: ignore[no-untyped-def]
    make_doc, free_port, fake_autopilot, fly_beside
) -> None:
    """A lost SET_MESSAGE_INTERVAL leaves GLOBAL_POSITION_INT at the autopilot's default rate:
    the runner asks for the wanted streams again (only those, every autopilot accepts them)
    while fewer than half the asked-for 20 Hz arrive, and stops once the stream is fast."""
    fake = fake_autopilot(mav_type=2, autopilot=3, custom_mode=5)  # ArduCopter, LOITER
    link = parse_link(make_doc())
    fake.place(link, (-100.0, 0.0, 0.0), (0.0, 0.0, 0.0))  # before the entrance
    mport = free_port()
    cfg = RunnerConfig(
        mavlink=f"udpin://127.0.0.1:{mport}",
        vehicle="uav1",
        network="purdue-demo",
        zenoh=False,  # no route: it waits, and only its streams matter here
    )
    period_s = [0.25]  # the autopilot's position period: 4 Hz until it "hears" a re-request

    def interval_requests() -> list[Any]:
        return [m for m in fake.of_type("COMMAND_LONG") if m.command == 511]

    async def scenario() -> tuple[int, int]:
        async with fly_beside(fake, cfg, period_s=lambda: period_s[0]) as runner:
            runner.stream_check_s = 0.5
            await async_wait_for(
                lambda: runner.stream_requests_sent >= 2,
                15.0,
                "runner.stream_requests_sent >= 2",
            )
            period_s[0] = 0.005  # the stream is fast now
            settled = runner.stream_requests_sent
            await async_wait_for(
                lambda: runner.stream_requests_sent == settled,
                5.0,
                "runner.stream_requests_sent == settled",
            )
            # a window of four checks: none may ask again (a bounded wait, not a settle)
            before, t_end = runner.stream_requests_sent, time.monotonic() + 4 * 0.5
            while time.monotonic() < t_end:
                await asyncio.sleep(0.05)
            after = runner.stream_requests_sent
        return before, after

    try:
        before, after = asyncio.run(scenario())
    finally:
        fake.close()
    assert before >= 2 and after == before
    asked = interval_requests()  # once at start, then once per re-request: 4 streams each
    assert len(asked) == 4 * (1 + after)
    assert {int(m.param1) for m in asked} == {33, 30, 74, 1}  # the wanted streams only
    assert all(m.param2 > 0 for m in asked)  # intervals, never "off" (-1)
