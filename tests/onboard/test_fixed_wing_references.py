"""Fixed-wing climb and altitude targets are references integrated from the protocol's u_z.

Taken from the measured state instead (climb ``w + u_z lead``, altitude ``alt + climb lead``),
they told an altitude-holding autopilot to descend whenever it sank: the real PX4 airplane's
TECS, given a carrot below it, sank at ~1.8 m/s for 12 s (docs/real-autopilots.md).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from onboard.guidance import GuidanceConfig, to_guidance
from onboard.types import OwnTelemetry
from protocols import load_link

ROOT = Path(__file__).resolve().parents[2]
LINK = load_link(ROOT / "examples" / "paper-link.json")  # v_hat (10, 0, 0): link z is up
CFG = GuidanceConfig(fixed_wing=True)
WINDOW = (LINK.v_min_mps, LINK.v_max_mps)
DT = 0.05


def _telemetry(t_s: float, alt_m: float, climb_mps: float) -> OwnTelemetry:
    o = LINK.origin  # the link's x is east here: fly east at |v_hat|
    return OwnTelemetry(t_s, o.lat_deg, o.lon_deg, alt_m, (0.0, LINK.speed_hat_mps, -climb_mps))


def _fly(
    u_z: float | None, climb_of: str, seconds: float = 20.0
) -> tuple[list[float], list[float], list[float]]:
    """Steps of to_guidance; the 'autopilot' either follows the references exactly
    (climb_of="ref") or sinks at 1.8 m/s whatever it is told ("sink"). Returns the measured
    altitude, the altitude target (alt_m) and the climb target, per step."""
    alt, w = 300.0, (0.0 if climb_of == "ref" else -1.8)
    climb_ref = alt_ref = None
    alts, targets, climbs = [], [], []
    for k in range(int(seconds / DT)):
        t = k * DT
        tel = _telemetry(t, alt, w)
        p = np.array([LINK.speed_hat_mps, 0.0, w])
        uz = -CFG.enter_gain_per_s * w if u_z is None else u_z  # the entering law's vertical
        u = np.array([0.0, 0.0, uz])
        g = to_guidance(u, tel, p, LINK, WINDOW, CFG, t, climb_ref_mps=climb_ref,
                        alt_ref_m=alt_ref, dt_s=DT if k else 0.0)  # fmt: skip
        alts.append(alt)
        targets.append(g.alt_m)
        climbs.append(g.climb_mps)
        climb_ref, alt_ref = g.climb_mps, g.alt_m - g.climb_mps * g.lead_s
        if climb_of == "ref":  # a perfect autopilot: at the reference after each step
            w, alt = climb_ref, alt_ref + climb_ref * DT
        else:
            w, alt = -1.8, alt - 1.8 * DT
    return alts, targets, climbs


def test_a_perfect_autopilot_flies_the_double_integrator_lead_ahead() -> None:
    """From level flight under a constant u_z = a: the climb target starts a lead ahead
    (``w + a lead``, as the speed target does) and then integrates a, so climb
    a (t + lead) and height a t^2 / 2 + a lead t."""
    a, lead = 0.4, CFG.lead_s
    alts, _, climbs = _fly(a, "ref", seconds=4.0)
    t = (len(alts) - 1) * DT
    assert climbs[-1] == pytest.approx(a * (t + lead), rel=1e-9)
    assert alts[-1] - alts[0] == pytest.approx(a * t * t / 2 + a * lead * t, rel=0.03)


def test_a_sink_it_did_not_ask_for_becomes_an_altitude_error_to_close() -> None:
    alts, targets, climbs = _fly(None, "sink")
    err = np.array(targets) - np.array(alts)
    # the target does not follow the airplane down: after the first seconds it lies above
    # it (climb back), and never further than the band plus a lead of climb
    assert err[0] == pytest.approx(-1.8 * (1 - CFG.enter_gain_per_s) * CFG.lead_s, abs=0.2)
    assert (err[int(5.0 / DT) :] > 0.0).all()
    assert err.max() <= CFG.alt_band_m + CFG.climb_max_mps * CFG.lead_s + 1e-9
    assert climbs[-1] > 0.0  # and the climb target asks to climb
    assert min(climbs) >= -1.8 - CFG.climb_band_mps - 1e-9  # within the band of the measured


def test_without_references_the_target_followed_the_sink() -> None:
    """The old form, the first step of every flight and after a gap: the target is below
    an airplane that sinks, whatever the protocol's u_z."""
    tel = _telemetry(0.0, 300.0, -1.8)
    g = to_guidance(np.array([0.0, 0.0, 0.54]), tel, np.array([LINK.speed_hat_mps, 0.0, -1.8]),
                    LINK, WINDOW, CFG, 0.0)  # fmt: skip
    assert g.alt_m < 300.0 and g.climb_mps == pytest.approx(-1.8 + 0.54 * CFG.lead_s)
    assert math.isclose(g.alt_m, 300.0 + g.climb_mps * CFG.lead_s)
