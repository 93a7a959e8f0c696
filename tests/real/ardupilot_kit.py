"""Run real ArduPlane / ArduCopter SITL binaries and talk to them as a ground station.

Used by the real-autopilot tests and by ``tests/real/record_ardupilot_responses.py``. Every
instance runs in its own scratch directory and process group, talks MAVLink only over UDP on
127.0.0.1 (``--serial0`` for the companion computer, ``--serial1`` for this ground station),
and is killed with its group by :meth:`ArduPilot.stop` (the fixtures call it in ``finally``).
Waits are conditions with deadlines, never sleeps.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import signal
import socket
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.kit.mavlink_udp import udp_messages
from tests.kit.waiting import wait_for

PLANE_MODES = {"MANUAL": 0, "RTL": 11, "LOITER": 12, "TAKEOFF": 13, "GUIDED": 15}
COPTER_MODES = {"STABILIZE": 0, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9, "BRAKE": 17}


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing holds right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Sample:
    """One GLOBAL_POSITION_INT (+ the latest VFR_HUD and HEARTBEAT) as received."""

    wall_s: float
    boot_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_ned_mps: tuple[float, float, float]
    heading_deg: float
    airspeed_mps: float
    mode: int
    armed: bool


@dataclass
class Gcs:
    """A ground station on one UDP port (the autopilot's ``--serial1 udpclient``).

    A reader thread keeps the latest HEARTBEAT, every COMMAND_ACK, parameters, STATUSTEXTs and
    the GLOBAL_POSITION_INT time series (``samples``).
    """

    port: int
    sysid: int = 1
    sock: socket.socket = field(init=False)
    mav: Any = field(init=False)
    samples: list[Sample] = field(default_factory=list)
    acks: list[tuple[float, int, int]] = field(default_factory=list)
    params: dict[str, float] = field(default_factory=dict)
    texts: list[str] = field(default_factory=list)
    mode: int = -1
    armed: bool = False
    airspeed_mps: float = math.nan
    attitude: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    peer: tuple[str, int] | None = None
    _stop: threading.Event = field(default_factory=threading.Event)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _thread: threading.Thread | None = None

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", self.port))
        self.sock.settimeout(0.1)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self.sock.close()

    def _read(self) -> None:
        for m, addr in udp_messages(self.sock, self._stop):
            self.peer = addr
            self._handle(m, time.monotonic())

    def _handle(self, m: Any, now: float) -> None:
        t = m.get_type()
        if t == "HEARTBEAT" and m.get_srcComponent() == 1 and m.type not in (6, 18):
            self.mode = int(m.custom_mode)
            self.armed = bool(m.base_mode & 128)
        elif t == "GLOBAL_POSITION_INT":
            s = Sample(
                now,
                m.time_boot_ms / 1000.0,
                m.lat * 1e-7,
                m.lon * 1e-7,
                m.alt * 1e-3,
                (m.vx * 0.01, m.vy * 0.01, m.vz * 0.01),
                m.hdg / 100.0,
                self.airspeed_mps,
                self.mode,
                self.armed,
            )
            with self._lock:
                self.samples.append(s)
        elif t == "VFR_HUD":
            self.airspeed_mps = float(m.airspeed)
        elif t == "ATTITUDE":
            self.attitude = (float(m.roll), float(m.pitch), float(m.yaw))
        elif t == "COMMAND_ACK":
            with self._lock:
                self.acks.append((now, int(m.command), int(m.result)))
        elif t == "PARAM_VALUE":
            pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
            self.params[pid.rstrip("\x00")] = float(m.param_value)
        elif t == "STATUSTEXT":
            text = m.text if isinstance(m.text, str) else m.text.decode(errors="replace")
            self.texts.append(text.rstrip("\x00"))

    # ------------------------------------------------------------------ sending
    def send(self, msg: Any) -> None:
        if self.peer is not None:
            self.sock.sendto(bytes(msg.pack(self.mav)), self.peer)

    def command_long(self, command: int, *params: float) -> None:
        p = [*params, *([0.0] * (7 - len(params)))]
        self.send(self.mav.command_long_encode(self.sysid, 1, command, 0, *p))

    def command_int(
        self, command: int, p1: float = 0, p2: float = 0, p3: float = 0, p4: float = 0,
        x: int = 0, y: int = 0, z: float = 0, frame: int = 0,
    ) -> None:  # fmt: skip
        self.send(
            self.mav.command_int_encode(
                self.sysid, 1, frame, command, 0, 0, p1, p2, p3, p4, x, y, z
            )
        )

    def ack_of(self, command: int, since_s: float) -> int | None:
        with self._lock:
            for t, c, r in reversed(self.acks):
                if c == command and t >= since_s:
                    return r
        return None

    def command_acked(
        self, command: int, *params: float, timeout_s: float = 5.0, use_int: bool = False
    ) -> int:
        """Send a command (again every 0.5 s) until its COMMAND_ACK arrives; the result."""
        sent_s: list[float] = [-math.inf]  # when it was last sent
        result: list[int | None] = [None]

        def acked() -> bool:
            if time.monotonic() - sent_s[0] >= 0.5:
                sent_s[0] = time.monotonic()
                send = self.command_int if use_int else self.command_long
                send(command, *params)
            result[0] = self.ack_of(command, sent_s[0])
            return result[0] is not None

        wait_for(acked, timeout_s, f"a COMMAND_ACK for command {command}")
        assert result[0] is not None
        return result[0]

    def set_mode(self, mode: int, timeout_s: float = 10.0) -> None:
        wait_for(
            lambda: self.command_acked(176, 1, mode) == 0 and self.mode == mode,
            timeout_s,
            f"mode {mode}",
            poll_s=0.1,
        )

    def set_interval(self, msg_id: int, hz: float) -> int:
        return self.command_acked(511, msg_id, 1e6 / hz)

    def param(self, name: str, timeout_s: float = 5.0) -> float:
        self.params.pop(name, None)

        def got() -> bool:
            self.send(self.mav.param_request_read_encode(self.sysid, 1, name.encode(), -1))
            return name in self.params

        wait_for(got, timeout_s, f"parameter {name}", poll_s=0.2)
        return self.params[name]

    def set_param(self, name: str, value: float, timeout_s: float = 5.0) -> None:
        def done() -> bool:
            self.send(self.mav.param_set_encode(self.sysid, 1, name.encode(), value, 9))
            return abs(self.params.get(name, math.nan) - value) < 1e-4

        self.params.pop(name, None)
        wait_for(done, timeout_s, f"set {name}={value}", poll_s=0.2)

    def latest(self) -> Sample | None:
        with self._lock:
            return self.samples[-1] if self.samples else None

    def series(self) -> list[Sample]:
        with self._lock:
            return list(self.samples)


@dataclass
class ArduPilot:
    """One real ArduPilot SITL process (plane or copter) in a scratch directory."""

    firmware: Path
    vehicle: str  # "plane" | "copter"
    workdir: Path
    instance: int
    home: tuple[float, float, float, float]  # lat, lon, alt AMSL, heading deg
    speedup: float = 10.0
    sysid: int = 1
    serial0_port: int = 0  # companion computer (skylane onboard listens here)
    gcs: Gcs | None = None
    proc: subprocess.Popen[bytes] | None = None

    def start(self) -> ArduPilot:
        binary = self.firmware / "ardupilot" / ("arduplane" if self.vehicle == "plane" else
                                                 "arducopter")  # fmt: skip
        defaults = self.workdir / f"{self.vehicle}.parm"
        self.workdir.mkdir(parents=True, exist_ok=True)
        shutil.copy(self.firmware / "ardupilot" / f"{self.vehicle}.parm", defaults)
        with defaults.open("a") as f:
            # no dataflash log and no terrain database: their disk writes are suspects of
            # the ArduCopter SITL pauses measured here (0.4-1.2 s of wall time, their own
            # clocks with them, two instances at once); the tests need neither
            f.write("\nLOG_BACKEND_TYPE 0\nTERRAIN_ENABLE 0\n")
        self.serial0_port = self.serial0_port or free_udp_port()
        self.gcs = Gcs(free_udp_port(), self.sysid)
        lat, lon, alt, hdg = self.home
        cmd = [
            str(binary),
            "--model", "plane" if self.vehicle == "plane" else "quad",
            "--speedup", f"{self.speedup:g}",
            "--defaults", str(defaults),
            "--home", f"{lat:.7f},{lon:.7f},{alt:.2f},{hdg:.1f}",
            "-I", str(self.instance),
            "-w",
            "--sysid", str(self.sysid),
            "--base-port", str(free_tcp_port()),
            "--rc-in-port", str(free_udp_port()),
            "--sim-port-in", str(free_udp_port()),
            "--sim-port-out", str(free_udp_port()),
            "--irlock-port", str(free_udp_port()),
            "--serial0", f"udpclient:127.0.0.1:{self.serial0_port}",
            "--serial1", f"udpclient:127.0.0.1:{self.gcs.port}",
        ]  # fmt: skip
        log = (self.workdir / "sitl.log").open("wb")
        self.proc = subprocess.Popen(
            cmd, cwd=self.workdir, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
        log.close()
        return self

    def stop(self) -> None:
        if self.gcs is not None:
            self.gcs.close()
        if self.proc is not None and self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)

    @property
    def g(self) -> Gcs:
        assert self.gcs is not None
        return self.gcs

    def connect(self, timeout_s: float = 30.0) -> None:
        """Wait for the first HEARTBEAT on the GCS link and ask for 10 Hz (simulated) streams."""
        wait_for(lambda: self.g.peer is not None and self.g.mode >= 0, timeout_s, "heartbeat")
        for msg_id in (33, 74, 30):  # GLOBAL_POSITION_INT, VFR_HUD, ATTITUDE
            self.g.set_interval(msg_id, 10.0)

    def arm(self, timeout_s: float = 60.0) -> float:
        """Arm as soon as the firmware lets us; the wall seconds it took."""
        t0 = time.monotonic()
        wait_for(lambda: self.g.command_acked(400, 1) == 0, timeout_s, "arm", poll_s=0.5)
        wait_for(lambda: self.g.armed, 5.0, "armed in HEARTBEAT")
        return time.monotonic() - t0

    def disarm(self, timeout_s: float = 10.0) -> None:
        wait_for(lambda: self.g.command_acked(400, 0) == 0, timeout_s, "disarm", poll_s=0.5)
        wait_for(lambda: not self.g.armed, 5.0, "disarmed in HEARTBEAT")

    def set_speedup(self, speedup: float) -> None:
        """Change the SITL's speed-up in flight (its SIM_SPEEDUP parameter)."""
        self.g.set_param("SIM_SPEEDUP", speedup)
        self.speedup = speedup

    def takeoff(self, alt_m: float, timeout_s: float = 60.0) -> None:
        """Plane: TAKEOFF mode (it climbs to TKOFF_ALT); copter: GUIDED + NAV_TAKEOFF."""
        if self.vehicle == "plane":
            self.g.set_param("TKOFF_ALT", alt_m)
            self.g.set_mode(PLANE_MODES["TAKEOFF"])
            self.arm(timeout_s)
        else:
            guided = COPTER_MODES["GUIDED"]
            self.g.set_mode(guided)

            def took_off() -> bool:
                # GUIDED asked for before the copter has initialised is replaced by its initial
                # mode (STABILIZE, 0) when initialisation completes (measured): ask again
                if self.g.mode != guided:
                    self.g.command_acked(176, 1, guided)
                    return False
                # armed on the ground it disarms itself after DISARM_DELAY (10 s simulated,
                # 1 s of wall time at speed-up 10): arm again until NAV_TAKEOFF is taken
                if not self.g.armed:
                    try:
                        self.arm(timeout_s)
                    except AssertionError:  # armed and disarmed again before it showed
                        return False
                return self.g.command_acked(22, 0, 0, 0, 0, 0, 0, alt_m) == 0

            try:
                wait_for(took_off, timeout_s, "NAV_TAKEOFF accepted", poll_s=0.2)
            except AssertionError as exc:
                raise AssertionError(f"{exc}; STATUSTEXT: {self.g.texts[-8:]}") from None
        home_alt = self.home[2]
        wait_for(
            lambda: (s := self.g.latest()) is not None and s.alt_m - home_alt > alt_m - 3.0,
            timeout_s,
            f"{self.vehicle} climbing to {alt_m} m",
        )
