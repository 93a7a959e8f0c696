"""A MAVLink router between one autopilot link and two clients, in a test: MAVProxy with
``--out`` or mavlink-router (the companion-computer topology of docs/companion-topology.md),
a ground station behind it, and a record of what the executor commands.

``mavproxy_command`` is the field command line with UDP stand-ins for the serial master;
:class:`Router` runs it or mavlink-routerd (``with Router(...) as r``: started, waited for,
SIGTERMed and reaped);
:class:`GroundStation` is a pymavlink GCS (sysid 255, compid 190 as QGroundControl) on a
socket bound to port 0, sending its HEARTBEAT every second from its own thread;
:class:`CommandTap` records every command the executor's link sends, with the phase it was in.
Waits are conditions with deadlines (tests.kit.waiting), never sleeps.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from onboard.state import Phase
from tests.kit.mavlink_udp import udp_messages
from tests.kit.waiting import async_wait_for, wait_for

ROOT = Path(__file__).resolve().parents[2]
MAVPROXY = Path(sys.executable).with_name("mavproxy.py")
GCS_SYSID, GCS_COMPID = 255, mavlink.MAV_COMP_ID_MISSIONPLANNER  # 190, QGroundControl's too
#: what skylane onboard sends that commands the aircraft (not HEARTBEAT, not stream requests)
COMMANDING = frozenset(
    {"CommandInt", "PositionTargetLocalNed", "PositionTargetGlobalInt", "AttitudeTarget"}
)


def mavproxy_command(master: str, outs: list[str], state_dir: Path) -> list[str]:
    """The MAVProxy command line of docs/companion-topology.md (``master``: the autopilot's
    link, ``outs``: the executor's and the GCS's UDP ports, ``udp:HOST:PORT``)."""
    return [
        sys.executable, str(MAVPROXY), f"--master={master}",
        *(f"--out={o}" for o in outs),
        "--streamrate=-1",  # leave the stream rates to the executor and the GCS
        "--heartbeat-rate=0",  # no HEARTBEAT of its own as sysid 255 (the GCS failsafe)
        "--default-modules=output",  # a router: no parameter, mission or terrain download
        "--daemon", f"--state-basedir={state_dir}",
    ]  # fmt: skip


def mavlink_router_binary() -> Path | None:
    """mavlink-routerd: ``$SKYLANE_MAVLINK_ROUTER``, else on PATH, else beside the firmware
    (``<firmware>/mavlink-router/mavlink-routerd``); None when there is none."""
    env = os.environ.get("SKYLANE_MAVLINK_ROUTER")
    if env:
        return Path(env) if Path(env).is_file() else None
    found = shutil.which("mavlink-routerd")
    if found:
        return Path(found)
    firmware = os.environ.get("SKYLANE_FIRMWARE") or str(ROOT.parent / "shared" / "firmware")
    beside = Path(firmware) / "mavlink-router" / "mavlink-routerd"
    return beside if beside.is_file() else None


def mavlink_router_conf(master_port: int, out_ports: list[int]) -> str:
    """A mavlink-router main.conf of docs/companion-topology.md with UDP stand-ins: the
    autopilot's endpoint listens on ``master_port`` ('Server' mode, where the field has a
    ``UartEndpoint``), one 'Normal' endpoint sends to each of ``out_ports``; no TCP server."""
    lines = ["[General]", "TcpServerPort = 0", "",
             "[UdpEndpoint autopilot]", "Mode = Server", "Address = 127.0.0.1",
             f"Port = {master_port}", ""]  # fmt: skip
    for k, port in enumerate(out_ports):
        lines += [f"[UdpEndpoint out{k}]", "Mode = Normal", "Address = 127.0.0.1",
                  f"Port = {port}", ""]  # fmt: skip
    return "\n".join(lines)


#: the routers a test can run, and why one cannot (None: it can)
ROUTERS = ("mavproxy", "mavlink-router")


def router_missing(kind: str) -> str | None:
    if kind == "mavproxy":
        return None if MAVPROXY.exists() else "mavproxy is not installed in this venv"
    if mavlink_router_binary() is None:
        return (
            "no mavlink-routerd ($SKYLANE_MAVLINK_ROUTER, PATH or "
            "<firmware>/mavlink-router/; docs/companion-topology.md says how to build it)"
        )
    return None


def udp_port_held(port: int) -> bool:
    """Whether a UDP socket on 127.0.0.1:``port`` is bound by someone (a readiness check)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return True
    return False


