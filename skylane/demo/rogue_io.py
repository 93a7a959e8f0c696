"""The demo's rogue: a plain script flying one SITL vehicle straight across the link.

It is what a non-cooperative operator would run: pymavlink commands to its own autopilot
(GUIDED_CHANGE_SPEED and GUIDED_CHANGE_HEADING, every half simulated second) and nothing of
skylane's protocol: it never asks for admission and never reads a protocol. It does
broadcast where it is (a Remote-ID-like ``skylane.state/1`` on Zenoh, as every aircraft in
the network must, on the key of the cell it is in and, for one release, on the legacy
``vehicle/<id>/state`` key: docs/wire.md), which is how the ground's monitor can call it a
rogue; the executors sense it through the SITL's ADS-B and, near it, those states.
"""

from __future__ import annotations

import contextlib
import signal
import socket
import threading
import time
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ground.zenoh_io import open_session
from protocols.wire import topics
from protocols.wire.cells import state_key_at
from protocols.wire.state import VehicleState
from protocols.wire.zenoh_config import ZenohSettings
from skylane.demo.clock import SharedClock
from skylane.demo.plan import Plan

GUIDED = mavlink.PLANE_MODE_GUIDED  # ArduPlane's custom mode number
#: the streams it asks its autopilot for: (message id, rate Hz)
STREAMS = (
    (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10.0),
    (mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1.0),
)
COMMAND_PERIOD_S = 0.5  # simulated s between its speed and heading commands
STATE_PERIOD_S = 0.1  # simulated s between its Remote-ID-like states


class _Autopilot:
    """The rogue's side of its autopilot's UDP port: what it sends, and what it last heard."""

    def __init__(self, sysid: int, port: int) -> None:
        self.sysid = sysid
        self.address = ("127.0.0.1", port)  # the SITL listens there
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(0.005)
        self.mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
        self.mav.robust_parsing = True
        self.armed, self.mode = False, -1
        self.pos: Any = None  # the last GLOBAL_POSITION_INT

    def send(self, msg: Any) -> None:
        self.sock.sendto(msg.pack(self.mav), self.address)

    def heartbeat(self) -> None:
        """A GCS heartbeat: the SITL answers whoever writes to it."""
        self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                            0, 0, 0))  # fmt: skip

    def receive(self) -> None:
        """Take in one datagram (waits at most the socket timeout)."""
        try:
            data, _ = self.sock.recvfrom(65536)
        except TimeoutError:
            return
        for msg in self.mav.parse_buffer(data) or []:
            kind = msg.get_type()
            if kind == "HEARTBEAT" and msg.get_srcSystem() == self.sysid:
                self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                self.mode = msg.custom_mode
            elif kind == "GLOBAL_POSITION_INT":
                self.pos = msg

    def command(self, cmd: int, *params: float) -> None:
        """COMMAND_LONG ``cmd`` with its first parameters (the rest 0)."""
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self.send(self.mav.command_long_encode(self.sysid, 1, cmd, 0, *p))

    def close(self) -> None:
        self.sock.close()


def _state(plan: Plan, ap: _Autopilot, t_unix_s: float, seq: int, final: bool) -> VehicleState:
    """Where it is, as every aircraft of the network broadcasts it (no link: never admitted)."""
    rogue, pos = plan.rogue, ap.pos
    assert rogue is not None and pos is not None
    return VehicleState(
        vehicle=rogue.vehicle,
        network=plan.network,
        link="",
        state="EXITED" if final else "WAITING",
        mode="GUIDED" if ap.mode == GUIDED else f"MODE({ap.mode})",
        t_unix_s=t_unix_s,
        lat_deg=pos.lat / 1e7,
        lon_deg=pos.lon / 1e7,
        alt_m=pos.alt / 1e3,
        vel_ned_mps=(pos.vx / 100.0, pos.vy / 100.0, pos.vz / 100.0),
        q_link_m=None,
        p_link_mps=None,
        seq=seq,
    )


def rogue_main(run_dir: Path) -> None:
    """The ``rogue`` process: fly the plan's rogue until SIGTERM or SIGINT."""
    plan = Plan.read(run_dir / "plan.json")
    rogue = plan.rogue
    assert rogue is not None
    clock = SharedClock(run_dir / "clock.bin", plan.epoch_unix_s, plan.speedup)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    ap = _Autopilot(rogue.index + 1, plan.mavlink_base_port + rogue.index)
    settings = ZenohSettings(connect=(plan.zenoh_endpoint,))
    with contextlib.closing(ap), open_session(settings) as session:
        pub = session.declare_publisher(topics.state_key(plan.network, rogue.vehicle))
        (run_dir / "ready.rogue").write_text(str(time.time()))
        slot = plan.beat_slot("rogue")
        next_hb = next_cmd = next_pub = 0.0
        seq, exited, asked_streams = 0, False, False
        try:
            while not stop.is_set():
                clock.beat(slot)
                if time.monotonic() >= next_hb:
                    next_hb = time.monotonic() + 0.5
                    ap.heartbeat()
                ap.receive()
                if not asked_streams:
                    for msg_id, hz in STREAMS:
                        ap.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
                    asked_streams = True
                now = clock.sim_s()
                if ap.armed and ap.mode == GUIDED and now >= next_cmd:
                    next_cmd = now + COMMAND_PERIOD_S
                    ap.command(mavlink.MAV_CMD_GUIDED_CHANGE_SPEED, 0, rogue.speed_mps, 0)
                    ap.command(mavlink.MAV_CMD_GUIDED_CHANGE_HEADING, 1, rogue.course_deg, 5.0)
                # parked after its crossing: say so once, so that the monitor does not call
                # it stale
                final = not ap.armed and seq > 0 and not exited
                if (ap.armed or final) and ap.pos is not None and now >= next_pub:
                    next_pub, exited = now + STATE_PERIOD_S, final
                    state = _state(plan, ap, clock.now_unix_s(), seq, final)
                    payload = state.encode()
                    key = state_key_at(plan.network, rogue.vehicle, state.lat_deg, state.lon_deg)
                    session.put(key, payload)  # where it is (the cell changes as it flies)
                    pub.put(payload)  # the legacy key, for one release
                    seq += 1
        finally:
            pub.undeclare()
