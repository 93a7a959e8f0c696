"""Issue 19 item 1: the airframe-aware analysis (skylane.analysis, `link check --airframe`).

The double integrator's airframe-aware lambda is today's estimate_lambda to the bit; the
fitted ArduPlane loop's H overshoot (max_t H(t)/H(t0), what `link check --airframe` reports
as growth) matches the SITL's own closed loop (the lockstep: sitl.core's ArduPlane
emulation and model, each vehicle with its own executor over MAVLink bytes) within 10 %.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from protocols import load_document
from protocols.control import entry
from protocols.control.energy import hamiltonian
from protocols.control.lam import estimate_lambda, initial_groups
from protocols.control.safety import safety_constants
from skylane.analysis.airframes import NAMES, UnknownAirframe, airframe
from skylane.analysis.certify import analyse_link
from skylane.analysis.trials import airframe_lambda, certified_m, fly_groups
from skylane.commands.link import link as link_group
from tests.onboard.lockstep_kit import Lockstep

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "examples" / "paper-link.json"


@pytest.fixture(scope="module")
def paper():  # type: ignore[no-untyped-def]
    return load_document(PAPER)


def test_double_integrator_lambda_is_todays_estimate(paper) -> None:  # type: ignore[no-untyped-def]
    today = estimate_lambda(paper, trials=12, seed=5, horizon_s=30.0)
    af = airframe_lambda(paper, airframe("double-integrator"), trials=12, seed=5, horizon_s=30.0)
    assert af.lam == today  # every field: max, p90, median, min, at_horizon, ...
    assert af.growth_max <= 1.0 + 1e-6  # dH/dt <= 0: H never grows (RK4 error only)
    # and Prop. 3 with it is today's M_max
    assert certified_m(2.0, 0.0, 8.4855, af, 20.0) == entry.m_max(2.0, 0.0, 8.4855,
                                                                   today.max_s, 20.0)  # fmt: skip


GAP_M = 11.0


def _column_pair() -> list[tuple[tuple[float, float, float], float]]:
    """tests/onboard/test_fixed_wing_swarm.py's pair: a slow leader, a fast follower 11 m behind."""
    return [((1.0 + GAP_M, 0.0, 0.0), 9.4), ((1.0, 0.0, 0.0), 10.6)]


def _six_in_the_tube(link):  # type: ignore[no-untyped-def]
    """A six-vehicle trial of lam.py's (seed 0, trial 44: spread over y and z, pairs inside
    r*), its speed errors along the link only (the lockstep starts vehicles level)."""
    sizes = [(1, 2, 3, 4, 6)[k % 5] for k in range(64)]
    q0, p0, _ = initial_groups(link, sizes, safety_constants(link).c_star,
                               np.random.default_rng(0))  # fmt: skip
    q, p = q0[44][:6].copy(), p0[44][:6]
    q[:, 0] -= q[:, 0].min() - 1.0  # just inside the entrance
    return [(tuple(map(float, q[i])), float(p[i, 0])) for i in range(6)]


@pytest.mark.timeout(120)
@pytest.mark.parametrize(("case", "seconds"), [("column pair", 10.0), ("six in the tube", 20.0)])
def test_arduplane_overshoot_matches_the_sitl_closed_loop(paper, case: str, seconds: float) -> None:  # type: ignore[no-untyped-def]
    doc = json.loads(PAPER.read_text())
    starts = _column_pair() if case == "column pair" else _six_in_the_tube(paper)
    world = Lockstep([doc], "arduplane", starts, ("L1",), sensing="adsb",
                     params={"AIRSPEED_MIN": float(doc["v_min_mps"])})  # fmt: skip
    link = world.links["L1"]
    rows = world.run(seconds)
    q, p = world.in_link(rows, link)
    h_sitl = np.array([hamiltonian(q[k], p[k], link) for k in range(len(rows))])
    # the fast loop from the lockstep's first sample (the executors engaged by then)
    n = q.shape[1]
    _, h_fast = fly_groups(airframe("arduplane", link), link, q[0][None], p[0][None],
                           np.ones((1, n), dtype=bool), dt_s=0.05, horizon_s=seconds)  # fmt: skip
    growth_sitl = h_sitl.max() / h_sitl[0]
    growth_fast = h_fast[:, 0].max() / h_fast[0, 0]
    print(f"{case}: H0 {h_sitl[0]:.3f}, SITL max {h_sitl.max():.3f} ({growth_sitl:.2f}x),"
          f" fast max {h_fast.max():.3f} ({growth_fast:.2f}x)")  # fmt: skip
    assert growth_sitl > 2.0  # the lag does make H grow (the double integrator's cannot)
    assert growth_fast == pytest.approx(growth_sitl, rel=0.10)


