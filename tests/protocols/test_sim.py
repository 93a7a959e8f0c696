"""The lockstep simulator: determinism, stepping, and convergence to the equilibrium."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from protocols.control.energy import hamiltonian
from protocols.control.potentials import wall_distances_m
from protocols.control.sim import random_states, sample_in_set_A, simulate, step
from protocols.document.link import Link


@pytest.mark.parametrize("n", [5, 80, 500])  # dense, cKDTree and cell-list pair paths
def test_same_seed_same_bits(paper_link: Link, n: int) -> None:
    runs = []
    for _ in range(2):
        q0, p0 = random_states(paper_link, n, seed=42, length_m=n * 4.0, speed_error_mps=1.5)
        runs.append(simulate(q0, p0, paper_link, 0.05, 3.0, record_every=5))
    a, b = runs
    for field in ("t_s", "q_m", "p_mps", "H", "pairwise", "kinetic", "boundary", "dissipated"):
        assert_array_equal(getattr(a, field), getattr(b, field))
    other = simulate(
        *random_states(paper_link, n, seed=43, length_m=n * 4.0), paper_link, 0.05, 3.0
    )
    assert not np.array_equal(other.q_m[-1], a.q_m[-1])


def test_simulate_is_repeated_step(paper_link: Link) -> None:
    q, p = random_states(paper_link, 6, seed=1, length_m=20.0)
    traj = simulate(q, p, paper_link, 0.02, 0.2, record_every=3)
    for _ in range(10):
        q, p = step(q, p, paper_link, 0.02)
    assert_array_equal(traj.q_m[-1], q)
    assert_array_equal(traj.p_mps[-1], p)
    assert_allclose(traj.t_s, [0.0, 0.06, 0.12, 0.18, 0.2])
    assert traj.H[-1] == hamiltonian(q, p, paper_link)


def test_damping_alone_decays_as_exp_minus_2Kt(paper_link: Link) -> None:
    """One vehicle, speed error along v_hat: no potential acts, H = H0 exp(-2 K t)."""
    q0 = np.zeros((1, 3))
    p0 = paper_link.v_hat_mps + np.array([[2.0, 0.0, 0.0]])
    traj = simulate(q0, p0, paper_link, 0.05, 30.0, record_every=20)
    assert_allclose(traj.H, 2.0 * np.exp(-2.0 * 0.1 * traj.t_s), rtol=1e-8)
    assert_allclose(traj.energy_error, 0.0, atol=1e-8)


@pytest.mark.timeout(60)
def test_a_close_pair_separates_to_r_star_and_regains_v_hat(paper_link: Link) -> None:
    """Theorem 1 (ii) and design item 9: two vehicles 4 m apart end >= r* apart at v_hat."""
    q0 = np.array([[0.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
    p0 = np.tile(paper_link.v_hat_mps, (2, 1))
    traj = simulate(q0, p0, paper_link, 0.05, 150.0, record_every=100)
    sep = np.linalg.norm(traj.q_m[:, 0] - traj.q_m[:, 1], axis=1)
    assert sep[-1] >= paper_link.r_star_m - 1e-3
    assert sep.min() >= paper_link.d_min_m
    assert_allclose(traj.p_mps[-1], p0, atol=1e-3)
    assert traj.H[-1] < 1e-6 * traj.H[0]


def test_sampled_states_lie_in_the_set_A(paper_link: Link) -> None:
    rng = np.random.default_rng(0)
    q = sample_in_set_A(paper_link, np.full(500, 300.0), rng)
    assert np.all(wall_distances_m(q, paper_link) >= paper_link.d_hat_b_m - 1e-9)
    assert q[:, 0].min() >= 0.0 and q[:, 0].max() <= 300.0
    assert q[:, 1].min() < -15.0 and q[:, 1].max() > 15.0  # fills the cross-section


def test_bad_arguments(paper_link: Link) -> None:
    q, p = random_states(paper_link, 2, seed=0)
    with pytest.raises(ValueError):
        simulate(q, p, paper_link, 0.0, 1.0)
    with pytest.raises(ValueError):
        simulate(q, p, paper_link, 0.1, 1.0, record_every=0)
