"""Real PX4 v1.16 SIH quads flown by ``skylane onboard`` in a link from ``skylane ground``.

The link (tests/data/real/px4-mc-link.json, v_hat 5 m/s east, walls |y|, |z| <= 30 m,
entrance x >= 15 m) has its origin 10 m above PX4's home (the link axis must not run along
the ground). Each quad takes off (AUTO_TAKEOFF, MIS_TAKEOFF_ALT 10 m) over its ground-station
link, then is handed to ``skylane onboard``; the same link
records the flight. Checks after entry: speed within 1 m/s of |v_hat|, inside the walls, and
(three quads handed over 20 s of PX4 time apart) pairwise separation >= d_min.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import px4_kit
import pytest
from px4_flight import OFFBOARD, Flight, entered, flight, inside_walls, summary

LINK = Path(__file__).resolve().parents[1] / "data" / "real" / "px4-mc-link.json"
SETTLE_S = 5.0  # PX4 seconds after crossing the entrance before the speed check starts
FLY_S = 30.0
TAKEOFF_ALT_M = 10.0  # MIS_TAKEOFF_ALT: the link origin is this far above home


@pytest.fixture
def px4_firmware(firmware: Path) -> Path:
    why = px4_kit.available(firmware)
    if why:
        pytest.skip(why)
    return firmware


def _homes(link_origin: tuple[float, float, float], n: int) -> list[tuple[float, float, float]]:
    """Homes 8 m apart across the link axis (north), the first at the link origin."""
    lat, lon, alt = link_origin
    dlat = 8.0 / 111_132.0
    offsets = [0.0, 1.0, -1.0][:n]
    return [(lat + k * dlat, lon, alt) for k in offsets]


def _fly(f: Flight, n: int, gap_s: float) -> list[dict[str, np.ndarray]]:
    o = f.link.origin
    f.start_ground()
    # home on the ground below the link origin; AUTO_TAKEOFF climbs to the link's axis
    home_alt = o.alt_m - TAKEOFF_ALT_M
    for i, home in enumerate(_homes((o.lat_deg, o.lon_deg, home_alt), n)):
        f.start_vehicle(i, "sihsim_quadx", home, {"MIS_TAKEOFF_ALT": TAKEOFF_ALT_M})
    for w in f.watchers:
        w.take_off(min_rel_alt_m=0.9 * TAKEOFF_ALT_M)
    tracks_done = [False] * n
    t_hand: list[float] = []
    deadline = time.monotonic() + 60.0 + 10.0 * n
    while not all(tracks_done):
        f.alive()
        now0 = f.watchers[0].sim_now()
        k = len(t_hand)
        if k < n and (k == 0 or now0 >= t_hand[0] + k * gap_s):
            f.hand_over(k)
            t_hand.append(now0)
        for i in range(len(t_hand)):
            a = f.watchers[i].arrays(f.link)
            past = entered(a["q"], f.link) & (a["mode"] == OFFBOARD)
            if past.any():
                t_in = a["sim"][np.argmax(past)]
                tracks_done[i] = a["sim"][-1] >= t_in + FLY_S
        if time.monotonic() > deadline:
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
    assert err.max() <= 1.0, f"quad {i}: |speed - v_hat| up to {err.max():.2f} m/s"
    return {
        "speed_mean": round(float(speed.mean()), 2),
        "speed_err_max": round(float(err.max()), 2),
        "y_max": round(float(np.abs(a["q"][after, 1]).max()), 2),
    }


@pytest.mark.timeout(150)
def test_one_real_px4_quad_flies_the_link(px4_firmware: Path, tmp_path: Path) -> None:
    t0 = time.monotonic()
    with flight(tmp_path, px4_firmware, LINK) as f:
        (a,) = _fly(f, 1, 0.0)
        stats = _check_vehicle(0, a, f)
    summary("px4 quad", wall_s=round(time.monotonic() - t0, 1), **stats)


@pytest.mark.timeout(200)
@pytest.mark.xfail(
    strict=False,
    reason="not yet seen passing: on the shared development machine (load average 20-50) "
    "three SIH instances ran at ~0.2x and did not finish their takeoffs within the deadline",
)
def test_three_real_px4_quads_enter_20_s_apart(px4_firmware: Path, tmp_path: Path) -> None:
    t0 = time.monotonic()
    with flight(tmp_path, px4_firmware, LINK) as f:
        tracks = _fly(f, 3, 20.0)
        stats = [_check_vehicle(i, a, f) for i, a in enumerate(tracks)]
        link = f.link
        # separation over a common wall-clock grid (each PX4 has its own boot clock)
        t_lo = max(a["wall"][0] for a in tracks)
        t_hi = min(a["wall"][-1] for a in tracks)
        grid = np.arange(t_lo, t_hi, 0.01)
        q = [np.stack([np.interp(grid, a["wall"], a["q"][:, j]) for j in range(3)], 1)
             for a in tracks]  # fmt: skip
        d_min = min(float(np.linalg.norm(q[i] - q[j], axis=1).min())
                    for i in range(3) for j in range(i + 1, 3))  # fmt: skip
        assert d_min >= link.d_min_m, f"separation {d_min:.2f} m < d_min {link.d_min_m} m"
    summary("px4 3 quads", wall_s=round(time.monotonic() - t0, 1), d_min_m=round(d_min, 2),
            per_vehicle=stats)  # fmt: skip
