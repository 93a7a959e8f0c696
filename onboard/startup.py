"""Start-up: open the links, meet the autopilot, read its envelope, build the :class:`Runner`.

:func:`start` is what ``skylane onboard`` runs before flying: it opens the MAVLink endpoint
(:mod:`onboard.autopilot.mavlink_io`), optionally gives the autopilot the signing key, waits
for its HEARTBEAT, asks for the telemetry streams and the airspeed-envelope parameters, then
opens the Zenoh session (:mod:`onboard.zenoh_io`) and waits for a peer or router at its
connect endpoints. :func:`build_runner` makes the runner for a link that has met its
autopilot (a lockstep harness calls it directly, ``skylane.lockstep``). With
``--tlog`` the tlog opens first (it records the whole link, the first HEARTBEAT included);
with ``--flight-log`` its directory is checked first (a path that cannot be written fails
before any wait) and the file opens once the autopilot is met, so a service restarting while
its autopilot is off leaves no empty logs (:mod:`onboard.flightlog`). Every wait is a
deadline on the injected wall clock; every failure a user can fix is one line (a
:class:`~protocols.errors.UserError`, exit 2).
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
from collections.abc import Callable, Sequence
from pathlib import Path

from onboard.autopilot.adapters import (
    Adapter,
    envelope_from_params,
    envelope_param_names,
    stream_requests,
)
from onboard.autopilot.mavlink_io import MavlinkLink, MavlinkUnavailable
from onboard.clock import AutopilotClock, monotonic_s, unix_s
from onboard.config import (
    RunnerConfig,
    executor_config,
    flight_log_header,
    protocol_verifier,
    read_protocol_files,
    zenoh_settings,
)
from onboard.flightlog.recorder import Recorder
from onboard.flightlog.writer_io import (
    FlightLogWriter,
    TlogWriter,
    check_rotation,
    check_writable,
)
from onboard.ports import MavlinkPort, ZenohPort
from onboard.runner import Runner
from onboard.state import initial_state
from onboard.zenoh_io import ZenohIO, ZenohNotYetReachable
from protocols.errors import UserError
from protocols.wire.endpoints import EndpointError, parse_endpoint
from protocols.wire.mavlink_signing import load_mavlink_key

log = logging.getLogger("skylane.onboard")


class ZenohUnreachable(UserError, OSError):
    """No Zenoh peer or router reachable at the --zenoh-connect endpoints (exit 2)."""


def build_runner(
    cfg: RunnerConfig,
    mav: MavlinkPort,
    zio: ZenohPort | None,
    *,
    clock: Callable[[], float] = unix_s,
    wall: Callable[[], float] = monotonic_s,
    flight_log: FlightLogWriter | None = None,
) -> Runner:
    """A runner for a link that has met its autopilot (HEARTBEAT seen, parameters read),
    recording into ``flight_log`` when given.

    Raises
    ------
    MavlinkUnavailable
        The autopilot is not one skylane drives and ``cfg.autopilot`` does not say which.
    """
    status = mav.store.status
    kind = cfg.autopilot or (status.kind if status else None)
    if kind is None:
        raise MavlinkUnavailable(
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
    runner = Runner(
        cfg=cfg,
        mav=mav,
        zio=zio,
        adapter=adapter,
        config=config,
        clock=clock,
        state=initial_state(config),
        wall=wall,
    )
    if flight_log is not None:
        runner.recorder = Recorder(flight_log.write, flight_log.context)
        runner.log_files.append(flight_log)
        limits = None if envelope is None else {
            "v_min_mps": envelope.v_min_mps, "v_max_mps": envelope.v_max_mps}  # fmt: skip
        runner.recorder.autopilot(clock(), str(kind), str(mav.endpoint), limits)
    runner.pending_offers = read_protocol_files(cfg.protocol_files, clock())
    log.info("%s: %s on %s, envelope %s", cfg.vehicle, kind, mav.endpoint, envelope)
    return runner


async def start(
    cfg: RunnerConfig,
    stack: contextlib.AsyncExitStack,
    *,
    clock: Callable[[], float] = unix_s,
    autopilot_clock: AutopilotClock | None = None,
    wall: Callable[[], float] = monotonic_s,
) -> Runner:
    """Open the links, meet the autopilot, read its envelope; everything closes with ``stack``.

    With ``autopilot_clock`` (``--clock autopilot``) the link feeds it the autopilot's
    time_boot_ms and stamps own telemetry with it; ``clock`` must then read it. ``wall``
    (monotonic s) times the waits.

    Raises
    ------
    EndpointError
        A malformed ``--mavlink`` or Zenoh endpoint, or ``--setup-signing`` without a key.
    MavlinkUnavailable
        The endpoint cannot be opened or no (correctly signed) HEARTBEAT arrives in time.
    ZenohUnreachable
        No Zenoh peer or router answers at the connect endpoints in time.
    """
    endpoint = parse_endpoint(cfg.mavlink)
    if cfg.setup_signing and cfg.mavlink_key is None:
        raise EndpointError("--setup-signing needs --mavlink-key FILE (the key to give)")
    key = load_mavlink_key(cfg.mavlink_key) if cfg.mavlink_key is not None else None
    if cfg.flight_log is not None:
        check_writable(Path(cfg.flight_log), "flight log")
        check_rotation(_max_bytes(cfg), cfg.flight_log_keep)
    tlog = None
    if cfg.tlog is not None:
        tlog = stack.enter_context(TlogWriter(Path(cfg.tlog), clock=clock, wall=wall))
        log.info("%s: tlog %s", cfg.vehicle, cfg.tlog)
    mav = await stack.enter_async_context(
        MavlinkLink(
            endpoint,
            clock=clock,
            kind_override=cfg.autopilot,
            autopilot_clock=autopilot_clock,
            mavlink_key=key,
            wall=wall,
        )
    )
    if tlog is not None:
        mav.tap = tlog.tap
    if key is None:
        log.info("%s: no --mavlink-key: MAVLink frames are not signed", cfg.vehicle)
    elif cfg.setup_signing:
        await mav.setup_signing(cfg.connect_timeout_s)
    status = await mav.wait_heartbeat(cfg.connect_timeout_s)
    kind = cfg.autopilot or status.kind
    for request in stream_requests(kind):
        mav.send_command(request)
    names = envelope_param_names(kind) if kind is not None else []
    deadline = wall() + cfg.param_timeout_s
    while names and kind is not None and envelope_from_params(kind, mav.store.params) is None:
        if wall() > deadline:
            break
        for name in names:
            mav.request_param(name)
        await asyncio.sleep(0.2)
    flight_log = open_flight_log(cfg, stack, clock=clock, wall=wall)
    zio = None
    if cfg.zenoh and (cfg.autopilot or status.kind):
        zio = await _open_zenoh(cfg, stack, clock, wall)
    runner = build_runner(cfg, mav, zio, clock=clock, wall=wall, flight_log=flight_log)
    if tlog is not None:
        runner.log_files.append(tlog)
    # Everything start-up made (protocols, pymavlink's message classes, the Zenoh session,
    # the other executors of a host) is moved out of the cyclic collector's sight: a full
    # collection otherwise re-scans it in flight, a pause of milliseconds in the control
    # loop (benchmarks/executor.py, 100 executors: p99 2.2-4.8 ms without, 0.6-1.3 ms with).
    # Frozen objects are still freed by reference counting; only cycles among them stay.
    gc.freeze()
    return runner


def open_flight_log(
    cfg: RunnerConfig,
    stack: contextlib.ExitStack | contextlib.AsyncExitStack,
    *,
    clock: Callable[[], float] = unix_s,
    wall: Callable[[], float] = monotonic_s,
) -> FlightLogWriter | None:
    """Open ``cfg.flight_log`` (the exact path; None: not asked for), closed by ``stack``.

    Raises
    ------
    FlightLogUnavailable
        The file cannot be created, or the rotation options are out of range (one line).
    """
    if cfg.flight_log is None:
        return None
    path = Path(cfg.flight_log)
    writer = FlightLogWriter(
        path,
        flight_log_header(cfg, path.stem, unix_s()),
        clock=clock,
        max_bytes=_max_bytes(cfg),
        keep=cfg.flight_log_keep,
        wall=wall,
    )
    log.info("%s: flight log %s", cfg.vehicle, path)
    return stack.enter_context(writer)


def _max_bytes(cfg: RunnerConfig) -> int:
    return int(cfg.flight_log_max_mb * 1024 * 1024)


async def _open_zenoh(
    cfg: RunnerConfig,
    stack: contextlib.AsyncExitStack,
    clock: Callable[[], float],
    wall: Callable[[], float],
) -> ZenohIO:
    """The vehicle's Zenoh session, once a peer or router answers (or ZenohUnreachable)."""
    zio = ZenohIO(cfg.network, cfg.vehicle, settings=zenoh_settings(cfg), clock=clock)
    endpoints = zio.connect_endpoints
    deadline = wall() + cfg.connect_timeout_s
    while True:
        # a vehicle that only connects is a Zenoh client (onboard.zenoh_io.session_config),
        # whose session does not open until a router or peer answers: retry until the
        # connect timeout, as a peer session's background retries would
        try:
            stack.enter_context(zio)
            break
        except ZenohNotYetReachable:
            if wall() > deadline:
                raise _unreachable(endpoints, cfg.connect_timeout_s) from None
            await asyncio.sleep(0.2)
    if endpoints:
        await wait_zenoh_peer(zio, endpoints, cfg.connect_timeout_s, deadline=deadline, wall=wall)
    return zio


async def wait_zenoh_peer(
    zio: ZenohIO,
    endpoints: Sequence[str],
    timeout_s: float,
    *,
    deadline: float | None = None,
    wall: Callable[[], float] = monotonic_s,
) -> None:
    """Wait until the session has a peer or a router; raise :class:`ZenohUnreachable` if not.

    Zenoh opens a peer session even when nothing answers at its connect endpoints (it keeps
    retrying in the background), so reachability is checked on the session's peer list.
    ``deadline`` (``wall`` s) overrides ``now + timeout_s`` when part of the time is spent.
    """
    if deadline is None:
        deadline = wall() + timeout_s
    while not zio.connected():
        if wall() > deadline:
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
