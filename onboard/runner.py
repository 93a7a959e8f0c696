"""Wiring: clock, MAVLink link, Zenoh session and the pure step, in one asyncio TaskGroup.

A step runs when a new GLOBAL_POSITION_INT arrives (so the setpoint follows the telemetry
with the least delay; the executor asks for it at 20 Hz) and, without one, every
``1 / rate_hz`` s (so stale telemetry is noticed); position steps never come faster than
``max_rate_hz``. A watchdog task hands control back if the step
loop itself stops (ArduPlane has no GUIDED timeout of its own).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from onboard.autopilot.adapters import (
    ENVELOPE_PARAMS,
    STREAMS,
    Adapter,
    AdapterMemo,
    envelope_from_params,
    stream_requests,
)
from onboard.autopilot.commands import EXECUTOR_COMMANDS
from onboard.autopilot.mavlink_io import EndpointError, MavlinkLink, parse_endpoint
from onboard.clock import AutopilotClock
from onboard.executor import (
    COMMANDING,
    ExecutorConfig,
    ExecutorState,
    Phase,
    initial_state,
    step,
)
from onboard.failsafe import FailsafeConfig
from onboard.guidance import GuidanceConfig
from onboard.neighbours import SightingTally
from onboard.protocol_cache import Verifier, accept_unsigned, offer_from_bytes
from onboard.types import AutopilotKind, Inputs, ModeRequest, Outputs, ProtocolOffer
from onboard.zenoh_io import (
    ZenohIO,
    ZenohNotYetReachable,
    config_connect_endpoints,
    load_config_file,
)
from protocols.control.kinematics import FixedWingLimits
from protocols.wire.keys import TrustStore
from protocols.wire.mavlink_signing import load_mavlink_key
from protocols.wire.signing import envelope_verifier
from protocols.wire.state import VehicleState

MAVLINK_MSG_ID_GLOBAL_POSITION_INT = 33

log = logging.getLogger("skylane.onboard")


@dataclass(frozen=True)
class RunnerConfig:
    """Everything ``skylane onboard`` is told (flags or TOML)."""

    mavlink: str
    vehicle: str
    network: str
    route: tuple[str, ...] = ()
    zenoh_connect: tuple[str, ...] = ()
    zenoh_listen: tuple[str, ...] = ()
    zenoh: bool = True
    zenoh_config: str | None = None  # --zenoh-config: a Zenoh JSON5 file (TLS, ACL client)
    protocol_files: tuple[str, ...] = ()
    trust_dir: str | None = None  # --trust: fly only protocols signed by a key in it
    autopilot: AutopilotKind | None = None
    failsafe_action: ModeRequest = ModeRequest.LOITER
    exit_action: ModeRequest = ModeRequest.LOITER
    required_sources: tuple[str, ...] = ()
    require_admission: bool = False
    rate_hz: float = 10.0
    max_rate_hz: float = 50.0
    state_rate_hz: float = 10.0
    connect_timeout_s: float = 10.0  # first HEARTBEAT; first Zenoh peer (--zenoh-connect)
    param_timeout_s: float = 3.0
    watchdog_s: float = 1.0
    lead_s: float = 1.0
    bank_max_deg: float = 45.0
    climb_max_mps: float = 5.0
    sink_max_mps: float = 5.0
    accel_max_mps2: float = 3.0
    # --mavlink-key: MAVLink 2 signing key file; sign everything, accept only signed frames
    mavlink_key: str | None = None
    setup_signing: bool = False  # --setup-signing: first give the autopilot the key


def protocol_verifier(cfg: RunnerConfig) -> Verifier:
    """What checks a received protocol: the ``--trust`` store's signatures, or nothing.

    With ``trust_dir``: :func:`protocols.wire.signing.envelope_verifier` over a
    :class:`protocols.wire.keys.TrustStore`, which re-reads the directory when it changes (a
    ``.pub`` deleted stops being trusted at the next document, no restart); unsigned
    documents are refused. Without: every document is accepted, and a warning says so once.

    Raises
    ------
    KeyFileError
        If ``trust_dir`` is not a directory (one line, exit 2).
    """
    if cfg.trust_dir is None:
        log.warning(
            "%s: no --trust DIR: protocols are NOT verified (unsigned documents accepted)",
            cfg.vehicle,
        )
        return accept_unsigned
    store = TrustStore(cfg.trust_dir)
    log.info("%s: trusting keys %s from %s", cfg.vehicle, sorted(store), cfg.trust_dir)
    if not len(store):
        log.warning("%s: trust store %s holds no key: every protocol is refused", cfg.vehicle,
                    cfg.trust_dir)  # fmt: skip
    return envelope_verifier(store)


def executor_config(
    cfg: RunnerConfig,
    kind: AutopilotKind,
    adapter: Adapter,
    verify: Verifier = accept_unsigned,
) -> ExecutorConfig:
    """The pure executor's configuration for this vehicle and autopilot."""
    env = adapter.envelope
    limits = FixedWingLimits(
        v_min_mps=env.v_min_mps if env else 1.0,
        v_max_mps=env.v_max_mps if env else 100.0,
        bank_max_rad=math.radians(cfg.bank_max_deg),
        climb_max_mps=cfg.climb_max_mps,
        sink_max_mps=cfg.sink_max_mps,
        accel_max_mps2=cfg.accel_max_mps2,
    )
    guidance = GuidanceConfig(
        lead_s=cfg.lead_s,
        fixed_wing=kind.is_fixed_wing,
        limits=limits if kind.is_fixed_wing else None,
        envelope=env,
        climb_max_mps=cfg.climb_max_mps,
        sink_max_mps=cfg.sink_max_mps,
    )
    return ExecutorConfig(
        vehicle=cfg.vehicle,
        network=cfg.network,
        autopilot=kind,
        guidance=guidance,
        failsafe=FailsafeConfig(action=cfg.failsafe_action, required_sources=cfg.required_sources),
        exit_action=cfg.exit_action,
        route=cfg.route,
        require_grant=cfg.require_admission,
        verify=verify,
    )


