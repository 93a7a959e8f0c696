"""Benchmark protocols.control.apf.acceleration against three baselines, in the same run.

The method under test is the default: from SMALL_N vehicles on, the compiled kernel
(protocols.control.apf_kernel; its first call, which loads or compiles it, is made before
timing). Baselines (all compute the same full law: pair term, walls and damping):
- kdtree: the straightforward numpy + scipy evaluation, ``cKDTree(q).query_pairs(r*,
  output_type="ndarray")``, per-pair math on the pair list and an ``np.add.at`` scatter
  (issue 16's goal: the kernel >= 5x faster than it at N = 5000 and 20000, every config);
- numpy cells: ``acceleration(..., method="cells")``, the numpy cell list of
  protocols.control.neighbours (the evaluation before the kernel, and its fallback);
- all pairs: protocols.control.apf.acceleration_all_pairs, the plain O(N^2) numpy evaluation
  (skipped where its (N, N, 3) temporaries would need more than ~2 GB).

Configurations: N vehicles uniform in the paper's tube (walls |y|, |z| <= 40 m, x as long as
needed) at a mean spacing of r* (each vehicle has ~4 neighbours within r*), a denser one at
0.75 r*, and one at r* inside the set A only (|y|, |z| <= 20 m, where vehicles settle).
Every method gets the same configuration and the results are asserted equal (to 1e-12
m/s^2) before anything is timed.

Timing: methods are interleaved round by round (so a noisy neighbour on the machine hits
them alike); each round times a batch of calls; a method's time is the best round's mean
per call, in wall time and (columns "(cpu)") in this thread's CPU time, which leaves out
time the OS gave to other processes. Only ratios are printed (baseline / kernel, measured in
this run). Run: ``taskset -c 0 .venv/bin/python benchmarks/apf.py`` (one core; ``--quick``
for fewer rounds; ``--startup 3`` for the first call's compile or cache-load cost instead).
Last, ``acceleration_for`` (one vehicle, 4 neighbours: an executor's step) on its Python-float
path against its numpy path, as a CPU-time ratio.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from protocols import load_link  # noqa: E402
from protocols.control.apf import acceleration, acceleration_all_pairs  # noqa: E402
from protocols.control.neighbours import build_cell_list  # noqa: E402
from protocols.control.potentials import wall_acceleration  # noqa: E402
from protocols.document.link import FloatArray, Link  # noqa: E402

SIZES = (10, 100, 1000, 5000, 20000)
GOAL_SIZES = (5000, 20000)  # issue 16: >= 5x the kdtree baseline at these, every config
GOAL_SPEEDUP = 5.0
ALL_PAIRS_BYTES_MAX = 2e9
Method = Callable[[FloatArray, FloatArray, Link], FloatArray]


def kdtree_pairlist(q: FloatArray, p: FloatArray, link: Link) -> FloatArray:
    """The straightforward numpy + cKDTree pair-list evaluation of the law."""
    pairs = cKDTree(q).query_pairs(link.r_star_m, output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    d = q[i] - q[j]
    r2 = np.einsum("ij,ij->i", d, d)
    s = np.sqrt(1.0 + link.eps * r2)
    sig = (s - 1.0) / link.eps
    w = np.where(sig < link.d_hat_m, np.tanh(sig - link.d_hat_m), 0.0) / s
    f = w[:, None] * d
    u = np.zeros_like(q)
    np.add.at(u, i, -f)
    np.add.at(u, j, f)
    u += wall_acceleration(q, link)
    u -= link.K_per_s * (p - link.v_hat_mps)
    return u


def tube_config(
    n: int, spacing_m: float, seed: int, half_width_m: float = 40.0
) -> tuple[FloatArray, FloatArray]:
    """n vehicles uniform in |y|, |z| <= half_width (40: the walls; 20: the set A)."""
    rng = np.random.default_rng(seed)
    w = half_width_m
    length = n * spacing_m**3 / (2.0 * w) ** 2
    q = rng.uniform([0.0, -w, -w], [length, w, w], size=(n, 3))
    p = np.array([10.0, 0.0, 0.0]) + rng.normal(scale=1.0, size=(n, 3))
    return q, p


def all_pairs_bytes(n: int) -> float:
    return 8.0 * n * n * 8  # d (N,N,3), r2, s, w and einsum temporaries: ~8 doubles per pair


def time_methods(
    methods: dict[str, Method], q: FloatArray, p: FloatArray, link: Link, rounds: int
) -> dict[str, tuple[float, float]]:
    """Best-round mean (wall s, thread-CPU s) per call of each method, interleaved by round.

    Wall time is what a caller waits; the thread's CPU time leaves out the time the OS gave
    other processes (this machine is shared), so both are reported.
    """
    batch: dict[str, int] = {}
    for name, fn in methods.items():  # calibrate: ~30 ms per batch, at least one call
        t0 = time.perf_counter()
        fn(q, p, link)
        dt = time.perf_counter() - t0
        batch[name] = max(1, int(0.03 / max(dt, 1e-7)))
    wall = dict.fromkeys(methods, float("inf"))
    cpu = dict.fromkeys(methods, float("inf"))
    for _ in range(rounds):
        for name, fn in methods.items():
            k = batch[name]
            t0, c0 = time.perf_counter(), time.thread_time()
            for _ in range(k):
                fn(q, p, link)
            wall[name] = min(wall[name], (time.perf_counter() - t0) / k)
            cpu[name] = min(cpu[name], (time.thread_time() - c0) / k)
    return {name: (wall[name], cpu[name]) for name in methods}


def numpy_cells(q: FloatArray, p: FloatArray, link: Link) -> FloatArray:
    """The law over the numpy cell list (protocols.control.neighbours), the kernel's fallback."""
    return acceleration(q, p, link, method="cells")


