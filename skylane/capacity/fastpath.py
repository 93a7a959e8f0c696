"""The fast path: lockstep simulation of link traffic without sockets (vectorised, seeded).

Two simulators share the entry placement and the constraint checks here:

- :func:`simulate_cells` runs many independent copies ("cells") of ONE link, each with its
  own entry schedule (M vehicles every T seconds), in a single state array: copy g is moved
  ``g * spacing`` along v_hat. The walls are parallel to v_hat, so the wall term is the
  same, and copies lie much further than r* apart, so no pair crosses copies: one call of
  ``protocols.control.apf.acceleration`` per RK4 stage serves every cell (the capacity study).
- :class:`skylane.capacity.fastnet.NetworkSim` runs a whole network (per-link neighbour search,
  junction transitions, entries and exits).

Both integrate with ``protocols.control.sim.rk4_step`` and the law
``protocols.control.apf.acceleration``;
no second implementation of the math. Constraint checks are Theorem 1's C1-C3 as design.md
section 2 reads them: speed ``|p| in [v_min, v_max]``, separation ``|q_ij| >= d_min`` and
wall distance ``d_in >= d_b_min``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from protocols.control.apf import acceleration
from protocols.control.neighbours import pairs_within
from protocols.control.potentials import wall_distances_m
from protocols.control.sim import cross_section_box, link_basis, rk4_step
from protocols.document.geometry import BoolArray
from protocols.document.link import FloatArray, Link

SEPARATION_WATCH = 2.0
"""Pairs closer than this many d_min are tracked for the reported minimum separation."""


@dataclass(frozen=True)
class Violation:
    """The first constraint a cell broke: ``constraint`` in {"separation", "speed",
    "boundary"}, at ``t_s`` (s after the first entry), with the offending ``value`` (m or m/s)
    and the ``limit`` it broke."""

    constraint: str
    t_s: float
    value: float
    limit: float


@dataclass(frozen=True)
class CellResult:
    """Outcome of one (M, T) cell: safe, or the first violation; with observed margins."""

    m: int
    period_s: float
    duration_s: float
    dt_s: float
    violation: Violation | None
    entered: int
    exited: int
    max_in_link: int
    min_separation_m: float | None  # None: no pair ever closer than SEPARATION_WATCH d_min
    min_speed_mps: float
    max_speed_mps: float
    min_wall_m: float

    @property
    def safe(self) -> bool:
        """No C1-C3 violation over the whole duration."""
        return self.violation is None

    @property
    def per_hour(self) -> float:
        """Scheduled throughput M * 3600 / T (sUAS/hour)."""
        return self.m * 3600.0 / self.period_s


def entrance_offset_m(link: Link, cross: FloatArray) -> FloatArray:
    """Distance along v_hat of the entrance plane for cross-section points (k, 3) (m, (k,)).

    The entrance rows are ``A_e q <= b_e`` with ``A_e . e < 0``; for ``q = s e + c`` the
    smallest admissible s is ``max_rows (b_e - A_e c) / (A_e e)``.
    """
    e = link_basis(link)[0]
    a, b = link.entrance.A, link.entrance.b_m
    s: FloatArray = ((b[None, :] - cross @ a.T) / (a @ e)[None, :]).max(axis=1)
    return s


def entrance_lattice(link: Link) -> tuple[FloatArray, float]:
    """Entry slots on the entrance face: points of the set A pairwise at least r* apart.

    A k1 x k2 lattice over the cross-section box of A (protocols.control.sim.cross_section_box),
    shrunk by a jitter margin j on every side so that a per-axis jitter in [-j, j] keeps every
    pair >= r* apart and every point inside A. Returns the slots (K, 3) in the link frame
    (on the entrance plane) and j (m).
    """
    basis = link_basis(link)
    box = cross_section_box(link)
    r = link.r_star_m
    width = box[1] - box[0]
    k = np.maximum(np.floor(width / r).astype(int) + 1, 1)
    # spacing (w - 2j)/(k - 1) - 2j >= r for the jitter j: j = (w - r (k - 1)) / (2k)
    jit = float(np.min(np.where(k > 1, (width - r * (k - 1)) / (2.0 * k), width / 2.0)))
    axes = [
        np.linspace(box[0, a] + jit, box[1, a] - jit, int(k[a]))
        if k[a] > 1
        else np.array([0.5 * (box[0, a] + box[1, a])])
        for a in range(2)
    ]
    g2, g3 = np.meshgrid(axes[0], axes[1], indexing="ij")
    cross = np.column_stack([g2.ravel(), g3.ravel()]) @ basis[1:]
    keep = (wall_distances_m(cross, link) >= link.d_hat_b_m + jit - 1e-9).all(axis=1)
    cross = cross[keep]
    slots: FloatArray = cross + (entrance_offset_m(link, cross) + 1e-6)[:, None] * basis[0]
    return slots, jit


def entry_group(
    link: Link,
    m: int,
    rng: np.random.Generator,
    speed_error_mps: float,
    slots: FloatArray,
    jitter_m: float,
) -> tuple[FloatArray, FloatArray]:
    """M entrants: distinct random slots with jitter, velocities v_hat + a uniform draw from
    the ball of radius ``speed_error_mps`` (so kappa <= 1/2 speed_error^2)."""
    if m > slots.shape[0]:
        raise ValueError(f"M = {m} > {slots.shape[0]} entry slots at r* spacing")
    basis = link_basis(link)
    pick = rng.choice(slots.shape[0], size=m, replace=False)
    jit = rng.uniform(-jitter_m, jitter_m, size=(m, 2)) @ basis[1:]
    q = slots[pick] + jit
    direction = rng.standard_normal((m, 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    radius = speed_error_mps * rng.uniform(0.0, 1.0, size=m) ** (1.0 / 3.0)
    p = link.v_hat_mps + direction * radius[:, None]
    return q, p


def beyond_exit(q_m: FloatArray, link: Link) -> BoolArray:
    """Whether each position (N, 3) is past an exit face (``A_x q > b_x`` for some row)."""
    out: BoolArray = np.any(q_m @ link.exit.A.T > link.exit.b_m, axis=1)
    return out


def cell_seed(seed: int, m: int, period_s: float) -> np.random.Generator:
    """The generator of one cell: depends on (seed, M, T) only, not on what else runs."""
    return np.random.default_rng([seed, m, round(period_s * 1000.0)])


def _no_dissipation(p: FloatArray) -> float:
    return 0.0


def simulate_cells(
    link: Link,
    cells: Sequence[tuple[int, float]],
    *,
    duration_s: float,
    dt_s: float,
    entry_speed_error_mps: float,
    seed: int,
    progress: Callable[[float], None] | None = None,
) -> list[CellResult]:
    """Simulate every (M, T) cell of ``cells`` on copies of ``link`` in one lockstep batch.

    Parameters
    ----------
    link : Link
    cells : sequence of (int, float)
        (M, T_s): M entrants every T seconds from t = 0.
    duration_s : float
        Simulated time per cell, s.
    dt_s : float
        RK4 step, s; entries happen at the step nearest to k T.
    entry_speed_error_mps : float
        Bound on ``|p - v_hat|`` of entrants, m/s.
    seed : int
        Each cell draws from :func:`cell_seed` (seed, M, T).
    progress : callable, optional
        Called after each step with the fraction of steps done.

    Returns
    -------
    list of CellResult, in the order of ``cells``.
    """
    g = len(cells)
    if g == 0:
        return []
    basis = link_basis(link)
    e = basis[0]
    slots, jit = entrance_lattice(link)
    length = float(np.ptp(np.concatenate([link.entrance.b_m, link.exit.b_m]))) + 1000.0
    spacing = 4.0 * (length + 100.0 * link.r_star_m)
    offsets = np.arange(g)[:, None] * spacing * e[None, :]
    rngs = [cell_seed(seed, m, t) for m, t in cells]
    entry_every = [max(1, round(t / dt_s)) for _, t in cells]
    n_steps = round(duration_s / dt_s)
    q = np.zeros((0, 3))
    p = np.zeros((0, 3))
    owner = np.zeros(0, dtype=np.intp)
    live = np.ones(g, dtype=bool)
    violation: list[Violation | None] = [None] * g
    entered = np.zeros(g, dtype=np.int64)
    exited = np.zeros(g, dtype=np.int64)
    peak = np.zeros(g, dtype=np.int64)
    min_sep = np.full(g, np.inf)
    vmin = np.full(g, np.inf)
    vmax = np.zeros(g)
    wmin = np.full(g, np.inf)
    watch = SEPARATION_WATCH * link.d_min_m

    def accel(qq: FloatArray, pp: FloatArray) -> FloatArray:
        return acceleration(qq, pp, link)

    for k in range(n_steps + 1):
        t_s = k * dt_s
        new_q, new_p, new_o = [q], [p], [owner]
        for c in np.flatnonzero(live).tolist():
            if k % entry_every[c] == 0 and k < n_steps:
                m = cells[c][0]
                gq, gp = entry_group(link, m, rngs[c], entry_speed_error_mps, slots, jit)
                new_q.append(gq + offsets[c])
                new_p.append(gp)
                new_o.append(np.full(m, c, dtype=np.intp))
                entered[c] += m
        q, p, owner = np.concatenate(new_q), np.concatenate(new_p), np.concatenate(new_o)
        bad_cells = _check(link, q, p, owner, t_s, watch, violation, min_sep, vmin, vmax, wmin)
        if bad_cells.size:
            live[bad_cells] = False
            keep = live[owner]
            q, p, owner = q[keep], p[keep], owner[keep]
        np.maximum(peak, np.bincount(owner, minlength=g), out=peak)
        if k == n_steps or not live.any():
            break
        q, p, _ = rk4_step(q, p, dt_s, accel, _no_dissipation)
        out = beyond_exit(q - offsets[owner], link)
        if out.any():
            exited += np.bincount(owner[out], minlength=g)
            q, p, owner = q[~out], p[~out], owner[~out]
        if progress is not None:
            progress((k + 1) / n_steps)
    return [
        CellResult(
            m=int(cells[c][0]),
            period_s=float(cells[c][1]),
            duration_s=float(duration_s),
            dt_s=float(dt_s),
            violation=violation[c],
            entered=int(entered[c]),
            exited=int(exited[c]),
            max_in_link=int(peak[c]),
            min_separation_m=None if not np.isfinite(min_sep[c]) else float(min_sep[c]),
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
    t_s: float,
    watch_m: float,
    violation: list[Violation | None],
    min_sep: FloatArray,
    vmin: FloatArray,
    vmax: FloatArray,
    wmin: FloatArray,
) -> np.ndarray:
    """Update the margins of every cell; record first violations; return the cells that
    broke a constraint at this sample."""
    if q.shape[0] == 0:
        return np.zeros(0, dtype=np.intp)
    speed = np.sqrt(np.einsum("ik,ik->i", p, p))
    wall = wall_distances_m(q, link).min(axis=1)
    np.minimum.at(vmin, owner, speed)
    np.maximum.at(vmax, owner, speed)
    np.minimum.at(wmin, owner, wall)
    i, _, _, r2 = pairs_within(q, watch_m)
    sep = np.sqrt(r2)
    if i.size:
        np.minimum.at(min_sep, owner[i], sep)
    bad: list[int] = []
    checks: list[tuple[str, np.ndarray, FloatArray, float]] = [
        ("separation", owner[i][sep < link.d_min_m], sep[sep < link.d_min_m], link.d_min_m),
        ("speed", owner[speed < link.v_min_mps], speed[speed < link.v_min_mps], link.v_min_mps),
        ("speed", owner[speed > link.v_max_mps], speed[speed > link.v_max_mps], link.v_max_mps),
        ("boundary", owner[wall < link.d_b_min_m], wall[wall < link.d_b_min_m], link.d_b_min_m),
    ]
    for name, who, value, limit in checks:
        for c, v in zip(who.tolist(), value.tolist(), strict=True):
            if violation[c] is None:
                violation[c] = Violation(name, t_s, float(v), float(limit))
                bad.append(c)
    return np.asarray(sorted(set(bad)), dtype=np.intp)
