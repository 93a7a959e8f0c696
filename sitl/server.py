"""The SITL server: a swarm, one emulated autopilot and MAVLink endpoint per vehicle, a clock.

:class:`Sitl` is the core without sockets: :meth:`Sitl.tick` advances simulated time by one
step (autopilots, physics, due telemetry, sensing) and hands every outgoing frame to a
sink; :meth:`Sitl.receive` feeds a datagram from a client to a vehicle. Lockstep runs call
``advance`` directly (bit-for-bit repeatable for a seed); :func:`serve` runs the same core
in real time with a speed-up over UDP (``sitl.udp_io``) inside one asyncio TaskGroup.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import struct
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from protocols.wire.faults import FaultConfig
from sitl.clock import FixedStepper, RealtimeClock
from sitl.firmware.autopilot import Autopilot, AutopilotConfig
from sitl.firmware.families import make_autopilot
from sitl.firmware.flavours import STREAMABLE, Flavour, Msg, Severity
from sitl.firmware.requests import Reply, SendMessage, StatusText
from sitl.link_signing import SetupSigning
from sitl.mavlink_io import Geodesy, VehicleLink, tlog_record
from sitl.models import FixedWingParams, MulticopterParams
from sitl.sensors import (
    LatencyQueue,
    RateGate,
    SensorConfig,
    adsb_reports_all,
    obstacle_relative_all,
)
from sitl.swarm import Swarm
from sitl.telemetry_io import Telemetry
from sitl.tlog_io import Tlog, open_tlog

log = logging.getLogger(__name__)

ADSB_OFF = SensorConfig(enabled=False)
OBSTACLES_OFF = SensorConfig(enabled=False)
MAX_DATAGRAM_B = 1400


class SitlError(ValueError):
    """A configuration the user can fix (bad spawn file, endpoint, options): one line."""


@dataclass(frozen=True)
class Endpoint:
    """``udpout://HOST:PORT`` (vehicle i sends to PORT+i) or ``udpin://HOST:PORT`` (listens)."""

    mode: str
    host: str
    port: int

    def port_of(self, index: int) -> int:
        return self.port + index

    def url_of(self, index: int) -> str:
        return f"{self.mode}://{self.host}:{self.port_of(index)}"


def parse_endpoint(url: str, vehicles: int) -> Endpoint:
    """Parse and check ``--mavlink`` for ``vehicles`` vehicles (raises SitlError)."""
    mode, sep, rest = url.partition("://")
    if not sep or mode not in ("udpout", "udpin"):
        raise SitlError(f"--mavlink {url!r}: expected udpout://HOST:PORT or udpin://HOST:PORT")
    host, colon, port_s = rest.rpartition(":")
    host = host.strip("[]")
    if not colon or not host or not port_s.isdigit():
        raise SitlError(f"--mavlink {url!r}: expected HOST:PORT after {mode}://")
    port = int(port_s)
    if not port >= 1 or port + vehicles - 1 > 65535:
        raise SitlError(
            f"--mavlink {url!r}: ports {port}..{port + vehicles - 1} are not all in 1..65535"
        )
    return Endpoint(mode, host, port)


@dataclass(frozen=True)
class VehicleSpec:
    """One vehicle at start: its firmware, identity, initial state, sensing and parameters."""

    flavour: Flavour
    sysid: int
    pos_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel_enu_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading_deg: float = 0.0
    on_ground: bool = True
    adsb: SensorConfig = ADSB_OFF
    obstacles: SensorConfig = OBSTACLES_OFF
    params: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class SitlConfig:
    """The whole SITL: home (WGS84, m AMSL), vehicles, physics step, seed, emulation settings."""

    home: Geodesy
    vehicles: tuple[VehicleSpec, ...]
    tick_s: float = 0.02
    seed: int = 0
    autopilot: AutopilotConfig = field(default_factory=AutopilotConfig)
    start_unix_s: float | None = None  # tlog and GPS time of t = 0 (None: the wall clock)
    fw: FixedWingParams | None = None
    mc: MulticopterParams | None = None
    faults: FaultConfig | None = None  # injected on the UDP edge by serve (sitl.udp_io)
    # MAVLink 2 signing key (32 bytes) of every vehicle; None: unsigned until SETUP_SIGNING
    mavlink_key: bytes | None = None


