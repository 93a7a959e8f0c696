"""Issue 4's multi-vehicle checks with fixed-wings: ArduPlane SITL vehicles entering the paper's
link together, each with its own executor, in lockstep over real MAVLink bytes.

The SITL plane's AIRSPEED_MIN defaults to 10 m/s = |v_hat| (design.md §8): the executor clamps
its speed window to the airframe's envelope, so a vehicle ahead could not slow down to make
room. As an operator would, the vehicles' AIRSPEED_MIN is set to the link's v_min (5 m/s).

Entry as Prop. 3 assumes: on or just after the entrance face, pairwise >= r* apart, H(0) <= c*.
Each vehicle that enters first is slower than |v_hat| and has a faster one 11 m behind it in
the same column, so the pair closes inside r* and the protocol's repulsion has to act.
The paper's potential has no attraction beyond r*: once apart, a pair's distance settles where
the transient leaves it (here, tens of metres for a column pair; 11 m for the lateral
neighbours, which never interact), so "converges past r*" is checked as the final minimum
distance being >= r*. The fixed-wing speed loop lags the commanded acceleration, so H is not
monotone here (printed): the lag lets the pair overshoot in speed.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from lockstep_kit import Lockstep

from onboard.state import Phase
from protocols.control.energy import hamiltonian
from protocols.control.safety import safety_constants

GAP_M = 11.0  # > r* = 10.49 m of the paper's link
LATERAL = [(0.0, 0.0), (-GAP_M, 0.0), (GAP_M, 0.0), (0.0, -GAP_M), (0.0, GAP_M)]  # (y, z)


def _starts(count: int) -> list[tuple[tuple[float, float, float], float]]:
    """count / 2 columns: a slow leader at x = 12 m and a fast follower at x = 1 m."""
    starts = []
    for k in range(count // 2):
        y, z = LATERAL[k]
        dv = 0.6 + 0.1 * k
        starts.append(((1.0 + GAP_M, y, z), 10.0 - dv))
        starts.append(((1.0, y, z), 10.0 + dv))
    return starts


@pytest.mark.timeout(120)
@pytest.mark.parametrize("count", [2, 10])
def test_fixed_wings_entering_together_keep_separation(make_doc, count: int) -> None:  # type: ignore[no-untyped-def]
    doc = make_doc()
    starts = _starts(count)
    world = Lockstep(
        [doc],
        "arduplane",
        starts,
        ("L1",),
        sensing="adsb",
        params={"AIRSPEED_MIN": float(doc["v_min_mps"])},
    )
    link = world.links["L1"]
    q0 = np.array([q for q, _ in starts])
    p0 = np.array([[v, 0.0, 0.0] for _, v in starts])
    d0 = np.linalg.norm(q0[:, None] - q0[None], axis=-1) + np.diag(np.full(count, np.inf))
    assert d0.min() >= link.r_star_m  # Prop. 3's entry assumptions hold
    assert hamiltonian(q0, p0, link) <= safety_constants(link).c_star
    rows = world.run(40.0)
    q, p = world.in_link(rows, link)  # (T, N, 3), through the geodesy, as onboard
    d = np.linalg.norm(q[:, :, None] - q[:, None], axis=-1)
    d[:, np.arange(count), np.arange(count)] = np.inf
    min_sep = d.min(axis=(1, 2))
    speeds = np.linalg.norm(p, axis=-1)
    h = np.array([hamiltonian(q[t], p[t], link) for t in range(len(rows))])
    print(
        f"{count} fixed-wings: min separation {min_sep.min():.2f} m (d_min {link.d_min_m}), "
        f"final {min_sep[-1]:.2f} m (r* {link.r_star_m:.2f}), speeds "
        f"{speeds.min():.2f}..{speeds.max():.2f} m/s, H {h[0]:.2f} -> max {h.max():.2f} -> "
        f"{h[-1]:.3f}"
    )
    assert min_sep.min() < link.r_star_m  # the scenario does make the repulsion act
    assert min_sep.min() >= link.d_min_m
    assert min_sep[-1] >= link.r_star_m
    assert speeds.min() >= link.v_min_mps and speeds.max() <= link.v_max_mps
    assert abs(speeds[-1] - link.speed_hat_mps).max() < 0.5
    phases: list[Any] = [r["phase"] for r in rows]
    assert all(ph == [Phase.FOLLOWING] * count for ph in phases[5:])
    refusals = [a for r in world.runners for a in r.mav.store.acks if not a.accepted]
    assert refusals == []  # every GUIDED_CHANGE_SPEED inside the configured envelope
