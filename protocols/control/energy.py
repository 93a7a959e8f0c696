"""The Hamiltonian H = V_p + V_k + V_b of a link's vehicles (design.md section 2).

    V_p = sum_{i<j} psi(||q_ij||_s)          pairwise (cell list at r*, O(N))
    V_k = 1/2 sum_i |p_i - v_hat|^2          kinetic (relative to the desired velocity)
    V_b = sum_i sum_n psi_b(d_in)            boundary

Under the law with the true gradient, dH/dt = -K sum_i |p_i - v_hat|^2 exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from protocols.control.apf import SMALL_N
from protocols.control.neighbours import build_cell_list
from protocols.control.potentials import psi, sigma_norm_of_r2, wall_distances_m
from protocols.document.link import Link


@dataclass(frozen=True)
class HamiltonianParts:
    """H and its three parts (m^2/s^2, the paper's unit-mass energy)."""

    pairwise: float
    kinetic: float
    boundary: float
    total: float


def pairwise_energy(q_m: npt.ArrayLike, link: Link, *, method: str = "auto") -> float:
    """``sum_{i<j} psi(||q_ij||_s)`` over the vehicles at ``q_m`` (N, 3)."""
    q = np.asarray(q_m, dtype=np.float64)
    n = q.shape[0]
    if n < 2:
        return 0.0
    if method == "all" or (method == "auto" and n < SMALL_N):
        iu, ju = np.triu_indices(n, 1)
        d = q[iu] - q[ju]
        r2 = np.einsum("ik,ik->i", d, d)
        return float(psi(sigma_norm_of_r2(r2, link.eps), link.d_hat_m).sum())
    total = 0.0
    for blk in build_cell_list(q, link.r_star_m).blocks():
        total += float(psi(sigma_norm_of_r2(blk.r2, link.eps), link.d_hat_m).sum())
    return total


def kinetic_energy(p_mps: npt.ArrayLike, link: Link) -> float:
    """``1/2 sum_i |p_i - v_hat|^2``."""
    dv = np.asarray(p_mps, dtype=np.float64) - link.v_hat_mps
    return 0.5 * float(np.vdot(dv, dv))


def boundary_energy(q_m: npt.ArrayLike, link: Link) -> float:
    """``sum_i sum_n psi_b(d_in)``."""
    return float(psi(wall_distances_m(q_m, link), link.d_hat_b_m).sum())


def hamiltonian_parts(q_m: npt.ArrayLike, p_mps: npt.ArrayLike, link: Link) -> HamiltonianParts:
    """H split into pairwise, kinetic and boundary parts for states (N, 3) in the link frame."""
    vp = pairwise_energy(q_m, link)
    vk = kinetic_energy(p_mps, link)
    vb = boundary_energy(q_m, link)
    return HamiltonianParts(pairwise=vp, kinetic=vk, boundary=vb, total=vp + vk + vb)


def hamiltonian(q_m: npt.ArrayLike, p_mps: npt.ArrayLike, link: Link) -> float:
    """H = V_p + V_k + V_b for positions (N, 3), m, and velocities (N, 3), m/s."""
    return hamiltonian_parts(q_m, p_mps, link).total
