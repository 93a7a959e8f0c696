"""The SITL's lockstep core: a swarm, one emulated autopilot and MAVLink link per vehicle.

:class:`Sitl` has no sockets: :meth:`Sitl.tick` advances simulated time by one step
(autopilots, physics, due telemetry, sensing) and hands every outgoing frame to a sink;
:meth:`Sitl.receive` feeds a datagram from a client to a vehicle. Lockstep runs call
``advance`` directly (bit-for-bit repeatable for a seed); :mod:`sitl.serve_io` runs the
same core in real time with a speed-up over UDP. :class:`StreamSchedule` holds every
vehicle's telemetry intervals (what SET_MESSAGE_INTERVAL and the stream-rate parameters set).
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from protocols.wire.mavlink_ids import Msg, Severity
from sitl.clock import FixedStepper
from sitl.config import SitlConfig, SitlError, VehicleSpec
from sitl.firmware.autopilot import Autopilot, AutopilotConfig
from sitl.firmware.families import make_autopilot
from sitl.firmware.flavours import STREAMABLE, Flavour
from sitl.firmware.requests import Reply, SendMessage, StatusText
from sitl.link_signing import SetupSigning
from sitl.mavlink_io import VehicleLink, tlog_record
from sitl.models import FixedWingParams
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

MAX_DATAGRAM_B = 1400  # frames joined for the sink up to this size (below a UDP MTU)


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
                index=i,
                flavour=s.flavour,
                swarm=self.swarm,
                streams=self.schedule.row(i),
                sysid=s.sysid,
                now_s=0.0,
                config=ap_config,
                param_overrides=s.params,
            )
            if not s.on_ground:  # spawned flying: armed, in the mode an external controller uses
                ap.mark_ready(0.0)
                ap.armed = True
                ap._set_mode(
                    s.flavour.mode(
                        s.flavour.guided_mode if s.flavour.family != "px4" else "AUTO_LOITER"
                    ),
                    0.0,
                )
                if hasattr(ap, "user_mode"):
                    ap.user_mode = ap.after_disarm = ap.mode
            self.autopilots.append(ap)
        self.links = [VehicleLink(sysid=s.sysid, compid=1, geodesy=self.geo) for s in specs]
        self.telemetry = Telemetry(
            geo=self.geo,
            swarm=self.swarm,
            autopilots=self.autopilots,
            links=self.links,
            start_unix_s=self.start_unix_s,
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
        if self.config.wind is not None:
            self.swarm.set_wind(self.config.wind.at(now))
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


#: the fixed-wing model's envelope from the firmware's parameters, in FixedWingParams
#: order (airspeed min, max, cruise, bank limit, climb max, sink max, takeoff altitude)
FW_ENVELOPE_PARAMS = {
    "ardupilot": (
        "AIRSPEED_MIN",
        "AIRSPEED_MAX",
        "AIRSPEED_CRUISE",
        "ROLL_LIMIT_DEG",
        "TECS_CLMB_MAX",
        "TECS_SINK_MAX",
        "TKOFF_ALT",
    ),
    "px4": (
        "FW_AIRSPD_STALL",
        "FW_AIRSPD_MAX",
        "FW_AIRSPD_TRIM",
        "FW_R_LIM",
        "FW_T_CLMB_MAX",
        "FW_T_SINK_MAX",
        "MIS_TAKEOFF_ALT",
    ),
}


def fixed_wing_params(flavour: Flavour, params: Mapping[str, float]) -> FixedWingParams:
    """The fixed-wing model's envelope for ``flavour`` with these parameter values (all of
    :data:`FW_ENVELOPE_PARAMS`' names; also what skylane.analysis flies)."""
    ardupilot = flavour.is_ardupilot
    names = FW_ENVELOPE_PARAMS["ardupilot" if ardupilot else "px4"]
    v_min, v_max, cruise, bank_deg, climb, sink, takeoff = (params[n] for n in names)
    return FixedWingParams(
        airspeed_min_mps=0.9 * v_min if ardupilot else v_min,
        airspeed_max_mps=v_max,
        cruise_mps=cruise,
        bank_max_rad=math.radians(bank_deg),
        climb_max_mps=climb,
        sink_max_mps=sink,
        takeoff_alt_m=takeoff,
        **(ARDUPLANE_RESPONSE if ardupilot else {}),
    )


def _fw_params(specs: Sequence[VehicleSpec]) -> FixedWingParams:
    """The fixed-wing model's envelope from the first fixed-wing flavour's parameter defaults."""
    for s in specs:
        if s.flavour.fixed_wing:
            d = {p.name: p.default for p in s.flavour.params}
            d.update(s.params)
            return fixed_wing_params(s.flavour, d)
    return FixedWingParams()


def _open_tlogs(directory: Path, specs: Sequence[VehicleSpec]) -> list[Tlog]:
    directory.mkdir(parents=True, exist_ok=True)
    return [open_tlog(directory / f"vehicle-{s.sysid}.tlog") for s in specs]
