"""Real PX4 v1.16 SIH quads flown by ``skylane onboard`` in a link from ``skylane ground``.

The link (tests/data/real/px4-mc-link.json, v_hat 5 m/s east, walls |y|, |z| <= 30 m,
entrance x >= 15 m) has its origin 10 m above PX4's home (the link axis must not run along
the ground). Each quad takes off (AUTO_TAKEOFF, MIS_TAKEOFF_ALT 10 m) over its ground-station
link, then is handed to ``skylane onboard``; the same link
records the flight. Checks after entry: speed within 1 m/s of |v_hat|, inside the walls, and
(three quads handed over 20 s of PX4 time apart) pairwise separation >= d_min.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from neighbour_log import check_heard
from px4_flight import OFFBOARD, Flight, entered, flight, inside_walls, summary

from protocols.wire import cells

LINK = Path(__file__).resolve().parents[1] / "data" / "real" / "px4-mc-link.json"
SETTLE_S = 5.0  # PX4 seconds after crossing the entrance before the speed check starts
FLY_S = 30.0
TAKEOFF_ALT_M = 10.0  # MIS_TAKEOFF_ALT: the link origin is this far above home
# PX4_SIM_SPEED_FACTOR: one SIH at 10x; three at 5x, which this 2-core host sustains beside
# their executors (at 10x their sensors timed out under load, MAG / BARO TIMEOUT, measured),
# so that the three simulations keep one common time (separation is judged in wall time)
SPEED_ONE = float(os.environ.get("SKYLANE_PX4_SPEED", "10"))
SPEED_THREE = float(os.environ.get("SKYLANE_PX4_SPEED_THREE", "5"))


def _homes(link_origin: tuple[float, float, float], n: int) -> list[tuple[float, float, float]]:
    """Homes 8 m apart across the link axis (north), the first at the link origin."""
    lat, lon, alt = link_origin
    dlat = 8.0 / 111_132.0
    offsets = [0.0, 1.0, -1.0][:n]
    return [(lat + k * dlat, lon, alt) for k in offsets]


def _fly(f: Flight, n: int, gap_s: float, speed_factor: float) -> list[dict[str, np.ndarray]]:
    o = f.link.origin
    f.start_ground()
    # home on the ground below the link origin; AUTO_TAKEOFF climbs to the link's axis.
    # COM_DISARM_PRFLT: PX4 disarms an armed quad that has not taken off after 10 s of its
    # time (1 s of wall time at 10x); a loaded host missed that window (measured)
    home_alt = o.alt_m - TAKEOFF_ALT_M
    params = {"MIS_TAKEOFF_ALT": TAKEOFF_ALT_M, "COM_DISARM_PRFLT": 60.0}
    # one at a time: booting SIH instances side by side starved each other's simulated
    # sensors (MAG / BARO TIMEOUT, "battery unhealthy", a failsafe blind landing; measured)
    # every executor first, without a route, then each routed by the ground at its time: an
    # executor started at its hand-over took 1.5-10 s of wall time to come up beside three
    # SIH instances, which stretched the 20 s between entries to 34-56 s of PX4 time, so
    # that the first quad reached the exit before the last had flown FLY_S (measured). Each
    # starts as soon as its quad is up, not after all three: three executors started beside
    # three airborne SIHs took 41-57 s to print their first line in one CI run
    for i, home in enumerate(_homes((o.lat_deg, o.lon_deg, home_alt), n)):
        f.start_vehicle(i, "sihsim_quadx", home, params, speed_factor=speed_factor)
        f.watchers[i].take_off(min_rel_alt_m=0.9 * TAKEOFF_ALT_M)
        f.start_executor(i)
    f.wait_executors_up()
    tracks_done = [False] * n
    t_hand: list[float] = []
    # wall-clock budget for the entries and FLY_S of PX4 time each: generous, since a
    # starved host slows the SIH below its speed factor (this VM lost 28 % of its CPU to
    # steal while the suite ran, and three quads then needed ~140 s, measured)
    deadline = time.monotonic() + 60.0 + 30.0 * n
    next_check = 0.0
    while not all(tracks_done):
        f.alive()
        now0 = f.watchers[0].sim_now()
        k = len(t_hand)
        if k < n and (k == 0 or now0 >= t_hand[0] + k * gap_s):
            f.route(k)
            t_hand.append(now0)
        # the whole track in the link frame once a second: converting it every poll
        # starved this process's GCS reader thread (6 MB queued on its socket, measured)
        due = time.monotonic() >= next_check
        if due:
            next_check = time.monotonic() + 1.0
        for i in range(len(t_hand) if due else 0):
            a = f.watchers[i].arrays(f.link)
            past = entered(a["q"], f.link) & (a["mode"] == OFFBOARD)
            if past.any():
                t_in = a["sim"][np.argmax(past)]
                tracks_done[i] = a["sim"][-1] >= t_in + FLY_S
        if time.monotonic() > deadline or any(p.poll() is not None for p in f.onboards.values()):
            for i, w in enumerate(f.watchers):  # for a post-mortem
                np.savez(f.tmp / f"track{i}.npz", **w.arrays(f.link))
            logs = "\n".join(f.log(f"onboard{i}") for i in f.onboards)
            raise AssertionError(f"quads did not fly {FLY_S} s past the entrance:\n{logs}")
        time.sleep(0.05)
    tracks = [w.arrays(f.link) for w in f.watchers]
    for i, a in enumerate(tracks):  # kept beside the logs for a post-mortem
        np.savez(f.tmp / f"track{i}.npz", **a)
    return tracks


def _check_vehicle(i: int, a: dict[str, np.ndarray], f: Flight) -> dict[str, float]:
    link = f.link
    past = entered(a["q"], link) & (a["mode"] == OFFBOARD)
    assert past.any(), f"quad {i} never entered {link.link_id} in OFFBOARD"
    k_in = int(np.argmax(past))
    t_in = a["sim"][k_in]
    after = np.arange(len(a["sim"])) >= k_in
    inside = inside_walls(a["q"][after], link)
    assert inside.all(), f"quad {i} left the walls at q = {a['q'][after][~inside][0]}"
    assert (a["mode"][after] == OFFBOARD).all(), f"quad {i} left OFFBOARD after entry"
    settled = after & (a["sim"] >= t_in + SETTLE_S)
    speed = np.linalg.norm(a["p"][settled], axis=1)
    v_hat = float(np.linalg.norm(link.v_hat_mps))
    err = np.abs(speed - v_hat)
    stats = {
        "speed_mean": round(float(speed.mean()), 2),
        "speed_err_max": round(float(err.max()), 2),
        "y_max": round(float(np.abs(a["q"][after, 1]).max()), 2),
    }
    assert err.max() <= 1.0, f"quad {i}: |speed - v_hat| up to {err.max():.2f} m/s ({stats})"
    return stats


@pytest.mark.timeout(150)
def test_one_real_px4_quad_flies_the_link(px4_firmware: Path, tmp_path: Path) -> None:
    t0 = time.monotonic()
    with flight(tmp_path, px4_firmware, LINK) as f:
        (a,) = _fly(f, 1, 0.0, SPEED_ONE)
        stats = _check_vehicle(0, a, f)
    summary("px4 quad", wall_s=round(time.monotonic() - t0, 1), **stats)


def _in_range(tracks: list[dict[str, np.ndarray]], link: Any) -> dict[str, dict[str, bool]]:
    """Which others each quad came within its neighbourhood radius R of (10 m inside it),
    and whether they stayed there, while both flew the link in OFFBOARD (the cells an
    executor subscribes to, issue 16: check_heard asks only for those)."""
    radius_m = cells.neighbourhood_radius_m([link.r_star_m]) - 10.0
    out: dict[str, dict[str, bool]] = {f"px4-{i}": {} for i in range(len(tracks))}
    for i, a in enumerate(tracks):
        for j, b in enumerate(tracks):
            if i == j:
                continue
            flying = [entered(t["q"], link) & (t["mode"] == OFFBOARD) for t in (a, b)]
            lo = max(float(a["wall"][flying[0]].min(initial=np.inf)),
                     float(b["wall"][flying[1]].min(initial=np.inf)))  # fmt: skip
            hi = min(float(a["wall"][-1]), float(b["wall"][-1]))
            if not lo < hi:
                continue
            grid = np.arange(lo, hi, 0.05)
            qa = np.stack([np.interp(grid, a["wall"], a["q"][:, k]) for k in range(3)], axis=1)
            qb = np.stack([np.interp(grid, b["wall"], b["q"][:, k]) for k in range(3)], axis=1)
            d = np.linalg.norm(qa - qb, axis=1)
            if d.size and d.min() <= radius_m:
                out[f"px4-{i}"][f"px4-{j}"] = bool(d.max() <= radius_m)
    return out


@pytest.mark.real_heavy  # make test-real (tests/real/conftest.py says why)
@pytest.mark.timeout(300)
def test_three_real_px4_quads_enter_20_s_apart(px4_firmware: Path, tmp_path: Path) -> None:
    t0 = time.monotonic()
    failed: list[str] = []  # every check runs, so that one run's log has all its numbers
    with flight(tmp_path, px4_firmware, LINK) as f:
        tracks = _fly(f, 3, 20.0, SPEED_THREE)
        stats: list[dict[str, float] | str] = []
        for i, a in enumerate(tracks):
            try:
                stats.append(_check_vehicle(i, a, f))
            except AssertionError as exc:
                stats.append(str(exc))
                failed.append(str(exc))
        logs = {f"px4-{i}": (f.tmp / f"onboard{i}.log").read_text(errors="replace")
                for i in sorted(f.onboards)}  # fmt: skip
        try:
            check_heard(logs, in_range=_in_range(tracks, f.link))
        except AssertionError as exc:
            failed.append(f"neighbours: {exc}")
        link = f.link
        # separation over a common wall-clock grid (each PX4 has its own boot clock)
        t_lo = max(a["wall"][0] for a in tracks)
        t_hi = min(a["wall"][-1] for a in tracks)
        grid = np.arange(t_lo, t_hi, 0.01)
        q = [np.stack([np.interp(grid, a["wall"], a["q"][:, j]) for j in range(3)], 1)
             for a in tracks]  # fmt: skip
        d_min = min(float(np.linalg.norm(q[i] - q[j], axis=1).min())
                    for i in range(3) for j in range(i + 1, 3))  # fmt: skip
        if d_min < link.d_min_m:
            failed.append(f"separation {d_min:.2f} m < d_min {link.d_min_m} m")
    summary("px4 3 quads", wall_s=round(time.monotonic() - t0, 1), d_min_m=round(d_min, 2),
            per_vehicle=stats)  # fmt: skip
    assert not failed, failed
