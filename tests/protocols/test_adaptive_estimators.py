"""protocols.control.observed: lambda from an H trace, the entry kappa, Prop. 3 solved for T."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from protocols import load_link
from protocols.control.entry import group_kappa_gamma, m_max
from protocols.control.lam import (
    GroupLaw,
    initial_groups,
    lambda_of_trajectories,
    simulate_groups,
)
from protocols.control.observed import (
    certified_rate_per_hour,
    decay_lambda,
    entry_kappa,
    stretched_period,
)
from protocols.control.safety import safety_constants
from skylane.demo.types import DEFAULT_LINK


@pytest.fixture(scope="module")
def link():  # type: ignore[no-untyped-def]
    return load_link(DEFAULT_LINK)


def test_decay_lambda_of_one_free_vehicle_is_the_closed_form(link) -> None:
    # one vehicle, no potentials: H = H0 exp(-2 K t), so lambda = max t exp(-2Kt) = 1/(2Ke)
    k = link.K_per_s
    t = np.linspace(0.0, 60.0, 60001) + 100.0
    h = 3.0 * np.exp(-2.0 * k * (t - 100.0))
    lam = decay_lambda(t, h, 100.0, 3.0, h_floor=1e-6)
    assert_allclose(lam, 1.0 / (2.0 * k * math.e), rtol=1e-6)


def test_decay_lambda_matches_the_simulated_trials_statistic(link) -> None:
    c_star = safety_constants(link).c_star
    rng = np.random.default_rng(3)
    q0, p0, active = initial_groups(link, [1, 2, 3, 4], c_star, rng)
    t, hs = simulate_groups(q0, p0, GroupLaw(link, active), dt_s=0.1, horizon_s=30.0)
    expected, _ = lambda_of_trajectories(t, hs)
    got = [decay_lambda(t, hs[:, g], 0.0, hs[0, g], h_floor=1e-12) for g in range(hs.shape[1])]
    assert_allclose(got, expected, rtol=1e-12)


def test_decay_lambda_floor_and_samples_before_the_entry(link) -> None:
    t = np.array([0.0, 1.0, 2.0, 4.0])
    h = np.array([9.0, 1e-6, 0.5, 0.25])
    # the 9.0 at t0 = 1 s itself and before it does not count; H(t0) = 1e-6 < floor = 0.1
    assert decay_lambda(t, h, 1.0, 1e-6, h_floor=0.1) == pytest.approx(max(0.5, 0.75) / 0.1)
    assert decay_lambda(t, h, 1.0, 2.0, h_floor=0.1) == pytest.approx(0.75 / 2.0)
    assert decay_lambda(t, h, 10.0, 1.0, h_floor=0.1) == 0.0
    with pytest.raises(ValueError, match="h_floor"):
        decay_lambda(t, h, 0.0, 1.0, h_floor=0.0)


def test_a_gust_that_adds_energy_gives_a_large_lambda(link) -> None:
    # energy injected after the entry: H rises where Prop. 1 says it decays
    t = np.linspace(0.0, 20.0, 201)
    h = 0.5 + 0.2 * t
    assert decay_lambda(t, h, 0.0, 0.5, h_floor=0.1) == pytest.approx(20.0 * 4.5 / 0.5)


def test_entry_kappa_is_the_group_kappa_per_vehicle(link) -> None:
    rng = np.random.default_rng(5)
    q = np.column_stack([rng.uniform(-5, 0, 6), rng.uniform(-35, 35, 6), rng.uniform(-35, 35, 6)])
    p = link.v_hat_mps + rng.normal(0.0, 1.5, (6, 3))
    each = entry_kappa(q, p, link)
    kappa, _ = group_kappa_gamma(q, p, link)
    assert each.shape == (6,)
    assert_allclose(each.max(), kappa)
    dv = p[0] - link.v_hat_mps
    assert each[0] >= 0.5 * float(dv @ dv)  # plus the wall energy, >= 0


@pytest.mark.parametrize(
    ("m", "kappa", "gamma", "lam"),
    [(1, 0.0, 0.0, 3.0), (2, 1.0, 0.0, 3.0), (2, 2.0, 0.5, 19.0), (3, 1.5, 0.2, 40.0)],
)
def test_stretched_period_is_the_shortest_certifying_one(link, m, kappa, gamma, lam) -> None:
    c_star, period = safety_constants(link).c_star, link.entry_period_s
    t = stretched_period(m, kappa, gamma, c_star, lam, period)
    assert t >= period
    assert m_max(kappa, gamma, c_star, lam, t) >= m
    if t > period:  # tight: a little shorter no longer certifies the group
        assert m_max(kappa, gamma, c_star, lam, t * (1.0 - 1e-6)) < m
    else:
        assert m_max(kappa, gamma, c_star, lam, period) >= m


def test_stretched_period_is_infinite_when_no_period_certifies(link) -> None:
    c_star = safety_constants(link).c_star
    assert stretched_period(2, 0.5 * c_star, 0.01, c_star, 1.0, 20.0) == math.inf
    assert certified_rate_per_hour(2, 0.5 * c_star, 0.01, c_star, 1.0, 20.0) == pytest.approx(
        3600.0 / stretched_period(1, 0.5 * c_star, 0.0, c_star, 1.0, 20.0)
    )
    with pytest.raises(ValueError):
        stretched_period(0, 0.0, 0.0, c_star, 1.0, 20.0)


def test_certified_rate_falls_with_lambda_and_is_the_schedule_when_certified(link) -> None:
    c_star, period = safety_constants(link).c_star, link.entry_period_s
    m = link.entries_per_period
    base = certified_rate_per_hour(m, 0.0, 0.0, c_star, 3.0, period)
    assert base == pytest.approx(m * 3600.0 / period)
    rates = [certified_rate_per_hour(m, 0.5, 0.0, c_star, lam, period) for lam in (3, 20, 60, 200)]
    assert all(a >= b for a, b in itertools.pairwise(rates))
    assert rates[-1] < rates[0] / 5