class StreamSchedule:
    """Message intervals and due times of every vehicle (N x M arrays), stepped vectorised."""

    def __init__(self, n: int) -> None:
        self.msgs = tuple(STREAMABLE)
        self.col = {m: k for k, m in enumerate(self.msgs)}
        self.interval_s = np.full((n, len(self.msgs)), np.inf)
        self.next_s = np.full((n, len(self.msgs)), np.inf)
        self.now_s = 0.0

    def row(self, i: int) -> RowStreams:
        return RowStreams(self, i)

    def due(self, now_s: float) -> list[tuple[Msg, list[int]]]:
        """(message, vehicles) due at ``now_s``; schedules their next send."""
        self.now_s = now_s
        hit = self.next_s <= now_s + 1e-9
        if not hit.any():
            return []
        nxt = self.next_s[hit] + self.interval_s[hit]
        self.next_s[hit] = np.where(nxt <= now_s, now_s + self.interval_s[hit], nxt)
        rows, cols = np.nonzero(hit)
        out = []
        for k in np.unique(cols).tolist():
            out.append((self.msgs[k], rows[cols == k].tolist()))
        return out


@dataclass
class RowStreams:
    """One vehicle's view of the schedule (the StreamControl the Autopilot talks to)."""

    schedule: StreamSchedule
    i: int

    def set_interval(self, msg: Msg, interval_s: float) -> None:
        k = self.schedule.col[msg]
        old = self.schedule.interval_s[self.i, k]
        self.schedule.interval_s[self.i, k] = interval_s
        if interval_s != old:  # a new rate starts now (an infinite interval: never)
            self.schedule.next_s[self.i, k] = (
                math.inf if math.isinf(interval_s) else self.schedule.now_s
            )

    def interval(self, msg: Msg) -> float:
        return float(self.schedule.interval_s[self.i, self.schedule.col[msg]])


Sink = Callable[[int, bytes], None]


