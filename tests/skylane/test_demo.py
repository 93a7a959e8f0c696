"""The demo's pieces without the transports: plan, shared clock, entry prediction, report,
and a short ``--fast`` (lockstep) run."""

from __future__ import annotations

import json
import math
import multiprocessing
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose

from onboard.guidance import GuidanceConfig, entering_acceleration
from protocols import load_link
from skylane.demo.clock import SharedClock, create
from skylane.demo.hosts import predict_entry
from skylane.demo.plan import Plan, lanes_m, make_plan
from skylane.demo.report import summarise

ROOT = Path(__file__).resolve().parents[2]
DOC = json.loads((ROOT / "examples" / "paper-link.json").read_text())


def _plan(**kw: Any) -> Plan:
    args: dict[str, Any] = dict(
        mode="fast", duration_s=180.0, speedup=4.0, per_period=2, period_s=20.0, seed=1,
        epoch_unix_s=1.8e9,
    )  # fmt: skip
    args.update(kw)
    return make_plan(DOC, **args)


def test_the_plan_is_one_group_of_m_per_period_upstream_and_round_trips(tmp_path: Path) -> None:
    plan = _plan(rogue_at_s=40.0, swap_at_s=90.0)
    groups: dict[int, list[Any]] = {}
    for v in plan.vehicles:
        groups.setdefault(v.group, []).append(v)
    assert all(len(g) == 2 for g in groups.values())
    appear = sorted({g[0].appear_s for g in groups.values()})
    assert_allclose(np.diff(appear), 20.0)
    # the last group can still reach the entrance within the run (ETA = 100 m / 10 m/s)
    assert appear[-1] + 10.0 <= 180.0 < appear[-1] + 10.0 + 20.0
    for g in groups.values():
        q = np.array([v.q_spawn_m for v in g])
        assert np.all(q[:, 0] == -plan.approach_m)  # upstream of x = 0
        assert np.linalg.norm(q[0] - q[1]) > 2 * plan.link.r_star_m  # side by side, apart
    assert plan.rogue is not None and plan.rogue.course_deg == pytest.approx(0.0)  # north: +y
    assert plan.swapped_doc()["v_hat_mps"] == [15.0, 0.0, 0.0]  # type: ignore[index]
    assert plan.link_at(89.0).speed_hat_mps == 10.0 and plan.link_at(91.0).speed_hat_mps == 15.0
    plan.write(tmp_path / "plan.json")
    assert Plan.read(tmp_path / "plan.json") == plan


@pytest.mark.parametrize("m", [1, 2, 3, 5, 9])
def test_lanes_are_distinct_and_inside_set_a(m: int) -> None:
    lanes = np.array(lanes_m(m))
    assert lanes.shape == (m, 2)
    assert len({tuple(x) for x in lanes.round(6)}) == m
    assert np.all(np.abs(lanes) <= 20.0)


def _writer(path: Path, n: int) -> None:
    clock = SharedClock(path, 100.0, 1000.0, writer=True)
    for k in range(1, n + 1):
        clock.publish(float(k), (float(k),))


def test_the_shared_clock_is_never_read_torn_or_backwards(tmp_path: Path) -> None:
    path = tmp_path / "clock.bin"
    create(path)
    reader = SharedClock(path, 100.0, 1000.0, max_ahead_s=0.0)
    assert reader.sim_s() == 0.0
    ctx = multiprocessing.get_context("fork")
    proc = ctx.Process(target=_writer, args=(path, 50_000))
    proc.start()
    seen = [reader.sim_s() for _ in range(200_000)]
    proc.join(30)
    assert proc.exitcode == 0
    assert np.all(np.diff(np.array(seen)) >= 0.0)  # a torn (zero-filled) read would drop
    assert reader.sim_s() == 50_000.0 and reader.now_unix_s() == 50_100.0
    assert reader.status()[0] == 50_000.0


def test_beats_pace_to_the_slowest(tmp_path: Path) -> None:
    path = tmp_path / "clock.bin"
    create(path)
    world = SharedClock(path, 0.0, 1.0, writer=True, max_ahead_s=0.0)
    a = SharedClock(path, 0.0, 1.0, max_ahead_s=0.0)
    world.publish(5.0)
    a.beat(0)
    world.publish(7.0)
    a.beat(1)
    assert world.slowest(2) == 5.0 and world.slowest(1) == 5.0
    assert math.isinf(world.slowest(0))


