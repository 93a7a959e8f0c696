"""Issue 19 item 2: `skylane link design` on the paper's tube (a small grid, few trials).

The chosen protocol passes `link check --airframe` from its document alone, its certified
capacity is printed with the empirical one, and the executors flying it in `skylane demo
--fast` (the lockstep SITL, each vehicle with its own executor, the ground's admission and
monitor) break no constraint.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from protocols import load_document
from protocols.control.potentials import wall_distances_m
from skylane.analysis.airframes import airframe
from skylane.analysis.design import Candidate, choose, pareto, speed_bounds
from skylane.capacity.fastpath import entrance_lattice
from skylane.cli import main
from skylane.commands.link import link as link_group
from tests.onboard.lockstep_kit import Lockstep

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "examples" / "paper-link.json"
TRIALS = "8"
SMALL = ["--speeds", "1", "--d-hat-m", "10,15", "--d-hat-b-m", "15", "--k-per-s", "0.3",
         "--eps", "0.9", "--search-trials", "4", "--trials", TRIALS, "--confirm-copies", "1",
         "--confirm-s", "40", "--empirical-hours", "0.005", "--period-min-s", "5"]  # fmt: skip


@pytest.fixture(scope="module")
def designed(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:  # type: ignore[type-arg]
    out = tmp_path_factory.mktemp("design") / "designed.json"
    res = CliRunner().invoke(link_group, ["design", str(PAPER), "--airframe", "arduplane",
                                          "--d-min-m", "1.5", "--out", str(out), "--json",
                                          *SMALL])  # fmt: skip
    assert res.exit_code == 0, res.output
    return json.loads(res.output[res.output.index("{\n") :]), out


def test_the_chosen_protocol_passes_link_check(designed) -> None:  # type: ignore[no-untyped-def]
    report, out = designed
    link = load_document(out)  # a valid skylane.link/1 document (what `protocol sign` takes)
    chosen = report["chosen"]
    assert link.entries_per_period == chosen["M"] and link.entry_period_s == chosen["T_s"]
    assert link.d_min_m == 1.5 and link.speed_hat_mps == pytest.approx(chosen["v_hat_speed_mps"])
    res = CliRunner().invoke(link_group, ["check", str(out), "--json", "--trials", TRIALS,
                                          "--airframe", "arduplane", "--entry-copies", "1",
                                          "--entry-duration-s", "40"])  # fmt: skip
    assert res.exit_code == 0, res.output
    check = json.loads(res.output)["airframes"]["arduplane"]["links"][0]
    assert check["holds"], check["verdict"]
    assert check["m_max"] >= link.entries_per_period


def test_certified_is_printed_with_the_empirical(designed) -> None:  # type: ignore[no-untyped-def]
    report, _ = designed
    chosen = report["chosen"]
    assert chosen["certified_per_hour"] == pytest.approx(chosen["M"] * 3600.0 / chosen["T_s"])
    assert chosen["certified_per_hour"] > report["baseline"]["paper_per_hour"]  # above 360/h
    emp = report["empirical"]["arduplane"]
    assert emp is not None and emp["T_s"] == chosen["T_s"]
    assert emp["M"] >= chosen["M"]  # what Prop. 3 certifies flies safely
    # the Pareto set: no member beaten on all three axes by another
    front = report["pareto"]
    for a in front:
        ka = (a["certified_per_hour"], a["separation_margin_m"], -a["peak_accel_mps2"])
        for b in front:
            kb = (b["certified_per_hour"], b["separation_margin_m"], -b["peak_accel_mps2"])
            assert not (all(x >= y for x, y in zip(kb, ka, strict=True)) and kb != ka)


@pytest.mark.timeout(120)
def test_executors_fly_the_designed_protocol_without_violations(designed) -> None:  # type: ignore[no-untyped-def]
    """Two periods' groups in the lockstep SITL (skylane/lockstep.py), each vehicle with its
    own ArduPlane executor: the second group one period upstream, entering a period later.
    `skylane demo --fast --link` on the same document is the long run (docs/paper-notes.md)."""
    report, out = designed
    doc = json.loads(out.read_text())
    link = load_document(out)
    m, period = link.entries_per_period, link.entry_period_s
    slots, _ = entrance_lattice(link)
    speed = link.speed_hat_mps
    starts = [((float(q[0]) + 1.0 - g * period * speed, float(q[1]), float(q[2])),
               speed + (0.5 if k % 2 else -0.5))
              for g in range(2) for k, q in enumerate(slots[:m])]  # fmt: skip
    world = Lockstep([doc], "arduplane", starts, (link.link_id,), sensing="adsb",
                     params={"AIRSPEED_MIN": link.v_min_mps + 1.0})  # fmt: skip
    rows = world.run(period + 25.0)
    q, p = world.in_link(rows, link)
    inside = q[:, :, 0] >= 0.0  # once in the tube
    d = np.linalg.norm(q[:, :, None] - q[:, None], axis=-1)
    d[:, np.arange(len(starts)), np.arange(len(starts))] = np.inf
    speeds = np.linalg.norm(p, axis=-1)
    walls = np.stack([wall_distances_m(q[k], link).min(axis=1) for k in range(len(rows))])
    assert inside[-1].all()  # both groups entered
    assert d.min() >= link.d_min_m
    assert speeds[inside].min() >= link.v_min_mps and speeds[inside].max() <= link.v_max_mps
    assert walls[inside].min() >= link.d_b_min_m
    assert len(report["confirm"]["arduplane"]["entry_violations"]) == 0


def _c(rate: float, r_star: float, peak: float) -> Candidate:
    return Candidate(10.0, 10.0, 15.0, 0.3, 0.9, c_star=8.0, r_star_m=r_star, slots=9,
                     peak_accel_mps2=peak, m=2, period_s=10.0, certified_per_hour=rate)  # fmt: skip


def test_pareto_and_choice() -> None:
    a, b, c = _c(1000.0, 10.0, 1.0), _c(800.0, 15.0, 1.0), _c(700.0, 9.0, 1.5)  # c: dominated
    infeasible = Candidate(10.0, 1.0, 1.0, 0.1, 0.9, why_not="c1* = 0")
    front = pareto([a, b, c, infeasible], 1.5)
    assert front == [a, b]
    assert choose(front, 1.5, None) is a  # the most capacity
    assert choose(front, 1.5, 750.0) is b  # meets the demand with the larger margin
    assert choose(front, 1.5, 5000.0) is a  # nothing meets it: the most capacity
    assert math.isclose(b.separation_margin_m(1.5), 13.5)


def test_airframes_without_a_common_speed_are_refused(capsys: pytest.CaptureFixture[str]) -> None:
    tube = load_document(PAPER)
    lo, hi = speed_bounds(tube, [airframe("arduplane", tube)])
    assert 5.0 < lo <= hi < 25.0
    code = main(["link", "design", str(PAPER), "--airframe", "arducopter", "--airframe",
                 "px4-fixed-wing", "--d-min-m", "1.5"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2
    assert "no |v_hat| fits" in err and "Traceback" not in err and len(err.splitlines()) == 1
