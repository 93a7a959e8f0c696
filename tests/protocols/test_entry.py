"""Prop. 3: M_max, certified sUAS/h, entry-group kappa/gamma and junction transitions."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from protocols.control.entry import (
    M_CAP,
    best_period,
    certified_per_hour,
    group_kappa_gamma,
    interpolate_v_hat,
    m_max,
    transition,
)
from protocols.control.potentials import psi, sigma_norm_of_distance
from protocols.document import frames
from protocols.document.link import Link, frozen_array

C1 = 8.485460926659039  # c* of Table 1 (= c1*)


@pytest.mark.parametrize(
    ("kappa", "gamma", "c_star", "lam", "period", "expected"),
    [
        (2.0, 0.0, C1, 0.0, 20.0, 4),  # floor(8.4855 / 2)
        (2.0, 0.0, C1, 3.0, 20.0, 3),  # budget 8.4855 * 0.85 = 7.21
        (2.0, 0.0, C1, 10.0, 20.0, 2),  # budget 4.24: the paper's "2 every 20 s"
        (2.0, 0.0, C1, 20.0, 20.0, 0),  # T <= lambda
        (2.0, 0.0, C1, 25.0, 20.0, 0),
        (1.0, 1.0, 9.0, 0.0, 20.0, 3),  # M + M(M-1) = M^2 <= 9: the bound is inclusive
        (1.0, 1.0, 8.999, 0.0, 20.0, 2),
        (9.0, 0.0, C1, 0.0, 20.0, 0),  # one vehicle already brings more than c*
        (0.0, 0.5, 4.0, 0.0, 20.0, 3),  # 0.5 M (M-1) <= 4
        (0.0, 0.0, C1, 3.0, 20.0, M_CAP),  # nothing bounds M
    ],
)
def test_m_max_cases(
    kappa: float, gamma: float, c_star: float, lam: float, period: float, expected: int
) -> None:
    assert m_max(kappa, gamma, c_star, lam, period) == expected


def test_m_max_is_the_largest_admissible_integer() -> None:
    rng = np.random.default_rng(1)
    for _ in range(500):
        kappa, gamma = rng.uniform(0.01, 5.0), rng.choice([0.0, rng.uniform(0.0, 2.0)])
        c_star, lam, period = rng.uniform(0.5, 50.0), rng.uniform(0, 10), rng.uniform(1, 40)
        m = m_max(kappa, gamma, c_star, lam, period)
        budget = c_star * (1 - lam / period)
        if period <= lam:
            assert m == 0
            continue
        assert m * kappa + m * (m - 1) * gamma <= budget
        assert (m + 1) * kappa + (m + 1) * m * gamma > budget
    with pytest.raises(ValueError):
        m_max(-1.0, 0.0, C1, 0.0, 20.0)


def test_certified_per_hour_and_best_period() -> None:
    assert certified_per_hour(2.0, 0.0, C1, 10.0, 20.0) == pytest.approx(360.0)  # the paper
    t_best, m_best, rate = best_period(2.0, 0.0, C1, 3.0)
    grid = np.round(np.arange(0.1, 120.0 + 0.05, 0.1), 9)
    rates = [m_max(2.0, 0.0, C1, 3.0, t) * 3600.0 / t for t in grid]
    assert rate == pytest.approx(max(rates))
    assert t_best == pytest.approx(grid[int(np.argmax(rates))])
    assert m_best == m_max(2.0, 0.0, C1, 3.0, t_best) and rate > certified_per_hour(
        2.0, 0.0, C1, 3.0, 20.0
    )
    assert np.isnan(best_period(100.0, 0.0, C1, 3.0)[0])


def test_group_kappa_gamma(paper_link: Link) -> None:
    v = paper_link.v_hat_mps
    kappa, gamma = group_kappa_gamma(np.zeros((1, 3)), v + np.array([[2.0, 0.0, 0.0]]), paper_link)
    assert (kappa, gamma) == (pytest.approx(2.0), 0.0)  # inside A: no wall energy
    q = np.array([[0.0, 0.0, 0.0], [6.0, 0.0, 0.0], [0.0, 30.0, 0.0]])
    p = np.array([v + np.array([1.0, 0.0, 0.0]), v, v])
    kappa, gamma = group_kappa_gamma(q, p, paper_link)
    # vehicle 2 sits 10 m from the +y wall: psi_b(10) = log cosh(-10); vehicle 0 has 1/2
    assert kappa == pytest.approx(max(0.5, float(np.log(np.cosh(10.0)))))
    assert gamma == pytest.approx(0.5 * float(psi(sigma_norm_of_distance(6.0, 0.9), 10.0)))
    with pytest.raises(ValueError):
        group_kappa_gamma(np.zeros((2, 3)), np.zeros((3, 3)), paper_link)


def with_speed(link: Link, vx: float, **changes: float) -> Link:
    return dataclasses.replace(link, v_hat_mps=frozen_array([vx, 0.0, 0.0]), **changes)


def test_transition_identical_links_is_unbounded(paper_link: Link) -> None:
    tr = transition(paper_link, paper_link, lambda_s=3.0)
    assert (tr.kappa, tr.gamma, tr.m_max) == (0.0, 0.0, M_CAP)
    assert tr.verdict.startswith("ok") and tr.ramps_needed == 0


def test_transition_small_speed_step_is_ok(paper_link: Link) -> None:
    tr = transition(with_speed(paper_link, 12.0), paper_link, lambda_s=3.0)
    assert tr.kappa == pytest.approx(2.0) and tr.gamma == 0.0
    assert tr.m_max == 3 and tr.verdict == "ok (M_max = 3)" and tr.suggested_v_hat_mps is None


def test_transition_fast_to_slow_needs_a_ramp(paper_link: Link) -> None:
    tr = transition(with_speed(paper_link, 14.0), paper_link, lambda_s=3.0)
    assert tr.kappa == pytest.approx(8.0) and tr.m_max == 0
    assert tr.verdict == "needs a ramp link" and tr.ramps_needed == 1
    assert tr.suggested_v_hat_mps is not None
    assert_allclose(tr.suggested_v_hat_mps, [12.0, 0.0, 0.0])
    # each leg of the ramp (kappa = 2) admits M_max = 3
    assert m_max(2.0, 0.0, C1, 3.0, 20.0) >= 2
    fast = with_speed(paper_link, 25.0, v_max_mps=30.0, v_min_mps=10.0)
    far = transition(fast, paper_link, lambda_s=3.0)
    assert far.verdict == "needs a ramp link" and far.suggested_v_hat_mps is None
    assert far.ramps_needed is not None and far.ramps_needed > 1


def test_transition_gamma_uses_the_upstream_spacing(paper_link: Link) -> None:
    tight = dataclasses.replace(paper_link, d_hat_m=6.0)
    tr = transition(tight, paper_link, lambda_s=3.0)
    assert tr.gamma == pytest.approx(0.5 * np.log(np.cosh(6.0 - 10.0)))


def test_transition_compares_v_hat_in_one_frame(paper_link: Link) -> None:
    """A downstream link whose x-axis points north (yaw 0) after an east-bound link (yaw 90):
    both fly (10, 0, 0) in their own frames, which raw vectors would call kappa = 0."""
    north = dataclasses.replace(paper_link, yaw_deg=0.0)
    in_up = frames.link_to_link_vectors(north.v_hat_mps[None, :], north, paper_link)[0]
    assert_allclose(in_up, [0.0, 10.0, 0.0], atol=1e-6)
    raw = transition(paper_link, north, lambda_s=3.0)
    common = transition(paper_link, north, lambda_s=3.0, v_hat2_in_link1_mps=in_up)
    assert raw.kappa == 0.0 and common.kappa == pytest.approx(100.0, rel=1e-6)
    assert raw.verdict.startswith("ok") and common.verdict == "needs a ramp link"
    assert common.ramps_needed is not None and common.ramps_needed > 1


def test_ramp_velocities_turn_along_the_great_circle() -> None:
    assert_allclose(interpolate_v_hat([14.0, 0, 0], [10.0, 0, 0], 0.5), [12.0, 0.0, 0.0])
    mid = interpolate_v_hat([10.0, 0, 0], [0, 10.0, 0], 0.5)  # a turn keeps its speed
    assert_allclose(mid, [10 / np.sqrt(2), 10 / np.sqrt(2), 0.0])
    back = interpolate_v_hat([10.0, 0, 0], [-20.0, 0, 0], 0.5)  # reversal: via a perpendicular
    assert np.linalg.norm(back) == pytest.approx(15.0) and abs(back[0]) < 1e-9
    assert_allclose(interpolate_v_hat([3.0, 4, 0], [0, 0, 7.0], 0.0), [3, 4, 0], atol=1e-12)
    assert_allclose(interpolate_v_hat([3.0, 4, 0], [0, 0, 7.0], 1.0), [0, 0, 7], atol=1e-12)