def read_protocol_files(paths: Sequence[str], now_s: float) -> list[ProtocolOffer]:
    """Protocol documents from files (offline use and tests); unreadable = OSError."""
    return [offer_from_bytes(now_s, path, Path(path).read_bytes()) for path in paths]


@dataclass
class Runner:
    """One executor beside one autopilot. Build with :meth:`start`, drive with :meth:`run`."""

    cfg: RunnerConfig
    mav: MavlinkLink
    zio: ZenohIO | None
    adapter: Adapter
    config: ExecutorConfig
    clock: Callable[[], float]
    state: ExecutorState = field(default_factory=lambda: ExecutorState())
    memo: AdapterMemo = field(default_factory=AdapterMemo)
    pending_offers: list[ProtocolOffer] = field(default_factory=list)
    last_tick_s: float = 0.0
    # the watchdog's time base: monotonic wall time by default (it watches this process's own
    # loop, which stalls in wall time whatever the autopilot's clock does); a lockstep or
    # paced simulation (the demo) passes its simulated clock, which stops when this process
    # does (the world waits for the slowest process), so a starved host is not a frozen loop
    watchdog_clock: Callable[[], float] = time.monotonic
    last_tick_wall_s: float = 0.0  # watchdog_clock() at the last step
    last_state_pub_s: float = -math.inf
    seq: int = 0
    last_out: Outputs = field(default_factory=Outputs)
    latencies_s: collections.deque[float] = field(
        default_factory=lambda: collections.deque(maxlen=100_000)
    )
    _seen_positions: int = 0
    _last_setpoint_s: float = -math.inf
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
        previous_route = self.state.route
        self.state, out = step(self.state, inputs, now, self.config)
        self.tally.step(self.state.neighbours.entries)
        if self.zio is not None and self.state.route != previous_route:
            self.zio.watch_links(self.state.route)
        sent = self.apply(out, now)
        if new_position and sent:
            self.latencies_s.append(time.perf_counter() - store.position_perf_s)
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
            self.mav.send_command(self.adapter.mode_command(out.mode_request))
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
        self.zio.publish_state(state)
        self.seq += 1
        self.last_state_pub_s = now

    def hand_back(self, why: str, *, level: int = logging.ERROR) -> None:
        """Stop commanding and hand back with the failsafe action (shutdown, watchdog)."""
        if self.state.phase in COMMANDING:
            log.log(
                level,
                "%s: %s; handing back with %s",
                self.cfg.vehicle,
                why,
                self.cfg.failsafe_action,
            )
            self.mav.send_command(self.adapter.mode_command(self.cfg.failsafe_action))
            self.state = replace(self.state, phase=Phase.FAILSAFE, engaged=False)

    async def run(self, stop: asyncio.Event) -> None:
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._heartbeats(stop))
                steps = tg.create_task(self._steps(stop))
                tg.create_task(self._watchdog(stop))
                tg.create_task(self._streams(stop))
                # the step loop may wait up to 1 / rate_hz for telemetry: stop it at once
                tg.create_task(self._cancel_on(stop, steps))
        finally:
            self.log_tally(self.clock())
            self.hand_back("executor stopping", level=logging.WARNING)

    @staticmethod
    async def _cancel_on(stop: asyncio.Event, task: asyncio.Task[None]) -> None:
        await stop.wait()
        task.cancel()

    async def _heartbeats(self, stop: asyncio.Event) -> None:
        while not stop.is_set():
            self.mav.send_heartbeat()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), 1.0)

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
            got = False
            with contextlib.suppress(TimeoutError):
                got = await asyncio.wait_for(event.wait(), period)
            if got:
                wait = min_period - (time.monotonic() - last_position_tick)
                if wait > 0:
                    await asyncio.sleep(wait)
                event.clear()
                last_position_tick = time.monotonic()
            self.tick()

    async def _streams(self, stop: asyncio.Event, poll_s: float = 0.1) -> None:
        """Ask for the telemetry streams again while the position stream is slow.

        Only the wanted streams (:func:`stream_requests` without a kind: every autopilot
        accepts them, so a re-request never adds to a refusal count); PX4's turned-off
        extras are asked for once, at start."""
        wanted_hz = dict(STREAMS)[MAVLINK_MSG_ID_GLOBAL_POSITION_INT]
        store = self.mav.store
        t0, n0 = self.clock(), store.position_count
        while not stop.is_set():
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), poll_s)
            now = self.clock()
            if now - t0 < self.stream_check_s:
                continue
            rate_hz = (store.position_count - n0) / (now - t0)
            if rate_hz < 0.5 * wanted_hz:
                log.info("%s: position stream at %.1f Hz (asked for %.0f): asking again",
                         self.cfg.vehicle, rate_hz, wanted_hz)  # fmt: skip
                for request in stream_requests():
                    self.mav.send_command(request)
                self.stream_requests_sent += 1
            t0, n0 = now, store.position_count

    async def _watchdog(self, stop: asyncio.Event) -> None:
        while not stop.is_set():
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), self.cfg.watchdog_s / 2)
            gap_s = self.watchdog_clock() - self.last_tick_wall_s
            if gap_s > self.cfg.watchdog_s and self.last_tick_wall_s > 0:
                self.hand_back(f"no executor step for {self.cfg.watchdog_s} s")


