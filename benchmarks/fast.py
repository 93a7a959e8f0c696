"""Benchmark the fast path (skylane.capacity.fastnet.NetworkSim) on a generated grid network.

For 1 000 and 10 000 vehicles on the 64-link grid (skylane.capacity.gridnet, 84 junctions), on one
core, it measures the real-time factor (simulated seconds per wall second) of three ways to
evaluate every link's law, in the same run and on the same states:

- batched: one protocols.control.apf.acceleration call per protocol class (the default);
- per-link: one protocols.control.apf.acceleration call per link;
- all-pairs: protocols.control.apf.acceleration_all_pairs per link (the O(n^2) reference).

Each configuration starts from the same populated state, runs a short warm-up, then times
``--steps`` steps (entries, RK4, junction transitions, exits included). Printed: vehicles x
RTF, RTF relative to real time (RTF >= 1 means faster than real time) and relative to the
all-pairs evaluation. Run: ``.venv/bin/python benchmarks/fast.py`` (``--quick``: fewer steps).
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from skylane.capacity.fastnet import NetworkSim  # noqa: E402
from skylane.capacity.gridnet import grid_network  # noqa: E402

METHODS = ("batched", "per-link", "all-pairs")


def measure(sim: NetworkSim, steps: int) -> tuple[float, float]:
    """(wall RTF, CPU RTF) over ``steps`` steps."""
    w0, c0 = time.perf_counter(), time.thread_time()
    for _ in range(steps):
        sim.step()
    wall, cpu = time.perf_counter() - w0, time.thread_time() - c0
    simulated = steps * sim.dt_s
    return simulated / wall, simulated / max(cpu, 1e-9)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--dt-s", type=float, default=0.1)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    steps = 10 if args.quick else args.steps
    net = grid_network(4, 10)
    print(
        f"grid: {len(net.links)} links, {len(net.junctions)} junctions; dt = {args.dt_s} s, "
        f"{steps} timed steps per row, one core"
    )
    print(
        f"{'vehicles':>9} {'method':>10} {'RTF':>8} {'RTF(cpu)':>9} {'veh x RTF':>11} "
        f"{'vs all-pairs':>13} {'transits':>9}"
    )
    for n in (1000, 10000):
        base = NetworkSim(net, dt_s=args.dt_s, seed=0)
        base.populate(n)
        for _ in range(5):
            base.step()
        results = {}
        for method in METHODS:
            sim = copy.deepcopy(base)
            sim.method = method
            before = sim.counters().transitions
            rtf, rtf_cpu = measure(sim, steps)
            results[method] = (rtf, rtf_cpu, sim.counters().transitions - before, sim.n)
        ref = results["all-pairs"][0]
        for method in METHODS:
            rtf, rtf_cpu, transits, live = results[method]
            print(
                f"{n:>9} {method:>10} {rtf:>7.2f}x {rtf_cpu:>8.2f}x {live * rtf:>11.0f} "
                f"{rtf / ref:>12.2f}x {transits:>9}"
            )


if __name__ == "__main__":
    main()