def test_entry_prediction_integrates_the_entering_law() -> None:
    link = load_link(ROOT / "examples" / "paper-link.json")  # walls |y|, |z| <= 40, d_hat_b 20
    cfg = GuidanceConfig()
    # outside the set A (|y| <= 20): steered into it, a closed-form check of the lateral
    # linear system e'' = g (-l e - e'), e = y - 20, g = 0.3, l = 0.05, e(0) = 10, e'(0) = 0
    q0, p0 = np.array([-100.0, 30.0, 0.0]), np.array([10.0, 0.0, 0.0])
    q, p, t = predict_entry(q0, p0, link, cfg, dt_s=0.01)
    assert q[0] == pytest.approx(0.0, abs=0.15)
    assert t == pytest.approx(10.0, rel=0.05)
    g, lat = cfg.enter_gain_per_s, cfg.enter_lateral_gain_per_s
    r = np.roots([1.0, g, g * lat])
    a = 10.0 * r[1] / (r[1] - r[0])
    e_t = a * np.exp(r[0] * t) + (10.0 - a) * np.exp(r[1] * t)
    assert q[1] - 20.0 == pytest.approx(float(np.real(e_t)), abs=0.1)
    u = entering_acceleration(q, p, link, cfg)
    assert p[1] < 0 < u[1]  # still moving toward A from y > 20, braking: never past its edge
    assert 20.0 < q[1] < 30.0
    # inside A it keeps its lane: side-by-side entrants are not brought together
    q1, p1, _ = predict_entry(np.array([-100.0, 15.0, -3.0]), p0, link, cfg, dt_s=0.01)
    np.testing.assert_allclose(q1[1:], [15.0, -3.0], atol=1e-12)
    np.testing.assert_allclose(p1, p0, atol=1e-12)


def test_the_report_counts_entries_exits_and_merges_violations() -> None:
    plan = _plan()
    results = {
        "wall_s": 12.0,
        "world": {
            "bin_columns": ["t_s", "inside", "min_sep_m", "min_speed_mps", "max_speed_mps",
                            "min_wall_m", "h"],
            "bins": [[0.0, 0, None, None, None, None, None], [0.5, 2, 12.0, 9.5, 10.5, 25.0, 0.3],
                     [1.0, 3, 1.2, 4.0, 11.0, 21.0, 9.0]],
            "entered": {"a": 1.0, "b": 1.0, "c": 2.0},
            "exited": {"a": 90.0},
            "inside_at_end": ["b"],
            "violations": [
                {"t_s": 1.0, "kind": "separation", "vehicle": "b", "source": "sitl truth"}
            ],
            "stats": {"sim_s": 180.0},
        },
        "ground": {"alerts": [{"rx_s": 1.1, "kind": "speed", "vehicle": "b", "value": 4.0,
                               "limit": 5.0}, {"rx_s": 2.0, "kind": "stale", "vehicle": "c"}]},
    }  # fmt: skip
    r = summarise(plan, results)
    assert (r["entered"], r["exited"], r["in_link_at_end"]) == (3, 1, 1)
    assert r["unaccounted"] == ["c"]
    assert r["rate_per_hour"] == pytest.approx(60.0)
    assert (r["min_separation_m"], r["min_speed_mps"], r["max_speed_mps"]) == (1.2, 4.0, 11.0)
    assert (r["min_wall_distance_m"], r["max_hamiltonian"]) == (21.0, 9.0)
    assert [v["source"] for v in r["violations"]] == ["sitl truth", "ground monitor"]
    assert len(r["alerts"]) == 2
    assert r["c_star"] == pytest.approx(8.4855, abs=1e-3)


@pytest.mark.timeout(240)
def test_fast_mode_flies_the_same_pieces_in_lockstep(tmp_path: Path) -> None:
    from skylane.demo.orchestrator import run
    from skylane.demo.types import DemoOptions

    report = run(DemoOptions(minutes=0.75, fast=True, out=tmp_path, plots=False))
    assert report["mode"] == "fast"
    assert report["entered"] == 4  # groups at 4 s and 24 s, each at x = 0 ten seconds later
    assert report["violations"] == []
    assert report["min_separation_m"] >= 1.5
    assert 5.0 <= report["min_speed_mps"] <= report["max_speed_mps"] <= 25.0
    assert report["admissions"] == 2
    assert report["max_hamiltonian"] <= report["c_star"]
