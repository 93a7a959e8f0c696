"""MAVLink 2 at the edge: one asyncio link to the autopilot, telemetry in, typed commands out.

Endpoints are MAVSDK URLs parsed by :func:`protocols.wire.endpoints.parse_endpoint`
(``udpin://HOST:PORT`` listens and answers whoever talks, ``udpout://HOST:PORT`` sends there
from an ephemeral port, ``serial:///dev/ttyAMA0:921600`` opens a tty through termios, no
pyserial needed). Companion-computer manners: HEARTBEAT every second as
MAV_TYPE_ONBOARD_CONTROLLER from MAV_COMP_ID_ONBOARD_COMPUTER (191), commands addressed to the
autopilot's sysid/compid learnt from its HEARTBEAT, streams asked for with
SET_MESSAGE_INTERVAL, only the COMMAND_ACKs addressed to us taken as ours (a router also
brings the autopilot's replies to a ground station: docs/companion-topology.md). Garbage on
the wire is counted and dropped, never raised; decoding is
:mod:`onboard.autopilot.telemetry`'s. Every time read goes through the injected clocks.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import socket
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from onboard.autopilot import commands as cmds
from onboard.autopilot.telemetry import TelemetryDecoder, TelemetryStore, is_autopilot_heartbeat
from onboard.clock import AutopilotClock, monotonic_s, unix_s
from onboard.types import AutopilotKind, AutopilotStatus
from protocols.wire.endpoints import Endpoint, EndpointError
from protocols.wire.mavlink_signing import (
    MavlinkSigner,
    Verdict,
    key_fingerprint,
    timestamp_of_unix,
)

log = logging.getLogger("skylane.onboard.mavlink")

COMP_ID_ONBOARD = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191


class MavlinkUnavailable(EndpointError, OSError):
    """The MAVLink endpoint cannot be opened, or no (correctly signed) autopilot answers on
    it: one line, exit 2 (a :class:`~protocols.errors.UserError`, and an ``OSError`` as the
    connection failure it is)."""


#: datagrams taken in per readiness callback at most (the rest wait for the next one)
DRAIN_MAX = 256


class _Datagram(asyncio.DatagramProtocol):
    """The link's UDP socket. asyncio's datagram transport reads *one* datagram per event
    loop iteration; a loop busy stepping (a companion computer under load, the demo's host
    of many executors) then falls behind a 20 Hz stream, and a position that has arrived
    waits in the socket while a timer step finds the telemetry stale (a 30-minute lossy demo
    failed safe at 0.52-0.56 s against the 0.5 s limit, issue 18). So each datagram
    received also drains what else is queued, up to :data:`DRAIN_MAX`."""

    def __init__(self, owner: MavlinkLink, sock: socket.socket | None = None) -> None:
        self.owner = owner
        self.sock = sock  # None: nothing to drain (bytes handed over without a socket)

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self._take(data, addr)
        if self.sock is None:
            return
        for _ in range(DRAIN_MAX - 1):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # ICMP port unreachable on udpout: as error_received
                self.error_received(exc)
                return
            self._take(data, addr)

    def _take(self, data: bytes, addr: Any) -> None:
        if self.owner.endpoint.kind == "udpin":
            self.owner.peer = addr
        self.owner.feed(data, datagram=True)

    def error_received(self, exc: Exception) -> None:
        log.debug("udp error: %s", exc)


def _udp_socket(kind: str, host: str, port: int) -> socket.socket:
    """A non-blocking UDP socket bound to (udpin) or connected to (udpout) ``host:port``."""
    family, _, _, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
    sock = socket.socket(family, socket.SOCK_DGRAM)
    try:
        sock.setblocking(False)
        if kind == "udpin":
            sock.bind(address)
        else:
            sock.connect(address)
    except OSError:
        sock.close()
        raise
    return sock


class MavlinkLink:
    """One MAVLink 2 connection to one autopilot (a context manager: ``async with``), or,
    with ``sink``, one whose frames go to memory (a lockstep run feeds it with :meth:`feed`)."""

    def __init__(
        self,
        endpoint: Endpoint,
        *,
        clock: Callable[[], float] = unix_s,
        kind_override: AutopilotKind | None = None,
        source_system: int | None = None,
        autopilot_clock: AutopilotClock | None = None,
        mavlink_key: bytes | None = None,
        wall: Callable[[], float] = monotonic_s,
        unix: Callable[[], float] = unix_s,
        sink: Callable[[bytes], None] | None = None,
    ) -> None:
        self.endpoint = endpoint
        # sink: every frame goes there instead of to a socket (a lockstep run: the link is
        # not entered, and what the autopilot sends comes in through feed())
        self._sink = sink
        self.store = TelemetryStore()
        self.position_event = asyncio.Event()
        # wall: timeouts, the boot time of our setpoints, arrival stamps; unix: the signing
        # timestamps (MAVLink counts them from 2015 in real time, whatever the executor's clock)
        self.wall = wall
        self.unix = unix
        self._t0_wall_s = wall()
        self.decoder = TelemetryDecoder(
            self.store,
            clock,
            kind_override=kind_override,
            on_position=self.position_event.set,
            autopilot_clock=autopilot_clock,
            wall=wall,
            own_ids=lambda: (self.mav.srcSystem, COMP_ID_ONBOARD),
        )
        self.mav = mavlink.MAVLink(self, srcSystem=source_system or 1, srcComponent=COMP_ID_ONBOARD)
        self.mav.robust_parsing = True
        self._fixed_sysid = source_system is not None
        self.peer: Any = None
        self._transport: asyncio.DatagramTransport | None = None
        self._fd: int | None = None
        self.sent = 0
        # every frame sent and received, as on the wire (skylane onboard --tlog)
        self.tap: Callable[[bytes], None] | None = None
        # MAVLink 2 signing (--mavlink-key): pymavlink signs what we send; our guard
        # (protocols.wire.mavlink_signing) judges what arrives, so pymavlink lets everything through
        self.guard: MavlinkSigner | None = None
        self.rejected_heartbeats: dict[Verdict, int] = {}
        self.rejected_heartbeat_src: tuple[int, int] | None = None
        self.setup_signing_sent = False
        if mavlink_key is not None:
            now_ts = timestamp_of_unix(unix())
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
        if self.tap is not None:
            self.tap(bytes(buf))
        if self._sink is not None:
            self._sink(bytes(buf))
        elif self._transport is not None:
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
            msgs = self._parse(data)
        except Exception as exc:  # pymavlink raises many types on garbage: never crash on it
            self.store.bad_frames += 1
            log.debug("unparseable bytes: %s", exc)
            return
        for msg in msgs:
            if self.tap is not None and msg.get_type() != "BAD_DATA":
                self.tap(bytes(msg.get_msgbuf()))
            if self.guard is not None and not self._signed_ok(msg):
                continue
            self.decoder.handle(msg)
        if self.guard is not None:
            self._sync_signing_clock()
        if not self._fixed_sysid and self.store.target is not None:
            self.mav.srcSystem = self.store.target[0]

    def _parse(self, data: bytes) -> list[Any]:
        """``parse_buffer`` of pymavlink, without its last call on an empty buffer (which
        finds nothing there and changes nothing under robust parsing): a datagram usually
        holds one frame, and that call was a tenth of its decoding."""
        mav = self.mav
        msgs = []
        msg = mav.parse_char(data)
        while msg is not None:
            msgs.append(msg)
            if mav.buf_len() == 0:
                break
            msg = mav.parse_char(b"")
        return msgs

    def _signed_ok(self, msg: Any) -> bool:
        """The signature check of one decoded frame (BAD_DATA passes: the decoder counts it)."""
        assert self.guard is not None
        if msg.get_type() == "BAD_DATA":
            return True
        verdict = self.guard.check(bytes(msg.get_msgbuf()), timestamp_of_unix(self.unix()))
        if verdict.accepted:
            return True
        if msg.get_type() == "HEARTBEAT" and is_autopilot_heartbeat(msg):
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
            signing.timestamp, self.guard.timestamp, timestamp_of_unix(self.unix())
        )

    async def __aenter__(self) -> MavlinkLink:
        loop = asyncio.get_running_loop()
        ep = self.endpoint
        try:
            if ep.kind in ("udpin", "udpout"):
                sock = _udp_socket(ep.kind, ep.host, ep.port)
                self._transport, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagram(self, sock), sock=sock
                )
            else:
                self._fd = _open_serial(ep.device, ep.baud)
                loop.add_reader(self._fd, self._read_serial)
        except OSError as exc:
            raise MavlinkUnavailable(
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

    def _boot_ms(self) -> int:
        """Our time_boot_ms: milliseconds of the wall clock since this link was made."""
        return int((self.wall() - self._t0_wall_s) * 1000) & 0xFFFFFFFF

    def send_command(self, cmd: cmds.AutopilotCommand) -> None:
        """Pack one typed command addressed to the autopilot."""
        ts, tc = self.store.target or (1, 1)
        m = self.mav
        if isinstance(cmd, cmds.CommandInt):
            msg = m.command_int_encode(
                ts, tc, cmd.frame, cmd.command, 0, 0, cmd.param1, cmd.param2, cmd.param3,
                cmd.param4, cmd.x, cmd.y, cmd.z,
            )  # fmt: skip
        elif isinstance(cmd, cmds.CommandLong):
            msg = m.command_long_encode(ts, tc, cmd.command, 0, *cmd.params)
        elif isinstance(cmd, cmds.PositionTargetLocalNed):
            msg = m.set_position_target_local_ned_encode(
                self._boot_ms(), ts, tc, cmd.frame, cmd.type_mask, *cmd.pos_ned_m, *cmd.vel_ned_mps,
                *cmd.accel_ned_mps2, cmd.yaw_rad, cmd.yaw_rate_rps,
            )  # fmt: skip
        elif isinstance(cmd, cmds.PositionTargetGlobalInt):
            msg = m.set_position_target_global_int_encode(
                self._boot_ms(), ts, tc, cmd.frame, cmd.type_mask, cmd.lat_int, cmd.lon_int,
                cmd.alt_m, *cmd.vel_ned_mps, *cmd.accel_ned_mps2, cmd.yaw_rad, cmd.yaw_rate_rps,
            )  # fmt: skip
        elif isinstance(cmd, cmds.ParamSet):
            msg = m.param_set_encode(ts, tc, cmd.name.encode(), cmd.value, cmd.param_type)
        elif isinstance(cmd, cmds.AttitudeTarget):
            msg = m.set_attitude_target_encode(
                self._boot_ms(), ts, tc, cmd.type_mask, list(cmd.q_wxyz), 0.0, 0.0, 0.0, cmd.thrust
            )
        else:  # pragma: no cover - exhaustive over AutopilotCommand
            raise TypeError(f"not an autopilot command: {cmd!r}")
        m.send(msg)

    async def wait_heartbeat(self, timeout_s: float) -> AutopilotStatus:
        """Wait for the autopilot's first HEARTBEAT (sending ours meanwhile)."""
        deadline = self.wall() + timeout_s
        while self.store.status is None:
            if self.wall() > deadline:
                raise MavlinkUnavailable(self._no_heartbeat(timeout_s))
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
        deadline = self.wall() + timeout_s
        while self.store.target is None and self.rejected_heartbeat_src is None:
            if self.wall() > deadline:
                raise MavlinkUnavailable(self._no_heartbeat(timeout_s))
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


def _open_serial(device: str, baud: int) -> int:
    import termios  # POSIX only; imported here so that UDP works everywhere

    speed = getattr(termios, f"B{baud}", None)
    if speed is None:
        raise MavlinkUnavailable(f"serial baud rate {baud} is not supported by this system")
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
        raise MavlinkUnavailable(f"{device} is not a serial port: {exc}") from None
    return fd
