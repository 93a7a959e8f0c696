"""Vehicle-state message rates over Zenoh on loopback, with several publisher processes.

Starts ``--processes`` publisher processes, each publishing ``--vehicles`` vehicle states at
``--rate-hz`` (protocols.wire.state encoding, key ``skylane/<net>/vehicle/<id>/state``), and one
subscriber (this process) that decodes every message with protocols.wire.state.decode. Optionally
(``--router``) everything goes through a Zenoh router process instead of peer-to-peer (the
deployment of docs/scaling.md: one router per region). All on tcp/127.0.0.1, multicast
scouting off, explicit endpoints.

Printed: offered and delivered msgs/s, loss, latency percentiles (send stamp in the payload's
t_unix_s to the subscriber's receive time; same clock), and the subscriber's CPU per message
(the ground station's ingest cost). Ratios against the offered rate, never bare times.
Run: ``.venv/bin/python benchmarks/zenoh_rates_io.py --processes 4 --vehicles 250``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from loopback import free_port  # noqa: E402

from protocols.wire.state import VehicleState, decode  # noqa: E402
from protocols.wire.zenoh_config import ZenohSettings, build_config  # noqa: E402

NET = "bench"


def config(mode: str, listen: list[str], connect: list[str]) -> zenoh.Config:
    """A ``mode`` session on exactly these endpoints (skylane's rules: no multicast)."""
    settings = ZenohSettings(connect=tuple(connect), listen=tuple(listen))
    return build_config(settings, zenoh, default_mode=mode)


def publisher(
    endpoint: str,
    index: int,
    vehicles: int,
    rate_hz: float,
    start: float,
    seconds: float,
    window: tuple[float, float],
) -> None:
    """Publish ``vehicles`` states at ``rate_hz`` each from ``start`` for ``seconds``, spread
    over the tick; print how many were sent inside ``window`` (unix s)."""
    with zenoh.open(config("peer", [], [endpoint])) as session:
        ids = [f"p{index}v{k}" for k in range(vehicles)]
        pubs = [session.declare_publisher(f"skylane/{NET}/vehicle/{v}/state") for v in ids]
        period = 1.0 / rate_hz
        seq = 0
        sent = 0
        while True:
            tick = start + seq * period
            if tick - start > seconds:
                break
            for k, (vid, pub) in enumerate(zip(ids, pubs, strict=True)):
                due = tick + period * k / vehicles
                delay = due - time.time()
                if delay > 0:
                    time.sleep(delay)
                state = VehicleState(
                    vehicle=vid,
                    network=NET,
                    link="L1",
                    state="FOLLOWING",
                    mode="GUIDED",
                    t_unix_s=time.time(),
                    lat_deg=40.4237,
                    lon_deg=-86.9212,
                    alt_m=200.0,
                    vel_ned_mps=(0.0, 10.0, 0.0),
                    q_link_m=(100.0, 1.0, 2.0),
                    p_link_mps=(10.0, 0.0, 0.0),
                    seq=seq,
                )
                pub.put(state.encode())
                sent += window[0] <= state.t_unix_s <= window[1]
            seq += 1
        time.sleep(0.5)
    print(json.dumps({"sent_in_window": sent}), flush=True)


def router(endpoint: str, seconds: float) -> None:
    with zenoh.open(config("router", [endpoint], [])):
        time.sleep(seconds)  # a router serves until its time is up


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--processes", type=int, default=4)
    ap.add_argument("--vehicles", type=int, default=250, help="vehicles per process")
    ap.add_argument("--rate-hz", type=float, default=10.0)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--router", action="store_true", help="route through a router process")
    ap.add_argument("--role", default="main", help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", default="", help=argparse.SUPPRESS)
    ap.add_argument("--index", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--start", type=float, default=0.0, help=argparse.SUPPRESS)
    ap.add_argument("--window", type=float, nargs=2, default=(0.0, 0.0), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role == "publisher":
        publisher(
            args.endpoint,
            args.index,
            args.vehicles,
            args.rate_hz,
            args.start,
            args.seconds,
            tuple(args.window),
        )
        return
    if args.role == "router":
        router(args.endpoint, args.seconds)
        return
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    children: list[subprocess.Popen[bytes]] = []
    me = [sys.executable, str(Path(__file__).resolve())]
    if args.router:
        children.append(
            subprocess.Popen(
                [
                    *me,
                    "--role",
                    "router",
                    "--endpoint",
                    endpoint,
                    "--seconds",
                    str(args.seconds + 8.0),
                ]
            )
        )
        time.sleep(1.0)  # the router must listen before peers connect
        session = zenoh.open(config("peer", [], [endpoint]))
    else:
        session = zenoh.open(config("peer", [endpoint], []))
    lat: list[float] = []
    seen: dict[str, int] = {}
    lock = threading.Lock()
    window = [float("inf"), float("-inf")]
    cpu_in_cb = [0.0]

    def on_state(sample: zenoh.Sample) -> None:
        c0 = time.thread_time()
        now = time.time()
        st = decode(sample.payload.to_bytes())
        with lock:
            if window[0] <= st.t_unix_s <= window[1]:
                lat.append(now - st.t_unix_s)
                seen[st.vehicle] = seen.get(st.vehicle, 0) + 1
            cpu_in_cb[0] += time.thread_time() - c0

    start = time.time() + 3.0  # publishers import and connect first
    window[0], window[1] = start + 1.0, start + args.seconds - 0.5
    sub = session.declare_subscriber(f"skylane/{NET}/vehicle/*/state", on_state)
    pubs = [
        subprocess.Popen(
            [
                *me,
                "--role",
                "publisher",
                "--endpoint",
                endpoint,
                "--index",
                str(k),
                "--vehicles",
                str(args.vehicles),
                "--rate-hz",
                str(args.rate_hz),
                "--start",
                repr(start),
                "--seconds",
                str(args.seconds),
                "--window",
                repr(window[0]),
                repr(window[1]),
            ],
            stdout=subprocess.PIPE,
        )
        for k in range(args.processes)
    ]
    sent = 0
    for ch in pubs:
        out, _ = ch.communicate(timeout=args.seconds + 60.0)
        sent += json.loads(out.decode().strip().splitlines()[-1])["sent_in_window"]
    time.sleep(0.5)
    sub.undeclare()
    session.close()
    for ch in children:
        ch.wait(timeout=30.0)
    span = window[1] - window[0]
    n_veh = args.processes * args.vehicles
    offered = n_veh * args.rate_hz
    delivered = sum(seen.values()) / span
    sent_rate = sent / span
    a = np.asarray(lat) * 1e3
    print(
        f"{args.processes} publisher processes x {args.vehicles} vehicles at "
        f"{args.rate_hz:g} Hz, {'via a router' if args.router else 'peer to peer'}, "
        f"tcp/127.0.0.1, window {span:.1f} s"
    )
    print(
        f"scheduled {offered:.0f} msgs/s, sent {sent_rate:.0f} ({sent_rate / offered:.3f} of "
        f"scheduled), delivered {delivered:.0f} ({delivered / max(sent_rate, 1e-9):.3f} of "
        f"sent), vehicles heard {len(seen)}/{n_veh}"
    )
    if a.size:
        p50, p90, p99 = np.percentile(a, [50, 90, 99])
        print(f"latency ms: p50 {p50:.2f}  p90 {p90:.2f}  p99 {p99:.2f}  max {a.max():.2f}")
        per_msg_us = cpu_in_cb[0] / max(len(lat), 1) * 1e6
        print(
            f"subscriber CPU per message (decode + bookkeeping): {per_msg_us:.1f} us "
            f"-> one core would ingest ~{1e6 / per_msg_us:.0f} msgs/s "
            f"({1e6 / per_msg_us / args.rate_hz:.0f} vehicles at {args.rate_hz:g} Hz)"
        )


if __name__ == "__main__":
    main()
