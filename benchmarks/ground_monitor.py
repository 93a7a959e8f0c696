"""Where one ground station stops being enough: the monitor's tick and ingest cost.

Vehicles are placed by the fast path (skylane.capacity.fastnet.NetworkSim.populate) on a network
(the
64-link generated grid, or a sub-grid), converted to the wire's geodetic states, ingested by
a ground.monitor.Monitor, and its ``tick`` is timed. The ground station ticks at 10 Hz
(ground.zenoh_io.GroundNode.run's default period 0.1 s), so the printed *load* is tick time
/ 0.1 s: above 1.0 one core cannot keep up. Also printed: the cost to decode and ingest one
state message, as the message rate one core sustains. Run:
``.venv/bin/python benchmarks/ground_monitor.py``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ground.monitor import Monitor  # noqa: E402
from protocols.document.frames import link_to_geodetic, link_to_ned_vectors  # noqa: E402
from protocols.wire.state import VehicleState, decode  # noqa: E402
from skylane.capacity.fastnet import NetworkSim  # noqa: E402
from skylane.capacity.gridnet import grid_network  # noqa: E402

TICK_PERIOD_S = 0.1


def states(sim: NetworkSim, t_unix_s: float) -> list[VehicleState]:
    out = []
    for lk in sim.links:
        q, p, ids = sim.states_in_link(lk.link_id)
        if not ids.size:
            continue
        lat, lon, alt = link_to_geodetic(q, lk)
        vel = link_to_ned_vectors(p, lk)
        for k, vid in enumerate(ids.tolist()):
            out.append(
                VehicleState(
                    vehicle=f"v{vid}",
                    network=sim.network.name,
                    link=lk.link_id,
                    state="FOLLOWING",
                    mode="GUIDED",
                    t_unix_s=t_unix_s,
                    lat_deg=float(lat[k]),
                    lon_deg=float(lon[k]),
                    alt_m=float(alt[k]),
                    vel_ned_mps=tuple(float(x) for x in vel[k]),  # type: ignore[arg-type]
                    q_link_m=tuple(float(x) for x in q[k]),  # type: ignore[arg-type]
                    p_link_mps=tuple(float(x) for x in p[k]),  # type: ignore[arg-type]
                    seq=0,
                )
            )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="*", default=[100, 1000, 3000])
    ap.add_argument("--grids", type=str, nargs="*", default=["2x3", "4x10"])
    args = ap.parse_args()
    print(f"{'links':>6} {'vehicles':>9} {'tick ms':>9} {'load @10Hz':>11} {'ingest us/msg':>14}")
    for g in args.grids:
        rows, cols = (int(x) for x in g.split("x"))
        net = grid_network(rows, cols)
        for n in args.sizes:
            sim = NetworkSim(net, dt_s=0.1, seed=0, entries=False)
            sim.populate(n)
            now = time.time()
            msgs = [s.encode() for s in states(sim, now)]
            mon = Monitor(net.links)
            c0 = time.perf_counter()
            for m in msgs:
                mon.ingest(decode(m), now)
            ingest_us = (time.perf_counter() - c0) / len(msgs) * 1e6
            mon.tick(now)  # the first tick starts every vehicle's motion track
            later = now + TICK_PERIOD_S
            for m in msgs:  # a fresh sample of every vehicle, as at 10 Hz
                st = decode(m)
                mon.ingest(dataclasses.replace(st, seq=1, t_unix_s=later), later)
            c0 = time.perf_counter()
            mon.tick(later)
            tick = time.perf_counter() - c0
            print(
                f"{len(net.links):>6} {len(msgs):>9} {tick * 1e3:>9.1f} "
                f"{tick / TICK_PERIOD_S:>10.2f}x {ingest_us:>14.1f}"
            )
    print("load = monitor tick time / 0.1 s tick period (one core); ingest = decode + ingest")


if __name__ == "__main__":
    main()