class Sitl:
    """The SITL core (no sockets): see the module docstring.

    Parameters
    ----------
    config : SitlConfig
    sink : callable(i, datagram) or None
        Receives outgoing datagrams of vehicle i (several frames joined, <= 1400 B).
    tlog_dir : path or None
        Writes ``vehicle-<sysid>.tlog`` per vehicle (both directions).
    """

    def __init__(
        self, config: SitlConfig, sink: Sink | None = None, tlog_dir: Path | None = None
    ) -> None:
        self.config = config
        specs = config.vehicles
        if not specs:
            raise SitlError("need at least one vehicle")
        sysids = [s.sysid for s in specs]
        if len(set(sysids)) != len(sysids) or not all(1 <= s <= 255 for s in sysids):
            raise SitlError("vehicle sysids must be unique and in 1..255")
        self.n = len(specs)
        self.sink = sink
        self.geo = config.home
        self.start_unix_s = time.time() if config.start_unix_s is None else config.start_unix_s
        fw = config.fw or _fw_params(specs)
        self.swarm = Swarm([s.flavour.kind for s in specs], fw=fw, mc=config.mc, seed=config.seed)
        for i, s in enumerate(specs):
            self.swarm.set_state(
                i,
                s.pos_enu_m,
                s.vel_enu_mps,
                on_ground=s.on_ground,
                theta_enu_rad=math.radians(90.0 - s.heading_deg),
            )
        self.schedule = StreamSchedule(self.n)
        self.autopilots: list[Autopilot] = []
        ap_config = AutopilotConfig(
            **{**config.autopilot.__dict__, "origin_alt_amsl_m": self.geo.alt_m}
        )
        for i, s in enumerate(specs):
            cls = make_autopilot(s.flavour.family)
            ap = cls(
                i,
                s.flavour,
                self.swarm,
                self.schedule.row(i),
                sysid=s.sysid,
                now_s=0.0,
                config=ap_config,
                param_overrides=s.params,
            )
            if not s.on_ground:  # spawned flying: armed, in the mode an external controller uses
                ap.booted = True
                ap.armed = True
                ap._set_mode(
                    s.flavour.mode(
                        s.flavour.guided_mode if s.flavour.family != "px4" else "AUTO_LOITER"
                    ),
                    0.0,
                )
                if hasattr(ap, "user_mode"):
                    ap.user_mode = ap.mode
            self.autopilots.append(ap)
        self.links = [VehicleLink(s.sysid, 1, self.geo) for s in specs]
        self.telemetry = Telemetry(
            self.geo, self.swarm, self.autopilots, self.links, self.start_unix_s
        )
        self.stepper = FixedStepper(config.tick_s)
        for link in self.links:  # signing timestamps follow the simulated unix time
            link.signing.time_unix = self._unix_now
            if config.mavlink_key is not None:
                link.signing.set_key(config.mavlink_key)
        self._next_nav_s = 0.0
        self._out: list[list[bytes]] = [[] for _ in range(self.n)]
        self._sensor_setup(specs)
        self.tlogs = _open_tlogs(tlog_dir, specs) if tlog_dir is not None else None
        self.frames_out = 0
        self.bytes_out = 0
        self.telemetry_errors = 0
        self.datagrams_in = 0

    @property
    def time_s(self) -> float:
        return self.stepper.time_s

    def _unix_now(self) -> float:
        return self.start_unix_s + self.stepper.time_s

    @property
    def signing_rejected(self) -> int:
        """Frames dropped by the MAVLink signing checks (unsigned, bad signature, replay)."""
        return sum(link.signing.rejected_total for link in self.links)

    # ------------------------------------------------------------------ stepping
    def tick(self) -> None:
        """One step of ``tick_s``: autopilots (every nav period), physics, telemetry, sensing."""
        now = self.time_s
        self.telemetry.begin_tick(now)
        if now >= self._next_nav_s - 1e-9:
            self._next_nav_s = now + self.config.autopilot.nav_period_s
            for i, ap in enumerate(self.autopilots):
                replies = ap.tick(now)
                if replies:
                    self._replies(i, replies, now)
        self.swarm.step(self.config.tick_s)
        now = self.stepper.advance()
        self.telemetry.begin_tick(now)
        for msg, idx in self.schedule.due(now):
            try:
                for i, frame in self.telemetry.frames(msg, idx, now):
                    self._out[i].append(frame)
            except (ValueError, OverflowError, struct.error):  # a state no frame can carry
                self.telemetry_errors += 1
                if self.telemetry_errors <= 10:
                    log.exception("%s of vehicles %s not sent", msg.name, idx)
        self._sense(now)
        self.flush()

    def advance(self, dt_s: float) -> None:
        """Lockstep: run whole ticks up to ``time_s + dt_s``."""
        for _ in range(self.stepper.due(self.time_s + dt_s)):
            self.tick()

    def run_until(self, t_s: float) -> None:
        for _ in range(self.stepper.due(t_s)):
            self.tick()

    # ------------------------------------------------------------------ input
    def receive(self, i: int, data: bytes) -> None:
        """A datagram for vehicle i from a client: decode, answer, send the answers now."""
        self.datagrams_in += 1
        if self.tlogs is not None:
            self.tlogs[i].write(tlog_record(self.start_unix_s + self.time_s, data))
        now = self.time_s
        for req in self.links[i].feed(data):
            log.debug("vehicle %d <- %r", self.links[i].sysid, req)
            if isinstance(req, SetupSigning):
                self._setup_signing(i, req, now)
                continue
            try:
                replies = self.autopilots[i].handle(req, now)
            except Exception:  # an emulation bug must not take the server down
                log.exception("vehicle %d: request %r failed", self.links[i].sysid, req)
                continue
            self._replies(i, replies, now)
        self.flush()

    def _setup_signing(self, i: int, req: SetupSigning, now: float) -> None:
        # ArduPilot (GCS_Signing.cpp handle_setup_signing): refused while armed, with this
        # STATUSTEXT; otherwise applied at once, no reply. Who sent it does not matter
        # (when signing is on, only a correctly signed SETUP_SIGNING gets this far).
        if self.autopilots[i].armed:
            reply = StatusText(Severity.WARNING, "ERROR: Won't setup signing when armed")
            self._replies(i, [reply], now)
            return
        self.links[i].signing.setup(req)

    def _replies(self, i: int, replies: Sequence[Reply], now: float) -> None:
        link = self.links[i]
        boot_ms = self.autopilots[i].time_boot_ms(now)
        for r in replies:
            if isinstance(r, SendMessage):
                self.telemetry.begin_tick(now)
                self._out[i].extend(f for _, f in self.telemetry.frames(r.msg, [i], now))
            else:
                frame = link.encode_reply(r, boot_ms)
                if frame is not None:
                    self._out[i].append(frame)

    # ------------------------------------------------------------------ output
    def flush(self) -> None:
        t_unix = self.start_unix_s + self.time_s
        for i, frames in enumerate(self._out):
            if not frames:
                continue
            self._out[i] = []
            self.frames_out += len(frames)
            if self.tlogs is not None:
                self.tlogs[i].write(b"".join(tlog_record(t_unix, f) for f in frames))
            if self.sink is None:
                self.bytes_out += sum(len(f) for f in frames)
                continue
            batch: list[bytes] = []
            size = 0
            for f in frames:
                if size + len(f) > MAX_DATAGRAM_B and batch:
                    self._send(i, b"".join(batch))
                    batch, size = [], 0
                batch.append(f)
                size += len(f)
            self._send(i, b"".join(batch))

    def _send(self, i: int, datagram: bytes) -> None:
        self.bytes_out += len(datagram)
        assert self.sink is not None
        self.sink(i, datagram)

    def close(self) -> None:
        if self.tlogs is not None:
            for f in self.tlogs:
                f.close()
            self.tlogs = None

    # ------------------------------------------------------------------ sensing
    def _sensor_setup(self, specs: Sequence[VehicleSpec]) -> None:
        self._sensors: list[tuple[str, SensorConfig, list[int], RateGate]] = []
        for kind in ("adsb", "obstacles"):
            groups: dict[SensorConfig, list[int]] = {}
            for i, s in enumerate(specs):
                cfg: SensorConfig = getattr(s, kind)
                if cfg.enabled:
                    groups.setdefault(cfg, []).append(i)
            for cfg, rx in groups.items():
                self._sensors.append((kind, cfg, rx, RateGate(cfg.rate_hz)))
        self._queues: dict[tuple[str, SensorConfig], LatencyQueue[tuple[int, object]]] = {
            (kind, cfg): LatencyQueue(cfg.latency_s) for kind, cfg, _, _ in self._sensors
        }

    def _sense(self, now: float) -> None:
        for kind, cfg, rx, gate in self._sensors:
            queue = self._queues[(kind, cfg)]
            if gate.due(now):
                pos, vel = self.swarm.pos_enu_m, self.swarm.vel_enu_mps
                if kind == "adsb":
                    reports = adsb_reports_all(pos, vel, cfg, self.swarm.rng, rx)
                    payloads = self.telemetry.adsb_payloads(reports)
                    for i, pl in zip(rx, payloads, strict=True):
                        queue.push(now, (i, pl))
                else:
                    for i, det in zip(
                        rx, obstacle_relative_all(pos, cfg, self.swarm.rng, rx), strict=True
                    ):
                        queue.push(now, (i, det))
            for i, item in queue.pop_ready(now):
                if kind == "adsb":
                    frames = self.telemetry.frames_of(i, Msg.ADSB_VEHICLE, item)  # type: ignore[arg-type]
                else:
                    frames = self.telemetry.obstacle_frames(i, item, now, cfg.range_m)  # type: ignore[arg-type]
                self._out[i].extend(frames)


