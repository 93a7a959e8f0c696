"""A real PX4 v1.16 SIH airplane flown by ``skylane onboard`` in a link from ``skylane ground``.

The link (tests/data/real/px4-fw-link.json: v_hat 12 m/s east, walls |y| <= 120 m and
-15 <= z <= 45 m about an origin 25 m above PX4's home, so its floor is 10 m above the
ground; d_hat_b 10 m; entrance x >= 150 m) is one the airframe can fly: its envelope is
FW_AIRSPD_MIN..MAX 10..20 m/s (trim 15), but the SIH airplane reaches only ~12.5..13.9 m/s
in level flight whatever the trim (measured, docs). After AUTO_TAKEOFF (25 m), once it heads
in on its loiter, the airplane is handed to ``skylane onboard`` (started during the take-off
without a route, then routed by the ground); checks: above the link's floor from the
hand-over on; after entry (past a settling time) course along the link axis within 5 deg,
ground speed within 1.5 m/s of |v_hat|, inside the walls. (Until 2026-12-13 the floor was
15 m below the ground, and the airplane sank to 3-6 m above it without failing a check.)
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import px4_flight
import pytest
from px4_flight import OFFBOARD, entered, flight, inside_walls, summary

from tests.kit.waiting import wait_for

LINK = Path(__file__).resolve().parents[1] / "data" / "real" / "px4-fw-link.json"
TAKEOFF_ALT_M = 25.0  # MIS_TAKEOFF_ALT of the airplane (default)
SETTLE_S = 10.0  # PX4 seconds after the entrance before course and speed are checked
FLY_S = 40.0
# 5x. With the executor on the autopilot's clock the course also holds at 10x (2.2 deg,
# speed error 0.57 m/s, 11.7 s wall at load 7; on the scaled wall clock it wandered +-10-45
# deg), but at load 15 the SIH airplane at 10x lost attitude ("Attitude failure (roll)")
# before the entrance. That was read as starvation; SIH runs in lockstep with PX4's
# controllers, and it matches the hand-over race that onboard.autopilot.adapters now avoids (a NaN
# latched in PX4's roll setpoint, docs/real-autopilots.md): not re-checked at 10x
SPEED_FACTOR = float(os.environ.get("SKYLANE_PX4_FW_SPEED", "5"))


def _heading_in(a: dict[str, np.ndarray]) -> bool:
    """In its loiter, inside the walls' |y| and heading 20-90 deg south of the link axis."""
    if not len(a["sim"]) or a["mode"][-1] != px4_flight.AUTO_LOITER:
        return False
    course_deg = float(np.degrees(np.arctan2(a["p"][-1, 1], a["p"][-1, 0])))
    return -90.0 <= course_deg <= -20.0 and abs(float(a["q"][-1, 1])) <= 110.0


def _story(w: px4_flight.GcsWatcher, a: dict[str, np.ndarray], routed_sim_s: float) -> str:
    """What PX4 said and how far it rolled after the route (PX4 seconds from the route)."""
    t = w.track
    with w.lock:
        said = list(zip(t.text_sim_s, t.texts, strict=True))
    texts = [f"{s - routed_sim_s:+.1f} s {x}" for s, x in said if s >= routed_sim_s - 5.0]
    after = a["att_sim"] >= routed_sim_s
    roll = np.degrees(np.abs(a["roll"][after])) if after.any() else np.zeros(1)
    q = a["q"][a["sim"] >= routed_sim_s]
    where = (f"q from {np.round(q[0])} to {np.round(q[-1])} m, z {q[:, 2].min():.0f}.."
             f"{q[:, 2].max():.0f} m" if len(q) else "no position after the route")  # fmt: skip
    return f"max |roll| {roll.max():.0f} deg after the route, {where}; PX4 said {texts}"


