"""A pymavlink client of one autopilot that records what it sees into a Transcript.

The same client drives the real firmware and the emulation: it binds a UDP socket on
127.0.0.1 (port 0 unless the firmware sends to a fixed port, as PX4's API link does to
14540), learns the autopilot's address from its first frame, and a reader thread stamps
every frame with the autopilot's own clock (the latest ``time_boot_ms``) and records it in
:class:`tests.conformance.transcript.Transcript`. Health flags are derived as MAVSDK does
(``telemetry_impl.cpp`` ``process_sys_status``, ``process_home_position``): a sensor is ok
when it is present and healthy in SYS_STATUS; ``armable`` is the PREARM_CHECK health bit;
``home`` is the first HOME_POSITION. Waits are conditions with deadlines.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from sitl.firmware.flavours import FLAVOURS
from tests.conformance.transcript import Transcript
from tests.kit.mavlink_udp import udp_messages
from tests.kit.waiting import wait_for


def _names(enum: str) -> dict[int, str]:
    return {k: e.name.removeprefix(enum + "_") for k, e in mav.enums[enum].items()}


RESULTS = _names("MAV_RESULT")
STATES = _names("MAV_STATE")
# SYS_STATUS sensor bits -> MAVSDK health names (present and healthy)
SENSOR_FLAGS = {
    "gyro": mav.MAV_SYS_STATUS_SENSOR_3D_GYRO,
    "accel": mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
    "mag": mav.MAV_SYS_STATUS_SENSOR_3D_MAG,
    "global_position": mav.MAV_SYS_STATUS_SENSOR_GPS,
}
PREARM = mav.MAV_SYS_STATUS_PREARM_CHECK
GCS_TYPES = (mav.MAV_TYPE_GCS, mav.MAV_TYPE_ADSB, mav.MAV_TYPE_ONBOARD_CONTROLLER)


def _text(value: Any) -> str:
    return (value if isinstance(value, str) else value.decode(errors="replace")).rstrip("\x00")


class Client:
    """One ground-station-like client of the autopilot ``sysid`` of flavour ``flavour``.

    ``flavour`` names the firmware family's mode table (sitl.firmware.flavours.FLAVOURS),
    used to name modes in the transcript for both targets alike.
    """

    def __init__(self, transcript: Transcript, flavour: str, port: int = 0, sysid: int = 1):
        self.tr = transcript
        self.flavour = FLAVOURS[flavour]
        self.sysid = sysid
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.1)
        self.port = int(self.sock.getsockname()[1])
        self.mav = mav.MAVLink(None, srcSystem=245, srcComponent=190)
        self.peer: tuple[str, int] | None = None
        self.t_s = 0.0  # the autopilot's clock, s since its boot
        self.mode = ""
        self.custom_mode = -1
        self.armed = False
        self.state = ""
        self.health: set[str] = set()
        self.home: tuple[float, float, float] | None = None
        self.gps_fix = 0
        self.rel_alt_m = math.nan
        self.vel_ned_mps = (math.nan, math.nan, math.nan)
        self.acks: list[tuple[float, int, int]] = []
        self.params: dict[str, float] = {}
        self.param_types: dict[str, int] = {}
        self.param_count = -1
        self.param_indices: set[int] = set()
        self.texts: list[str] = []
        self.mission_count: int | None = None
        self.versions = 0
        self.on_change: Callable[[float, str], None] | None = None  # (t_s, what) on each change
        self._last_summary = ""
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True, name="conformance-client")
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ receiving
    def _read(self) -> None:
        for m, addr in udp_messages(self.sock, self._stop):
            if m.get_srcSystem() != self.sysid or m.get_type() == "BAD_DATA":
                continue
            self.peer = addr
            with self.lock:
                self._handle(m)
                if self.on_change is not None:
                    self._report(m)

    def _report(self, m: Any) -> None:
        assert self.on_change is not None
        if m.get_type() == "STATUSTEXT":
            self.on_change(self.t_s, f"text {_text(m.text)!r}")
        now = (f"state={self.state} mode={self.mode} armed={self.armed} gps_fix={self.gps_fix} "
               f"health={','.join(sorted(self.health))}")  # fmt: skip
        if now != self._last_summary:
            self._last_summary = now
            self.on_change(self.t_s, now)

    def _handle(self, m: Any) -> None:
        t = m.get_type()
        boot_ms = getattr(m, "time_boot_ms", None)
        if isinstance(boot_ms, int) and boot_ms > 0:
            self.t_s = boot_ms / 1000.0
        if m.get_srcComponent() == 1:
            self.tr.saw(t, self.t_s)
        if t == "HEARTBEAT" and m.get_srcComponent() == 1 and m.type not in GCS_TYPES:
            self.custom_mode = int(m.custom_mode)
            mode = self.flavour.mode_by_number(self.custom_mode)
            self.mode = mode.name if mode else str(self.custom_mode)
            self.armed = bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            self.state = STATES.get(m.system_status, str(m.system_status))
            self.tr.mode_is(self.mode)
            self.tr.armed_is(self.armed)
            if self.state == "STANDBY":
                self._flag("standby")
        elif t == "SYS_STATUS":
            for name, bit in SENSOR_FLAGS.items():
                present = m.onboard_control_sensors_present & bit
                ok = present and m.onboard_control_sensors_health & bit
                (self._flag(name) if ok else self.health.discard(name))
            if m.onboard_control_sensors_health & PREARM:
                self._flag("armable")
            else:
                self.health.discard("armable")
        elif t == "HOME_POSITION":
            self.home = (m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)
            self._flag("home")
        elif t == "GPS_RAW_INT":
            self.gps_fix = int(m.fix_type)
            if self.gps_fix >= 3:
                self._flag("gps_fix_3d")
        elif t == "GLOBAL_POSITION_INT":
            self.rel_alt_m = m.relative_alt * 1e-3
            self.vel_ned_mps = (m.vx * 0.01, m.vy * 0.01, m.vz * 0.01)
        elif t == "COMMAND_ACK":
            if m.result != mav.MAV_RESULT_IN_PROGRESS:
                self.acks.append((time.monotonic(), int(m.command), int(m.result)))
        elif t == "PARAM_VALUE":
            self.params[_text(m.param_id)] = float(m.param_value)
            self.param_types[_text(m.param_id)] = int(m.param_type)
            self.param_count = int(m.param_count)
            self.param_indices.add(int(m.param_index))
        elif t == "STATUSTEXT":
            self.texts.append(_text(m.text))
        elif t == "MISSION_COUNT":
            self.mission_count = int(m.count)
        elif t == "AUTOPILOT_VERSION":
            self.versions += 1

    def _flag(self, name: str) -> None:
        self.health.add(name)
        self.tr.flags_are([name], self.t_s)

    # ------------------------------------------------------------------ sending
    def send(self, msg: Any) -> None:
        if self.peer is not None:
            self.sock.sendto(bytes(msg.pack(self.mav)), self.peer)

    def connect(self, timeout_s: float = 60.0) -> None:
        """Wait for the autopilot's first HEARTBEAT."""
        wait_for(lambda: self.peer is not None and self.mode, timeout_s, "a HEARTBEAT")

    def heartbeat(self) -> None:
        self.send(self.mav.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0))

    def request_data_streams(self, rate_hz: int) -> None:
        """REQUEST_DATA_STREAM(ALL) at ``rate_hz``, as MAVProxy and QGC do with ArduPilot."""
        self.send(self.mav.request_data_stream_encode(self.sysid, 1, mav.MAV_DATA_STREAM_ALL,
                                                      rate_hz, 1))  # fmt: skip

    def command(
        self, command: int, *params: float, timeout_s: float = 10.0, frame: int | None = None
    ) -> int:
        """COMMAND_LONG (COMMAND_INT in ``frame``), resent every second until its COMMAND_ACK
        arrives; the result."""
        p = [*params, *([0.0] * (7 - len(params)))]
        if frame is None:
            msg = self.mav.command_long_encode(self.sysid, 1, command, 0, *p)
        else:
            msg = self.mav.command_int_encode(self.sysid, 1, frame, command, 0, 0, *p[:4],
                                              int(p[4]), int(p[5]), p[6])  # fmt: skip
        sent = [-math.inf]

        def acked() -> int | None:
            if time.monotonic() - sent[0] >= 1.0:
                sent[0] = time.monotonic()
                self.heartbeat()
                self.send(msg)
            with self.lock:
                for t, c, r in reversed(self.acks):
                    if c == command and t >= sent[0]:
                        return r + 1  # truthy also for ACCEPTED (0)
            return None

        return int(wait_for(acked, timeout_s, f"a COMMAND_ACK of command {command}")) - 1

    def step(
        self, label: str, command: int, *params: float, timeout_s: float = 10.0,
        frame: int | None = None,
    ) -> str:  # fmt: skip
        """A labelled command: its result goes into the transcript's acks; returns its name."""
        code = self.command(command, *params, timeout_s=timeout_s, frame=frame)
        result = RESULTS.get(code, "?")
        self.tr.acks.append((label, result))
        return result

    def mode_params(self, name: str) -> tuple[float, float, float]:
        number = self.flavour.mode(name).number
        if self.flavour.is_ardupilot:
            return 1.0, float(number), 0.0
        return 1.0, float((number >> 16) & 0xFF), float((number >> 24) & 0xFF)

    def set_mode(self, label: str, name: str, timeout_s: float = 10.0) -> str:
        return self.step(label, mav.MAV_CMD_DO_SET_MODE, *self.mode_params(name),
                         timeout_s=timeout_s)  # fmt: skip

    def wait(self, what: str, cond: Any, timeout_s: float) -> Any:
        return wait_for(cond, timeout_s, lambda: f"{what} (mode {self.mode}, state {self.state},"
                        f" armed {self.armed}, health {sorted(self.health)}, last texts"
                        f" {self.texts[-4:]})", poll_s=0.05)  # fmt: skip

    def wait_sim(self, seconds: float, timeout_s: float) -> None:
        """Wait until the autopilot's clock has advanced ``seconds``."""
        t0 = self.t_s
        self.wait(f"{seconds} s of autopilot time", lambda: self.t_s >= t0 + seconds, timeout_s)

    def measure(self, seconds: float, timeout_s: float) -> None:
        """Count messages over the next ``seconds`` of autopilot time (the transcript window)."""
        t0 = self.t_s
        self.tr.messages.clear()
        self.tr.window_s = (t0, t0 + seconds)
        self.wait_sim(seconds, timeout_s)

    # ------------------------------------------------------------------ parameters
    def param_read(self, label: str, name: str, timeout_s: float = 10.0) -> float:
        with self.lock:
            self.params.pop(name, None)

        def got() -> bool:
            self.send(self.mav.param_request_read_encode(self.sysid, 1, name.encode(), -1))
            return name in self.params

        wait_for(got, timeout_s, f"parameter {name}", poll_s=0.5)
        value = self.params[name]
        self.tr.params[label] = f"{name} = {value:g}"
        return value

    def param_set(self, label: str, name: str, value: float, timeout_s: float = 10.0) -> None:
        # the type the autopilot reported (as a GCS does after the download); PX4 then
        # decodes INT32 values bytewise. An unknown name: REAL32.
        kind = self.param_types.get(name, mav.MAV_PARAM_TYPE_REAL32)
        with self.lock:
            self.params.pop(name, None)

        def echoed() -> bool:  # replies to earlier reads may still be on their way: skip them
            self.send(self.mav.param_set_encode(self.sysid, 1, name.encode(), value, kind))
            return self.params.get(name) == value

        try:
            wait_for(echoed, timeout_s, f"the echo of {name} = {value}", poll_s=0.5)
            self.tr.params[label] = "echoed"
        except AssertionError:
            self.tr.params[label] = f"echo kept {self.params.get(name)}"

    def param_list(self, timeout_s: float) -> int:
        """PARAM_REQUEST_LIST, then re-read missing indices (as QGC does); the count."""
        with self.lock:
            self.param_indices.clear()
            self.param_count = -1
        self.send(self.mav.param_request_list_encode(self.sysid, 1))

        seen = [0, time.monotonic()]  # indices received, when that last grew

        def complete() -> bool:
            with self.lock:
                missing = [k for k in range(self.param_count) if k not in self.param_indices]
                n = len(self.param_indices)
            if n != seen[0]:
                seen[:] = [n, time.monotonic()]
            elif time.monotonic() - seen[1] > 1.0:  # the stream stalled: ask for the gaps
                seen[1] = time.monotonic()
                if n == 0:
                    self.send(self.mav.param_request_list_encode(self.sysid, 1))
                for k in missing[:20]:
                    self.send(self.mav.param_request_read_encode(self.sysid, 1, b"", k))
            return self.param_count > 0 and not missing

        self.wait("the full parameter list", complete, timeout_s)
        return self.param_count