#: ArduPlane's inner loops fitted to the real ArduPlane 4.8-dev SITL's GUIDED step responses
#: (tests/data/real/ardupilot-plane.json; tests/sitl/test_response_fit.py checks the fit,
#: docs/real-autopilots.md lists real beside emulated): course hold, TECS speed ramp, climb
ARDUPLANE_RESPONSE: dict[str, float] = {
    "heading_kp": 0.30,
    "tau_bank_s": 0.38,
    "tau_airspeed_s": 1.0,
    "airspeed_accel_max_mps2": 0.6,
    "alt_kp": 0.20,
    "tau_climb_s": 1.9,
}


def _fw_params(specs: Sequence[VehicleSpec]) -> FixedWingParams:
    """The fixed-wing model's envelope from the first fixed-wing flavour's parameter defaults."""
    for s in specs:
        if s.flavour.fixed_wing:
            d = {p.name: p.default for p in s.flavour.params}
            d.update(s.params)
            if s.flavour.is_ardupilot:
                return FixedWingParams(
                    airspeed_min_mps=0.9 * d["AIRSPEED_MIN"],
                    airspeed_max_mps=d["AIRSPEED_MAX"],
                    cruise_mps=d["AIRSPEED_CRUISE"],
                    bank_max_rad=math.radians(d["ROLL_LIMIT_DEG"]),
                    climb_max_mps=d["TECS_CLMB_MAX"],
                    sink_max_mps=d["TECS_SINK_MAX"],
                    takeoff_alt_m=d["TKOFF_ALT"],
                    **ARDUPLANE_RESPONSE,
                )
            return FixedWingParams(
                airspeed_min_mps=d["FW_AIRSPD_STALL"],
                airspeed_max_mps=d["FW_AIRSPD_MAX"],
                cruise_mps=d["FW_AIRSPD_TRIM"],
                bank_max_rad=math.radians(d["FW_R_LIM"]),
                climb_max_mps=d["FW_T_CLMB_MAX"],
                sink_max_mps=d["FW_T_SINK_MAX"],
                takeoff_alt_m=d["MIS_TAKEOFF_ALT"],
            )
    return FixedWingParams()


def _open_tlogs(directory: Path, specs: Sequence[VehicleSpec]) -> list[Tlog]:
    directory.mkdir(parents=True, exist_ok=True)
    return [open_tlog(directory / f"vehicle-{s.sysid}.tlog") for s in specs]


