"""The fixed-wing speed reference flies the law's own speed profile: no wind-up behind a lag.

The reference used to integrate the law's along-track acceleration taken at the *measured*
speed. Behind an airspeed loop that lags (the SITL's ArduPlane: first order, tau 2 s) the
law kept asking for the full acceleration while the airframe caught up, so the reference
ran ahead: in a 30-minute lossy demo entrants at 8.2 m/s overshot v_hat = 10 m/s to
10.9 m/s while the law asked to slow down, and the ground's monitor raised `malfunction`
alerts on them (issue 18). Now it integrates the law at the reference speed
(``speed_gain_per_s``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from onboard.guidance import GuidanceConfig, to_guidance
from onboard.types import OwnTelemetry
from protocols import load_link
from protocols.control.kinematics import FixedWingLimits

ROOT = Path(__file__).resolve().parents[2]
LINK = load_link(ROOT / "examples" / "paper-link.json")  # v_hat (10, 0, 0): link x is east
LIMITS = FixedWingLimits(v_min_mps=5.0, v_max_mps=30.0, bank_max_rad=np.radians(45),
                         climb_max_mps=5.0, sink_max_mps=5.0, accel_max_mps2=3.0)  # fmt: skip
CFG = GuidanceConfig(fixed_wing=True, limits=LIMITS)
WINDOW = (LINK.v_min_mps, LINK.v_max_mps)
# the SITL's ArduPlane airspeed loop: first order, and TECS's ramp of the speed demand
# (sitl/models.py tau_airspeed_s, airspeed_accel_max_mps2 fitted to the real SITL)
DT, TAU_S, RAMP_MPS2 = 0.05, 2.0, 0.6


def _enter(speed_gain_per_s: float, v0: float = 8.2, seconds: float = 40.0) -> np.ndarray:
    """Speeds of a fixed-wing under the entering law's along-track part g (|v_hat| - v),
    commanded through to_guidance's speed reference, flown by a lagging airspeed loop."""
    g, v_hat = CFG.enter_gain_per_s, LINK.speed_hat_mps
    o = LINK.origin
    v, ref = v0, None
    speeds = []
    for k in range(int(seconds / DT)):
        tel = OwnTelemetry(k * DT, o.lat_deg, o.lon_deg, o.alt_m, (0.0, v, 0.0))
        u = np.array([g * (v_hat - v), 0.0, 0.0])
        out = to_guidance(u, tel, np.array([v, 0.0, 0.0]), LINK, WINDOW, CFG, k * DT,
                          speed_ref_mps=ref, dt_s=DT if ref is not None else 0.0,
                          speed_gain_per_s=speed_gain_per_s)  # fmt: skip
        ref = out.speed_mps
        v += min(max((ref - v) / TAU_S, -RAMP_MPS2), RAMP_MPS2) * DT
        speeds.append(v)
    return np.array(speeds)


def test_an_entrant_below_v_hat_reaches_it_without_overshoot() -> None:
    speeds = _enter(CFG.enter_gain_per_s)
    assert speeds.max() <= LINK.speed_hat_mps + 0.02
    assert speeds[-1] == pytest.approx(LINK.speed_hat_mps, abs=0.05)


def test_integrating_the_law_at_the_measured_speed_overshoots() -> None:
    """The cause, kept as a check that the test above can fail: without the law's gain on the
    reference, the same entrant overshoots v_hat (here by 0.14 m/s; in the lossy demo, with
    its lost and late setpoints, by 0.9 m/s)."""
    assert _enter(0.0).max() > LINK.speed_hat_mps + 0.1
