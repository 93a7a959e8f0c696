"""Entries into a link flown by an airframe's closed loop: H over time and Theorem 1's C1-C3.

Each cell (M, T) is one copy of the link receiving M entrants every T seconds, placed as
the capacity study places them (``skylane.capacity.fastpath``: distinct entrance slots at
least r* apart, speed errors drawn up to e, the same per-cell seeds). All copies fly in one
:class:`~skylane.analysis.closed_loop.Loop`, copy g moved ``g * spacing`` along v_hat (the
walls are parallel to v_hat and copies lie far beyond r*, so one call of the law serves
every copy, as in the fast path). Per copy the result holds the peak of H (the link's
energy: pairs, speed errors and walls of the vehicles in it), its time, and the first
violation of separation (|q_ij| >= d_min), speed (|p| in [v_min, v_max]) or boundary
(d_in >= d_b_min).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from protocols.control.apf import acceleration
from protocols.control.neighbours import pairs_within
from protocols.control.potentials import psi, sigma_norm_of_r2, wall_distances_m
from protocols.control.sim import link_basis
from protocols.document.link import FloatArray, Link
from skylane.analysis.airframes import Airframe
from skylane.analysis.closed_loop import make_loop
from skylane.capacity.fastpath import (
    Violation,
    beyond_exit,
    cell_seed,
    entrance_lattice,
    entry_group,
)


@dataclass(frozen=True)
class StreamResult:
    """One cell: M entrants every T s for ``duration_s``, flown by one airframe's loop."""

    m: int
    period_s: float
    duration_s: float
    violation: Violation | None
    h_max: float
    h_max_t_s: float
    entered: int
    exited: int
    min_separation_m: float
    min_speed_mps: float
    max_speed_mps: float
    min_wall_m: float

    @property
    def safe(self) -> bool:
        return self.violation is None

    @property
    def per_hour(self) -> float:
        return self.m * 3600.0 / self.period_s


def _energy_per_copy(
    link: Link, q: FloatArray, p: FloatArray, owner: np.ndarray, g: int
) -> tuple[FloatArray, FloatArray, np.ndarray]:
    """H of every copy (g,), and the pairs' owners and distances (for the separation check)."""
    i, _, _, r2 = pairs_within(q, link.r_star_m)
    pair = psi(sigma_norm_of_r2(r2, link.eps), link.d_hat_m)
    h = np.bincount(owner[i], weights=pair, minlength=g).astype(np.float64)
    dv = p - link.v_hat_mps
    h += np.bincount(owner, weights=0.5 * np.einsum("ik,ik->i", dv, dv), minlength=g)
    walls = wall_distances_m(q, link)
    h += np.bincount(owner, weights=psi(walls, link.d_hat_b_m).sum(axis=1), minlength=g)
    out: FloatArray = h
    return out, owner[i], np.sqrt(r2)