# ---------------------------------------------------------------------- real time over UDP
@dataclass
class ServeStats:
    sim_s: float = 0.0
    wall_s: float = 0.0
    ticks: int = 0
    faults: dict[str, dict[str, float]] | None = None  # sitl.udp_io.fault_report at the end

    @property
    def realtime_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.nan


async def serve(
    sitl: Sitl,
    endpoint: Endpoint,
    speedup: float,
    stop: asyncio.Event,
    on_ready: Callable[[list[str]], None] | None = None,
) -> ServeStats:
    """Run ``sitl`` in real time x ``speedup`` over UDP until ``stop`` is set.

    Opens one socket per vehicle (raises ``sitl.udp_io.EndpointError`` on an endpoint it
    cannot use), calls ``on_ready`` with one line per vehicle, and closes everything (and
    the tlogs) on the way out.
    """
    from sitl.udp_io import fault_report, open_links

    links = await open_links(
        endpoint, sitl.n, sitl.receive, faults=sitl.config.faults, time_scale=speedup
    )
    sitl.sink = lambda i, data: links[i].send(data)
    stats = ServeStats()
    try:
        if on_ready is not None:
            names = [
                f"vehicle {link.sysid} ({ap.flavour.name})"
                for link, ap in zip(sitl.links, sitl.autopilots, strict=True)
            ]
            on_ready([f"{names[i]}: {links[i].describe()}" for i in range(sitl.n)])
        async with asyncio.TaskGroup() as tg:
            tg.create_task(_realtime_loop(sitl, speedup, stop, stats))
    finally:
        stats.faults = fault_report(links)
        if stats.faults is not None:
            log.info("fault injection (%s): %s", sitl.config.faults, stats.faults)
        for link in links:
            link.close()
        sitl.close()
    return stats


async def _realtime_loop(
    sitl: Sitl, speedup: float, stop: asyncio.Event, stats: ServeStats
) -> None:
    clock = RealtimeClock(speedup, start_s=sitl.time_s)
    wall0, sim0 = time.monotonic(), sitl.time_s
    tick = sitl.config.tick_s
    while not stop.is_set():
        target = clock.now_s()
        behind = target - sitl.time_s
        if behind > 50 * tick:  # cannot keep up: let simulated time slip instead of bursting
            clock = RealtimeClock(speedup, start_s=sitl.time_s)
            target = sitl.time_s + tick
        for _ in range(min(sitl.stepper.due(target), 50)):
            sitl.tick()
            stats.ticks += 1
        delay = clock.wall_delay_s(sitl.time_s + tick)
        if delay > 0:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), timeout=delay)
        else:
            await asyncio.sleep(0)
    stats.sim_s = sitl.time_s - sim0
    stats.wall_s = time.monotonic() - wall0


class BackgroundSitl:
    """Runs :func:`serve` in a thread with its own event loop (tests, notebooks, scripts).

    A context manager: ``with BackgroundSitl(config, "udpout://127.0.0.1:PORT", 10) as s:``
    starts the server and waits until its sockets are open (``s.lines`` holds the endpoint
    lines); leaving the block stops it, joins the thread and closes sockets and tlogs.
    The Sitl belongs to the server thread: talk to it over MAVLink only.
    """

    def __init__(
        self,
        config: SitlConfig,
        mavlink_url: str,
        speedup: float = 1.0,
        tlog_dir: Path | None = None,
    ) -> None:
        import threading

        self.sitl = Sitl(config, tlog_dir=tlog_dir)
        self.endpoint = parse_endpoint(mavlink_url, self.sitl.n)
        self.speedup = speedup
        self.lines: list[str] = []
        self.stats: ServeStats | None = None
        self.error: BaseException | None = None
        self._ready = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._main, name="sitl-server", daemon=True)

    def _main(self) -> None:
        async def main() -> None:
            self._loop = asyncio.get_running_loop()
            self._stop = asyncio.Event()

            def ready(lines: list[str]) -> None:
                self.lines = lines
                self._ready.set()

            self.stats = await serve(self.sitl, self.endpoint, self.speedup, self._stop, ready)

        try:
            asyncio.run(main())
        except BaseException as exc:
            self.error = exc
        finally:
            self._ready.set()

    def __enter__(self) -> BackgroundSitl:
        self._thread.start()
        self._ready.wait(timeout=30.0)
        if self.error is not None:
            self._thread.join()
            raise self.error
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stop(self) -> None:
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # the loop already ended
                loop.call_soon_threadsafe(stop.set)
        self._thread.join(timeout=30.0)
