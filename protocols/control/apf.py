"""The APF control law of the paper (eq. control_law), as design.md section 2 corrects it.

    u_i = - sum_j phi(||q_ij||_s) q_ij / sqrt(1 + eps |q_ij|^2)   (true sigma-norm gradient)
          + sum_n phi_b(d_in) A_n / |A_n|                         (pushes inward; phi_b <= 0)
          - K (p_i - v_hat)

phi <= 0, so the pair term pushes i away from j. Pairs with ``|q_ij| >= r*`` have
``||q_ij||_s >= d_hat`` and contribute exactly 0, so the pair sum runs over a cell list
(protocols.control.neighbours) in O(N). ``gradient="printed"`` replaces the unit-less gradient by
the paper's printed ``q_hat = q / (sqrt(1 + eps |q|^2) - 1)``; it is kept only to show that
with it the energy balance dH/dt = -K sum |dv|^2 fails (tests/protocols/test_energy.py).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from protocols.control.neighbours import build_cell_list
from protocols.control.potentials import Gradient, pair_weight, wall_acceleration
from protocols.document.link import FloatArray, Link

SMALL_N = 32
"""Below this many vehicles all pairs are evaluated densely (cheaper than any pair search)."""


def _states(q_m: npt.ArrayLike, p_mps: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    q = np.asarray(q_m, dtype=np.float64)
    p = np.asarray(p_mps, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 3 or p.shape != q.shape:
        raise ValueError(f"q and p must both have shape (N, 3), got {q.shape} and {p.shape}")
    return q, p


def pair_acceleration(
    q_m: npt.ArrayLike, link: Link, *, gradient: Gradient = "true", method: str = "auto"
) -> FloatArray:
    """Pair term ``-sum_j phi(||q_ij||_s) grad||q_ij||_s`` of the law, shape (N, 3), m/s^2.

    ``method``: ``"cells"`` (protocols.control.neighbours: O(N); cKDTree pairs below its
    KDTREE_BELOW vehicles, a cell list above), ``"all"`` (every pair, O(N^2) memory) or
    ``"auto"`` (all pairs below :data:`SMALL_N` vehicles, else ``"cells"``).
    """
    q = np.asarray(q_m, dtype=np.float64)
    n = q.shape[0]
    if method == "all" or (method == "auto" and n < SMALL_N):
        return _pair_all(q, link, gradient)
    if method not in ("auto", "cells"):
        raise ValueError(f"method must be 'auto', 'cells' or 'all', got {method!r}")
    cells = build_cell_list(q, link.r_star_m)
    acc = np.zeros((3, n))
    for blk in cells.blocks():
        w = pair_weight(blk.r2, link, gradient)
        i, j = blk.i - blk.lo, blk.j - blk.lo
        width = blk.top - blk.lo
        window = acc[:, blk.lo : blk.top]
        for k, dk in enumerate((blk.dx, blk.dy, blk.dz)):
            f = w * dk  # force on i is -f, on j +f (each pair found once)
            window[k] += np.bincount(j, weights=f, minlength=width)
            window[k] -= np.bincount(i, weights=f, minlength=width)
    u = np.empty((n, 3))
    columns = u.T  # fill u's columns through its transpose: the cheapest unsort measured
    for k in range(3):
        columns[k][cells.order] = acc[k]
    return u


def _pair_all(q: FloatArray, link: Link, gradient: Gradient) -> FloatArray:
    d = q[:, None, :] - q[None, :, :]
    r2 = np.einsum("ijk,ijk->ij", d, d)
    w = pair_weight(r2, link, gradient)
    np.fill_diagonal(w, 0.0)
    out: FloatArray = -np.einsum("ij,ijk->ik", w, d)
    return out


def acceleration(
    q_m: npt.ArrayLike, p_mps: npt.ArrayLike, link: Link, *, gradient: Gradient = "true"
) -> FloatArray:
    """The law's acceleration command for every vehicle in the link frame.

    Parameters
    ----------
    q_m : array_like, shape (N, 3)
        Positions in the link frame, m.
    p_mps : array_like, shape (N, 3)
        Velocities in the link frame, m/s.
    link : Link
        The link's protocol (d_hat, eps, walls, d_hat_b, K, v_hat).
    gradient : {"true", "printed"}
        Pair-term direction: the sigma-norm's gradient (default) or the paper's printed
        ``q_hat`` (only to show that it breaks the energy balance).

    Returns
    -------
    ndarray, shape (N, 3)
        u_i, m/s^2. Cost O(N) (cell list at cutoff r*).
    """
    q, p = _states(q_m, p_mps)
    return _law(pair_acceleration(q, link, gradient=gradient), q, p, link)


def acceleration_all_pairs(
    q_m: npt.ArrayLike, p_mps: npt.ArrayLike, link: Link, *, gradient: Gradient = "true"
) -> FloatArray:
    """Reference evaluation of :func:`acceleration` over every pair (O(N^2) time and memory)."""
    q, p = _states(q_m, p_mps)
    return _law(_pair_all(q, link, gradient), q, p, link)


def acceleration_for(
    q_m: npt.ArrayLike,
    p_mps: npt.ArrayLike,
    q_neighbours_m: npt.ArrayLike,
    link: Link,
    *,
    gradient: Gradient = "true",
) -> FloatArray:
    """The law for one vehicle given its neighbours' positions (what an executor flies).

    Parameters
    ----------
    q_m, p_mps : array_like, shape (3,)
        Own position (m) and velocity (m/s) in the link frame.
    q_neighbours_m : array_like, shape (k, 3)
        Positions of the other vehicles it senses, m (any k >= 0; those at or beyond r*
        contribute 0; an entry equal to ``q_m`` contributes 0).
    link : Link

    Returns
    -------
    ndarray, shape (3,)
        u, m/s^2.
    """
    q = np.asarray(q_m, dtype=np.float64).reshape(3)
    p = np.asarray(p_mps, dtype=np.float64).reshape(3)
    nb = np.asarray(q_neighbours_m, dtype=np.float64).reshape(-1, 3)
    d = q - nb
    w = pair_weight(np.einsum("ik,ik->i", d, d), link, gradient)
    return _law(-(w @ d), q, p, link)


def _law(pair_u: FloatArray, q: FloatArray, p: FloatArray, link: Link) -> FloatArray:
    """u = the pair term ``pair_u`` + the walls' push - K (p - v_hat), m/s^2 (design.md 2)."""
    u: FloatArray = pair_u + wall_acceleration(q, link)
    u -= link.K_per_s * (p - link.v_hat_mps)
    return u
