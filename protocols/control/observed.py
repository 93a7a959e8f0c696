"""Prop. 1's lambda and the entry kappa as flown traffic shows them, and Prop. 3 solved for T.

The certificate's lambda (:mod:`protocols.control.lam`) is simulated for the double
integrator in still air; the kappa of an admission is computed from the entry states the
request *predicts*. Live traffic can be worse on both counts (gusts, lagging airframes,
entries off their prediction). These pure functions measure both from what was flown:

* :func:`decay_lambda`: after an entry at t0 (H(t0) just after it), Prop. 1 says
  ``H(t) <= lambda H(t0) / (t - t0)`` until the next entry, so the smallest lambda the
  samples agree with is ``max_t (t - t0) H(t) / H(t0)`` (the same statistic
  :func:`protocols.control.lam.lambda_of_trajectories` takes over simulated trials). Below
  ``h_floor`` H(t0) is taken as ``h_floor``: energies that small are measurement noise, and
  a ratio over them says nothing.
* :func:`entry_kappa`: the kappa of eq. (kappa_def) of each vehicle's own state,
  ``1/2 |p - v_hat|^2 + sum_n psi_b(d_n)``, for the state it requested with and the first
  state the ground saw of it inside the link.
* :func:`stretched_period`: Prop. 3, ``M kappa + M (M - 1) gamma <= c* (1 - lambda / T)``,
  solved for the shortest entry period ``T' >= T`` that certifies a group of M with these
  numbers: ``T' = lambda / (1 - E / c*)`` with E the group's entry energy (infinite when
  ``E >= c*``); :func:`certified_rate_per_hour` is the rate it allows.

No clock: every time is an argument.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from protocols.control.potentials import psi, wall_distances_m
from protocols.document.link import FloatArray, Link


def decay_lambda(
    t_s: npt.ArrayLike, h: npt.ArrayLike, t0_s: float, h0: float, *, h_floor: float
) -> float:
    """The smallest lambda (s) with ``H(t) <= lambda H(t0) / (t - t0)`` at every sample.

    Parameters
    ----------
    t_s, h : array_like (N,)
        Sample times (s) and H at them (m^2/s^2); samples at or before ``t0_s`` are ignored.
    t0_s, h0 : float
        The entry's time (s) and H just after it.
    h_floor : float
        Least H(t0) the ratio is taken over (> 0), m^2/s^2.

    Returns
    -------
    float
        ``max (t - t0) H(t) / max(h0, h_floor)`` over the samples after t0; 0 without any.
    """
    if not h_floor > 0.0:
        raise ValueError(f"h_floor must be > 0, got {h_floor}")
    t = np.asarray(t_s, dtype=np.float64).reshape(-1)
    hh = np.asarray(h, dtype=np.float64).reshape(-1)
    if t.shape != hh.shape:
        raise ValueError(f"t_s and h differ in length: {t.shape} vs {hh.shape}")
    after = (t > t0_s) & np.isfinite(hh)
    if not after.any():
        return 0.0
    ratio = (t[after] - t0_s) * np.maximum(hh[after], 0.0) / max(float(h0), h_floor)
    return float(ratio.max())


def entry_kappa(q_m: npt.ArrayLike, p_mps: npt.ArrayLike, link: Link) -> FloatArray:
    """Each vehicle's own kappa, ``1/2 |p - v_hat|^2 + sum_n psi_b(d_n)`` (m^2/s^2).

    States (N, 3) in ``link``'s frame; returns (N,). The max over a group is the kappa of
    :func:`protocols.control.entry.group_kappa_gamma`.
    """
    q = np.asarray(q_m, dtype=np.float64).reshape(-1, 3)
    p = np.asarray(p_mps, dtype=np.float64).reshape(-1, 3)
    if q.shape != p.shape:
        raise ValueError(f"positions {q.shape} and velocities {p.shape} differ")
    dv = p - link.v_hat_mps
    wall = psi(wall_distances_m(q, link), link.d_hat_b_m).sum(axis=1)
    out: FloatArray = 0.5 * np.einsum("ik,ik->i", dv, dv) + wall
    return out


def stretched_period(
    m: int, kappa: float, gamma: float, c_star: float, lambda_s: float, period_s: float
) -> float:
    """The shortest entry period ``T' >= period_s`` (s) at which Prop. 3 admits a group of
    ``m`` with these entry energies: ``max(T, lambda / (1 - E / c*))``,
    ``E = m kappa + m (m - 1) gamma``; ``inf`` when ``E >= c*`` (no period certifies it).

    The bound is ``<=``, so ``E = c* (1 - lambda / T')`` holds at T' (up to rounding).
    """
    if m < 1 or kappa < 0.0 or gamma < 0.0 or lambda_s < 0.0 or not c_star > 0.0:
        raise ValueError(
            f"need m >= 1, kappa, gamma, lambda >= 0 and c* > 0; got {m}, {kappa}, {gamma}, "
            f"{lambda_s}, {c_star}"
        )
    energy = m * kappa + m * (m - 1) * gamma
    if energy >= c_star:
        return math.inf
    needed = lambda_s / (1.0 - energy / c_star)
    # a hair above: the strict T > lambda of m_max, and the floor of a rounded quotient
    return max(float(period_s), needed * (1.0 + 1e-9) + 1e-12)


def certified_rate_per_hour(
    per_period: int, kappa: float, gamma: float, c_star: float, lambda_s: float, period_s: float
) -> float:
    """Vehicles per hour Prop. 3 certifies with groups of at most ``per_period`` spaced by
    :func:`stretched_period`: the best ``m * 3600 / T'(m)`` over ``m = 1..per_period``
    (0 when no group size is certified)."""
    best = 0.0
    for m in range(1, per_period + 1):
        t = stretched_period(m, kappa, gamma, c_star, lambda_s, period_s)
        if math.isfinite(t):
            best = max(best, m * 3600.0 / t)
    return best
