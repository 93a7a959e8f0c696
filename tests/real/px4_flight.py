"""Fly real PX4 SITL instances with ``skylane ground`` and ``skylane onboard`` (subprocesses).

The test takes off each vehicle itself over PX4's ground-station link (every instance sends
it to udp 14550; the test reads it as the independent record of the flight), then hands the
API link (udp 14540 + N)
to ``skylane onboard``. Everything runs in its own process group and is killed at exit.
"""

from __future__ import annotations

import contextlib
import math
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import px4_kit
from pymavlink import mavutil

from protocols import load_link
from protocols.document.frames import geodetic_to_link
from protocols.document.link import Link
from protocols.wire.mavlink_ids import Cmd
from tests.kit.priority import set_session_nice
from tests.kit.waiting import wait_for

ROOT = Path(__file__).resolve().parents[2]
OFFBOARD = 0x60000
AUTO_LOITER = 0x3040000
AUTO_TAKEOFF = 0x2040000
# GCS-link streams PX4's rcS starts at 50 Hz (px4-rc.mavlink) that the test does not need
_QUIET = (31, 32, 36, 65, 83, 85, 106, 147, 230, 241, 245)


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Track:
    """What the ground-station link showed of one vehicle (wall-clock stamped)."""

    wall_s: list[float] = field(default_factory=list)
    sim_s: list[float] = field(default_factory=list)
    geo: list[tuple[float, float, float]] = field(default_factory=list)
    vel_ned: list[tuple[float, float, float]] = field(default_factory=list)
    mode: list[int] = field(default_factory=list)
    current_mode: int = 0
    armed: bool = False
    rel_alt_m: float = math.nan
    texts: list[str] = field(default_factory=list)
    text_sim_s: list[float] = field(default_factory=list)  # PX4 time of each text (last position)
    att_sim_s: list[float] = field(default_factory=list)
    roll_rad: list[float] = field(default_factory=list)  # ATTITUDE, 10 Hz of PX4 time
    # what PX4's position controller does, 2 Hz of PX4 time (fixed-wing): VFR_HUD (PX4 time,
    # airspeed m/s, throttle %), NAV_CONTROLLER_OUTPUT (PX4 time, roll and pitch setpoints
    # deg, target bearing deg, altitude error m, cross-track error m) and WIND_COV (PX4 time,
    # the estimator's wind north, east m/s)
    hud: list[tuple[float, float, float]] = field(default_factory=list)
    wind: list[tuple[float, float, float]] = field(default_factory=list)
    nav: list[tuple[float, float, float, float, float, float]] = field(default_factory=list)


class GcsLink:
    """PX4's ground-station link of every instance (all send to udp 14550), read by a thread
    and split by sysid (instance N is sysid N + 1); commands go to 18570 + N."""

    def __init__(self) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{px4_kit.GCS_PORT}", source_system=255, source_component=190
        )
        self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.tracks: dict[int, Track] = {}
        self.quieted: dict[int, float] = {}  # instance -> wall time of the last quiet()
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=0.2)
            if msg is None or msg.get_srcComponent() != 1:
                continue
            name = msg.get_type()
            instance = msg.get_srcSystem() - 1
            if (
                name == "GLOBAL_POSITION_INT"
                and time.monotonic() - self.quieted.get(instance, -math.inf) > 1.0
            ):
                # every instance streams ~10 messages at 50 Hz of its time to 14550 (rcS):
                # thin them at once, or three instances at speed 10 flood this reader
                self.quiet(instance)
            with self.lock:
                t = self.tracks.setdefault(instance, Track())
                if name == "HEARTBEAT" and msg.type != 6:
                    t.current_mode = int(msg.custom_mode)
                    t.armed = bool(msg.base_mode & 128)
                elif name == "GLOBAL_POSITION_INT":
                    t.wall_s.append(time.monotonic())
                    t.sim_s.append(msg.time_boot_ms / 1000.0)
                    t.geo.append((msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3))
                    t.vel_ned.append((msg.vx / 100, msg.vy / 100, msg.vz / 100))
                    t.mode.append(t.current_mode)
                    t.rel_alt_m = msg.relative_alt * 1e-3
                elif name == "ATTITUDE":
                    t.att_sim_s.append(msg.time_boot_ms / 1000.0)
                    t.roll_rad.append(float(msg.roll))
                elif name == "NAV_CONTROLLER_OUTPUT" and t.sim_s:
                    t.nav.append((t.sim_s[-1], float(msg.nav_roll), float(msg.nav_pitch),
                                  float(msg.target_bearing), float(msg.alt_error),
                                  float(msg.xtrack_error)))  # fmt: skip
                elif name == "WIND_COV" and t.sim_s:
                    t.wind.append((t.sim_s[-1], float(msg.wind_x), float(msg.wind_y)))
                elif name == "VFR_HUD" and t.sim_s:
                    t.hud.append((t.sim_s[-1], float(msg.airspeed), float(msg.throttle)))
                elif name == "STATUSTEXT":
                    t.texts.append(str(msg.text))
                    t.text_sim_s.append(t.sim_s[-1] if t.sim_s else 0.0)

    def quiet(self, instance: int) -> None:
        """Position and attitude at 10 Hz (PX4 time), the 50 Hz extras off (re-sent while
        they flow)."""
        self.quieted[instance] = time.monotonic()
        mav = self.conn.mav
        streams = ((33, 1e5), (30, 1e5), (74, 5e5), (62, 5e5), (231, 5e5))
        for msg_id, interval_us in (*streams, *((m, -1) for m in _QUIET)):
            ask = mav.command_long_encode(instance + 1, 1, Cmd.SET_MESSAGE_INTERVAL, 0, msg_id,
                                          interval_us, 0, 0, 0, 0, 0)  # fmt: skip
            self.send(instance, ask)

    def send(self, instance: int, msg: Any) -> None:
        buf = msg.pack(self.conn.mav)
        self.conn.port.sendto(buf, ("127.0.0.1", px4_kit.GCS_LOCAL_PORT_BASE + instance))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.conn.close()


