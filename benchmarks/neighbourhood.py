"""What one executor receives with neighbourhood keys: its share of the network's states.

Vehicles are placed by the fast path (skylane.capacity.fastnet.NetworkSim.populate) on the
64-link grid (skylane.capacity.gridnet.grid_network(4, 10); ``--grid``), ``--vehicles``
(10 000) of them. Each state is keyed by the cell it is in (protocols.wire.cells); each
executor subscribes to the cells within R = r* + 30 m of it (what onboard.zenoh_io.ZenohIO
declares), and up to R + 20 m once it moves (the hysteresis keeps cells until then). For
every vehicle, the share of the network's states its subscription receives (its own state
included: a Zenoh session gets its own puts on a key it subscribes) is printed as p50, p99
and max, for:

- the cell subscription, fresh (cells within R) and at its largest (within R + 20 m);
- a per-link subscription: its link and the links touching it at junctions (next and
  previous links), the scheme the issue names first;
- all-to-all (``vehicle/*/state``, today's executor): 100 %.

Then the ratios to all-to-all and to per-link, the subscriptions per executor (cells within
R, within R + 20 m), and the declarations and undeclarations per second of one executor
flying 2 km at 10 m/s (10 Hz own-state publications, as onboard.zenoh_io.ZenohIO.follow) at
several headings. The issue's goal: the cell share <= 1 % at 10 000 vehicles on the 64-link
grid. Last (unless ``--no-zenoh``), benchmarks/neighbourhood_put_io.py: does the legacy-key
put that publishers add for one release cost a publisher anything when no one subscribes it?

Run: ``.venv/bin/python benchmarks/neighbourhood.py``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from protocols.document.frames import link_to_geodetic  # noqa: E402
from protocols.document.link import Network  # noqa: E402
from protocols.wire import cells  # noqa: E402
from skylane.capacity.fastnet import NetworkSim  # noqa: E402
from skylane.capacity.gridnet import grid_network  # noqa: E402


def positions(net: Network, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(lat, lon, link id) of ``n`` vehicles placed by the fast path."""
    sim = NetworkSim(net, dt_s=0.1, seed=seed, entries=False)
    sim.populate(n)
    lat, lon, link = [], [], []
    for lk in sim.links:
        q, _, ids = sim.states_in_link(lk.link_id)
        if not ids.size:
            continue
        la, lo, _ = link_to_geodetic(q, lk)
        lat.append(la)
        lon.append(lo)
        link += [lk.link_id] * len(ids)
    return np.concatenate(lat), np.concatenate(lon), link