def build_runner(
    cfg: RunnerConfig,
    mav: MavlinkLink,
    zio: ZenohIO | None,
    *,
    clock: Callable[[], float] = time.time,
) -> Runner:
    """A runner for a link that has met its autopilot (HEARTBEAT seen, parameters read)."""
    status = mav.store.status
    kind = cfg.autopilot or (status.kind if status else None)
    if kind is None:
        raise EndpointError(
            f"the autopilot on {mav.endpoint} is not one skylane drives (ArduPlane, ArduCopter, "
            "PX4); pass --autopilot to override"
        )
    envelope = envelope_from_params(kind, mav.store.params)
    names = envelope_param_names(kind)
    if names and envelope is None:
        log.warning(
            "%s: airspeed envelope %s not read; flying the link's range", cfg.vehicle, names
        )
    adapter = Adapter(kind, envelope)
    config = executor_config(cfg, kind, adapter, protocol_verifier(cfg))
    if zio is not None:
        zio.watch_links(cfg.route)
    runner = Runner(cfg, mav, zio, adapter, config, clock, state=initial_state(config))
    runner.pending_offers = read_protocol_files(cfg.protocol_files, clock())
    log.info("%s: %s on %s, envelope %s", cfg.vehicle, kind, mav.endpoint, envelope)
    return runner


def envelope_param_names(kind: AutopilotKind) -> list[str]:
    return [n for pair in ENVELOPE_PARAMS[kind] for n in pair]