class Router:
    """A MAVLink router (``kind``: MAVProxy or mavlink-router) listening for the autopilot on
    udp 127.0.0.1:``master_port``, forwarding to each of ``out_ports`` (127.0.0.1).

    ``master_port`` 0: a free port is chosen, and another one if the router could not bind it
    (another process took it first). Its output goes to ``workdir/router.log``; MAVProxy's
    tlog of everything it routed is ``workdir/mav.tlog``.
    """

    def __init__(
        self, kind: str, workdir: Path, out_ports: list[int], master_port: int = 0
    ) -> None:
        assert kind in ROUTERS, kind
        self.kind = kind
        self.workdir = workdir
        self.out_ports = out_ports
        self.master_port = master_port
        self.proc: subprocess.Popen[bytes] | None = None
        self.log = workdir / "router.log"

    def command(self) -> list[str]:
        if self.kind == "mavproxy":
            outs = [f"udp:127.0.0.1:{p}" for p in self.out_ports]
            return mavproxy_command(f"udpin:127.0.0.1:{self.master_port}", outs, self.workdir)
        binary = mavlink_router_binary()
        assert binary is not None, router_missing(self.kind)
        conf = self.workdir / "main.conf"
        conf.write_text(mavlink_router_conf(self.master_port, self.out_ports))
        return [str(binary), "-c", str(conf)]

    def __enter__(self) -> Router:
        self.workdir.mkdir(parents=True, exist_ok=True)
        fixed = self.master_port != 0
        for _ in range(1 if fixed else 3):
            if not fixed:
                self.master_port = _free_udp_port()
            with self.log.open("wb") as out:
                self.proc = subprocess.Popen(
                    self.command(), cwd=self.workdir, stdin=subprocess.DEVNULL, stdout=out,
                    stderr=subprocess.STDOUT, start_new_session=True,
                )  # fmt: skip
            proc = self.proc
            wait_for(lambda p=proc: p.poll() is not None or udp_port_held(self.master_port),
                     30, f"{self.kind} listening")  # fmt: skip
            if proc.poll() is None:
                return self
        raise AssertionError(f"{self.kind} did not start: {self.output()[-800:]}")

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stop(self) -> None:
        proc = self.proc
        if proc is None or proc.poll() is not None:
            return
        proc.terminate()  # SIGTERM: both shut down cleanly (MAVProxy's quit handler)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)

    def output(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass(frozen=True)
class Heard:
    """One HEARTBEAT as the GCS received it."""

    sysid: int
    compid: int
    mav_type: int
    autopilot: int


@dataclass
class GroundStation:
    """A GCS client behind the router: sysid 255, compid 190, HEARTBEAT at 1 Hz.

    Binds 127.0.0.1 port 0 (``port`` after construction); sends to whoever sent to it last
    (the router's output socket). Records every HEARTBEAT source, every COMMAND_ACK with its
    target, the autopilot's mode (HEARTBEAT custom_mode of ``autopilot``'s compid 1) and
    the parameters it received.
    """

    autopilot_sysid: int = 1
    sock: socket.socket = field(init=False)
    mav: Any = field(init=False)
    port: int = 0
    peer: tuple[str, int] | None = None
    heard: set[Heard] = field(default_factory=set)
    acks: list[tuple[float, int, int, int, int]] = field(default_factory=list)
    params: dict[str, float] = field(default_factory=dict)
    param_indices: set[int] = field(default_factory=set)
    param_count: int = -1
    mode: int = -1
    modes_seen: list[int] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _threads: list[threading.Thread] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = int(self.sock.getsockname()[1])
        self.mav = mavlink.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        for target in (self._read, self._beat):
            t = threading.Thread(target=target, daemon=True)
            t.start()
            self._threads.append(t)

    def __enter__(self) -> GroundStation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(2.0)
        self.sock.close()

    def _beat(self) -> None:
        while not self._stop.wait(1.0):  # the GCS's own 1 Hz HEARTBEAT, as QGroundControl's
            beat = self.mav.heartbeat_encode(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
            )
            self.send(beat)

    def _read(self) -> None:
        for m, addr in udp_messages(self.sock, self._stop):
            self.peer = addr
            self._handle(m)

    def _handle(self, m: Any) -> None:
        t = m.get_type()
        src = (m.get_srcSystem(), m.get_srcComponent())
        with self._lock:
            if t == "HEARTBEAT":
                self.heard.add(Heard(*src, int(m.type), int(m.autopilot)))
                if src == (self.autopilot_sysid, 1):
                    self.mode = int(m.custom_mode)
                    self.modes_seen.append(self.mode)
            elif t == "COMMAND_ACK":
                self.acks.append((time.monotonic(), int(m.command), int(m.result),
                                  int(m.target_system), int(m.target_component)))  # fmt: skip
            elif t == "PARAM_VALUE":
                pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
                self.params[pid.rstrip("\x00")] = float(m.param_value)
                self.param_indices.add(int(m.param_index))
                self.param_count = int(m.param_count)

    # ---------------------------------------------------------------- sending
    def send(self, msg: Any) -> None:
        if self.peer is not None:
            self.sock.sendto(bytes(msg.pack(self.mav)), self.peer)

    def command_long(self, command: int, *params: float) -> float:
        """Send one COMMAND_LONG to the autopilot; the monotonic time it was sent."""
        p = [*params, *([0.0] * (7 - len(params)))]
        now = time.monotonic()
        self.send(self.mav.command_long_encode(self.autopilot_sysid, 1, command, 0, *p))
        return now

    def ack(self, command: int, since_s: float) -> tuple[int, int, int] | None:
        """(result, target_system, target_component) of the first ACK of ``command`` since,
        addressed to this GCS (or to no one: target 0). Behind MAVProxy the GCS also gets
        the ACKs of the executor's commands (1/191), as the executor gets the GCS's."""
        with self._lock:
            for t, c, r, ts, tc in self.acks:
                ours = (ts, tc) in ((GCS_SYSID, GCS_COMPID), (GCS_SYSID, 0)) or ts == 0
                if c == command and t >= since_s and ours:
                    return r, ts, tc
        return None

    def command_acked(self, command: int, *params: float, timeout_s: float = 10.0) -> int:
        """Send ``command`` (again every 0.5 s) until the autopilot ACKs it; the result."""
        sent = [-math.inf]
        first = [math.inf]

        def acked() -> tuple[int, int, int] | None:
            if time.monotonic() - sent[0] >= 0.5:
                sent[0] = self.command_long(command, *params)
                first[0] = min(first[0], sent[0])
            return self.ack(command, first[0])

        result, _, _ = wait_for(acked, timeout_s, f"the GCS's ACK of command {command}")
        return result

    def set_mode(self, custom_mode: int, timeout_s: float = 10.0) -> None:
        """DO_SET_MODE from the GCS, accepted and shown in the autopilot's HEARTBEAT."""
        result = self.command_acked(mavlink.MAV_CMD_DO_SET_MODE, 1, custom_mode,
                                    timeout_s=timeout_s)  # fmt: skip
        assert result == mavlink.MAV_RESULT_ACCEPTED, f"mode {custom_mode}: result {result}"
        wait_for(lambda: self.mode == custom_mode, timeout_s, f"mode {custom_mode}")

    def request_parameters(self, timeout_s: float = 20.0, *, complete: bool = True) -> int:
        """PARAM_REQUEST_LIST, then PARAM_REQUEST_READ by index for any that did not arrive
        (as QGroundControl and Mission Planner do), until every parameter is in; how many
        arrived. ``complete=False``: only until the first 100 (or all) are in.
        """
        with self._lock:
            self.params.clear()
            self.param_indices.clear()
            self.param_count = -1
        self.send(self.mav.param_request_list_encode(self.autopilot_sysid, 1))
        asked = [time.monotonic()]

        def done() -> bool:
            with self._lock:
                count, have = self.param_count, set(self.param_indices)
            if count > 0 and set(range(count)) <= have:
                return True
            if not complete and len(have) >= min(100, max(count, 1)):
                return True
            if time.monotonic() - asked[0] >= 0.5 and count > 0:  # a lost one: ask for it
                asked[0] = time.monotonic()
                for index in sorted(set(range(count)) - have)[:20]:
                    self.send(self.mav.param_request_read_encode(self.autopilot_sysid, 1,
                                                                 b"", index))  # fmt: skip
            return False

        wait_for(
            done, timeout_s, lambda: f"parameters ({len(self.param_indices)} of {self.param_count})"
        )
        return len(self.params)

    def request_streams(self, rate_hz: int) -> None:
        """REQUEST_DATA_STREAM MAV_DATA_STREAM_ALL at ``rate_hz`` (what a GCS sends ArduPilot)."""
        all_streams = mavlink.MAV_DATA_STREAM_ALL
        self.send(
            self.mav.request_data_stream_encode(self.autopilot_sysid, 1, all_streams, rate_hz, 1)
        )

    def heard_from(self, sysid: int, compid: int) -> set[Heard]:
        with self._lock:
            return {h for h in self.heard if (h.sysid, h.compid) == (sysid, compid)}


@dataclass(frozen=True)
class Sent:
    """One command the executor's link sent."""

    wall_s: float
    phase: str
    kind: str  # the command's class name (onboard.autopilot.commands)
    command: int  # MAV_CMD for COMMAND_INT/LONG, else -1


class CommandTap:
    """Wraps a running executor's ``runner.mav.send_command`` to record what it sends, with
    the executor's phase at that moment (``runner.state.phase``)."""

    def __init__(self, runner: Any) -> None:
        self.sent: list[Sent] = []
        self._runner = runner
        self._send = runner.mav.send_command
        runner.mav.send_command = self._record

    def _record(self, cmd: Any) -> None:
        phase = self._runner.state.phase.name
        self.sent.append(Sent(time.monotonic(), phase, type(cmd).__name__,
                              int(getattr(cmd, "command", -1))))  # fmt: skip
        self._send(cmd)

    def commanding(self, since_s: float = -math.inf) -> list[Sent]:
        """Setpoints and guided commands (not stream requests) sent since ``since_s``."""
        return [s for s in list(self.sent) if s.wall_s >= since_s and (
            s.kind in COMMANDING or s.command == mavlink.MAV_CMD_DO_SET_MODE)]  # fmt: skip

    def restore(self) -> None:
        with contextlib.suppress(AttributeError):
            del self._runner.mav.send_command


def tlog_heartbeats(path: Path) -> set[Heard]:
    """Every HEARTBEAT source in a MAVProxy tlog (8-byte big-endian microseconds, then one
    frame: what came from the master and what MAVProxy forwarded to it from its outputs)."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    data = path.read_bytes()
    heard: set[Heard] = set()
    i = 0
    while i + 8 < len(data):
        start = i + 8
        magic = data[start]
        if magic == 0xFD:  # MAVLink 2: 10-byte header, 2 CRC, 13 signature if flagged
            n = 10 + data[start + 1] + 2 + (13 if data[start + 2] & 1 else 0)
        elif magic == 0xFE:  # MAVLink 1: 6-byte header, 2 CRC
            n = 6 + data[start + 1] + 2
        else:
            raise AssertionError(f"{path}: no frame at byte {start} (magic {magic:#x})")
        for m in parser.parse_buffer(data[start : start + n]) or []:
            if m.get_type() == "HEARTBEAT":
                heard.add(Heard(m.get_srcSystem(), m.get_srcComponent(), int(m.type),
                                int(m.autopilot)))  # fmt: skip
        i = start + n
    return heard


async def start_executor(cfg_at: Any, stack: contextlib.AsyncExitStack, **clocks: Any) -> Any:
    """``onboard.startup.start`` (what ``skylane onboard`` runs) on a ``udpin`` port of its
    own, as a task; returns ``(task, port)`` once its socket is bound, before any router
    sends to it (``cfg_at(port)`` makes its RunnerConfig). A port another process took
    between the choice and the bind is replaced by another one."""
    from onboard.autopilot.mavlink_io import MavlinkUnavailable
    from onboard.startup import start
    from tests.kit.waiting import async_wait_for

    for _ in range(3):
        port = _free_udp_port()
        task = asyncio.create_task(start(cfg_at(port), stack, **clocks))
        # the bind happens in the task's first step: the probe runs before or after it
        await async_wait_for(lambda t=task, p=port: t.done() or udp_port_held(p), 5,
                             "the executor's socket")  # fmt: skip
        if task.done() and isinstance(task.exception(), MavlinkUnavailable):
            continue
        return task, port
    raise AssertionError("the executor could not bind a UDP port in 3 tries")


def check_undisturbed(runner: Any, gcs: GroundStation, tap: CommandTap, kind: str,
                      t_gcs: float, guided: int, phase: Any) -> None:  # fmt: skip
    """After the GCS's own traffic from ``t_gcs`` on: the executor still FOLLOWING with no
    refusal, the GCS's ACKs not taken as its own, commands sent throughout, still GUIDED."""
    store = runner.mav.store
    assert runner.state.phase is Phase.FOLLOWING, phase()
    assert runner.state.refusals == 0 and not runner.state.failsafe_kind
    if kind == "mavproxy":  # MAVProxy sends every ACK to every output
        assert store.foreign_acks >= 4, store.foreign_acks
    else:  # mavlink-router routes an ACK to the endpoint of its target only
        assert store.foreign_acks == 0, store.foreign_acks
    disturbed = tap.commanding(t_gcs)
    assert len(disturbed) > 20, disturbed  # it kept commanding throughout
    assert gcs.mode == guided


async def check_rtl_hands_back(runner: Any, gcs: GroundStation, tap: CommandTap, rtl: int,
                               timeout_s: float, phase: Any) -> None:  # fmt: skip
    """The GCS switches to RTL: the executor fails safe as ``pilot`` and sends nothing more
    over the next three autopilot HEARTBEATs, which stay in RTL (it does not fight back)."""
    await asyncio.to_thread(gcs.set_mode, rtl)
    first_rtl = len(gcs.modes_seen) - 1
    await async_wait_for(lambda: runner.state.phase is Phase.FAILSAFE, timeout_s, phase)
    t_back = time.monotonic()
    assert runner.state.failsafe_kind == "pilot", phase()
    assert "RTL" in runner.state.failsafe_reason
    await async_wait_for(lambda: len(gcs.modes_seen) >= first_rtl + 4, timeout_s,
                         "3 more HEARTBEATs")  # fmt: skip
    after = [s for s in tap.commanding() if s.phase == Phase.FAILSAFE.name]
    assert after == [], after  # not one setpoint or mode command after it
    assert tap.commanding(t_back) == []
    modes_since = gcs.modes_seen[first_rtl:]
    assert set(modes_since) == {rtl}, modes_since  # it does not fight the pilot
