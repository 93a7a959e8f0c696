"""The law, H and the separation of vehicles spread over many links, in one pass each.

Each vehicle is taken in its own link (an index into a
:class:`~protocols.document.link_table.LinkTable`); the functions here are what
:func:`protocols.control.apf.acceleration`, :func:`protocols.control.energy.hamiltonian` and a
per-link nearest-neighbour search give link by link, evaluated for every link at once:

* :func:`neighbour_pairs`: candidate pairs from one cKDTree of ECEF positions (distances
  are frame-free): pairs at or beyond r* contribute exactly 0 to the law and to V_p, and
  d_min is below the search radius, so these pairs are every pair that counts;
* :func:`nearest_in_link`: each vehicle's nearest other vehicle of the same link, among
  those pairs (a link with none is searched whole: positions get a fourth coordinate,
  ``link * LINK_APART_M``, 0 between two vehicles of one link, more than any distance on
  Earth between two links, and one cKDTree serves every such link);
* :func:`energy_per_link`: H = V_p + V_k + V_b of each link's vehicles;
* :func:`acceleration_in_own_links`: u of some vehicles, each by its own link's law, with
  every vehicle given as a neighbour (in whatever link, or in none) converted to that link's
  frame pair by pair, as that link's own evaluation converts it.

Equal to the per-link functions up to rounding (tests/protocols/test_many_links.py).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from protocols.control.potentials import log_cosh
from protocols.document.link import FloatArray
from protocols.document.link_table import LinkTable

IntArray = np.ndarray[Any, np.dtype[np.intp]]

#: the fourth coordinate's step between two links: above any distance between two points
#: near the Earth (the diameter is 1.3e7 m), below 2^53 for 10^5 links
LINK_APART_M = 1.0e9
#: added to the largest r* in the ECEF neighbour search (ECEF rounds to ~1e-9 m)
_SEARCH_MARGIN_M = 1e-3


def neighbour_pairs(
    x_m: FloatArray, v_mps: FloatArray, dt_s: FloatArray, still_m: float, moving_m: float
) -> tuple[IntArray, IntArray]:
    """Candidate pairs (i < j, shape (P, 2)) among points (N, 3) of one frame (ECEF):
    a superset of the pairs closer than ``still_m`` as given, and a superset of those closer
    than ``moving_m`` once each point is carried by ``v_mps * dt_s``. One cKDTree serves both
    when the carried distance is small beside ``moving_m``, else one tree each."""
    empty = np.zeros((0, 2), dtype=np.intp)
    if len(x_m) < 2:
        return empty, empty
    reach = float(np.max(np.sqrt(np.add.reduce(v_mps * v_mps, axis=1)) * dt_s))
    tree = cKDTree(x_m, balanced_tree=False, compact_nodes=False)  # built fastest
    if 2.0 * reach <= 0.25 * moving_m:
        radius = max(still_m, moving_m + 2.0 * reach) + _SEARCH_MARGIN_M
        pairs = tree.query_pairs(radius, output_type="ndarray").astype(np.intp)
        return pairs, pairs
    still = tree.query_pairs(still_m + _SEARCH_MARGIN_M, output_type="ndarray")
    carried = cKDTree(x_m + v_mps * dt_s[:, None], balanced_tree=False, compact_nodes=False)
    moving = carried.query_pairs(moving_m + _SEARCH_MARGIN_M, output_type="ndarray")
    return still.astype(np.intp), moving.astype(np.intp)


def same_link_pairs(pairs: IntArray, slot: IntArray, link: IntArray) -> IntArray:
    """``pairs`` of rows renumbered by ``slot`` (row -> index, -1: not taken), keeping the
    pairs whose two ends are taken and in the same ``link`` (indexed by the new numbers)."""
    a, b = slot[pairs[:, 0]], slot[pairs[:, 1]]
    keep = (a >= 0) & (b >= 0)
    a, b = a[keep], b[keep]
    keep = link[a] == link[b]
    out: IntArray = np.column_stack([a[keep], b[keep]]).astype(np.intp).reshape(-1, 2)
    return out


def nearest_in_link(
    q_m: FloatArray, link: IntArray, pairs: IntArray
) -> tuple[FloatArray, IntArray]:
    """Each vehicle's nearest other vehicle of its own link.

    Parameters
    ----------
    q_m : ndarray (N, 3)
        Positions, each in its link's frame, m.
    link : ndarray (N,) of int
    pairs : ndarray (P, 2) of int
        Pairs of one link (:func:`same_link_pairs`) holding every such pair closer than
        some r: the nearest neighbour is found among them. A link with two vehicles or
        more and no pair is searched whole (a cKDTree).

    Returns
    -------
    dist_m : ndarray (N,)
        Distance to it, m, exact where it is below r and for the link's nearest pair;
        +inf where it is not among the pairs (it is then at least r), and for a vehicle
        alone in its link.
    other : ndarray (N,) of int
        Its row; -1 where dist_m is +inf.
    """
    n = len(q_m)
    dist = np.full(n, np.inf)
    other = np.full(n, -1, dtype=np.intp)
    if n < 2:
        return dist, other
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]
        d = q_m[i] - q_m[j]
        r = np.sqrt(np.add.reduce(d * d, axis=1))
        a, b, rr = np.concatenate([i, j]), np.concatenate([j, i]), np.concatenate([r, r])
        order = np.lexsort((b, rr, a))  # per vehicle, nearest first (ties: lower row)
        a, b, rr = a[order], b[order], rr[order]
        first = np.ones(len(a), dtype=bool)
        first[1:] = a[1:] != a[:-1]
        dist[a[first]], other[a[first]] = rr[first], b[first]
    counts = np.bincount(link)
    paired = np.zeros(len(counts), dtype=bool)
    paired[link[pairs[:, 0]]] = True
    whole = np.flatnonzero((counts >= 2) & ~paired)
    if len(whole):
        rows = np.flatnonzero(np.isin(link, whole))
        lifted = np.column_stack([q_m[rows], link[rows].astype(np.float64) * LINK_APART_M])
        d2, idx = cKDTree(lifted).query(lifted, k=2)
        dist[rows], other[rows] = d2[:, 1], rows[idx[:, 1]]
    return dist, other


def energy_per_link(
    table: LinkTable, q_m: FloatArray, p_mps: FloatArray, link: IntArray, pairs: IntArray
) -> FloatArray:
    """H = V_p + V_k + V_b of the vehicles of each link of ``table``, shape (L,), m^2/s^2.

    Parameters
    ----------
    table : LinkTable
    q_m, p_mps : ndarray (N, 3)
        Positions (m) and velocities (m/s), each in its link's frame.
    link : ndarray (N,) of int
        The link each vehicle is in (it counts in that link's H only).
    pairs : ndarray (P, 2) of int
        Pairs of one link holding every pair closer than its r* (:func:`same_link_pairs`).
    """
    n_links = len(table)
    dv = p_mps - table.v_hat_mps[link]
    vk_rows = 0.5 * np.add.reduce(dv * dv, axis=1)
    d_in = table.wall_distances_m(q_m, link)
    vb_rows = _psi(d_in, table.d_hat_b_m[link][:, None]).sum(axis=1)
    h: FloatArray = np.bincount(link, weights=vk_rows + vb_rows, minlength=n_links).astype(
        np.float64
    )
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]
        d = q_m[i] - q_m[j]
        r2 = np.add.reduce(d * d, axis=1)
        lk = link[i]
        eps = table.eps[lk]
        sigma = r2 / (np.sqrt(1.0 + eps * r2) + 1.0)
        h += np.bincount(lk, weights=_psi(sigma, table.d_hat_m[lk]), minlength=n_links)
    return h


def _psi(x: FloatArray, d_hat: Any) -> FloatArray:
    """protocols.control.potentials.psi with a d_hat per element (broadcast)."""
    out: FloatArray = np.where(x < d_hat, log_cosh(x - d_hat), 0.0)
    return out


def acceleration_in_own_links(
    table: LinkTable,
    x_ecef_m: FloatArray,
    v_ecef_mps: FloatArray,
    dt_s: FloatArray,
    targets: IntArray,
    target_link: IntArray,
    pairs: IntArray,
) -> FloatArray:
    """The law's u for the ``targets`` rows, each in its own link, among all the vehicles.

    Every vehicle j is carried at constant velocity for ``dt_s[j]``; vehicle i's u is its
    link's law (protocols.control.apf.acceleration, true gradient) at those positions, with
    every other vehicle as a neighbour, converted to i's link frame exactly (its rotation and
    offset) as that link's own evaluation would.

    Parameters
    ----------
    table : LinkTable
    x_ecef_m, v_ecef_mps : ndarray (N, 3)
        Every vehicle's ECEF position (m) and velocity (m/s).
    dt_s : ndarray (N,)
        How long each is carried, s.
    targets : ndarray (M,) of int
        Rows whose u is wanted.
    target_link : ndarray (M,) of int
        The link of each target.
    pairs : ndarray (P, 2) of int
        Pairs of rows holding every pair closer than the targets' r* once carried
        (:func:`neighbour_pairs`).

    Returns
    -------
    ndarray (M, 3)
        u, m/s^2, each in its target's link frame.
    """
    m = len(targets)
    u = np.zeros((m, 3))
    if m == 0:
        return u
    dt = dt_s[:, None]
    q_own = table.to_link(x_ecef_m[targets], target_link)
    p_own = table.vectors_to_link(v_ecef_mps[targets], target_link)
    q_own = q_own + p_own * dt[targets]
    n = len(x_ecef_m)
    if len(pairs):
        at = np.full(n, -1, dtype=np.intp)
        at[targets] = np.arange(m)
        a = np.concatenate([pairs[:, 0], pairs[:, 1]])
        b = np.concatenate([pairs[:, 1], pairs[:, 0]])
        keep = at[a] >= 0
        k, j = at[a[keep]], b[keep]  # target slot k feels vehicle row j
        lk = target_link[k]
        q_j = table.to_link(x_ecef_m[j], lk) + table.vectors_to_link(v_ecef_mps[j], lk) * dt[j]
        d = q_own[k] - q_j
        r2 = np.einsum("nk,nk->n", d, d)
        s = np.sqrt(1.0 + table.eps[lk] * r2)
        sigma = r2 / (s + 1.0)
        w = np.tanh(np.minimum(sigma - table.d_hat_m[lk], 0.0)) / s
        for c in range(3):
            u[:, c] -= np.bincount(k, weights=w * d[:, c], minlength=m)
    unit = table.wall_unit[target_link]
    x = -np.einsum("nkj,nj->nk", unit, q_own)
    x += table.wall_offset_m[target_link] - table.d_hat_b_m[target_link][:, None]
    np.minimum(x, 0.0, out=x)
    np.tanh(x, out=x)
    u += np.einsum("nk,nkj->nj", x, unit)
    u -= table.K_per_s[target_link][:, None] * (p_own - table.v_hat_mps[target_link])
    return u


__all__ = [
    "LINK_APART_M",
    "acceleration_in_own_links",
    "energy_per_link",
    "nearest_in_link",
    "neighbour_pairs",
    "same_link_pairs",
]