async def start(
    cfg: RunnerConfig,
    stack: contextlib.AsyncExitStack,
    *,
    clock: Callable[[], float] = time.time,
    autopilot_clock: AutopilotClock | None = None,
) -> Runner:
    """Open the links, meet the autopilot, read its envelope; everything closes with ``stack``.

    With ``autopilot_clock`` (``--clock autopilot``) the link feeds it the autopilot's
    time_boot_ms and stamps own telemetry with it; ``clock`` must then read it.
    """
    endpoint = parse_endpoint(cfg.mavlink)
    if cfg.setup_signing and cfg.mavlink_key is None:
        raise EndpointError("--setup-signing needs --mavlink-key FILE (the key to give)")
    key = load_mavlink_key(cfg.mavlink_key) if cfg.mavlink_key is not None else None
    mav = await stack.enter_async_context(
        MavlinkLink(
            endpoint,
            clock=clock,
            kind_override=cfg.autopilot,
            autopilot_clock=autopilot_clock,
            mavlink_key=key,
        )
    )
    if key is None:
        log.info("%s: no --mavlink-key: MAVLink frames are not signed", cfg.vehicle)
    elif cfg.setup_signing:
        await mav.setup_signing(cfg.connect_timeout_s)
    status = await mav.wait_heartbeat(cfg.connect_timeout_s)
    kind = cfg.autopilot or status.kind
    for request in stream_requests(kind):
        mav.send_command(request)
    names = envelope_param_names(kind) if kind is not None else []
    deadline = time.monotonic() + cfg.param_timeout_s
    while names and kind is not None and envelope_from_params(kind, mav.store.params) is None:
        if time.monotonic() > deadline:
            break
        for name in names:
            mav.request_param(name)
        await asyncio.sleep(0.2)
    zio = None
    if cfg.zenoh and (cfg.autopilot or status.kind):
        endpoints = list(cfg.zenoh_connect)
        if not endpoints and cfg.zenoh_config is not None:
            endpoints = config_connect_endpoints(load_config_file(cfg.zenoh_config))
        deadline = time.monotonic() + cfg.connect_timeout_s
        while zio is None:
            # a vehicle that only connects is a Zenoh client (onboard.zenoh_io.make_config),
            # whose session does not open until a router or peer answers: retry until the
            # connect timeout, as a peer session's background retries would
            try:
                zio = stack.enter_context(
                    ZenohIO(
                        cfg.network,
                        cfg.vehicle,
                        connect=cfg.zenoh_connect,
                        listen=cfg.zenoh_listen,
                        clock=clock,
                        config_file=cfg.zenoh_config,
                    )
                )
            except ZenohNotYetReachable:
                if time.monotonic() > deadline:
                    raise _unreachable(endpoints, cfg.connect_timeout_s) from None
                await asyncio.sleep(0.2)
        if endpoints:
            await wait_zenoh_peer(zio, endpoints, cfg.connect_timeout_s, deadline=deadline)
    return build_runner(cfg, mav, zio, clock=clock)


class ZenohUnreachable(OSError):
    """No Zenoh peer or router reachable at the --zenoh-connect endpoints (exit 2)."""


async def wait_zenoh_peer(
    zio: ZenohIO, endpoints: Sequence[str], timeout_s: float, *, deadline: float | None = None
) -> None:
    """Wait until the session has a peer or a router; raise :class:`ZenohUnreachable` if not.

    Zenoh opens a peer session even when nothing answers at its connect endpoints (it keeps
    retrying in the background), so reachability is checked on the session's peer list.
    ``deadline`` (monotonic s) overrides ``now + timeout_s`` when part of the time is spent.
    """
    if deadline is None:
        deadline = time.monotonic() + timeout_s
    while not zio.connected():
        if time.monotonic() > deadline:
            raise _unreachable(endpoints, timeout_s)
        await asyncio.sleep(0.05)


def _unreachable(endpoints: Sequence[str], timeout_s: float) -> ZenohUnreachable:
    hint = "is the ground or a router running there?"
    if any(e.startswith(("tls/", "quic/")) for e in endpoints):
        # a TLS ground that refuses our certificate looks the same to a client as no ground
        # at all (zenoh only says "Unable to connect")
        hint += " does it accept this vehicle's certificate?"
    return ZenohUnreachable(
        f"no Zenoh peer or router reachable at {', '.join(endpoints)} within "
        f"{timeout_s:g} s (--zenoh-connect; {hint})"
    )