class GcsWatcher:
    """One instance seen through the shared :class:`GcsLink` (arm, takeoff, watching)."""

    def __init__(self, gcs: GcsLink, instance: int) -> None:
        self.gcs = gcs
        self.instance = instance
        self.lock = gcs.lock

    @property
    def track(self) -> Track:
        with self.lock:
            return self.gcs.tracks.setdefault(self.instance, Track())

    def command(self, cmd: int, *params: float) -> None:
        p = [*params, *([0.0] * (7 - len(params)))]
        mav = self.gcs.conn.mav
        self.gcs.send(self.instance, mav.command_long_encode(self.instance + 1, 1, cmd, 0, *p))

    def set_param(self, name: str, value: float) -> None:
        mav = self.gcs.conn.mav
        self.gcs.send(self.instance, mav.param_set_encode(self.instance + 1, 1, name.encode(),
                                                          value, 9))  # fmt: skip

    def until(self, cond: Callable[[Track], bool], timeout_s: float, what: str) -> None:
        """Wait until ``cond(track)`` holds (read under the lock); the failure tells the state."""

        track = self.track  # taken outside: ``track`` takes the (non-reentrant) lock itself

        def holds() -> bool:
            with self.lock:
                return cond(track)

        wait_for(holds, timeout_s, self._described(what), poll_s=0.02)

    def _described(self, what: str) -> Callable[[], str]:
        """``what``, with the vehicle's state when it is asked (at a timeout)."""
        track = self.track

        def text() -> str:
            return (
                f"vehicle {self.instance}: {what} (mode {track.current_mode:#x}, armed "
                f"{track.armed}, {track.rel_alt_m:.1f} m, {len(track.sim_s)} positions); "
                f"{track.texts[-5:]}"
            )

        return text

    def sim_now(self) -> float:
        track = self.track
        with self.lock:
            return track.sim_s[-1] if track.sim_s else 0.0

    def take_off(self, min_rel_alt_m: float, timeout_s: float = 90.0) -> None:
        """Arm and NAV_TAKEOFF until PX4 loiters above ``min_rel_alt_m``.

        Both are re-sent as long as they have not taken: PX4 refuses to arm while its
        estimator settles, and disarms again (COM_DISARM_PRFLT) if no takeoff follows."""
        self.until(lambda t: bool(t.sim_s), 60.0, "telemetry on the GCS link")
        track = self.track
        last_s = [-math.inf]  # when arm or takeoff was last sent

        def loitering() -> bool:
            with self.lock:
                mode, armed, alt = track.current_mode, track.armed, track.rel_alt_m
            if mode == AUTO_LOITER and armed and alt >= min_rel_alt_m:
                return True
            if time.monotonic() - last_s[0] >= 0.5:
                last_s[0] = time.monotonic()
                if not armed:
                    self.command(Cmd.COMPONENT_ARM_DISARM, 1)
                elif mode != AUTO_TAKEOFF and alt < min_rel_alt_m:
                    self.command(Cmd.NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
            return False

        what = self._described(f"AUTO_LOITER above {min_rel_alt_m} m")
        wait_for(loitering, timeout_s, what, poll_s=0.02)

    def arrays(self, link: Link) -> dict[str, np.ndarray]:
        """The track in the link frame: wall, sim, q (N, 3), p (N, 3), mode; and the
        attitude's att_sim, roll (rad); hud, nav, wind as in :class:`Track`."""
        t = self.track
        with self.lock:
            geo = np.array(t.geo, dtype=float).reshape(-1, 3)
            vel = np.array(t.vel_ned, dtype=float).reshape(-1, 3)
            wall, sim, mode = np.array(t.wall_s), np.array(t.sim_s), np.array(t.mode)
            att_sim, roll = np.array(t.att_sim_s), np.array(t.roll_rad)
            hud = np.array(t.hud, dtype=float).reshape(-1, 3)
            nav = np.array(t.nav, dtype=float).reshape(-1, 6)
            wind = np.array(t.wind, dtype=float).reshape(-1, 3)
        q = np.asarray(geodetic_to_link(geo[:, 0], geo[:, 1], geo[:, 2], link)).reshape(-1, 3)
        # the link's axes are ENU about its origin: NED velocity to ENU (no rotation, ENU axes)
        p = np.stack([vel[:, 1], vel[:, 0], -vel[:, 2]], axis=1)
        return {"wall": wall, "sim": sim, "q": q, "p": p, "mode": mode, "att_sim": att_sim,
                "roll": roll, "hud": hud, "nav": nav, "wind": wind}  # fmt: skip


#: the ground and the executors run at this nice level when the test may raise priority
#: (root, as in CI): on a companion computer the executor has a processor of its own, here it
#: shares two cores with three PX4s (at nice 0, px4_kit) and whatever else runs. At
#: nice 0 beside a loaded host its steps came up to 4.7 s apart and PX4 left OFFBOARD, and
#: in one CI run three executors took 41-57 s to print their first line. Each is a session
#: of its own (start_new_session), so its autogroup is niced (tests/kit/priority.py)
EXECUTOR_NICE = int(os.environ.get("SKYLANE_EXECUTOR_NICE", "-5"))


def _spawn(argv: list[str], log: Path) -> subprocess.Popen[bytes]:
    with log.open("wb") as f:
        proc = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=f,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            cwd=ROOT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
    # from here, at once (a preexec_fn is unsafe beside this process's reader threads)
    set_session_nice(proc.pid, EXECUTOR_NICE)
    return proc


@dataclass
class Flight:
    """Ground, PX4 instances, their watchers and executors of one test (see :func:`flight`)."""

    tmp: Path
    firmware: Path
    link_path: Path
    link: Link
    zenoh_port: int
    procs: list[subprocess.Popen[bytes]] = field(default_factory=list)
    px4: list[px4_kit.Px4Process] = field(default_factory=list)
    watchers: list[GcsWatcher] = field(default_factory=list)
    gcs: GcsLink = field(default_factory=GcsLink)
    onboards: dict[int, subprocess.Popen[bytes]] = field(default_factory=dict)
    session: Any = None  # a Zenoh session for the ground's route commands (route())
    speed_factor: float = px4_kit.SPEED_FACTOR  # the last started instance's (the executors')

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.zenoh_port}"

    def start_ground(self) -> None:
        argv = [sys.executable, "-m", "skylane", "-v", "ground", "--network", str(self.link_path),
                "--zenoh-listen", self.endpoint, "--no-view", "--lambda-trials", "2"]  # fmt: skip
        self.procs.append(_spawn(argv, self.tmp / "ground.log"))

    def start_vehicle(
        self,
        instance: int,
        model: str,
        home: tuple[float, float, float],
        params: dict[str, float] | None = None,
        speed_factor: float = px4_kit.SPEED_FACTOR,
    ) -> None:
        proc = px4_kit.start_px4(self.firmware, self.tmp, instance, model, home, params=params,
                                 speed_factor=speed_factor)  # fmt: skip
        self.speed_factor = speed_factor
        self.px4.append(proc)
        self.watchers.append(GcsWatcher(self.gcs, instance))

    def hand_over(self, instance: int, extra: tuple[str, ...] = ()) -> None:
        """Start the executor of ``instance`` with its route (it engages at once)."""
        self.start_executor(instance, ("--route", self.link.link_id, *extra))

    def start_executor(self, instance: int, extra: tuple[str, ...] = ()) -> None:
        """Start the executor of ``instance``; without ``--route`` in ``extra`` it waits for
        one from the ground (:meth:`route`), publishing its state meanwhile."""
        argv = [sys.executable, "-m", "skylane", "-v", "onboard",
                "--mavlink", f"udpin://127.0.0.1:{px4_kit.API_PORT_BASE + instance}",
                "--vehicle", self.vehicle(instance), "--network", self.link.network,
                # connect only: a Zenoh client of the ground, which routes the other
                # vehicles' states to it (protocols.wire.zenoh_config.executor_mode; neighbour_log)
                "--zenoh-connect", self.endpoint,
                "--clock", "autopilot", "--speedup", f"{self.speed_factor:g}",
                "--rate-hz", "50", *extra]  # fmt: skip
        self.onboards[instance] = _spawn(argv, self.tmp / f"onboard{instance}.log")

    @staticmethod
    def vehicle(instance: int) -> str:
        return f"px4-{instance}"

    def executor_up(self, instance: int) -> bool:
        """Whether the executor has met its autopilot and the ground (its start-up log line)."""
        path = self.tmp / f"onboard{instance}.log"
        log = path.read_text(errors="replace") if path.exists() else ""
        return any(f"{self.vehicle(instance)}: px4-{k} on udpin://" in log for k in ("mc", "fw"))

    def wait_executors_up(self, timeout_s: float = 60.0) -> None:
        """Until every started executor is up (:meth:`executor_up`); fails if one exits."""

        def up() -> bool:
            if all(self.executor_up(i) for i in self.onboards):
                return True
            self.alive()
            return False

        def down() -> str:
            down = [i for i in self.onboards if not self.executor_up(i)]
            logs = "\n".join(self.log(f"onboard{i}") for i in down)
            return f"executors {down} up:\n{logs}"

        wait_for(up, timeout_s, down, poll_s=0.05)

    def route(self, instance: int) -> None:
        """Ask the ground to route ``instance`` through the link (its route command)."""
        from ground.zenoh_io import open_session, send_route
        from protocols.wire.zenoh_config import ZenohSettings

        if self.session is None:
            self.session = open_session(ZenohSettings(connect=[self.endpoint]))
        reply = send_route(self.session, self.link.network, self.vehicle(instance),
                           [self.link.link_id])  # fmt: skip
        assert reply is not None and reply.get("ok"), f"the ground did not route: {reply}"

    def alive(self) -> None:
        """Fail with the logs if a child died."""
        for name, proc in [
            ("ground", self.procs[0]),
            *[(f"onboard{i}", p) for i, p in self.onboards.items()],
        ]:
            if proc.poll() is not None:
                raise AssertionError(f"{name} exited with {proc.returncode}:\n{self.log(name)}")
        for p in self.px4:
            if p.proc.poll() is not None:
                raise AssertionError(f"px4 {p.instance} exited:\n{p.log_tail()}")

    def log(self, name: str, n: int = 40) -> str:
        path = self.tmp / f"{name}.log"
        lines = path.read_text(errors="replace").splitlines() if path.exists() else []
        return "\n".join(lines[-n:])

    def close(self) -> None:
        if self.session is not None:
            self.session.close()
        for proc in list(self.onboards.values()):
            px4_kit.kill_group(proc)
        for proc in self.procs:
            px4_kit.kill_group(proc)
        for p in self.px4:
            px4_kit.kill_group(p.proc)
        self.gcs.close()


@contextlib.contextmanager
def flight(tmp: Path, firmware: Path, link_path: Path) -> Iterator[Flight]:
    """A :class:`Flight` holding the PX4 port lock; every child is killed on exit."""
    link = load_link(link_path)
    with px4_kit.port_lock():
        busy = px4_kit.ports_busy(range(3))
        if busy:
            raise AssertionError(f"PX4's fixed ports {busy} are in use by another process")
        f = Flight(tmp, firmware, link_path, link, free_tcp_port())
        try:
            yield f
        finally:
            f.close()


def inside_walls(q: np.ndarray, link: Link) -> np.ndarray:
    """Rows of q (N, 3) inside the walls (A q <= b)."""
    return np.all(q @ link.walls.A.T <= link.walls.b_m + 1e-9, axis=1)


def entered(q: np.ndarray, link: Link) -> np.ndarray:
    """Rows of q past the entrance face (A_entrance q <= b_entrance)."""
    return np.all(q @ link.entrance.A.T <= link.entrance.b_m, axis=1)


def summary(name: str, **values: Any) -> None:
    """One line of measured numbers for the test log (pytest -s, or -rA)."""
    print(f"[{name}] " + ", ".join(f"{k}={v}" for k, v in values.items()))