def test_lagging_loops_raise_lambda_and_shrink_capacity(paper) -> None:  # type: ignore[no-untyped-def]
    di = analyse_link(paper, "double-integrator", trials=10, entry_copies=0)
    plane = analyse_link(paper, "arduplane", trials=10, entry_copies=2, entry_duration_s=60.0)
    assert plane.lam.growth_max > 1.5 > di.lam.growth_max
    assert plane.lam.lam.max_s > di.lam.lam.max_s
    assert plane.m_max <= di.m_max
    assert plane.capacity.certified_per_hour <= di.capacity.certified_per_hour
    # the verdict is what the numbers say, and a margin is offered when it does not hold
    assert plane.holds == (plane.m_max >= plane.m_link and plane.entry_h_max <= 8.4855
                           and not plane.entry_violations)  # fmt: skip
    if not plane.holds:
        assert plane.verdict.startswith("does not hold")
        assert plane.margins.c_star_needed > 0.0
        assert plane.margins.m_at_period == plane.m_max


@pytest.mark.parametrize("name", NAMES)
def test_every_airframe_flies_the_paper_link(paper, name: str) -> None:  # type: ignore[no-untyped-def]
    est = airframe_lambda(paper, airframe(name, paper), trials=5, horizon_s=10.0)
    assert np.isfinite(est.lam.max_s) and est.lam.max_s > 0.0
    assert est.growth_max >= 1.0 - 1e-6  # H at t0 is one of the samples


def test_unknown_airframe_is_a_user_error() -> None:
    with pytest.raises(UnknownAirframe, match="expected one of"):
        airframe("cessna")


def test_cli_reports_the_airframe_in_json() -> None:
    res = CliRunner().invoke(link_group, ["check", str(PAPER), "--json", "--trials", "4",
                                          "--airframe", "arducopter", "--entry-copies", "1",
                                          "--entry-duration-s", "30"])  # fmt: skip
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    a = doc["airframes"]["arducopter"]["links"][0]
    assert a["airframe"] == "arducopter" and a["link"] == "L1"
    assert a["lambda_s"]["trials"] == 4
    assert a["verdict"].startswith(("holds", "does not hold"))
    assert doc["c_star"] == pytest.approx(a["c_star"])  # the same link, the same c*
    bad = CliRunner().invoke(link_group, ["check", str(PAPER), "--airframe", "cessna"])
    assert bad.exit_code == 2 and "cessna" in bad.output


def test_capacity_with_an_airframe_prints_certified_and_empirical() -> None:
    from skylane.commands.capacity import capacity

    args = [str(PAPER), "--json", "--periods-s", "10,20", "--max-group", "3", "--hours",
            "0.01"]  # fmt: skip
    res = CliRunner().invoke(capacity, [*args, "--airframe", "arduplane"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output[res.output.index("{") :])
    assert doc["airframe"] == "arduplane" and doc["growth"] > 1.0
    lam_di = estimate_lambda(load_document(PAPER)).max_s
    assert doc["lambda_s"] > lam_di  # ArduPlane's loop converges slower
    for cert, emp in zip(doc["certified"], doc["empirical"], strict=True):
        assert cert["T_s"] == emp["T_s"]
        # Prop. 3 with a longer lambda and c*/growth: not above the double integrator's M
        di = entry.m_max(doc["kappa"], 0.0, doc["c_star"], lam_di, cert["T_s"])
        assert cert["M"] <= min(di, 3)
    assert all(c["entered"] > 0 for c in doc["grid"])  # every cell flew entrants
    assert {c["period_s"] for c in doc["grid"]} <= {10.0, 20.0}


def test_junction_transition_under_an_airframe() -> None:
    from protocols import parse_link
    from skylane.analysis.certify import analyse_junction

    doc = json.loads(PAPER.read_text())
    up = parse_link(doc)
    slow = parse_link(dict(doc, link="L2", v_hat_mps=[7.0, 0.0, 0.0]))
    down = analyse_link(slow, "arduplane", trials=6, entry_copies=0, lambda_horizon_s=20.0)
    same = analyse_junction(up, up, analyse_link(up, "arduplane", trials=6, entry_copies=0,
                                                 lambda_horizon_s=20.0),
                            up.v_hat_mps, horizon_s=20.0)  # fmt: skip
    step = analyse_junction(up, slow, down, up.v_hat_mps, horizon_s=20.0)
    assert same.kappa == 0.0 and step.kappa == pytest.approx(4.5)  # 1/2 |10 - 7|^2
    # M entrants 3 m/s too fast: H starts at M kappa and the loop's peak is at least that
    assert step.h_max >= step.m_link * step.kappa - 1e-9
    assert step.m_max == certified_m(step.kappa, step.gamma, step.c_star, down.lam,
                                     slow.entry_period_s)  # fmt: skip
    assert ("ok" in step.verdict) == (step.m_max >= step.m_link and step.h_max <= step.c_star)


def test_the_analysis_carries_certified_and_empirical_capacity(paper) -> None:  # type: ignore[no-untyped-def]
    a = analyse_link(paper, "arducopter", trials=4, entry_copies=0, empirical_periods_s=(10.0,),
                     empirical_hours=0.005, max_group=3)  # fmt: skip
    cap = a.capacity
    assert cap.empirical_per_hour is not None and cap.empirical_period_s == 10.0
    assert cap.empirical_per_hour == cap.empirical_m * 360.0 <= 3 * 360.0
    assert cap.cells and all(c.safe == (c.violation is None) for c in cap.cells)
    assert a.as_json()["capacity"]["empirical_per_hour"] == cap.empirical_per_hour
