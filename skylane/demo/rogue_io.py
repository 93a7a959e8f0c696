"""Sockets of the demo: free ports, and the rogue (a plain script flying one SITL vehicle
straight across the link).

It is what a non-cooperative operator would run: pymavlink commands to its own autopilot
(GUIDED_CHANGE_SPEED and GUIDED_CHANGE_HEADING, every half simulated second) and nothing of
skylane's protocol: it never asks for admission and never reads a protocol. It does
broadcast where it is (a Remote-ID-like ``skylane.state/1`` on Zenoh, as every aircraft in
the network must), which is how the ground's monitor can call it a rogue; the executors
sense it through the SITL's ADS-B like any other traffic.
"""

from __future__ import annotations

import signal
import socket
import threading
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ground.zenoh_io import open_session
from protocols.wire import topics
from protocols.wire.state import VehicleState
from skylane.demo.clock import SharedClock
from skylane.demo.plan import Plan

GUIDED = 15
CMD_SPEED, CMD_HEADING = 43000, 43002


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` right now (for the ground's Zenoh listener)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def rogue_main(run_dir: Path) -> None:
    plan = Plan.read(run_dir / "plan.json")
    rogue = plan.rogue
    assert rogue is not None
    clock = SharedClock(run_dir / "clock.bin", plan.epoch_unix_s, plan.speedup)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    autopilot = ("127.0.0.1", plan.mavlink_base_port + rogue.index)  # the SITL listens there
    sock.settimeout(0.005)
    mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
    mav.robust_parsing = True
    session = open_session(connect=[plan.zenoh_endpoint])
    pub = session.declare_publisher(topics.state_key(plan.network, rogue.vehicle))
    (run_dir / "ready.rogue").write_text(str(time.time()))
    peer = autopilot
    next_hb = 0.0
    sysid = rogue.index + 1
    armed, mode, pos = False, -1, None
    asked_streams = False
    next_cmd = next_pub = 0.0
    seq = 0
    exited = False
    from skylane.demo.processes import beat_slot

    slot = beat_slot("rogue", plan)
    try:
        while not stop.is_set():
            clock.beat(slot)
            if time.monotonic() >= next_hb:  # a GCS heartbeat: the SITL answers who writes
                next_hb = time.monotonic() + 0.5
                sock.sendto(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav), autopilot)
            try:
                data, _ = sock.recvfrom(65536)
                for msg in mav.parse_buffer(data) or []:
                    kind = msg.get_type()
                    if kind == "HEARTBEAT" and msg.get_srcSystem() == sysid:
                        armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                        mode = msg.custom_mode
                    elif kind == "GLOBAL_POSITION_INT":
                        pos = msg
            except TimeoutError:
                pass
            if not asked_streams:
                for msg_id, hz in ((33, 10.0), (0, 1.0)):
                    out = mav.command_long_encode(sysid, 1, 511, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0)
                    sock.sendto(out.pack(mav), peer)
                asked_streams = True
            now = clock.sim_s()
            if armed and mode == GUIDED and now >= next_cmd:
                next_cmd = now + 0.5
                for cmd, p1, p2, p3 in (
                    (CMD_SPEED, 0, rogue.speed_mps, 0),
                    (CMD_HEADING, 1, rogue.course_deg, 5.0),
                ):
                    out = mav.command_long_encode(sysid, 1, cmd, 0, p1, p2, p3, 0, 0, 0, 0)
                    sock.sendto(out.pack(mav), peer)
            # parked after its crossing: say so once, so that the monitor does not call it stale
            final = not armed and seq > 0 and not exited
            if (armed or final) and pos is not None and now >= next_pub:
                next_pub = now + 0.1
                exited = final
                state = VehicleState(
                    vehicle=rogue.vehicle,
                    network=plan.network,
                    link="",
                    state="EXITED" if final else "WAITING",
                    mode="GUIDED" if mode == GUIDED else f"MODE({mode})",
                    t_unix_s=clock.now_unix_s(),
                    lat_deg=pos.lat / 1e7,
                    lon_deg=pos.lon / 1e7,
                    alt_m=pos.alt / 1e3,
                    vel_ned_mps=(pos.vx / 100.0, pos.vy / 100.0, pos.vz / 100.0),
                    q_link_m=None,
                    p_link_mps=None,
                    seq=seq,
                )
                seq += 1
                pub.put(state.encode())
    finally:
        pub.undeclare()
        session.close()
        sock.close()
