"""Real-time factor of the MAVLink SITL: N fixed-wing vehicles, all streams at default rates.

Run from the repository root: ``.venv/bin/python benchmarks/sitl.py [--seconds S]``.

Three measurements for N = 1, 10, 50, 200 ArduPlane vehicles spawned flying in GUIDED (so
each one also runs its loiter guidance at 10 Hz), streams at the firmware defaults:

- lockstep, no sockets: ``Sitl.advance`` with every frame packed (the encoding is part of
  the cost), without and with sensing (ADS-B and OBSTACLE_DISTANCE_3D at their defaults);
- UDP: the real-time server with a speed-up it cannot reach (so it runs flat out), pinned to
  one core, every vehicle sending to its own port, drained by a receiver process on the
  other core;
- the encoder against pymavlink's own ``pack`` for the same telemetry (a ratio measured in
  the same run), and the physics alone (benchmarks/sitl_lockstep.py) for reference.

Prints vehicles x RTF; the goal is 200 vehicles at >= 10x real time in lockstep.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import os
import socket
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.sitl_lockstep import lockstep_rtf
from protocols.wire.mavlink_ids import Msg
from sitl.config import ADSB_OFF, OBSTACLES_OFF, SitlConfig, VehicleSpec
from sitl.core import Sitl
from sitl.firmware.flavours import FLAVOURS
from sitl.mavlink_io import MSG_CLASSES, PACKERS, Geodesy, frame_bytes
from sitl.sensors import ADSB_DEFAULT, OBSTACLE_DEFAULT
from sitl.serve_io import BackgroundSitl
from sitl.udp_io import free_udp_port_base

HOME = Geodesy(40.4144, -86.9290, 180.0)
SIZES = (1, 10, 50, 200)


def config(n: int, sensing: bool, flavour: str = "arduplane") -> SitlConfig:
    side = max(1, math.ceil(math.sqrt(n)))
    specs = []
    for i in range(n):
        pos = (80.0 * (i % side), 80.0 * (i // side), 100.0)
        specs.append(
            VehicleSpec(
                flavour=FLAVOURS[flavour],
                sysid=i + 1,
                pos_enu_m=pos,
                vel_enu_mps=(0.0, 22.0, 0.0),
                heading_deg=0.0,
                on_ground=False,
                adsb=ADSB_DEFAULT if sensing else ADSB_OFF,
                obstacles=OBSTACLE_DEFAULT if sensing else OBSTACLES_OFF,
            )
        )
    return SitlConfig(HOME, tuple(specs), start_unix_s=1.7e9)


def lockstep(
    n: int, seconds: float, sensing: bool, flavour: str = "arduplane"
) -> tuple[float, float]:
    """(RTF, frames per simulated second) of a lockstep run without sockets."""
    sitl = Sitl(config(n, sensing, flavour))
    sitl.advance(2.0)  # boot and settle
    frames0 = sitl.frames_out
    t0 = time.perf_counter()
    sitl.advance(seconds)
    wall = time.perf_counter() - t0
    return seconds / wall, (sitl.frames_out - frames0) / seconds


def _drain(base: int, n: int, stop: mp.Event, counts: mp.Array) -> None:  # type: ignore[type-arg]
    """Receiver process: bind the n ports and count datagrams and bytes until told to stop."""
    import selectors

    if hasattr(os, "sched_setaffinity") and len(os.sched_getaffinity(0)) > 1:
        os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})
    sel = selectors.DefaultSelector()
    socks = []
    for k in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        s.bind(("127.0.0.1", base + k))
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ)
        socks.append(s)
    counts[2] = 1  # ready
    datagrams = size = 0
    while not stop.is_set():
        for key, _ in sel.select(timeout=0.1):
            while True:
                try:
                    data = key.fileobj.recv(65536)  # type: ignore[union-attr]
                except BlockingIOError:
                    break
                datagrams += 1
                size += len(data)
    counts[0], counts[1] = datagrams, size
    for s in socks:
        s.close()


def over_udp(n: int, seconds: float) -> tuple[float, float, int]:
    """(RTF, datagrams received per simulated second, bytes) of the UDP server flat out."""
    base = free_udp_port_base(n)
    stop, counts = mp.Event(), mp.Array("d", 3)
    rx = mp.Process(target=_drain, args=(base, n, stop, counts), daemon=True)
    rx.start()
    while counts[2] == 0:
        time.sleep(0.01)
    affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    if affinity is not None and len(affinity) > 1:
        os.sched_setaffinity(0, {min(affinity)})
    try:
        server = BackgroundSitl(config(n, False), f"udpout://127.0.0.1:{base}", speedup=1000.0)
        with server:
            deadline = time.monotonic() + seconds
            while time.monotonic() < deadline:
                time.sleep(0.05)
        stats = server.stats
        assert stats is not None
    finally:
        if affinity is not None:
            os.sched_setaffinity(0, affinity)
        stop.set()
        rx.join(timeout=10)
    return stats.realtime_factor, counts[0] / max(stats.sim_s, 1e-9), int(counts[1])


def encoder_speedup(messages: int = 20_000) -> tuple[float, float]:
    """(our us/frame, pymavlink us/frame) packing GLOBAL_POSITION_INT, ATTITUDE, VFR_HUD."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    samples = [
        (
            Msg.GLOBAL_POSITION_INT,
            (1000, 404144000, -869290000, 280000, 100000, 10, 2200, -5, 9000),
        ),
        (Msg.ATTITUDE, (1000, 0.1, 0.02, 1.5, 0.0, 0.0, 0.05)),
        (Msg.VFR_HUD, (22.0, 21.5, 90, 45, 280.0, 0.1)),
    ]
    t0 = time.perf_counter()
    for k in range(messages):
        msg, values = samples[k % 3]
        frame_bytes(PACKERS[msg], PACKERS[msg].payload(values), 1, 1, k & 0xFF)
    ours = (time.perf_counter() - t0) / messages * 1e6
    m = mav.MAVLink(None, 1, 1)
    t0 = time.perf_counter()
    for k in range(messages):
        msg, values = samples[k % 3]
        MSG_CLASSES[msg](*values).pack(m)
    theirs = (time.perf_counter() - t0) / messages * 1e6
    return ours, theirs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated s per lockstep run")
    parser.add_argument("--udp-seconds", type=float, default=4.0, help="wall s per UDP run")
    parser.add_argument("--skip-udp", action="store_true")
    args = parser.parse_args()
    ours, theirs = encoder_speedup()
    print(
        f"encode: {ours:.2f} us/frame here vs {theirs:.2f} us/frame pymavlink pack "
        f"({theirs / ours:.1f}x)"
    )
    print("ArduPlane fixed-wings flying in GUIDED, default streams (~1 Hz per group), one core")
    print(
        f"{'N':>4} {'physics RTF':>11} {'lockstep RTF':>12} {'N x RTF':>8} {'frames/s':>9} "
        f"{'+sensing RTF':>12} {'frames/s':>9} {'UDP RTF':>8} {'N x RTF':>8} {'rx dgram/s':>10}"
    )
    for n in SIZES:
        phys = lockstep_rtf(n, min(args.seconds, 10.0), sensing=False)
        rtf, fps = lockstep(n, args.seconds, sensing=False)
        rtf_s, fps_s = lockstep(n, args.seconds / 2, sensing=True)
        if args.skip_udp:
            udp, dps = math.nan, math.nan
        else:
            udp, dps, _ = over_udp(n, args.udp_seconds)
        print(
            f"{n:>4} {phys:>11.1f} {rtf:>12.1f} {n * rtf:>8.0f} {fps:>9.0f} {rtf_s:>12.1f} "
            f"{fps_s:>9.0f} {udp:>8.1f} {n * udp:>8.0f} {dps:>10.0f}"
        )
    rtf_px4, fps_px4 = lockstep(10, args.seconds / 4, sensing=False, flavour="px4-fixedwing")
    print(
        f"PX4 fixed-wing (onboard-link rates, ~160 frames/s each): N=10 lockstep RTF "
        f"{rtf_px4:.1f}, {fps_px4:.0f} frames/s"
    )


if __name__ == "__main__":
    threading.current_thread().name = "bench"
    main()
