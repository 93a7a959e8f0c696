"""Benchmark protocols.control.apf.acceleration against two baselines, in the same run.

Baselines (both compute the same full law: pair term, walls and damping):
- all pairs: protocols.control.apf.acceleration_all_pairs, the plain O(N^2) numpy evaluation
  (skipped where its (N, N, 3) temporaries would need more than ~2 GB);
- kdtree: the straightforward numpy + scipy evaluation, ``cKDTree(q).query_pairs(r*,
  output_type="ndarray")``, per-pair math on the pair list and an ``np.add.at`` scatter.

Configurations: N vehicles uniform in the paper's tube (walls |y|, |z| <= 40 m, x as long as
needed) at a mean spacing of r* (each vehicle has ~4 neighbours within r*), a denser one at
0.75 r*, and one at r* inside the set A only (|y|, |z| <= 20 m, where vehicles settle).
Every method gets the same configuration and the results are asserted equal (to 1e-12
m/s^2) before anything is timed.

Timing: methods are interleaved round by round (so a noisy neighbour on the machine hits
them alike); each round times a batch of calls; the reported time is the best round's mean
per call, in wall time and (ratio column "(cpu)") in this thread's CPU time, which leaves
out time the OS gave to other processes. Run: ``.venv/bin/python benchmarks/apf.py``
(``--quick`` for fewer rounds).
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


def run(
    spacing_factor: float, rounds: int, link: Link, half_width_m: float = 40.0
) -> dict[int, dict[str, tuple[float, float]]]:
    spacing = spacing_factor * link.r_star_m
    print(
        f"\n## mean spacing {spacing_factor:g} r* = {spacing:.2f} m"
        f" (|y|,|z| <= {half_width_m:g} m{': the walls' if half_width_m == 40 else ': the set A'})"
    )
    head = (
        f"{'N':>6} {'nb/veh':>6} | {'cells us':>9} {'us/veh':>6} | {'kdtree us':>9} {'us/veh':>6}"
        f" | {'kd/cells':>8} {'(cpu)':>6} | {'all-pairs us':>12} {'all/cells':>9}"
    )
    print(head)
    print("-" * len(head))
    results: dict[int, dict[str, tuple[float, float]]] = {}
    for n in SIZES:
        q, p = tube_config(n, spacing, seed=n, half_width_m=half_width_m)
        u = acceleration(q, p, link)
        np.testing.assert_allclose(u, kdtree_pairlist(q, p, link), rtol=0.0, atol=1e-12)
        methods: dict[str, Method] = {"cells": acceleration, "kdtree": kdtree_pairlist}
        if all_pairs_bytes(n) <= ALL_PAIRS_BYTES_MAX:
            np.testing.assert_allclose(u, acceleration_all_pairs(q, p, link), rtol=0.0, atol=1e-12)
            methods["all"] = acceleration_all_pairs
        nb = 2.0 * len(cKDTree(q).query_pairs(link.r_star_m)) / n
        t = time_methods(methods, q, p, link, rounds if n < 20000 else max(3, rounds // 2))
        results[n] = t
        (cw, cc), (kw, kc) = t["cells"], t["kdtree"]
        all_txt = (
            f"{t['all'][0] * 1e6:12.0f} {t['all'][0] / cw:9.1f}"
            if "all" in t
            else f"{'skipped':>12} {'':>9}"
        )
        print(
            f"{n:6d} {nb:6.2f} | {cw * 1e6:9.1f} {cw / n * 1e6:6.3f} | {kw * 1e6:9.1f}"
            f" {kw / n * 1e6:6.3f} | {kw / cw:8.2f} {kc / cc:6.2f} | {all_txt}"
        )
    skipped = [n for n in SIZES if "all" not in results[n]]
    if skipped:
        print(
            f"all pairs skipped at N = {skipped}: it would need > {ALL_PAIRS_BYTES_MAX / 1e9:g} GB"
            f" ({all_pairs_bytes(skipped[0]) / 1e9:.0f} GB at N = {skipped[0]})"
        )
    for col, label in ((0, "wall"), (1, "cpu")):
        per_1k = results[1000]["cells"][col] / 1000
        per_20k = results[20000]["cells"][col] / 20000
        speedup = results[5000]["kdtree"][col] / results[5000]["cells"][col]
        print(
            f"[{label:4s}] speed-up over kdtree at N = 5000: {speedup:.2f}x;"
            f" time per vehicle N = 20000 / N = 1000: {per_20k / per_1k:.2f}"
        )
    return results


def z_bin_sweep(link: Link, rounds: int) -> None:
    """Why neighbours.Z_BINS = 2: the pair search at N = 5000 for 1, 2, 4 z bins per cell."""
    q, p = tube_config(5000, link.r_star_m, seed=5000)
    print("\n## z bins per cell (N = 5000, spacing r*): candidates and pair-search time")
    for bins in (1, 2, 4):
        cells = build_cell_list(q, link.r_star_m, z_bins=bins)
        cand = sum(cells._block(a, min(5000, a + 1000))[1] for a in range(0, 5000, 1000)) / 5000

        def pairs_only(qq: FloatArray, pp: FloatArray, lk: Link, b: int = bins) -> FloatArray:
            found = sum(blk.i.size for blk in build_cell_list(qq, lk.r_star_m, z_bins=b).blocks())
            return np.full(1, float(found))

        wall, cpu = time_methods({"pairs": pairs_only}, q, p, link, rounds)["pairs"]
        print(
            f"z_bins = {bins}: {cand:5.2f} candidates/vehicle, pair search {wall * 1e6:7.1f} us"
            f" (cpu {cpu * 1e6:7.1f} us)"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer timing rounds")
    args = ap.parse_args()
    rounds = 5 if args.quick else 15
    link = load_link(ROOT / "examples" / "paper-link.json")
    print(f"protocols.control.apf.acceleration, r* = {link.r_star_m:.3f} m, numpy {np.__version__}")
    print("times: best round's mean wall time per call (methods interleaved); us = microseconds")
    run(1.0, rounds, link)
    run(0.75, rounds, link)
    run(1.0, rounds, link, half_width_m=20.0)
    z_bin_sweep(link, rounds)


if __name__ == "__main__":
    main()
