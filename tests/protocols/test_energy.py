"""H and its parts, and the energy balance dH/dt = -K sum |p_i - v_hat|^2 (erratum 1)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from protocols.control.apf import acceleration
from protocols.control.energy import hamiltonian, hamiltonian_parts, pairwise_energy
from protocols.control.potentials import psi, sigma_norm
from protocols.control.sim import simulate
from protocols.document.link import FloatArray, Link


def tube_cloud(n: int, seed: int, spacing_m: float) -> FloatArray:
    """n positions uniform in the tube |y|, |z| <= 40 at mean spacing ~ spacing_m."""
    rng = np.random.default_rng(seed)
    length = n * spacing_m**3 / 80.0**2
    return rng.uniform([0.0, -40.0, -40.0], [length, 40.0, 40.0], size=(n, 3))


def cluster(n: int, seed: int) -> tuple[FloatArray, FloatArray]:
    """A tight group with pairs inside r* and vehicles in the wall layer (as in test_apf)."""
    rng = np.random.default_rng(seed)
    q = rng.uniform([-12.0, -36.0, -36.0], [12.0, 36.0, 36.0], size=(n, 3))
    q[: n // 2, 1:] *= 0.3
    p = np.array([10.0, 0.0, 0.0]) + rng.normal(scale=2.0, size=(n, 3))
    return q, p


def naive_parts(q: FloatArray, p: FloatArray, link: Link) -> tuple[float, float, float]:
    n = q.shape[0]
    pair = sum(
        float(psi(sigma_norm(q[i] - q[j], link.eps), link.d_hat_m))
        for i in range(n)
        for j in range(i + 1, n)
    )
    kin = 0.5 * float(np.sum((p - link.v_hat_mps) ** 2))
    d = (link.walls.b_m - q @ link.walls.A.T) / np.linalg.norm(link.walls.A, axis=1)
    bnd = float(np.sum(np.where(d < 20.0, np.log(np.cosh(d - 20.0)), 0.0)))
    return pair, kin, bnd


@pytest.mark.parametrize("n", [7, 200])
def test_parts_match_their_definitions(paper_link: Link, n: int) -> None:
    q = tube_cloud(n, seed=n, spacing_m=8.0)
    p = np.random.default_rng(n).normal(size=(n, 3)) + paper_link.v_hat_mps
    parts = hamiltonian_parts(q, p, paper_link)
    pair, kin, bnd = naive_parts(q, p, paper_link)
    assert pair > 0.0 and bnd > 0.0
    assert_allclose([parts.pairwise, parts.kinetic, parts.boundary], [pair, kin, bnd], rtol=1e-12)
    assert parts.total == pytest.approx(pair + kin + bnd, rel=1e-14)
    assert hamiltonian(q, p, paper_link) == parts.total
    assert pairwise_energy(q, paper_link, method="cells") == pytest.approx(pair, rel=1e-12)


def potential_gradient(q: FloatArray, link: Link, h: float = 1e-6) -> FloatArray:
    grad = np.zeros_like(q)
    v0 = np.zeros(3)
    for i in range(q.shape[0]):
        for k in range(3):
            qp, qm = q.copy(), q.copy()
            qp[i, k] += h
            qm[i, k] -= h
            pz = np.tile(v0, (q.shape[0], 1)) + link.v_hat_mps  # kinetic part is 0
            grad[i, k] = (hamiltonian(qp, pz, link) - hamiltonian(qm, pz, link)) / (2 * h)
    return grad


@pytest.mark.parametrize("seed", [1, 2])
def test_instantaneous_dH_dt(paper_link: Link, seed: int) -> None:
    """dH/dt = grad V . p + sum (p - v_hat) . u equals -K sum |dv|^2 with the true gradient;
    with the printed q_hat it does not (the pair force is then not -grad V)."""
    q, p = cluster(8, seed)
    dv = p - paper_link.v_hat_mps
    grad_v = potential_gradient(q, paper_link)
    target = -paper_link.K_per_s * float(np.sum(dv * dv))
    dh_true = float(np.sum(grad_v * p) + np.sum(dv * acceleration(q, p, paper_link)))
    dh_printed = float(
        np.sum(grad_v * p) + np.sum(dv * acceleration(q, p, paper_link, gradient="printed"))
    )
    assert dh_true == pytest.approx(target, abs=1e-6)
    assert abs(dh_printed - target) > 1e-2


@pytest.mark.timeout(120)
def test_energy_balance_over_60_s_true_vs_printed_gradient(paper_link: Link) -> None:
    """Erratum 1. RK4 at dt = 5 ms for 60 s: |H(t) - H(0) + K int sum|dv|^2 dt| / H(0) stays
    < 1e-5 with the true gradient (measured ~7e-7 here; it is not O(dt^4) because psi'' jumps
    at ||q||_s = d_hat). With the printed q_hat = q / (sqrt(1 + eps|q|^2) - 1) the pair force
    is phi / (s - 1) q instead of phi / s q, i.e. (s / (s - 1)) times -grad V along q_ij:
    it adds energy sum phi q_ij.p_ij (1/(s - 1) - 1/s) that the balance does not account for
    (measured ~1.6e-2 of H(0), more than 1000x the bound)."""
    q, p = cluster(6, seed=1)
    true = simulate(q, p, paper_link, 0.005, 60.0, record_every=50)
    printed = simulate(q, p, paper_link, 0.005, 60.0, gradient="printed", record_every=50)
    assert true.t_s[-1] == pytest.approx(60.0)
    assert true.pairwise.max() > 1.0 and true.boundary.max() > 1.0  # both potentials act
    assert true.H[-1] < 0.01 * true.H[0]  # the law did dissipate
    assert true.relative_energy_error < 1e-5
    assert printed.relative_energy_error > 1e-3
    assert np.all(np.diff(true.H) <= 1e-9 * true.H[0])  # Theorem 1 (i): H never increases
