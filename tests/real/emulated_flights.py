"""The real-firmware flight scenarios of tests/real, flown in skylane's own SITL emulation.

``.venv/bin/python tests/real/emulated_flights.py`` prints, per scenario, the numbers the
real flights report (speed error after the same settling time, least distance to the walls,
least separation, fixed-wing course error), so that docs/real-autopilots.md can put the
emulation beside the firmware. Lockstep (tests/onboard/lockstep_kit.py, on the harness
skylane.lockstep): the same runner and
executor code on the SITL's simulated clock, no sockets; a staggered entry is emulated by
withholding the protocol from a vehicle's executor until its turn (it waits in WAITING,
hovering or flying on).
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "onboard"))
from lockstep_kit import Lockstep  # noqa: E402

from onboard.state import Phase  # noqa: E402
from protocols import parse_link  # noqa: E402

DATA = ROOT / "tests" / "data" / "real"


@dataclass(frozen=True)
class Scenario:
    name: str
    link_file: str
    flavour: str
    starts: tuple[tuple[tuple[float, float, float], float], ...]  # (q in the link, speed)
    stagger_s: float
    settle_s: float
    judge_s: float


SCENARIOS = (
    # the real planes are handed over ~800-1000 m along x at ~22 m/s after TAKEOFF, 20 s
    # apart: here all at once, 20 s x 22 m/s apart along the axis (a plane without a protocol
    # would fly out of the tube while it waited)
    Scenario("arduplane x3 (20 s apart)", "arduplane-link.json", "arduplane",
             (((900.0, 0.0, 0.0), 22.0), ((460.0, 0.0, 0.0), 22.0), ((20.0, 0.0, 0.0), 22.0)),
             0.0, 25.0, 15.0),
    Scenario("arducopter x3", "arducopter-link.json", "arducopter",
             (((20.0, 0.0, 0.0), 0.0), ((5.0, 0.0, 0.0), 0.0), ((-10.0, 0.0, 0.0), 0.0)),
             0.0, 25.0, 15.0),
    Scenario("px4 quad x1", "px4-mc-link.json", "px4-multicopter",
             (((0.0, 0.0, 0.0), 0.0),), 0.0, 5.0, 30.0),
    Scenario("px4 quad x3 (20 s apart)", "px4-mc-link.json", "px4-multicopter",
             (((0.0, 0.0, 0.0), 0.0), ((0.0, 8.0, 0.0), 0.0), ((0.0, -8.0, 0.0), 0.0)),
             20.0, 5.0, 30.0),
    Scenario("px4 fixed-wing x1", "px4-fw-link.json", "px4-fixedwing",
             (((0.0, 0.0, 0.0), 13.0),), 0.0, 10.0, 40.0),
)  # fmt: skip


def fly(sc: Scenario) -> dict[str, Any]:
    """Fly one scenario in lockstep; its numbers (the real tests' definitions)."""
    doc = json.loads((DATA / sc.link_file).read_text())
    link = parse_link(doc)
    n = len(sc.starts)
    world = Lockstep([doc], sc.flavour, list(sc.starts), (link.link_id,))
    offers = [r.pending_offers for r in world.runners]
    for r in world.runners[1:]:
        r.pending_offers = []
    t_wall = time.monotonic()
    rows: list[dict[str, Any]] = []
    entered: list[float | None] = [None] * n
    total_s = sc.stagger_s * (n - 1) + 60.0 + sc.settle_s + sc.judge_s
    while world.sitl.time_s < total_s:
        t = world.sitl.time_s
        for k, r in enumerate(world.runners):  # the protocol at the vehicle's turn
            if k and offers[k] and t >= k * sc.stagger_s:
                r.pending_offers, offers[k] = offers[k], []
        rows += world.run(1.0)
        for k, r in enumerate(world.runners):
            if entered[k] is None and r.state.phase is Phase.FOLLOWING:
                entered[k] = world.sitl.time_s
        if (
            all(e is not None for e in entered)
            and world.sitl.time_s
            >= max(e for e in entered if e is not None) + sc.settle_s + sc.judge_s
        ):
            break
    q, p = world.in_link(rows, link)  # (T, N, 3)
    t = np.array([row["t"] for row in rows])
    out: dict[str, Any] = {
        "scenario": sc.name,
        "lockstep_wall_s": round(time.monotonic() - t_wall, 1),
    }
    v_hat = float(np.linalg.norm(link.v_hat_mps))
    per = []
    for k in range(n):
        t_in = entered[k]
        if t_in is None:
            per.append({"entered": False})
            continue
        after = t >= t_in
        judged = t >= t_in + sc.settle_s
        d_in = link.walls.b_m - q[after, k] @ link.walls.A.T
        speed = np.hypot(p[judged, k, 0], p[judged, k, 1])
        m = {
            "speed_err_max_mps": round(float(np.max(np.abs(speed - v_hat))), 2),
            "speed_mean_mps": round(float(speed.mean()), 2),
            "min_wall_distance_m": round(float(d_in.min()), 1),
        }
        if sc.flavour == "px4-fixedwing":
            course = np.degrees(np.abs(np.arctan2(p[judged, k, 1], p[judged, k, 0])))
            m["course_err_max_deg"] = round(float(course.max()), 2)
        per.append(m)
    out["vehicles"] = per
    if n > 1:
        least = math.inf
        for a in range(n):
            for b in range(a + 1, n):
                ta, tb = entered[a], entered[b]
                if ta is None or tb is None:
                    continue
                both = t >= max(ta, tb)
                d = np.linalg.norm(q[both, a] - q[both, b], axis=1)
                least = min(least, float(d.min()))
        out["min_separation_m"] = round(least, 2)
    return out


def main() -> None:
    for sc in SCENARIOS:
        print(json.dumps(fly(sc)))


if __name__ == "__main__":
    main()