@pytest.mark.timeout(150)
def test_real_px4_airplane_flies_the_link_axis_at_v_hat(px4_firmware: Path, tmp_path: Path) -> None:
    t0 = time.monotonic()
    with flight(tmp_path, px4_firmware, LINK) as f:
        link, o = f.link, f.link.origin
        f.start_ground()
        f.start_vehicle(0, "sihsim_airplane", (o.lat_deg, o.lon_deg, o.alt_m - TAKEOFF_ALT_M),
                        speed_factor=SPEED_FACTOR)  # fmt: skip
        w = f.watchers[0]
        w.until(lambda t: bool(t.sim_s), 60.0, "telemetry on the GCS link")
        f.start_executor(0)  # without a route: it comes up while the airplane takes off
        w.take_off(min_rel_alt_m=0.8 * TAKEOFF_ALT_M)
        f.wait_executors_up()
        # routed once the airplane, climbing out north into a clockwise loiter, has passed
        # the top of its circle (y 127-137 m, outside the walls |y| <= 120) and heads south
        # of east inside the walls: handed over at the top, or before it heading north, it
        # crossed the entrance at y = 125-136 m (4 of 6 runs, measured); started only at the
        # hand-over, the executor took 1-1.5 s of wall time to come up, which decided where
        wait_for(lambda: _heading_in(w.arrays(link)), 60.0, "the airplane heading in")
        routed_sim_s = w.sim_now()
        f.route(0)
        latest: list[dict[str, np.ndarray]] = []  # the track of the last poll

        def flown_past() -> bool:
            f.alive()
            latest[:] = [w.arrays(link)]
            a = latest[0]
            past = entered(a["q"], link) & (a["mode"] == OFFBOARD)
            return bool(past.any() and a["sim"][-1] >= a["sim"][np.argmax(past)] + FLY_S)

        def stuck() -> str:  # at the timeout: the track kept for a post-mortem, and the story
            np.savez(tmp_path / "track0.npz", routed_sim=routed_sim_s, **latest[0])
            story = _story(w, latest[0], routed_sim_s)
            return f"{FLY_S} s past the entrance ({story}):\n{f.log('onboard0')}"

        wait_for(flown_past, 90.0, stuck, poll_s=0.05)
        a = latest[0]
        past = entered(a["q"], link) & (a["mode"] == OFFBOARD)
        np.savez(tmp_path / "track0.npz", routed_sim=routed_sim_s, **a)
        k_in = int(np.argmax(past))
        after = np.arange(len(a["sim"])) >= k_in
        inside = inside_walls(a["q"][after], link)
        assert inside.all(), f"left the walls at q = {a['q'][after][~inside][0]}"
        assert (a["mode"][after] == OFFBOARD).all(), "left OFFBOARD after entry"
        flown = a["sim"] >= routed_sim_s  # from the hand-over on, entering included
        vertical = np.abs(link.walls.A[:, 2]) > 0.0
        above = np.all(a["q"][flown] @ link.walls.A[vertical].T <= link.walls.b_m[vertical], axis=1)
        assert above.all(), f"out of the link's height at q = {a['q'][flown][~above][0]}"
        settled = after & (a["sim"] >= a["sim"][k_in] + SETTLE_S)
        p = a["p"][settled]
        course_err = np.degrees(np.abs(np.arctan2(p[:, 1], p[:, 0])))  # axis = link x
        speed = np.hypot(p[:, 0], p[:, 1])
        v_hat = float(np.linalg.norm(link.v_hat_mps))
        assert course_err.max() <= 5.0, f"course off the axis by up to {course_err.max():.1f} deg"
        speed_err = np.abs(speed - v_hat)
        assert speed_err.max() <= 1.5, f"|ground speed - v_hat| up to {speed_err.max():.2f} m/s"
    roll = np.degrees(np.abs(a["roll"][a["att_sim"] >= routed_sim_s]))
    summary("px4 airplane", wall_s=round(time.monotonic() - t0, 1),
            roll_max_deg=round(float(roll.max()), 1),
            height_min_m=round(float(a["q"][flown, 2].min()) + TAKEOFF_ALT_M, 1),
            course_err_max_deg=round(float(course_err.max()), 2),
            speed_mean=round(float(speed.mean()), 2),
            speed_err_max=round(float(speed_err.max()), 2))  # fmt: skip
