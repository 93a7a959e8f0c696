"""Prop. 3's entry condition and the junction transition between two links.

    M kappa + M (M - 1) gamma <= c* (1 - lambda / T)                       (eq. numberieq)

M_max is the largest integer M satisfying it (0 when T <= lambda). kappa bounds what one
entering vehicle brings (its speed error and wall energy), gamma half the pair energy of two
entering vehicles. At a junction L1 -> L2 (vehicles leave L1 at its equilibrium):
kappa = 1/2 |v_hat1 - v_hat2|^2 and gamma = 1/2 psi2(d_hat1); M_max <= 1 means that at most
one vehicle may transit per period: a fast link must not feed a slow one directly, it needs
a ramp link in between (the paper's on/off ramp).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from protocols.control.potentials import psi, sigma_norm_of_r2, wall_distances_m
from protocols.control.safety import c1_star, c3_star, safety_constants
from protocols.document.link import FloatArray, Link

M_CAP = 10_000
"""What :func:`m_max` returns when the condition does not bound M (kappa = gamma = 0)."""


def m_max(kappa: float, gamma: float, c_star: float, lambda_s: float, period_s: float) -> int:
    """Largest integer M >= 0 with ``M kappa + M (M - 1) gamma <= c* (1 - lambda / T)``.

    Parameters
    ----------
    kappa, gamma : float
        Entry energies per vehicle and per pair (>= 0), m^2/s^2.
    c_star : float
        Safe energy level of the link, m^2/s^2.
    lambda_s : float
        Prop. 1's lambda, s.
    period_s : float
        Entry period T, s.

    Returns
    -------
    int
        M_max; 0 if ``T <= lambda``; :data:`M_CAP` if nothing bounds M.
    """
    if kappa < 0.0 or gamma < 0.0:
        raise ValueError(f"kappa and gamma must be >= 0, got {kappa}, {gamma}")
    if period_s <= lambda_s or c_star <= 0.0:
        return 0
    budget = c_star * (1.0 - lambda_s / period_s)
    if gamma > 0.0:
        # gamma M^2 + (kappa - gamma) M - budget <= 0
        b = kappa - gamma
        m = math.floor((-b + math.sqrt(b * b + 4.0 * gamma * budget)) / (2.0 * gamma))
    elif kappa > 0.0:
        m = math.floor(budget / kappa)
    else:
        return M_CAP
    # floor of a rounded root: step to the exact integer answer
    while m > 0 and m * kappa + m * (m - 1) * gamma > budget:
        m -= 1
    while (m + 1) * kappa + (m + 1) * m * gamma <= budget and m < M_CAP:
        m += 1
    return max(0, min(m, M_CAP))


def certified_per_hour(
    kappa: float, gamma: float, c_star: float, lambda_s: float, period_s: float
) -> float:
    """sUAS per hour the condition certifies: ``M_max * 3600 / T``."""
    return m_max(kappa, gamma, c_star, lambda_s, period_s) * 3600.0 / period_s


def best_period(
    kappa: float,
    gamma: float,
    c_star: float,
    lambda_s: float,
    *,
    period_max_s: float = 120.0,
    step_s: float = 0.1,
) -> tuple[float, int, float]:
    """The entry period (on a ``step_s`` grid up to ``period_max_s``) certifying most sUAS/h.

    Returns ``(T_s, M_max, per_hour)``; the shortest T wins ties. ``(nan, 0, 0.0)`` if no
    period on the grid admits a vehicle.
    """
    best = (float("nan"), 0, 0.0)
    for period in np.arange(step_s, period_max_s + 0.5 * step_s, step_s):
        t = round(float(period), 9)
        m = m_max(kappa, gamma, c_star, lambda_s, t)
        rate = m * 3600.0 / t
        if rate > best[2] * (1.0 + 1e-12):
            best = (t, m, rate)
    return best


def group_kappa_gamma(q_m: npt.ArrayLike, p_mps: npt.ArrayLike, link: Link) -> tuple[float, float]:
    """kappa and gamma (eq. kappa_def) of a group about to enter ``link``.

    kappa = max_i 1/2 |p_i - v_hat|^2 + sum_n psi_b(d_in); gamma = max_{i != j}
    1/2 psi(||q_ij||_s) (0 for one vehicle). States (M, 3) in the link frame.
    """
    q = np.asarray(q_m, dtype=np.float64).reshape(-1, 3)
    p = np.asarray(p_mps, dtype=np.float64).reshape(-1, 3)
    if q.shape != p.shape or q.shape[0] == 0:
        raise ValueError("need matching (M, 3) positions and velocities, M >= 1")
    dv = p - link.v_hat_mps
    wall = psi(wall_distances_m(q, link), link.d_hat_b_m).sum(axis=1)
    kappa = float(np.max(0.5 * np.einsum("ik,ik->i", dv, dv) + wall))
    if q.shape[0] < 2:
        return kappa, 0.0
    iu, ju = np.triu_indices(q.shape[0], 1)
    d = q[iu] - q[ju]
    pair = psi(sigma_norm_of_r2(np.einsum("ik,ik->i", d, d), link.eps), link.d_hat_m)
    return kappa, float(0.5 * pair.max())


@dataclass(frozen=True)
class Transition:
    """Prop. 3 at a junction L1 -> L2.

    ``suggested_v_hat_mps`` is the desired velocity of one intermediate (ramp) link, in the
    frame the two v_hat were compared in, such that both legs admit M_max >= 2; None when
    no ramp is needed or no single ramp suffices. ``ramps_needed`` is the smallest number
    of equally spaced intermediate links that make every leg admit 2 (0: none needed; None:
    not found up to 8).
    """

    kappa: float
    gamma: float
    m_max: int
    verdict: str
    suggested_v_hat_mps: FloatArray | None
    ramps_needed: int | None


def _ramp_c_star(link1: Link, link2: Link, speed_mps: float) -> float:
    """c* of a ramp flying link2's protocol at ``speed_mps`` within both links' speed ranges."""
    v_min = min(link1.v_min_mps, link2.v_min_mps)
    v_max = max(link1.v_max_mps, link2.v_max_mps)
    v_tilde = min(v_max - speed_mps, speed_mps - v_min)
    c2 = 0.5 * v_tilde * v_tilde if v_tilde > 0.0 else 0.0
    return min(c1_star(link2), c2, c3_star(link2))


def interpolate_v_hat(v1: npt.ArrayLike, v2: npt.ArrayLike, fraction: float) -> FloatArray:
    """The desired velocity a ``fraction`` of the way from ``v1`` to ``v2``: speed linear in
    the fraction, direction turned along the great circle (so a turn keeps its speed)."""
    a, b = np.asarray(v1, dtype=np.float64), np.asarray(v2, dtype=np.float64)
    sa, sb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if sa == 0.0 or sb == 0.0:
        out: FloatArray = a + (b - a) * fraction
        return out
    ua, ub = a / sa, b / sb
    angle = float(np.arccos(np.clip(ua @ ub, -1.0, 1.0)))
    if angle < 1e-9:
        u = ua
    else:
        # the great circle from ua towards ub (for opposite directions, through any
        # perpendicular): u = cos(f angle) ua + sin(f angle) w, w the unit normal to ua in it
        w = ub - (ua @ ub) * ua
        if np.linalg.norm(w) < 1e-9:
            w = np.cross(ua, np.eye(3)[int(np.argmin(np.abs(ua)))])
        w /= np.linalg.norm(w)
        u = np.cos(fraction * angle) * ua + np.sin(fraction * angle) * w
    out = ((1.0 - fraction) * sa + fraction * sb) * u
    return out


def _chain_m_max(
    link1: Link,
    link2: Link,
    v1: FloatArray,
    v2: FloatArray,
    ramps: int,
    lambda_s: float,
    period_s: float,
) -> int:
    """Smallest M_max over the legs L1 -> ramp 1 -> ... -> ramp k -> L2.

    Ramp velocities are equally spaced by :func:`interpolate_v_hat`; ramps fly link2's
    protocol (its potentials, gains and lambda) at their intermediate v_hat.
    """  # fmt: skip
    vs = [interpolate_v_hat(v1, v2, k / (ramps + 1)) for k in range(ramps + 2)]
    worst = M_CAP
    for leg in range(ramps + 1):
        step = vs[leg + 1] - vs[leg]
        kappa = 0.5 * float(step @ step)
        d_hat_from = link1.d_hat_m if leg == 0 else link2.d_hat_m
        gamma = 0.5 * float(psi(d_hat_from, link2.d_hat_m))
        if leg == ramps:
            c_star = safety_constants(link2).c_star
        else:
            c_star = _ramp_c_star(link1, link2, float(np.linalg.norm(vs[leg + 1])))
        worst = min(worst, m_max(kappa, gamma, c_star, lambda_s, period_s))
    return worst


def transition(
    link1: Link,
    link2: Link,
    *,
    lambda_s: float,
    period_s: float | None = None,
    v_hat2_in_link1_mps: npt.ArrayLike | None = None,
    max_ramps: int = 8,
) -> Transition:
    """kappa, gamma, M_max and a verdict for vehicles moving from ``link1`` into ``link2``.

    Parameters
    ----------
    link1, link2 : Link
        Upstream and downstream links.
    lambda_s : float
        lambda of the downstream link, s (a ramp with link2's gains and potentials has the
        same lambda: the dynamics relative to v_hat do not depend on v_hat).
    period_s : float, optional
        Entry period of link2, s (default ``link2.entry_period_s``).
    v_hat2_in_link1_mps : array_like (3,), optional
        link2's v_hat expressed in link1's frame; without it the raw vectors are compared
        (right only when the two frames are aligned). The suggested ramp v_hat is in the
        frame of the comparison.
    max_ramps : int
        Most intermediate links tried for ``ramps_needed``.

    Returns
    -------
    Transition
        verdict ``"ok (M_max = n)"`` (``"ok (no limit)"`` when kappa = gamma = 0, ``"ok
        (M_max >= M_CAP)"`` when the bound is beyond M_CAP) or ``"needs a ramp link"`` when
        M_max <= 1.
    """
    period = link2.entry_period_s if period_s is None else float(period_s)
    v1 = np.asarray(link1.v_hat_mps, dtype=np.float64)
    v2 = (
        np.asarray(link2.v_hat_mps, dtype=np.float64)
        if v_hat2_in_link1_mps is None
        else np.asarray(v_hat2_in_link1_mps, dtype=np.float64).reshape(3)
    )
    dv = v1 - v2
    kappa = 0.5 * float(dv @ dv)
    gamma = 0.5 * float(psi(link1.d_hat_m, link2.d_hat_m))
    m = m_max(kappa, gamma, safety_constants(link2).c_star, lambda_s, period)
    if m >= 2:
        if m < M_CAP:
            verdict = f"ok (M_max = {m})"
        else:
            verdict = "ok (no limit)" if kappa == gamma == 0.0 else f"ok (M_max >= {M_CAP})"
        return Transition(kappa, gamma, m, verdict, None, 0)
    ramps = next(
        (
            k
            for k in range(1, max_ramps + 1)
            if _chain_m_max(link1, link2, v1, v2, k, lambda_s, period) >= 2
        ),
        None,
    )
    suggested = interpolate_v_hat(v1, v2, 0.5) if ramps == 1 else None
    return Transition(kappa, gamma, m, "needs a ramp link", suggested, ramps)
