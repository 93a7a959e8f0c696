"""lambda of Prop. 1 by simulation: closed form, lower bound, determinism (design item 8)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from protocols.control.apf import acceleration_all_pairs
from protocols.control.energy import hamiltonian_parts
from protocols.control.lam import (
    GroupLaw,
    estimate_lambda,
    initial_groups,
    lambda_of_trajectories,
    simulate_groups,
)
from protocols.control.potentials import wall_distances_m
from protocols.control.safety import safety_constants
from protocols.document.link import Link


def test_single_vehicle_closed_form(paper_link: Link) -> None:
    """No potential acts on one vehicle with a speed error along v_hat: H = H0 exp(-2Kt),
    so lambda = max_t t exp(-2Kt) = 1 / (2 K e), reached at t = 1/(2K) = 5 s."""
    q0 = np.zeros((3, 1, 3))
    p0 = np.tile(paper_link.v_hat_mps, (3, 1, 1)) + np.array(
        [[[0.5, 0, 0]], [[2, 0, 0]], [[-4, 0, 0]]]
    )
    law = GroupLaw(paper_link, np.ones((3, 1), dtype=bool))
    t_s, h = simulate_groups(q0, p0, law, dt_s=0.05, horizon_s=40.0)
    lam, arg = lambda_of_trajectories(t_s, h)
    assert_allclose(lam, 1.0 / (2.0 * 0.1 * np.e), rtol=1e-9)
    assert_allclose(t_s[arg], 5.0)


def test_group_law_matches_the_reference_law(paper_link: Link) -> None:
    rng = np.random.default_rng(0)
    sizes = [1, 2, 3, 4, 6] * 4
    q, p, active = initial_groups(paper_link, sizes, safety_constants(paper_link).c_star, rng)
    law = GroupLaw(paper_link, active)
    u, e = law.acceleration(q, p), law.energies(q, p)
    assert np.all(u[~active] == 0.0)
    assert e[:, 0].max() > 0.5  # some trials start with pair energy
    for g, m in enumerate(sizes):
        assert_allclose(
            u[g, :m], acceleration_all_pairs(q[g, :m], p[g, :m], paper_link), atol=1e-13
        )
        parts = hamiltonian_parts(q[g, :m], p[g, :m], paper_link)
        assert_allclose(e[g], [parts.pairwise, parts.kinetic, parts.boundary], atol=1e-12)


def test_initial_groups_are_admissible(paper_link: Link) -> None:
    """Every trial starts inside the set A with H(t0) <= c*."""
    c_star = safety_constants(paper_link).c_star
    q, p, active = initial_groups(paper_link, [1, 2, 4, 6] * 8, c_star, np.random.default_rng(5))
    h0 = GroupLaw(paper_link, active).energies(q, p).sum(axis=1)
    assert np.all(h0 <= c_star * (1 + 1e-12)) and np.all(h0 > 0.0)
    assert np.all(wall_distances_m(q[active], paper_link) >= paper_link.d_hat_b_m - 1e-9)


@pytest.mark.timeout(60)
def test_estimate_is_deterministic_and_bounded(paper_link: Link) -> None:
    est = estimate_lambda(paper_link, trials=24, seed=7)
    again = estimate_lambda(paper_link, trials=24, seed=7)
    other = estimate_lambda(paper_link, trials=24, seed=8)
    assert est == again
    assert other.max_s != est.max_s
    # dH/dt = -K sum|dv|^2 >= -2K H, so every trial has lambda >= 1/(2Ke) (sampled at dt)
    floor = 1.0 / (2.0 * paper_link.K_per_s * np.e)
    assert est.min_s >= floor * (1.0 - 1e-4)
    assert est.min_s <= est.median_s <= est.p90_s <= est.max_s
    assert est.at_horizon == 0 and est.horizon_s == pytest.approx(60.0)
    assert est.max_s < paper_link.entry_period_s  # Prop. 3 needs T > lambda
    assert est.trials == 24


@pytest.mark.timeout(60)
def test_default_step_is_converged(paper_link: Link) -> None:
    """The default dt = 0.05 s against dt = 0.01 s on the same trials."""
    coarse = estimate_lambda(paper_link, trials=10, seed=3, horizon_s=30.0)
    fine = estimate_lambda(paper_link, trials=10, seed=3, horizon_s=30.0, dt_s=0.01)
    assert_allclose(
        [coarse.max_s, coarse.median_s, coarse.min_s],
        [fine.max_s, fine.median_s, fine.min_s],
        rtol=1e-3,
    )


def test_bad_arguments(paper_link: Link) -> None:
    with pytest.raises(ValueError):
        estimate_lambda(paper_link, trials=0)
    with pytest.raises(ValueError):
        estimate_lambda(paper_link, group_sizes=())
