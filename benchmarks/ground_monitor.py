"""Where one ground station stops being enough: the monitor's tick and ingest cost.

Vehicles are placed by the fast path (skylane.capacity.fastnet.NetworkSim.populate) on grid
networks (skylane.capacity.gridnet: 4 x 10 is the 64-link grid, 8 x 18 has 256 links),
turned into the wire's geodetic states, admitted (a grant each: the steady state of admitted
traffic, not an alert storm) and ingested by a ground.monitor.Monitor; then ``--ticks`` (15) ticks
are timed, each after a fresh state of every vehicle (as at 10 Hz), and the median is
printed (wall and CPU time of this process). The ground station ticks at 10 Hz
(ground.zenoh_io.GroundNode.run's default period 0.1 s), so *load* = tick / 0.1 s: above 1.0
one core cannot keep up. The baseline of the same run is the monitor as it was before issue
16 item 4 (tests/ground/reference_monitor.py: every vehicle in every link's frame), timed the
same way on the sizes of ``--baseline-sizes``. Also printed: the cost to decode and ingest
one state message.

Then the figures of issue 16's check: tick at 10 000 vehicles on the 64-link grid (goal
<= 50 ms), tick(10 000) / tick(1 000) (goal <= 12) and tick on 256 links / tick on 64 links
at the same fleet (goal <= 1.5), all from this run. The process pins itself to one core and
numpy/numba to one thread. Run: ``.venv/bin/python benchmarks/ground_monitor.py``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core: set before numpy is imported

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "ground"))  # the reference monitor (the baseline)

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


@dataclasses.dataclass(frozen=True)
class Timing:
    links: int
    vehicles: int
    wall_s: float
    cpu_s: float
    ingest_us: float


def time_ticks(make: Any, net: Any, n: int, ticks: int, seed: int = 0) -> Timing:
    """Median tick of ``make(links)`` with ``n`` vehicles on ``net`` over ``ticks`` ticks."""
    sim = NetworkSim(net, dt_s=0.1, seed=seed, entries=False)
    sim.populate(n)
    now = time.time()
    first = states(sim, now)
    msgs = [s.encode() for s in first]
    mon = make(net.links)
    c0 = time.perf_counter()
    for m in msgs:
        mon.ingest(decode(m), now)
    ingest_us = (time.perf_counter() - c0) / len(msgs) * 1e6
    for s in first:
        mon.authorise(s.vehicle, s.link, now)
    mon.tick(now)  # the first tick starts every vehicle's motion track
    walls, cpus = [], []
    for k in range(1, ticks + 1):
        later = now + k * TICK_PERIOD_S
        for s in first:  # a fresh sample of every vehicle, as at 10 Hz
            mon.ingest(dataclasses.replace(s, seq=k, t_unix_s=later), later)
        w0, c0 = time.perf_counter(), time.process_time()
        mon.tick(later)
        cpus.append(time.process_time() - c0)
        walls.append(time.perf_counter() - w0)
    return Timing(
        len(net.links), len(first), statistics.median(walls), statistics.median(cpus), ingest_us
    )


def _grid(spec: str) -> tuple[int, int]:
    rows, cols = (int(x) for x in spec.split("x"))
    return rows, cols


def _pin_one_core() -> str:
    if hasattr(os, "sched_setaffinity"):
        core = max(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
        return f"pinned to core {core}"
    return "not pinned (no sched_setaffinity)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="*", default=[1000, 3000, 10000])
    ap.add_argument("--grids", type=str, nargs="*", default=["4x10", "8x18"],
                    help="ROWSxCOLS grids (gridnet); the first is the base")  # fmt: skip
    ap.add_argument("--ticks", type=int, default=15, help="timed ticks per case (median)")
    ap.add_argument("--baseline-sizes", type=int, nargs="*", default=[1000, 3000],
                    help="sizes the old monitor is timed at, on the first grid")  # fmt: skip
    args = ap.parse_args()
    from reference_monitor import ReferenceMonitor

    print(f"one core: {_pin_one_core()}, OMP/NUMBA threads {os.environ['OMP_NUM_THREADS']}")
    print(
        f"{'links':>6} {'vehicles':>9} {'tick ms wall':>13} {'cpu':>7} {'load @10Hz':>11} "
        f"{'old tick ms':>12} {'old / new':>10} {'ingest us/msg':>14}"
    )
    new: dict[tuple[int, int], Timing] = {}
    for g in args.grids:
        net = grid_network(*_grid(g))
        for n in args.sizes:
            t = new[(len(net.links), n)] = time_ticks(Monitor, net, n, args.ticks)
            old_txt = ratio_txt = "-"
            if g == args.grids[0] and n in args.baseline_sizes:
                old = time_ticks(ReferenceMonitor, net, n, 1)
                old_txt, ratio_txt = f"{old.cpu_s * 1e3:.1f}", f"{old.cpu_s / t.cpu_s:.1f}x"
            print(
                f"{t.links:>6} {t.vehicles:>9} {t.wall_s * 1e3:>13.1f} {t.cpu_s * 1e3:>7.1f} "
                f"{t.cpu_s / TICK_PERIOD_S:>10.2f}x {old_txt:>12} {ratio_txt:>10} "
                f"{t.ingest_us:>14.1f}",
                flush=True,
            )
    print("tick: median over the timed ticks; load = CPU tick / 0.1 s tick period; old = the")
    print("monitor before issue 16 item 4 (CPU, one tick); ingest = decode + ingest per message")
    base_links = len(grid_network(*_grid(args.grids[0])).links)
    sizes = sorted(args.sizes)
    big, small = sizes[-1], sizes[0]
    if (base_links, big) in new:
        t = new[(base_links, big)]
        print(f"check: tick at {big} vehicles on {base_links} links: {t.cpu_s * 1e3:.1f} ms cpu, "
              f"{t.wall_s * 1e3:.1f} ms wall (goal <= 50 ms)")  # fmt: skip
    if small != big:
        a, b = new[(base_links, big)], new[(base_links, small)]
        print(f"check: tick({big}) / tick({small}) on {base_links} links: "
              f"{a.cpu_s / b.cpu_s:.2f} cpu, {a.wall_s / b.wall_s:.2f} wall (goal <= 12; "
              f"vehicles x{big / small:g})")  # fmt: skip
    for g in args.grids[1:]:
        links = len(grid_network(*_grid(g)).links)
        for n in sizes:
            a, b = new[(links, n)], new[(base_links, n)]
            print(f"check: tick on {links} links / on {base_links} links at {n} vehicles: "
                  f"{a.cpu_s / b.cpu_s:.2f} cpu, {a.wall_s / b.wall_s:.2f} wall "
                  "(goal <= 1.5)")  # fmt: skip


if __name__ == "__main__":
    main()