def pct(values: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    a = np.asarray(values, dtype=float)
    return float(np.percentile(a, 50)), float(np.percentile(a, 99)), float(a.max())


def cell_shares(lat: np.ndarray, lon: np.ndarray, radius_m: float) -> tuple[list[float], list[int]]:
    """Each vehicle's share of all states on the cells within ``radius_m``, and their count."""
    per_cell = Counter(cells.cell_of(a, b) for a, b in zip(lat.tolist(), lon.tolist(), strict=True))
    n = len(lat)
    shares, counts = [], []
    for a, b in zip(lat.tolist(), lon.tolist(), strict=True):
        subscribed = cells.cells_within(a, b, radius_m)
        shares.append(sum(per_cell.get(c, 0) for c in subscribed) / n)
        counts.append(len(subscribed))
    return shares, counts


def link_shares(net: Network, link: list[str]) -> list[float]:
    """Each vehicle's share with a subscription to its link and the links touching it."""
    per_link = Counter(link)
    touching = {lid: {lid, *lk.next_links} for lid, lk in net.links.items()}
    for up, down in net.junctions:
        touching[down].add(up)
    n = len(link)
    return [sum(per_link[t] for t in touching[lid]) / n for lid in link]


def declarations(
    lat0: float, lon0: float, radius_m: float, heading_deg: float
) -> tuple[float, float]:
    """(declared, undeclared) per second of one executor flying 2 km at 10 m/s, 10 Hz."""
    import pymap3d

    held: frozenset[cells.Cell] = frozenset()
    declared = undeclared = 0
    steps = 2000  # 200 s at 10 m/s
    t = np.arange(steps) * 0.1
    east = 10.0 * t * math.sin(math.radians(heading_deg))
    north = 10.0 * t * math.cos(math.radians(heading_deg))
    lat, lon, _ = pymap3d.enu2geodetic(east, north, 0.0, lat0, lon0, 200.0)
    for k, (a, b) in enumerate(
        zip(np.asarray(lat).tolist(), np.asarray(lon).tolist(), strict=True)
    ):
        add, drop = cells.resubscribe(held, a, b, radius_m)
        held = (held | add) - drop
        if k > 0:  # the first step's declarations are the start, not the motion
            declared += len(add)
            undeclared += len(drop)
    seconds = (steps - 1) * 0.1
    return declared / seconds, undeclared / seconds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=10_000)
    ap.add_argument("--grid", default="4x10", help="ROWSxCOLS of gridnet (4x10: 64 links)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-zenoh", action="store_true", help="skip the legacy-put measurement")
    ap.add_argument("--puts", type=int, default=20_000, help="puts per case of the Zenoh run")
    args = ap.parse_args()
    rows, cols = (int(x) for x in args.grid.split("x"))
    net = grid_network(rows, cols)
    r_star_m = max(lk.r_star_m for lk in net.links.values())
    radius_m = cells.neighbourhood_radius_m([r_star_m])
    t0 = time.perf_counter()
    lat, lon, link = positions(net, args.vehicles, args.seed)
    n = len(lat)
    print(f"grid {args.grid}: {len(net.links)} links, {n} vehicles (fastnet populate, seed "
          f"{args.seed}); r* {r_star_m:.2f} m, R = r* + {cells.NEIGHBOURHOOD_MARGIN_M:g} m = "
          f"{radius_m:.1f} m, hysteresis {cells.HYSTERESIS_M:g} m; cell {cells.CELL_DEG * 3600:.3f}"
          f" arcsec")  # fmt: skip
    fresh, fresh_counts = cell_shares(lat, lon, radius_m)
    widest, widest_counts = cell_shares(lat, lon, radius_m + cells.HYSTERESIS_M)
    per_link = link_shares(net, link)
    print(f"\nshare of the network's states one executor receives ({n} vehicles)")
    print(f"{'subscription':<34} {'p50 %':>8} {'p99 %':>8} {'max %':>8} {'max/all':>9}")
    rows_out = [
        ("cells within R (fresh)", fresh),
        ("cells within R + 20 m (largest)", widest),
        ("its link + touching links", per_link),
        ("all-to-all (vehicle/*/state)", [1.0] * n),
    ]
    for name, shares in rows_out:
        p50, p99, mx = pct(shares)
        print(f"{name:<34} {100 * p50:8.3f} {100 * p99:8.3f} {100 * mx:8.3f} {mx:9.4f}")
    p50c, p99c, maxc = pct(widest)
    p50l, p99l, maxl = pct(per_link)
    print(f"\nratios: cells (largest) / all-to-all: p50 {p50c:.4f}, p99 {p99c:.4f}, max {maxc:.4f}")
    print(f"        cells (largest) / per-link:   p50 {p50c / p50l:.4f}, p99 {p99c / p99l:.4f}, "
          f"max {maxc / maxl:.4f}")  # fmt: skip
    goal = "met" if maxc <= 0.01 else "NOT met"
    print(f"goal share <= 1 %: {goal} (max {100 * maxc:.3f} % with every held cell, "
          f"{100 * pct(fresh)[2]:.3f} % fresh)")  # fmt: skip
    print(f"states/s one executor receives at 10 Hz: p50 {p50c * n * 10:.0f}, max "
          f"{maxc * n * 10:.0f} (all-to-all: {n * 10})")  # fmt: skip
    print("\nsubscriptions (cell subscribers) per executor: within R p50 {:.0f} max {:.0f}; "
          "within R + 20 m p50 {:.0f} max {:.0f}".format(*pct(fresh_counts)[::2],
                                                          *pct(widest_counts)[::2]))  # fmt: skip
    lat0, lon0 = float(np.median(lat)), float(np.median(lon))
    print("declarations per second of one executor at 10 m/s (10 Hz publications, 200 s):")
    for heading in (0.0, 8.53, 45.0, 90.0):
        dec, undec = declarations(lat0, lon0, radius_m, heading)
        print(f"  heading {heading:5.2f} deg: {dec:.3f} declared/s, {undec:.3f} undeclared/s")
    print(f"(pure part: {time.perf_counter() - t0:.1f} s)")
    if not args.no_zenoh:
        from neighbourhood_put_io import measure

        measure(args.puts)


if __name__ == "__main__":
    main()