def run(
    spacing_factor: float, rounds: int, link: Link, half_width_m: float = 40.0
) -> dict[int, dict[str, tuple[float, float]]]:
    spacing = spacing_factor * link.r_star_m
    print(
        f"\n## mean spacing {spacing_factor:g} r* = {spacing:.2f} m"
        f" (|y|,|z| <= {half_width_m:g} m{': the walls' if half_width_m == 40 else ': the set A'})"
    )
    head = (
        f"{'N':>6} {'nb/veh':>6} | {'kdtree/kernel':>13} {'(cpu)':>6}"
        f" | {'numpy-cells/kernel':>18} {'(cpu)':>6} | {'all/kernel':>10}"
    )
    print(head)
    print("-" * len(head))
    results: dict[int, dict[str, tuple[float, float]]] = {}
    for n in SIZES:
        q, p = tube_config(n, spacing, seed=n, half_width_m=half_width_m)
        u = acceleration(q, p, link)
        np.testing.assert_allclose(u, kdtree_pairlist(q, p, link), rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(u, numpy_cells(q, p, link), rtol=0.0, atol=1e-12)
        methods: dict[str, Method] = {
            "kernel": acceleration,
            "kdtree": kdtree_pairlist,
            "cells": numpy_cells,
        }
        if all_pairs_bytes(n) <= ALL_PAIRS_BYTES_MAX:
            np.testing.assert_allclose(u, acceleration_all_pairs(q, p, link), rtol=0.0, atol=1e-12)
            methods["all"] = acceleration_all_pairs
        nb = 2.0 * len(cKDTree(q).query_pairs(link.r_star_m)) / n
        t = time_methods(methods, q, p, link, rounds if n < 20000 else max(3, rounds // 2))
        results[n] = t
        (cw, cc), (kw, kc) = t["kernel"], t["kdtree"]
        all_txt = f"{t['all'][0] / cw:10.1f}" if "all" in t else f"{'skipped':>10}"
        print(
            f"{n:6d} {nb:6.2f} | {kw / cw:13.2f} {kc / cc:6.2f}"
            f" | {t['cells'][0] / cw:18.2f} {t['cells'][1] / cc:6.2f} | {all_txt}"
        )
    skipped = [n for n in SIZES if "all" not in results[n]]
    if skipped:
        print(
            f"all pairs skipped at N = {skipped}: it would need > {ALL_PAIRS_BYTES_MAX / 1e9:g} GB"
            f" ({all_pairs_bytes(skipped[0]) / 1e9:.0f} GB at N = {skipped[0]})"
        )
    for col, label in ((0, "wall"), (1, "cpu")):
        per_1k = results[1000]["kernel"][col] / 1000
        per_20k = results[20000]["kernel"][col] / 20000
        ups = [results[n]["kdtree"][col] / results[n]["kernel"][col] for n in GOAL_SIZES]
        print(
            f"[{label:4s}] speed-up over kdtree at N = 5000: {ups[0]:.2f}x, N = 20000:"
            f" {ups[1]:.2f}x; time per vehicle N = 20000 / N = 1000: {per_20k / per_1k:.2f}"
        )
    return results


def z_bin_sweep(link: Link, rounds: int) -> None:
    """Why neighbours.Z_BINS = 2 (the numpy cell list): its pair search at N = 5000 for 1, 2,
    4 z bins per cell, as time relative to 2 bins."""
    q, p = tube_config(5000, link.r_star_m, seed=5000)
    print("\n## numpy cell list, z bins per cell (N = 5000, spacing r*): pair search")
    methods: dict[str, Method] = {}
    cand: dict[int, float] = {}
    for bins in (1, 2, 4):
        cells = build_cell_list(q, link.r_star_m, z_bins=bins)
        cand[bins] = sum(cells._block(a, min(5000, a + 1000))[1] for a in range(0, 5000, 1000))

        def pairs_only(qq: FloatArray, pp: FloatArray, lk: Link, b: int = bins) -> FloatArray:
            found = sum(blk.i.size for blk in build_cell_list(qq, lk.r_star_m, z_bins=b).blocks())
            return np.full(1, float(found))

        methods[str(bins)] = pairs_only
    t = time_methods(methods, q, p, link, rounds)
    for bins in (1, 2, 4):
        wall, cpu = (t[str(bins)][k] / t["2"][k] for k in (0, 1))
        print(
            f"z_bins = {bins}: {cand[bins] / 5000:5.2f} candidates/vehicle, pair search time"
            f" / z_bins = 2: {wall:5.2f} (cpu {cpu:5.2f})"
        )


_FIRST_CALL = """
import sys, time
t0 = time.perf_counter()
import numpy as np
from protocols import load_link
from protocols.control.apf import acceleration
link = load_link("examples/paper-link.json")
q = np.random.default_rng(1).uniform([0.0, -40.0, -40.0], [180.0, 40.0, 40.0], (1000, 3))
acceleration(q, np.zeros_like(q), link, method=sys.argv[1])
print(time.perf_counter() - t0)
"""


def startup(repeats: int) -> None:
    """Process start to the first law of 1000 vehicles: the kernel on a cold numba cache and
    on a warm one, against the numpy cell list (no numba), each in a fresh process, as the
    extra seconds over the numpy one (median of ``repeats``). NUMBA_CACHE_DIR points at a
    temporary folder, so the checkout's own cache is neither used nor touched."""
    import os
    import statistics
    import subprocess
    import tempfile

    def once(method: str, cache: str) -> float:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        out = subprocess.run(
            [sys.executable, "-c", _FIRST_CALL, method],
            cwd=ROOT, env=env, check=True, capture_output=True, text=True,
        )  # fmt: skip
        return float(out.stdout.split()[-1])

    cold, warm, plain = [], [], []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as cache:
            plain.append(once("cells", cache))
            cold.append(once("kernel", cache))  # compiles and writes the cache
            warm.append(once("kernel", cache))  # loads it
    base = statistics.median(plain)
    print(f"\n## first call in a fresh process, N = 1000 (median of {repeats})")
    print(f"kernel, cold numba cache: +{statistics.median(cold) - base:.2f} s over numpy cells")
    print(f"kernel, warm numba cache: +{statistics.median(warm) - base:.2f} s over numpy cells")


def one_vehicle(link: Link) -> None:
    """acceleration_for (an executor's law, 4 neighbours): numpy evaluation / float path."""
    from protocols.control import apf

    rng = np.random.default_rng(4)
    q, p = np.array([100.0, 25.0, -5.0]), np.array([10.0, 0.3, -0.2])
    nb = q + rng.normal(scale=6.0, size=(4, 3))
    best: dict[int, float] = {}
    for _ in range(5):
        for few in (apf.FEW_NEIGHBOURS, -1):  # -1: every call takes the numpy path
            saved, apf.FEW_NEIGHBOURS = apf.FEW_NEIGHBOURS, few
            try:
                c0 = time.thread_time()
                for _ in range(2000):
                    apf.acceleration_for(q, p, nb, link)
                best[few] = min(best.get(few, float("inf")), time.thread_time() - c0)
            finally:
                apf.FEW_NEIGHBOURS = saved
    ratio = best[-1] / best[apf.FEW_NEIGHBOURS]
    print(f"\n## acceleration_for, 4 neighbours: numpy path / float path = {ratio:.2f} (cpu)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer timing rounds")
    ap.add_argument(
        "--startup",
        type=int,
        metavar="K",
        default=0,
        help="only measure the kernel's first-call cost (cold and warm numba cache), K runs",
    )
    args = ap.parse_args()
    if args.startup:
        startup(args.startup)
        return
    rounds = 5 if args.quick else 15
    link = load_link(ROOT / "examples" / "paper-link.json")
    print(f"protocols.control.apf.acceleration, r* = {link.r_star_m:.3f} m, numpy {np.__version__}")
    print("ratios: baseline's best-round time per call / the kernel's (methods interleaved)")
    configs = {
        "spacing r*, walls": run(1.0, rounds, link),
        "spacing 0.75 r*, walls": run(0.75, rounds, link),
        "spacing r*, set A": run(1.0, rounds, link, half_width_m=20.0),
    }
    print(f"\n## kdtree / kernel at N = {GOAL_SIZES} (goal >= {GOAL_SPEEDUP:g}x everywhere)")
    worst = {0: float("inf"), 1: float("inf")}
    for name, res in configs.items():
        cells = []
        for n in GOAL_SIZES:
            w, c = (res[n]["kdtree"][k] / res[n]["kernel"][k] for k in (0, 1))
            worst[0], worst[1] = min(worst[0], w), min(worst[1], c)
            cells.append(f"N = {n}: {w:5.2f}x wall, {c:5.2f}x cpu")
        print(f"{name:24s} " + "; ".join(cells))
    met = "met" if min(worst.values()) >= GOAL_SPEEDUP else "NOT met"
    print(f"worst: {worst[0]:.2f}x wall, {worst[1]:.2f}x cpu: goal {met}")
    z_bin_sweep(link, rounds)
    one_vehicle(link)


if __name__ == "__main__":
    main()
