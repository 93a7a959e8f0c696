"""MAVLink 2 at the edge: one asyncio link to the autopilot, telemetry in, typed commands out.

Endpoints in MAVSDK URL form: ``udpin://HOST:PORT`` (listen; answer whoever talks),
``udpout://HOST:PORT`` (send there from an ephemeral port), ``serial:///dev/ttyAMA0:921600``
(a tty through termios, no pyserial needed). Companion-computer manners: HEARTBEAT every
second as MAV_TYPE_ONBOARD_CONTROLLER from MAV_COMP_ID_ONBOARD_COMPUTER (191), commands
addressed to the autopilot's sysid/compid learnt from its HEARTBEAT, streams asked for with
SET_MESSAGE_INTERVAL. Garbage on the wire is counted and dropped, never raised.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from onboard.autopilot.commands import (
    AttitudeTarget,
    AutopilotCommand,
    CommandInt,
    CommandLong,
    ParamSet,
    PositionTargetGlobalInt,
    PositionTargetLocalNed,
)
from onboard.autopilot.modes import detect, mode_name
from onboard.clock import AutopilotClock
from onboard.types import (
    AIRSPEED_RANGE_MPS,
    AutopilotKind,
    AutopilotStatus,
    CommandAck,
    ImpossibleValue,
    NeighbourObservation,
    OwnTelemetry,
)
from protocols.wire.mavlink_signing import (
    MavlinkSigner,
    Verdict,
    key_fingerprint,
    timestamp_of_unix,
)

log = logging.getLogger("skylane.onboard.mavlink")

COMP_ID_ONBOARD = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
MAV_FRAME_BODY_FRD = 12
MAV_FRAME_LOCAL_NED = 1
ADSB_MAX_TSLC_S = 2
_NOT_AUTOPILOT_TYPES = {mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER}
#: autopilot messages carrying its time_boot_ms (drive the --clock autopilot estimator)
_TIMED = frozenset({"GLOBAL_POSITION_INT", "ATTITUDE", "SYSTEM_TIME"})
#: a position this much older than the one held is a reboot of the autopilot, not reordering
REBOOT_MS = 5000


class EndpointError(OSError):
    """A MAVLink endpoint that cannot be parsed or opened (one clear line, exit 2)."""


@dataclass(frozen=True)
class Endpoint:
    kind: str  # "udpin" | "udpout" | "serial"
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"{self.kind}://{self.host}:{self.port}"


_UDP = re.compile(r"^(udpin|udpout)://(\[[^\]]*\]|[^:/]*):(\d+)$")
_SERIAL = re.compile(r"^serial://(/[^:]+)(?::(\d+))?$")


def parse_endpoint(url: str) -> Endpoint:
    """Parse a MAVSDK-style URL; raises EndpointError naming what is wrong."""
    m = _UDP.match(url)
    if m:
        host = m.group(2).strip("[]") or "0.0.0.0"
        port = int(m.group(3))
        if not 0 < port < 65536:
            raise EndpointError(f"MAVLink endpoint {url!r}: port {port} out of range")
        if m.group(1) == "udpout" and host == "0.0.0.0":
            raise EndpointError(f"MAVLink endpoint {url!r}: udpout needs a host to send to")
        return Endpoint(m.group(1), host=host, port=port)
    m = _SERIAL.match(url)
    if m:
        return Endpoint("serial", device=m.group(1), baud=int(m.group(2) or 57600))
    raise EndpointError(
        f"MAVLink endpoint {url!r} is not udpin://HOST:PORT, udpout://HOST:PORT "
        "or serial:///dev/DEVICE:BAUD"
    )


@dataclass
class TelemetryStore:
    """Latest telemetry and what arrived since the last drain; written by the decoder only."""

    telemetry: OwnTelemetry | None = None
    status: AutopilotStatus | None = None
    kind: AutopilotKind | None = None
    target: tuple[int, int] | None = None  # autopilot (sysid, compid)
    params: dict[str, float] = field(default_factory=dict)
    neighbours: list[NeighbourObservation] = field(default_factory=list)
    acks: list[CommandAck] = field(default_factory=list)
    attitude_rad: tuple[float, float, float] | None = None  # roll, pitch, yaw
    airspeed_mps: float | None = None
    position_perf_s: float = 0.0  # perf_counter at the last GLOBAL_POSITION_INT (latency)
    position_count: int = 0
    stale_positions: int = 0  # GLOBAL_POSITION_INT older than the one held (dropped)
    bad_frames: int = 0

    def drain(self) -> tuple[list[NeighbourObservation], list[CommandAck]]:
        neighbours, acks = self.neighbours, self.acks
        self.neighbours, self.acks = [], []
        return neighbours, acks


class TelemetryDecoder:
    """Turns pymavlink messages into the typed :class:`TelemetryStore` (testable without I/O)."""

    def __init__(
        self,
        store: TelemetryStore,
        clock: Callable[[], float],
        *,
        kind_override: AutopilotKind | None = None,
        on_position: Callable[[], None] | None = None,
        autopilot_clock: AutopilotClock | None = None,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        self.store = store
        self.clock = clock
        # --clock autopilot: messages that carry time_boot_ms drive it, and own telemetry is
        # stamped with the autopilot's time of the sample (onboard/clock.py)
        self.autopilot_clock = autopilot_clock
        self.wall = wall
        self.kind_override = kind_override
        self.on_position = on_position
        self._position_boot_ms: int | None = None  # time_boot_ms of the position we hold

    def handle(self, msg: Any) -> None:
        try:
            self._handle(msg)
        except (AttributeError, TypeError, ValueError, OverflowError) as exc:
            self.store.bad_frames += 1
            log.debug("dropped %s: %s", type(msg).__name__, exc)

    def _from_autopilot(self, msg: Any) -> bool:
        target = self.store.target
        return target is not None and msg.get_srcSystem() == target[0]

    def _handle(self, msg: Any) -> None:
        name = msg.get_type()
        now = self.clock()
        s = self.store
        if name == "BAD_DATA":
            s.bad_frames += 1
            return
        if name == "HEARTBEAT":
            if msg.type in _NOT_AUTOPILOT_TYPES or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                return
            if s.target is None:
                s.target = (msg.get_srcSystem(), msg.get_srcComponent())
                log.info("autopilot at sysid %d compid %d", *s.target)
            if (msg.get_srcSystem(), msg.get_srcComponent()) != s.target:
                return
            detected = detect(msg.autopilot, msg.type)
            s.kind = self.kind_override or detected
            armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            mode = mode_name(s.kind, msg.custom_mode) if s.kind else f"MODE({msg.custom_mode})"
            s.status = AutopilotStatus(now, mode, armed, s.kind)
            return
        if not self._from_autopilot(msg):
            return
        sample_s = now
        if self.autopilot_clock is not None and name in _TIMED:
            sample_s = self.autopilot_clock.observe(msg.time_boot_ms / 1000.0, self.wall())
        if name == "GLOBAL_POSITION_INT":
            hdg = None if msg.hdg == 65535 else msg.hdg / 100.0
            telemetry = OwnTelemetry(  # an impossible value raises here: a bad frame
                t_s=sample_s,
                lat_deg=msg.lat * 1e-7,
                lon_deg=msg.lon * 1e-7,
                alt_m=msg.alt * 1e-3,
                vel_ned_mps=(msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01),
                airspeed_mps=s.airspeed_mps,
                heading_deg=hdg,
            )
            # a duplicated or overtaken sample (a lossy radio, reordering) is older than the
            # one we hold: keep the newer. A boot time far back is a reboot, taken as new;
            # an autopilot that leaves time_boot_ms 0 is not ordered at all.
            boot_ms = int(msg.time_boot_ms)
            last_ms = self._position_boot_ms
            if boot_ms > 0 and last_ms is not None and last_ms - REBOOT_MS < boot_ms <= last_ms:
                s.stale_positions += 1
                return
            self._position_boot_ms = boot_ms
            s.telemetry = telemetry
            s.position_perf_s = time.perf_counter()
            s.position_count += 1
            if self.on_position is not None:
                self.on_position()
        elif name == "VFR_HUD":
            airspeed = float(msg.airspeed)  # NaN, negative or supersonic: unknown, counted
            lo, hi = AIRSPEED_RANGE_MPS
            s.airspeed_mps = airspeed if lo <= airspeed <= hi else None
            if s.airspeed_mps is None:
                raise ImpossibleValue(f"VFR_HUD airspeed {airspeed} m/s")
        elif name == "ATTITUDE":
            attitude = (float(msg.roll), float(msg.pitch), float(msg.yaw))
            if not all(math.isfinite(v) for v in attitude):  # would rotate obstacles to NaN
                raise ImpossibleValue(f"ATTITUDE {attitude}")
            s.attitude_rad = attitude
        elif name == "COMMAND_ACK":
            s.acks.append(CommandAck(now, int(msg.command), int(msg.result)))
        elif name == "PARAM_VALUE":
            pid = msg.param_id
            pid = pid.decode("ascii", "replace") if isinstance(pid, bytes) else str(pid)
            s.params[pid.rstrip("\x00")] = float(msg.param_value)
        elif name == "ADSB_VEHICLE":
            self._adsb(msg, now)
        elif name == "OBSTACLE_DISTANCE_3D":
            self._obstacle(msg, now)

    def _adsb(self, msg: Any, now: float) -> None:
        valid = mavlink.ADSB_FLAGS_VALID_COORDS | mavlink.ADSB_FLAGS_VALID_ALTITUDE
        if msg.flags & valid != valid or msg.tslc > ADSB_MAX_TSLC_S:
            return
        vel = None
        if msg.flags & mavlink.ADSB_FLAGS_VALID_VELOCITY and msg.flags & (
            mavlink.ADSB_FLAGS_VALID_HEADING
        ):
            hdg = math.radians(msg.heading / 100.0)
            h = msg.hor_velocity / 100.0
            vel = (h * math.cos(hdg), h * math.sin(hdg), -msg.ver_velocity / 100.0)
        self.store.neighbours.append(
            NeighbourObservation(
                "adsb",
                f"{msg.ICAO_address:06X}",
                # tslc is whole seconds (1 for a fresh report): the position is taken as of
                # its arrival, and a report older than ADSB_MAX_TSLC_S is dropped above
                now,
                lat_deg=msg.lat * 1e-7,
                lon_deg=msg.lon * 1e-7,
                alt_m=msg.altitude * 1e-3,
                vel_ned_mps=vel,
            )
        )

    def _obstacle(self, msg: Any, now: float) -> None:
        x, y, z = float(msg.x), float(msg.y), float(msg.z)
        if not all(math.isfinite(v) for v in (x, y, z)):
            return
        if msg.frame == MAV_FRAME_BODY_FRD:
            if self.store.attitude_rad is None:
                return
            x, y, z = _body_to_ned((x, y, z), self.store.attitude_rad)
        elif msg.frame != MAV_FRAME_LOCAL_NED:
            return
        oid = "unknown" if msg.obstacle_id == 65535 else str(msg.obstacle_id)
        self.store.neighbours.append(
            NeighbourObservation("obstacle", oid, now, rel_ned_m=(x, y, z))
        )


def _body_to_ned(
    v: tuple[float, float, float], attitude: tuple[float, float, float]
) -> tuple[float, float, float]:
    """FRD body vector to NED with the ZYX Euler angles (roll, pitch, yaw) of ATTITUDE."""
    roll, pitch, yaw = attitude
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    x, y, z = v
    n = cp * cy * x + (sr * sp * cy - cr * sy) * y + (cr * sp * cy + sr * sy) * z
    e = cp * sy * x + (sr * sp * sy + cr * cy) * y + (cr * sp * sy - sr * cy) * z
    d = -sp * x + sr * cp * y + cr * cp * z
    return n, e, d


class _Datagram(asyncio.DatagramProtocol):
    def __init__(self, owner: MavlinkLink) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: Any) -> None:
        if self.owner.endpoint.kind == "udpin":
            self.owner.peer = addr
        self.owner.feed(data, datagram=True)

    def error_received(self, exc: Exception) -> None:
        log.debug("udp error: %s", exc)


class MavlinkLink:
    """One MAVLink 2 connection to one autopilot (a context manager: ``async with``)."""

    def __init__(
        self,
        endpoint: Endpoint,
        *,
        clock: Callable[[], float] = time.time,
        kind_override: AutopilotKind | None = None,
        source_system: int | None = None,
        autopilot_clock: AutopilotClock | None = None,
        mavlink_key: bytes | None = None,
    ) -> None:
        self.endpoint = endpoint
        self.store = TelemetryStore()
        self.position_event = asyncio.Event()
        self.decoder = TelemetryDecoder(
            self.store,
            clock,
            kind_override=kind_override,
            on_position=self.position_event.set,
            autopilot_clock=autopilot_clock,
        )
        self.mav = mavlink.MAVLink(self, srcSystem=source_system or 1, srcComponent=COMP_ID_ONBOARD)
        self.mav.robust_parsing = True
        self._fixed_sysid = source_system is not None
        self.peer: Any = None
        self._transport: asyncio.DatagramTransport | None = None
        self._fd: int | None = None
        self.sent = 0
        # MAVLink 2 signing (--mavlink-key): pymavlink signs what we send; our guard
        # (protocols.wire.mavlink_signing) judges what arrives, so pymavlink lets everything through
        self.guard: MavlinkSigner | None = None
        self.rejected_heartbeats: dict[Verdict, int] = {}
        self.rejected_heartbeat_src: tuple[int, int] | None = None
        self.setup_signing_sent = False
        if mavlink_key is not None:
            now_ts = timestamp_of_unix(time.time())
            self.guard = MavlinkSigner(mavlink_key, 0, now_ts)
            signing = self.mav.signing
            signing.secret_key = mavlink_key
            signing.sign_outgoing = True
            signing.link_id = 0
            signing.timestamp = now_ts
            signing.allow_unsigned_callback = lambda _mav, _msgid: True
            log.info("MAVLink signing on (key %s)", key_fingerprint(mavlink_key))

    # pymavlink writes packed frames here (MAVLink(file=self)); seq numbers handled by it
    def write(self, buf: bytes) -> None:
        if self._transport is not None:
            if self.endpoint.kind == "udpout":
                self._transport.sendto(buf)
            elif self.peer is not None:
                self._transport.sendto(buf, self.peer)
            else:
                return
        elif self._fd is not None:
            with contextlib.suppress(BlockingIOError):
                os.write(self._fd, buf)
        self.sent += 1

    def feed(self, data: bytes, *, datagram: bool = False) -> None:
        if datagram:
            # a UDP datagram holds whole frames: a truncated frame left over from the
            # previous one is garbage, not the start of this one
            mav = self.mav
            if mav.buf_len() > 0:
                self.store.bad_frames += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception as exc:  # pymavlink raises many types on garbage: never crash on it
            self.store.bad_frames += 1
            log.debug("unparseable bytes: %s", exc)
            return
        for msg in msgs:
            if self.guard is not None and not self._signed_ok(msg):
                continue
            self.decoder.handle(msg)
        if self.guard is not None:
            self._sync_signing_clock()
        if not self._fixed_sysid and self.store.target is not None:
            self.mav.srcSystem = self.store.target[0]

    def _signed_ok(self, msg: Any) -> bool:
        """The signature check of one decoded frame (BAD_DATA passes: the decoder counts it)."""
        assert self.guard is not None
        if msg.get_type() == "BAD_DATA":
            return True
        verdict = self.guard.check(bytes(msg.get_msgbuf()), timestamp_of_unix(time.time()))
        if verdict.accepted:
            return True
        if (
            msg.get_type() == "HEARTBEAT"
            and msg.type not in _NOT_AUTOPILOT_TYPES
            and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID
        ):
            self.rejected_heartbeats[verdict] = self.rejected_heartbeats.get(verdict, 0) + 1
            self.rejected_heartbeat_src = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.guard.rejected_total in (1, 10, 100) or self.guard.rejected_total % 1000 == 0:
            # before the autopilot is met, the connection error says it in one line
            level = logging.WARNING if self.store.status is not None else logging.INFO
            log.log(
                level,
                "dropped %d MAVLink frame(s) failing the --mavlink-key check (%s)",
                self.guard.rejected_total,
                ", ".join(f"{v.value} {n}" for v, n in self.guard.rejected.items()),
            )
        return False

    def _sync_signing_clock(self) -> None:
        # outgoing timestamps: at least the wall clock and the newest accepted incoming one
        # (an autopilot whose clock runs ahead, e.g. a SITL with a speed-up, must not see
        # our frames as replays or as a stream older than its one-minute window)
        assert self.guard is not None
        signing = self.mav.signing
        signing.timestamp = max(
            signing.timestamp, self.guard.timestamp, timestamp_of_unix(time.time())
        )

    async def __aenter__(self) -> MavlinkLink:
        loop = asyncio.get_running_loop()
        ep = self.endpoint
        try:
            if ep.kind == "udpin":
                self._transport, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagram(self), local_addr=(ep.host, ep.port)
                )
            elif ep.kind == "udpout":
                self._transport, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagram(self), remote_addr=(ep.host, ep.port)
                )
            else:
                self._fd = _open_serial(ep.device, ep.baud)
                loop.add_reader(self._fd, self._read_serial)
        except OSError as exc:
            raise EndpointError(
                f"cannot open MAVLink endpoint {ep}: {exc.strerror or exc}"
            ) from None
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        if self._fd is not None:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self._fd)
            os.close(self._fd)
            self._fd = None

    def _read_serial(self) -> None:
        assert self._fd is not None
        try:
            data = os.read(self._fd, 4096)
        except BlockingIOError:
            return
        except OSError as exc:
            log.warning("serial read failed: %s", exc)
            return
        self.feed(data)

    # ------------------------------------------------------------------ sending

    def send_heartbeat(self) -> None:
        if self.guard is not None:
            self._sync_signing_clock()
        self.mav.send(
            self.mav.heartbeat_encode(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                mavlink.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink.MAV_STATE_ACTIVE,
            )
        )

    def request_param(self, name: str) -> None:
        ts, tc = self.store.target or (1, 1)
        self.mav.send(self.mav.param_request_read_encode(ts, tc, name.encode(), -1))

    def send_command(self, cmd: AutopilotCommand) -> None:
        """Pack one typed command addressed to the autopilot."""
        ts, tc = self.store.target or (1, 1)
        m = self.mav
        if isinstance(cmd, CommandInt):
            msg = m.command_int_encode(
                ts, tc, cmd.frame, cmd.command, 0, 0, cmd.param1, cmd.param2, cmd.param3,
                cmd.param4, cmd.x, cmd.y, cmd.z,
            )  # fmt: skip
        elif isinstance(cmd, CommandLong):
            msg = m.command_long_encode(ts, tc, cmd.command, 0, *cmd.params)
        elif isinstance(cmd, PositionTargetLocalNed):
            msg = m.set_position_target_local_ned_encode(
                _boot_ms(), ts, tc, cmd.frame, cmd.type_mask, *cmd.pos_ned_m, *cmd.vel_ned_mps,
                *cmd.accel_ned_mps2, cmd.yaw_rad, cmd.yaw_rate_rps,
            )  # fmt: skip
        elif isinstance(cmd, PositionTargetGlobalInt):
            msg = m.set_position_target_global_int_encode(
                _boot_ms(), ts, tc, cmd.frame, cmd.type_mask, cmd.lat_int, cmd.lon_int,
                cmd.alt_m, *cmd.vel_ned_mps, *cmd.accel_ned_mps2, cmd.yaw_rad, cmd.yaw_rate_rps,
            )  # fmt: skip
        elif isinstance(cmd, ParamSet):
            msg = m.param_set_encode(ts, tc, cmd.name.encode(), cmd.value, cmd.param_type)
        elif isinstance(cmd, AttitudeTarget):
            msg = m.set_attitude_target_encode(
                _boot_ms(), ts, tc, cmd.type_mask, list(cmd.q_wxyz), 0.0, 0.0, 0.0, cmd.thrust
            )
        else:  # pragma: no cover - exhaustive over AutopilotCommand
            raise TypeError(f"not an autopilot command: {cmd!r}")
        m.send(msg)

    async def wait_heartbeat(self, timeout_s: float) -> AutopilotStatus:
        """Wait for the autopilot's first HEARTBEAT (sending ours meanwhile)."""
        deadline = time.monotonic() + timeout_s
        while self.store.status is None:
            if time.monotonic() > deadline:
                raise EndpointError(self._no_heartbeat(timeout_s))
            self.send_heartbeat()
            await asyncio.sleep(0.1)
        return self.store.status

    def _no_heartbeat(self, timeout_s: float) -> str:
        within = f"on --mavlink {self.endpoint} within {timeout_s:g} s"
        if not self.rejected_heartbeats:
            return (
                f"no autopilot HEARTBEAT {within} (is the autopilot running and sending to this "
                "endpoint?)"
            )
        src = self.rejected_heartbeat_src or (0, 0)
        counts = ", ".join(f"{v.value} {n}" for v, n in self.rejected_heartbeats.items())
        if Verdict.UNSIGNED in self.rejected_heartbeats:
            why = (
                "are unsigned: the autopilot has no signing key (give it this one with "
                "--setup-signing or MAVProxy's 'signing setup', or run without --mavlink-key)"
            )
            if self.setup_signing_sent:
                why += "; --setup-signing was sent (ArduPilot refuses it while armed)"
        elif Verdict.BAD_SIGNATURE in self.rejected_heartbeats:
            why = "are signed with another key than --mavlink-key"
        else:
            why = (
                "are signed with this key but their timestamps are replays or more than 1 minute "
                "behind this computer's clock (the autopilot's signing clock is behind)"
            )
        return (
            f"HEARTBEATs from sysid {src[0]} compid {src[1]} {why}: no correctly signed "
            f"HEARTBEAT {within} ({counts})"
        )

    async def setup_signing(self, timeout_s: float) -> None:
        """Send SETUP_SIGNING with our key to the autopilot once its HEARTBEAT is heard.

        Any HEARTBEAT counts (signed or not): this is how an unsigned autopilot gets the key.
        The message is signed itself, so an autopilot that already has another key ignores it
        (ArduPilot except on its USB channel 0). Sent three times (UDP may drop one).
        """
        assert self.guard is not None, "setup_signing needs a key"
        deadline = time.monotonic() + timeout_s
        while self.store.target is None and self.rejected_heartbeat_src is None:
            if time.monotonic() > deadline:
                raise EndpointError(self._no_heartbeat(timeout_s))
            self.send_heartbeat()
            await asyncio.sleep(0.1)
        ts, tc = self.store.target or self.rejected_heartbeat_src or (1, 1)
        if not self._fixed_sysid:
            self.mav.srcSystem = ts
        for _ in range(3):
            self._sync_signing_clock()
            initial = self.mav.signing.timestamp
            self.mav.send(self.mav.setup_signing_encode(ts, tc, self.guard.key, initial))
            await asyncio.sleep(0.05)
        self.setup_signing_sent = True
        log.info("SETUP_SIGNING sent to sysid %d compid %d", ts, tc)


_T0 = time.monotonic()


def _boot_ms() -> int:
    return int((time.monotonic() - _T0) * 1000) & 0xFFFFFFFF


def _open_serial(device: str, baud: int) -> int:
    import termios  # POSIX only; imported here so that UDP works everywhere

    speed = getattr(termios, f"B{baud}", None)
    if speed is None:
        raise EndpointError(f"serial baud rate {baud} is not supported by this system")
    fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        attrs = termios.tcgetattr(fd)
        attrs[0] = 0  # iflag: raw
        attrs[1] = 0  # oflag
        attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL  # cflag
        attrs[3] = 0  # lflag
        attrs[4] = attrs[5] = speed
        attrs[6][termios.VMIN] = 0
        attrs[6][termios.VTIME] = 0
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
    except termios.error as exc:
        os.close(fd)
        raise EndpointError(f"{device} is not a serial port: {exc}") from None
    return fd
