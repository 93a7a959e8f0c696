"""The running executor: one :class:`Runner` steps the pure executor between its two ports.

The :class:`~onboard.ports.MavlinkPort` (the autopilot) and the
:class:`~onboard.ports.ZenohPort` (the ground and the other vehicles) are driven in one
asyncio TaskGroup (:meth:`Runner.run`). A step runs when a new GLOBAL_POSITION_INT arrives (so
the setpoint follows the telemetry with the least delay; the executor asks for it at 20 Hz)
and, without one, every ``1 / rate_hz`` s (so stale telemetry is noticed); position steps
never come faster than ``max_rate_hz``. A watchdog task hands control back if the step loop
itself stops (ArduPlane has no GUIDED timeout of its own). Every time read goes through the
injected clocks. Opening the links and meeting the autopilot is :mod:`onboard.startup`'s.
With a flight log (``recorder``, :mod:`onboard.flightlog`) each step, command and ACK is
recorded after the setpoints have gone out, and a timer flushes the log files at least
every second.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Protocol

from onboard.autopilot.adapters import STREAMS, Adapter, AdapterMemo, stream_requests
from onboard.autopilot.commands import EXECUTOR_COMMANDS
from onboard.clock import monotonic_s
from onboard.config import RunnerConfig
from onboard.executor import step
from onboard.flightlog.recorder import Recorder
from onboard.flightlog.writer_io import FLUSH_CHECK_S
from onboard.neighbours import SightingTally
from onboard.ports import MavlinkPort, ZenohPort
from onboard.state import COMMANDING, ExecutorConfig, ExecutorState, Phase
from onboard.types import Inputs, Outputs, ProtocolOffer
from protocols.wire.mavlink_ids import Msg
from protocols.wire.state import VehicleState

log = logging.getLogger("skylane.onboard")


async def _until_stop(stop: asyncio.Event, seconds: float) -> None:
    """Wait ``seconds`` or until ``stop`` is set. asyncio.timeout rather than wait_for:
    wait_for runs the wait in a task of its own (a task and two more passes of the event
    loop per wait; a hundred executors in one process make thousands of these a second)."""
    with contextlib.suppress(TimeoutError):
        async with asyncio.timeout(seconds):
            await stop.wait()


class Flushable(Protocol):
    """A log file the runner flushes: ``onboard.flightlog.writer_io`` writers."""

    def flush(self) -> None: ...

    def flush_due(self) -> None: ...


@dataclass
class Runner:
    """One executor beside one autopilot. Build with :func:`onboard.startup.start` (or
    :func:`~onboard.startup.build_runner` for a link already met), drive with :meth:`run`."""

    cfg: RunnerConfig
    mav: MavlinkPort
    zio: ZenohPort | None
    adapter: Adapter
    config: ExecutorConfig
    clock: Callable[[], float]  # the executor's clock (Unix s, scaled, autopilot or simulated)
    state: ExecutorState = field(default_factory=lambda: ExecutorState())
    memo: AdapterMemo = field(default_factory=AdapterMemo)
    pending_offers: list[ProtocolOffer] = field(default_factory=list)
    last_tick_s: float = 0.0
    # the watchdog's time base: monotonic wall time by default (it watches this process's own
    # loop, which stalls in wall time whatever the autopilot's clock does); a lockstep or
    # paced simulation (the demo) passes its simulated clock, which stops when this process
    # does (the world waits for the slowest process), so a starved host is not a frozen loop
    watchdog_clock: Callable[[], float] = monotonic_s
    last_tick_wall_s: float = 0.0  # watchdog_clock() at the last step
    last_state_pub_s: float = -math.inf
    seq: int = 0
    last_out: Outputs = field(default_factory=Outputs)
    latencies_s: collections.deque[float] = field(
        default_factory=lambda: collections.deque(maxlen=100_000)
    )
    _seen_positions: int = 0
    _last_setpoint_s: float = -math.inf
    # monotonic s: the position-step throttle and the latency (the same clock as the
    # MavlinkPort's arrival stamps, TelemetryStore.position_wall_s)
    wall: Callable[[], float] = monotonic_s
    # neighbour sightings heard (MAVLink and Zenoh), logged every tally_period_s of executor
    # time at INFO: the record that this executor heard the other vehicles (tests/real)
    tally: SightingTally = field(default_factory=SightingTally)
    tally_period_s: float = 5.0
    _last_tally_s: float = -math.inf
    _step_gap_s: float = 0.0  # longest time between two steps since the last tally line
    # the telemetry streams are asked for again (idempotent) while fewer than half the
    # asked-for positions arrive, checked every stream_check_s of the executor's clock: start
    # sends each SET_MESSAGE_INTERVAL once, and on a lossy link a lost one leaves
    # GLOBAL_POSITION_INT at the autopilot's ~1 Hz default, too slow to fly on
    stream_check_s: float = 1.0
    stream_requests_sent: int = 0
    # the flight log (onboard.flightlog): None when off; log_files are flushed by a timer
    recorder: Recorder | None = None
    log_files: list[Flushable] = field(default_factory=list)

    def tick(self) -> Outputs:
        """One step: drain inputs, step, send commands, publish alerts and state."""
        now = self.clock()
        store = self.mav.store
        neighbours, acks = store.drain()
        offers, self.pending_offers = self.pending_offers, []
        route = None
        seen: tuple[tuple[str, float], ...] = ()
        if self.zio is not None:
            z_offers, z_neighbours, route, z_seen = self.zio.drain()
            offers += z_offers
            neighbours += z_neighbours
            if z_seen is not None:
                seen = (("zenoh", z_seen),)
            seen += getattr(self.zio, "ground_seen", tuple)()  # a ground outage (issue 18)
        self.tally.add(neighbours, now)
        if now - self._last_tally_s >= self.tally_period_s:
            self.log_tally(now)
        granted = self.zio.granted(now) if self.zio is not None else frozenset()
        inputs = Inputs(
            granted_links=granted,
            telemetry=store.telemetry,
            status=store.status,
            neighbours=tuple(neighbours),
            protocols=tuple(offers),
            route=route,
            acks=tuple(a for a in acks if a.command in EXECUTOR_COMMANDS),
            source_seen_s=seen,
        )
        for ack in acks:
            if ack.command not in EXECUTOR_COMMANDS and not ack.accepted:
                log.warning("autopilot refused command %d (MAV_RESULT %d)", ack.command, ack.result)
        new_position = store.position_count != self._seen_positions
        self._seen_positions = store.position_count
        before = self.state
        self.state, out = step(self.state, inputs, now, self.config)
        self.tally.step(self.state.neighbours.entries)
        if self.zio is not None and self.state.route != before.route:
            self.zio.watch_links(self.state.route)
        sent = self.apply(out, now)
        if new_position and sent:
            self.latencies_s.append(self.wall() - store.position_wall_s)
        recorder = self.recorder
        if recorder is not None:  # after the setpoints went out: never delays them
            recorder.step(before, inputs, self.state, out, now, sent=sent)
            if acks:
                recorder.acks(acks, now)
        self.last_out = out
        self.last_tick_s = now
        tick_wall_s = self.watchdog_clock()
        if self.last_tick_wall_s > 0:
            self._step_gap_s = max(self._step_gap_s, tick_wall_s - self.last_tick_wall_s)
        self.last_tick_wall_s = tick_wall_s
        # 10% slack: ticks at 20 Hz then publish every other one, a steady 10 Hz
        if now - self.last_state_pub_s >= 0.9 / self.cfg.state_rate_hz:
            self.publish_state(now)
        return out

    def apply(self, out: Outputs, now: float) -> bool:
        """Send the step's mode request and setpoints (at most at the adapter's rate), publish
        its alerts, log its lines. Returns whether setpoints were sent."""
        for line in out.log:
            getattr(log, line.level)("%s: %s", self.cfg.vehicle, line.text)
        if out.mode_request is not None:
            mode_cmd = self.adapter.mode_command(out.mode_request)
            self.mav.send_command(mode_cmd)
            if self.recorder is not None:
                self.recorder.command(mode_cmd, now, request=str(out.mode_request))
        sent = False
        # 10% slack so that a 20 Hz telemetry stream is not thinned to 10 Hz by jitter
        due = now - self._last_setpoint_s >= 0.9 * self.adapter.setpoint_period_s
        if out.guidance is not None and due:
            status = self.mav.store.status
            commands, self.memo = self.adapter.setpoints(
                out.guidance,
                self.mav.store.telemetry,
                self.memo,
                in_mode=status is not None and status.mode == self.adapter.engage_mode,
            )
            for cmd in commands:
                self.mav.send_command(cmd)
            if self.recorder is not None:
                self.recorder.setpoints(commands)
            self._last_setpoint_s = now
            sent = True
        if self.zio is not None:
            for alert in out.alerts:
                self.zio.publish_alert(alert)
            if out.admission_request is not None:
                self.zio.request_admission(out.admission_request)
        for alert in out.alerts:
            log.warning("%s: alert %s: %s", self.cfg.vehicle, alert.kind, alert.reason)
        return sent

    def log_tally(self, now: float) -> None:
        """One INFO line of the neighbour sightings heard (:class:`SightingTally`) and of the
        longest time between two steps since the line before (watchdog clock: a stall of
        this process shows here, a silent neighbour only in its gap)."""
        log.info("%s: neighbours heard: %s; steps up to %.2f s apart", self.cfg.vehicle,
                 self.tally.summary(now), self._step_gap_s)  # fmt: skip
        self._last_tally_s = now
        self._step_gap_s = 0.0

    def publish_state(self, now: float) -> None:
        telemetry = self.mav.store.telemetry
        if self.zio is None or telemetry is None:
            return
        status = self.mav.store.status
        in_link = self.last_out.q_link_m is not None and bool(self.state.link_id)
        try:
            state = VehicleState(
                vehicle=self.cfg.vehicle,
                network=self.cfg.network,
                link=self.state.link_id if in_link else "",
                state=str(self.state.phase),
                mode=status.mode if status else "",
                t_unix_s=max(telemetry.t_s, 0.0),
                lat_deg=telemetry.lat_deg,
                lon_deg=telemetry.lon_deg,
                alt_m=telemetry.alt_m,
                vel_ned_mps=telemetry.vel_ned_mps,
                q_link_m=self.last_out.q_link_m if in_link else None,
                p_link_mps=self.last_out.p_link_mps if in_link else None,
                seq=self.seq,
            )
        except ValueError as exc:  # ProtocolRejected: e.g. an out-of-range position
            log.warning("own state not published: %s", exc)
            return
        hold = getattr(self.zio, "hold_protocols", None)  # its neighbourhood's r* (issue 16)
        if hold is not None:
            hold(self.state.cache.links.values())
        self.zio.publish_state(state)
        self.seq += 1
        self.last_state_pub_s = now

    def hand_back(self, why: str, *, level: int = logging.ERROR, kind: str = "watchdog") -> None:
        """Stop commanding and hand back with the failsafe action (``kind`` shutdown or
        watchdog)."""
        if self.state.phase in COMMANDING:
            log.log(
                level,
                "%s: %s; handing back with %s",
                self.cfg.vehicle,
                why,
                self.cfg.failsafe_action,
            )
            cmd = self.adapter.mode_command(self.cfg.failsafe_action)
            self.mav.send_command(cmd)
            before = self.state
            self.state = replace(self.state, phase=Phase.FAILSAFE, engaged=False)
            if self.recorder is not None:
                now = self.clock()
                action = str(self.cfg.failsafe_action)
                self.recorder.command(cmd, now, request=action)
                self.recorder.handed_back(before, self.state, kind, why, action, now)

    async def run(self, stop: asyncio.Event) -> None:
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._heartbeats(stop))
                steps = tg.create_task(self._steps(stop))
                tg.create_task(self._watchdog(stop))
                tg.create_task(self._streams(stop))
                if self.log_files:
                    tg.create_task(self._flush_logs(stop))
                # the step loop may wait up to 1 / rate_hz for telemetry: stop it at once
                tg.create_task(self._cancel_on(stop, steps))
        finally:
            self.log_tally(self.clock())
            self.hand_back("executor stopping", level=logging.WARNING, kind="shutdown")
            if self.recorder is not None:
                self.recorder.stop(self.state, "executor stopping", self.clock())
            for f in self.log_files:
                f.flush()

    async def _flush_logs(self, stop: asyncio.Event) -> None:
        """Flush the flight log and tlog whose oldest unwritten record is due (wall time)."""
        while not stop.is_set():
            await _until_stop(stop, FLUSH_CHECK_S)
            for f in self.log_files:
                f.flush_due()

    @staticmethod
    async def _cancel_on(stop: asyncio.Event, task: asyncio.Task[None]) -> None:
        await stop.wait()
        task.cancel()

    async def _heartbeats(self, stop: asyncio.Event) -> None:
        while not stop.is_set():
            self.mav.send_heartbeat()
            await _until_stop(stop, 1.0)

    async def _steps(self, stop: asyncio.Event) -> None:
        # A new position steps at once. Without one for 1 / rate_hz (telemetry lost, or a slow
        # stream) a timer step runs so that failsafes still fire. Only position steps are
        # throttled to max_rate_hz, and only against each other, so a timer step that happens
        # just before a position never delays it.
        period = 1.0 / self.cfg.rate_hz
        min_period = 1.0 / self.cfg.max_rate_hz
        event = self.mav.position_event
        last_position_tick = -math.inf
        while not stop.is_set():
            # asyncio.timeout, not wait_for (see _until_stop): a position wakes this task in
            # one pass of the event loop, not three behind every other executor's callbacks
            got = event.is_set()
            if got:
                await asyncio.sleep(0)  # yield to the loop between steps, as a wait would
            else:
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(period):
                        got = await event.wait()
            if got:
                wait = min_period - (self.wall() - last_position_tick)
                if wait > 0:
                    await asyncio.sleep(wait)
                event.clear()
                last_position_tick = self.wall()
            self.tick()

    async def _streams(self, stop: asyncio.Event, poll_s: float = 0.1) -> None:
        """Ask for the telemetry streams again while the position stream is slow.

        Only the wanted streams (:func:`stream_requests` without a kind: every autopilot
        accepts them, so a re-request never adds to a refusal count); PX4's turned-off
        extras are asked for once, at start."""
        wanted_hz = dict(STREAMS)[Msg.GLOBAL_POSITION_INT]
        store = self.mav.store
        t0, n0 = self.clock(), store.position_count
        while not stop.is_set():
            await _until_stop(stop, poll_s)
            now = self.clock()
            if now - t0 < self.stream_check_s:
                continue
            rate_hz = (store.position_count - n0) / (now - t0)
            if rate_hz < 0.5 * wanted_hz:
                log.info("%s: position stream at %.1f Hz (asked for %.0f): asking again",
                         self.cfg.vehicle, rate_hz, wanted_hz)  # fmt: skip
                for request in stream_requests():
                    self.mav.send_command(request)
                    if self.recorder is not None:
                        self.recorder.command(request, now, request="stream")
                self.stream_requests_sent += 1
            t0, n0 = now, store.position_count

    async def _watchdog(self, stop: asyncio.Event) -> None:
        while not stop.is_set():
            await _until_stop(stop, self.cfg.watchdog_s / 2)
            gap_s = self.watchdog_clock() - self.last_tick_wall_s
            if gap_s > self.cfg.watchdog_s and self.last_tick_wall_s > 0:
                self.hand_back(f"no executor step for {self.cfg.watchdog_s} s")