def fly_entries(
    af: Airframe,
    link: Link,
    cells: Sequence[tuple[int, float]],
    *,
    duration_s: float,
    entry_speed_error_mps: float,
    seed: int,
    stop_on_violation: bool = True,
    step_s: float | None = None,
) -> list[StreamResult]:
    """Fly every (M, T) cell of ``cells`` for ``duration_s`` with ``af``'s loop, all at once.

    Parameters
    ----------
    af, link : the airframe and the link.
    cells : (M, T_s) pairs; M entrants every T seconds from t = 0.
    duration_s : simulated time per cell, s.
    entry_speed_error_mps : bound on |p - v_hat| of entrants, m/s.
    seed : each cell draws from ``fastpath.cell_seed(seed, M, T)``; the r-th repeat of
        a cell in ``cells`` from ``cell_seed(seed + r, M, T)`` (independent replicas).
    stop_on_violation : drop a cell's vehicles at its first violation (capacity search).
    step_s : the loop's step (default: the executor's control period; 0.05 s for the
        double integrator, integrated by RK4).

    Returns
    -------
    list of StreamResult, in the order of ``cells``.
    """
    g = len(cells)
    if g == 0:
        return []
    dt = af.control_period_s if step_s is None else float(step_s)
    e = link_basis(link)[0]
    slots, jit = entrance_lattice(link)
    length = float(np.ptp(np.concatenate([link.entrance.b_m, link.exit.b_m]))) + 1000.0
    spacing = 4.0 * (length + 100.0 * link.r_star_m)
    offsets = np.arange(g)[:, None] * spacing * e[None, :]
    # a cell repeated is an independent replica: its r-th copy draws with seed + r
    replica = [sum(1 for other in cells[:c] if other == cells[c]) for c in range(g)]
    rngs = [cell_seed(seed + r, m, t) for r, (m, t) in zip(replica, cells, strict=True)]
    every = [max(1, round(t / dt)) for _, t in cells]
    n_steps = round(duration_s / dt)
    loop = make_loop(af, link)
    owner = np.zeros(0, dtype=np.intp)
    live = np.ones(g, dtype=bool)
    violation: list[Violation | None] = [None] * g
    entered = np.zeros(g, dtype=np.int64)
    exited = np.zeros(g, dtype=np.int64)
    h_max = np.zeros(g)
    h_max_t = np.zeros(g)
    min_sep = np.full(g, np.inf)
    vmin = np.full(g, np.inf)
    vmax = np.zeros(g)
    wmin = np.full(g, np.inf)

    def accel(q: FloatArray, p: FloatArray) -> FloatArray:
        return acceleration(q, p, link)

    for k in range(n_steps + 1):
        t_s = k * dt
        for c in np.flatnonzero(live).tolist():
            if k % every[c] == 0 and k < n_steps:
                m = cells[c][0]
                gq, gp = entry_group(link, m, rngs[c], entry_speed_error_mps, slots, jit)
                loop.add(gq + offsets[c], gp)
                owner = np.concatenate([owner, np.full(m, c, dtype=np.intp)])
                entered[c] += m
        q, p = loop.q, loop.p
        if q.shape[0]:
            h, pair_owner, sep = _energy_per_copy(link, q, p, owner, g)
            better = live & (h > h_max)
            h_max = np.where(better, h, h_max)
            h_max_t = np.where(better, t_s, h_max_t)
            bad = _check(link, q, p, owner, pair_owner, sep, t_s, violation,
                         (min_sep, vmin, vmax, wmin))  # fmt: skip
            if stop_on_violation and bad.size:
                live[bad] = False
                keep = live[owner]
                loop.keep(keep)
                owner = owner[keep]
        if k == n_steps or not live.any():
            break
        if loop.n:
            loop.control(accel(loop.q, loop.p), t_s)
            loop.advance(dt, accel)
            out = beyond_exit(loop.q - offsets[owner], link)
            if out.any():
                exited += np.bincount(owner[out], minlength=g)
                loop.keep(~out)
                owner = owner[~out]
    return [
        StreamResult(
            m=int(cells[c][0]),
            period_s=float(cells[c][1]),
            duration_s=float(duration_s),
            violation=violation[c],
            h_max=float(h_max[c]),
            h_max_t_s=float(h_max_t[c]),
            entered=int(entered[c]),
            exited=int(exited[c]),
            min_separation_m=float(min_sep[c]),
            min_speed_mps=float(vmin[c]),
            max_speed_mps=float(vmax[c]),
            min_wall_m=float(wmin[c]),
        )
        for c in range(g)
    ]


def _check(
    link: Link,
    q: FloatArray,
    p: FloatArray,
    owner: np.ndarray,
    pair_owner: np.ndarray,
    sep: FloatArray,
    t_s: float,
    violation: list[Violation | None],
    margins: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
) -> np.ndarray:
    """Update every copy's margins, record first violations, return the copies that broke
    a constraint at this sample."""
    min_sep, vmin, vmax, wmin = margins
    speed = np.sqrt(np.einsum("ik,ik->i", p, p))
    wall = wall_distances_m(q, link).min(axis=1)
    np.minimum.at(vmin, owner, speed)
    np.maximum.at(vmax, owner, speed)
    np.minimum.at(wmin, owner, wall)
    if sep.size:
        np.minimum.at(min_sep, pair_owner, sep)
    bad: list[int] = []
    checks = (
        ("separation", pair_owner[sep < link.d_min_m], sep[sep < link.d_min_m], link.d_min_m),
        ("speed", owner[speed < link.v_min_mps], speed[speed < link.v_min_mps], link.v_min_mps),
        ("speed", owner[speed > link.v_max_mps], speed[speed > link.v_max_mps], link.v_max_mps),
        ("boundary", owner[wall < link.d_b_min_m], wall[wall < link.d_b_min_m], link.d_b_min_m),
    )
    for name, who, value, limit in checks:
        for c, v in zip(who.tolist(), value.tolist(), strict=True):
            if violation[c] is None:
                violation[c] = Violation(name, t_s, float(v), float(limit))
                bad.append(c)
    return np.asarray(sorted(set(bad)), dtype=np.intp)
