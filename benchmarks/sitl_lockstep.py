"""Lockstep cost of the SITL physics (sitl.swarm.Swarm.step), no sockets, no MAVLink.

Run: ``.venv/bin/python benchmarks/sitl_lockstep.py [--seconds S] [--physics-hz HZ]``.
Prints, for N = 1, 10, 50, 200 fixed-wing vehicles, the cost of one physics step (us), the
implied real-time factor of the physics alone, and the measured real-time factor of a
lockstep run that also sends every vehicle a new GUIDED-like command at 10 Hz (as an
executor would) and computes ADS-B and relative-position sensing at their default rates.
``benchmarks/sitl.py`` (sitl-mavlink helper) calls :func:`lockstep_rtf` and adds the MAVLink
stream generation on top.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

# run as a script, this folder comes first on sys.path and its sitl.py would shadow the
# sitl package: the repository root goes first (as benchmarks/sitl.py does)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl import sensors
from sitl.swarm import Swarm


def flying_swarm(n_vehicles: int, *, physics_hz: float = 50.0, seed: int = 0) -> Swarm:
    """n fixed-wing vehicles airborne at cruise on a 60 m grid, 100 m up."""
    swarm = Swarm(["fixedwing"] * n_vehicles, substep_s=1.0 / physics_hz, seed=seed)
    side = max(1, math.ceil(math.sqrt(n_vehicles)))
    for i in range(n_vehicles):
        swarm.set_state(i, (60.0 * (i % side), 60.0 * (i // side), 100.0), (22.0, 0.0, 0.0))
        swarm.set_fixed_wing(i, turn_rate_rps=0.05 * ((i % 5) - 2))
    return swarm


def step_cost_us(n_vehicles: int, steps: int = 2000, *, physics_hz: float = 50.0) -> float:
    """Best-of-5 wall time of one ``Swarm.step(1/physics_hz)`` in microseconds (the least
    disturbed by other load on the machine)."""
    swarm = flying_swarm(n_vehicles, physics_hz=physics_hz)
    dt = 1.0 / physics_hz
    swarm.step(dt)
    runs = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(steps):
            swarm.step(dt)
        runs.append((time.perf_counter() - t0) / steps)
    return min(runs) * 1e6


def lockstep_rtf(
    n_vehicles: int,
    sim_seconds: float,
    *,
    physics_hz: float = 50.0,
    command_hz: float = 10.0,
    sensing: bool = True,
    seed: int = 0,
) -> float:
    """Simulated seconds per wall second of a lockstep run of ``n_vehicles`` fixed-wings.

    Each physics step is ``Swarm.step(1/physics_hz)``; every ``1/command_hz`` s each vehicle
    gets a new airspeed, course and altitude (one ``set_fixed_wing`` call each, as the
    MAVLink server would make for GUIDED_CHANGE_*); with ``sensing`` the ADS-B
    (``sensors.ADSB_DEFAULT``) and relative-position (``sensors.OBSTACLE_DEFAULT``) reports
    are computed for every vehicle at their default rates. No sockets, no MAVLink encoding.
    """
    swarm = flying_swarm(n_vehicles, physics_hz=physics_hz, seed=seed)
    rng = np.random.default_rng(seed)
    dt = 1.0 / physics_hz
    n_steps = max(1, round(sim_seconds * physics_hz))
    cmd_every = max(1, round(physics_hz / command_hz))
    adsb_every = max(1, round(physics_hz / sensors.ADSB_DEFAULT.rate_hz))
    obst_every = max(1, round(physics_hz / sensors.OBSTACLE_DEFAULT.rate_hz))
    courses = rng.uniform(-math.pi, math.pi, size=n_vehicles).tolist()
    t0 = time.perf_counter()
    for k in range(n_steps):
        if k % cmd_every == 0:
            for i in range(n_vehicles):
                swarm.set_fixed_wing(i, airspeed_mps=22.0, course_enu_rad=courses[i], alt_m=100.0)
        swarm.step(dt)
        if sensing and k % adsb_every == 0:
            sensors.adsb_reports_all(swarm.pos_enu_m, swarm.vel_enu_mps, sensors.ADSB_DEFAULT,
                                     swarm.rng)  # fmt: skip
        if sensing and k % obst_every == 0:
            sensors.obstacle_relative_all(swarm.pos_enu_m, sensors.OBSTACLE_DEFAULT, swarm.rng)
    wall = time.perf_counter() - t0
    return n_steps * dt / wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run")
    parser.add_argument("--physics-hz", type=float, default=50.0)
    args = parser.parse_args()
    hz = args.physics_hz
    print(f"physics {hz:g} Hz (Swarm.substep_s = {1 / hz:g} s), one core, lockstep, no sockets")
    print(f"{'N':>5} {'us/step':>9} {'RTF physics':>12} {'RTF +cmds+sensing':>18} "
          f"{'vehicles x RTF':>15}")  # fmt: skip
    for n in (1, 10, 50, 200):
        us = step_cost_us(n, physics_hz=hz)
        rtf = lockstep_rtf(n, args.seconds, physics_hz=hz)
        print(f"{n:>5} {us:>9.1f} {1e6 / (us * hz):>12.1f} {rtf:>18.1f} {n * rtf:>15.0f}")


if __name__ == "__main__":
    main()
