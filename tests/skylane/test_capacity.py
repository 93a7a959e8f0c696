"""The capacity study: Prop. 3 by hand, the empirical simulator's verdicts, the search."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from protocols import load_link
from protocols.control import entry, safety
from skylane.capacity import study as cap
from skylane.capacity.fastpath import CellResult, Violation, entrance_lattice, simulate_cells
from skylane.commands.capacity import capacity as capacity_cmd
from skylane.commands.link import report_link

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "examples" / "paper-link.json"


@pytest.fixture(scope="module")
def link():  # type: ignore[no-untyped-def]
    return load_link(PAPER)


def test_parse_periods() -> None:
    assert cap.parse_periods("1:4") == [1.0, 2.0, 3.0, 4.0]
    assert cap.parse_periods("0.5:1.5:0.5") == [0.5, 1.0, 1.5]
    assert cap.parse_periods("20,5,10") == [5.0, 10.0, 20.0]
    for bad in ("", "a:b", "0:3", "1:3:0", "-1,2"):
        with pytest.raises(ValueError):
            cap.parse_periods(bad)


def test_certified_is_prop3_with_link_checks_lambda(link) -> None:  # type: ignore[no-untyped-def]
    periods = [2.0, 3.0, 4.0, 6.0, 7.0, 20.0, 40.0]
    c = cap.certified(link, periods, entry_speed_error_mps=2.0, max_group=16)
    rep = report_link(link, trials=64, seed=0, entry_speed_error_mps=2.0)
    assert c.lambda_s == rep.lam.max_s  # lambda as `link check` estimates it
    assert c.kappa == 2.0 and c.gamma == 0.0
    assert c.c_star == safety.safety_constants(link).c_star
    for row in c.rows:
        t, m = row["T_s"], row["M"]
        budget = c.c_star * (1.0 - c.lambda_s / t)
        if t <= c.lambda_s:
            assert m == 0
            continue
        # the largest M with M kappa <= c* (1 - lambda / T)  (gamma = 0)
        assert m == min(math.floor(budget / c.kappa), 16)
        assert m * c.kappa <= budget < (m + 1) * c.kappa or m == 16
        assert row["per_hour"] == pytest.approx(m * 3600.0 / t)
    t20 = next(r for r in c.rows if r["T_s"] == 20.0)
    assert t20["M"] == rep.m_max
    best = c.best
    assert best["per_hour"] == max(r["per_hour"] for r in c.rows)


def test_certified_with_pair_energy_matches_the_quadratic() -> None:
    # hand case: kappa = 1, gamma = 0.5, c* = 10, lambda = 2, T = 4: budget 5;
    # M + M (M - 1) / 2 <= 5  ->  M = 2 (2 + 1 = 3 <= 5; M = 3: 3 + 3 = 6 > 5)
    assert entry.m_max(1.0, 0.5, 10.0, 2.0, 4.0) == 2
    assert entry.m_max(2.0, 0.0, 8.0, 2.0, 4.0) == 2  # 4 / 2
    assert entry.m_max(2.0, 0.0, 8.0, 4.0, 4.0) == 0  # T <= lambda


def test_zero_entry_error_is_capped_by_the_slots(link) -> None:  # type: ignore[no-untyped-def]
    c = cap.certified(link, [2.0, 10.0], entry_speed_error_mps=0.0, max_group=99)
    slots = entrance_lattice(link)[0].shape[0]
    assert slots == c.slots
    for row in c.rows:
        assert row["M"] == (slots if row["T_s"] > c.lambda_s else 0)


def test_entrance_slots_are_r_star_apart_and_in_A(link) -> None:  # type: ignore[no-untyped-def]
    slots, jit = entrance_lattice(link)
    assert slots.shape[0] == 16  # 4 x 4 in the 40 m x 40 m section of A
    d = np.linalg.norm(slots[:, None] - slots[None], axis=2) + np.eye(len(slots)) * 1e9
    assert d.min() - 2 * jit * np.sqrt(2) >= link.r_star_m - 1e-9 or d.min() - 2 * jit >= (
        link.r_star_m - 1e-9
    )
    assert np.all(np.abs(slots[:, 1:]) + jit <= 20.0 + 1e-9)
    np.testing.assert_allclose(slots[:, 0], 0.0, atol=1e-5)


def test_obviously_unsafe_cell_is_flagged(link) -> None:  # type: ignore[no-untyped-def]
    # 16 vehicles every 0.1 s on the same 16 slots: groups 1 m apart, below d_min = 1.5 m
    (r,) = simulate_cells(
        link, [(16, 0.1)], duration_s=2.0, dt_s=0.05, entry_speed_error_mps=2.0, seed=0
    )
    assert not r.safe
    assert r.violation is not None and r.violation.constraint == "separation"
    assert r.violation.value < link.d_min_m
    assert r.violation.t_s <= 0.2


def test_safe_cell_passes_with_margins(link) -> None:  # type: ignore[no-untyped-def]
    safe, other = simulate_cells(
        link,
        [(2, 10.0), (1, 5.0)],
        duration_s=150.0,
        dt_s=0.5,
        entry_speed_error_mps=2.0,
        seed=3,
    )
    assert safe.safe and safe.entered == 2 * 15 and safe.exited >= 2
    assert link.v_min_mps < safe.min_speed_mps <= safe.max_speed_mps < link.v_max_mps
    # entrants start within the speed error bound and the law pulls them to v_hat
    assert safe.min_speed_mps >= 10.0 - 2.0 and safe.max_speed_mps <= 10.0 + 2.0
    assert safe.min_wall_m > link.d_b_min_m
    assert other.safe and other.entered == 30  # an independent cell of the same batch


def test_speed_violation_is_flagged(link) -> None:  # type: ignore[no-untyped-def]
    (r,) = simulate_cells(
        link, [(16, 5.0)], duration_s=5.0, dt_s=0.5, entry_speed_error_mps=9.0, seed=1
    )
    assert r.violation is not None and r.violation.constraint == "speed"
    assert r.violation.t_s == 0.0


def test_deterministic_for_a_seed(link) -> None:  # type: ignore[no-untyped-def]
    kw = dict(duration_s=40.0, dt_s=0.5, entry_speed_error_mps=2.0)
    a = simulate_cells(link, [(4, 2.0), (2, 3.0)], seed=7, **kw)  # type: ignore[arg-type]
    b = simulate_cells(link, [(4, 2.0), (2, 3.0)], seed=7, **kw)  # type: ignore[arg-type]
    c = simulate_cells(link, [(4, 2.0), (2, 3.0)], seed=8, **kw)  # type: ignore[arg-type]
    assert a == b
    assert a[0].min_speed_mps != c[0].min_speed_mps


def _fake_cell(m: int, t: float, limit_per_hour: float, dt_s: float) -> CellResult:
    rate = m * 3600.0 / t
    v = None if rate <= limit_per_hour else Violation("separation", 1.0, 1.0, 1.5)
    return CellResult(m, t, 10.0, dt_s, v, m, 0, m, None, 9.0, 11.0, 20.0)


def test_search_finds_the_frontier_and_prunes(monkeypatch, link) -> None:  # type: ignore[no-untyped-def]
    limit = 5000.0  # pretend: every cell above 5000 sUAS/h is unsafe
    ran: list[tuple[int, float]] = []

    def fake_run(lk, cells, *, workers, on_progress=None, **kw):  # type: ignore[no-untyped-def]
        if kw["dt_s"] == 0.5:  # the search (the confirmation runs at dt / 2)
            ran.extend(cells)
        return [_fake_cell(m, t, limit, kw["dt_s"]) for m, t in cells]

    monkeypatch.setattr(cap, "run_cells", fake_run)
    emp = cap.empirical(
        link,
        [1.0, 2.0, 5.0, 10.0, 40.0],
        max_group=16,
        entry_speed_error_mps=2.0,
        duration_s=10.0,
        dt_s=0.5,
        seed=0,
    )
    assert emp.best is not None
    # the best safe cell: the largest M * 3600 / T <= 5000 on the grid
    grid = [(m, t) for t in (1.0, 2.0, 5.0, 10.0, 40.0) for m in range(1, 17)]
    best = max(m * 3600 / t for m, t in grid if m * 3600 / t <= limit)
    assert emp.best.per_hour == best
    for row in emp.per_period:
        truth = min(16, math.floor(limit * row["T_s"] / 3600.0))
        if not row["pruned"]:
            assert row["M_safe"] == truth
    assert len(set(ran)) == len(ran)  # no cell runs twice
    assert [c["half_dt"]["dt_s"] for c in emp.confirm] == [0.25] * len(emp.confirm)
    # T = 40 s can carry at most 16 * 90 = 1440/h < best: never beyond its first cell
    assert sum(1 for _, t in ran if t == 40.0) <= 1


def test_cli_json_and_plot(tmp_path: Path) -> None:
    out = tmp_path / "cap.png"
    res = CliRunner().invoke(
        capacity_cmd,
        [
            str(PAPER),
            "--periods-s",
            "5,10",
            "--max-group",
            "2",
            "--hours",
            "0.01",
            "--dt-s",
            "0.5",
            "--json",
            "--plot",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    for key in ("certified_best", "empirical_best"):
        assert set(doc[key]) >= {"per_hour", "M", "T_s"}
    assert doc["grid"] and all("safe" in c for c in doc["grid"])
    assert doc["empirical_best"]["per_hour"] == max(c["per_hour"] for c in doc["grid"] if c["safe"])
    assert out.stat().st_size > 1000 and out.read_bytes()[:4] == b"\x89PNG"


def test_cli_errors_are_one_line(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    from skylane.cli import main

    assert main(["capacity", str(tmp_path / "missing.json")]) == 2
    assert main(["capacity", str(PAPER), "--periods-s", "1.3", "--dt-s", "0.5"]) == 2
    err = capsys.readouterr().err
    assert "missing.json" in err and "multiple of --dt-s" in err
