"""Lockstep simulation of the double-integrator link under the APF law (pure, deterministic).

``step`` advances (q, p) by one classical RK4 step; ``simulate`` runs a fixed group for a
duration and records H, its parts and the dissipated energy ``K int sum |p_i - v_hat|^2 dt``,
which RK4 integrates alongside the state from the same four stages. With the true gradient,
``H(t) - H(0) + dissipated(t)`` stays at the integrator's error: for a 6-vehicle cluster over
60 s, 7e-7 of H(0) at dt = 5 ms, 1.8e-6 at 10 ms, 5e-6 at 20 ms (second order, not fourth:
psi'' jumps at ||q||_s = d_hat). With the printed q_hat it is 1.6e-2
(tests/protocols/test_energy.py).

No clock, no global state, no randomness inside: equal inputs give equal bits. Random
initial states come from :func:`random_states` with an explicit seed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from protocols.control.apf import acceleration
from protocols.control.energy import hamiltonian_parts
from protocols.control.potentials import Gradient, wall_distances_m
from protocols.document.link import FloatArray, Link
from protocols.document.lp import linprog

Field = Callable[[FloatArray, FloatArray], FloatArray]


@dataclass(frozen=True)
class Trajectory:
    """Recorded samples of a simulation (K samples of N vehicles).

    ``dissipated`` is ``K int_0^t sum_i |p_i - v_hat|^2 dt`` at each sample, so that
    ``energy_error`` = H(t) - H(0) + dissipated(t) is zero for exact dynamics.
    """

    t_s: FloatArray  # (K,)
    q_m: FloatArray  # (K, N, 3)
    p_mps: FloatArray  # (K, N, 3)
    H: FloatArray  # (K,)
    pairwise: FloatArray  # (K,)
    kinetic: FloatArray  # (K,)
    boundary: FloatArray  # (K,)
    dissipated: FloatArray  # (K,)

    @property
    def energy_error(self) -> FloatArray:
        """H(t) - H(0) + K int sum |dv|^2 dt at every sample (m^2/s^2)."""
        out: FloatArray = self.H - self.H[0] + self.dissipated
        return out

    @property
    def relative_energy_error(self) -> float:
        """max_t |energy_error(t)| / H(0)."""
        return float(np.max(np.abs(self.energy_error)) / self.H[0])


def rk4_step(
    q: FloatArray,
    p: FloatArray,
    dt_s: float,
    accel: Field,
    dissipation: Callable[[FloatArray], float],
) -> tuple[FloatArray, FloatArray, float]:
    """One RK4 step of q' = p, p' = accel(q, p), D' = dissipation(p); returns (q, p, dD)."""
    h = dt_s
    a1 = accel(q, p)
    d1 = dissipation(p)
    q2, p2 = q + 0.5 * h * p, p + 0.5 * h * a1
    a2 = accel(q2, p2)
    d2 = dissipation(p2)
    q3, p3 = q + 0.5 * h * p2, p + 0.5 * h * a2
    a3 = accel(q3, p3)
    d3 = dissipation(p3)
    q4, p4 = q + h * p3, p + h * a3
    a4 = accel(q4, p4)
    d4 = dissipation(p4)
    q_new = q + (h / 6.0) * (p + 2.0 * p2 + 2.0 * p3 + p4)
    p_new = p + (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    return q_new, p_new, (h / 6.0) * (d1 + 2.0 * d2 + 2.0 * d3 + d4)


def _dissipation(link: Link) -> Callable[[FloatArray], float]:
    def rate(p: FloatArray) -> float:
        dv = p - link.v_hat_mps
        return link.K_per_s * float(np.vdot(dv, dv))

    return rate


def step(
    q_m: npt.ArrayLike,
    p_mps: npt.ArrayLike,
    link: Link,
    dt_s: float,
    *,
    gradient: Gradient = "true",
) -> tuple[FloatArray, FloatArray]:
    """Advance positions (N, 3), m, and velocities (N, 3), m/s, by ``dt_s`` (RK4)."""
    q = np.asarray(q_m, dtype=np.float64)
    p = np.asarray(p_mps, dtype=np.float64)
    q1, p1, _ = rk4_step(q, p, dt_s, _field(link, gradient), _dissipation(link))
    return q1, p1


def _field(link: Link, gradient: Gradient) -> Field:
    def accel(q: FloatArray, p: FloatArray) -> FloatArray:
        return acceleration(q, p, link, gradient=gradient)

    return accel


def simulate(
    q0_m: npt.ArrayLike,
    p0_mps: npt.ArrayLike,
    link: Link,
    dt_s: float,
    duration_s: float,
    *,
    gradient: Gradient = "true",
    record_every: int = 1,
) -> Trajectory:
    """Simulate a fixed group (no entries or exits) and record every ``record_every`` steps.

    Parameters
    ----------
    q0_m, p0_mps : array_like, shape (N, 3)
        Initial positions (m) and velocities (m/s) in the link frame.
    link : Link
    dt_s : float
        Step, s; ``duration_s / dt_s`` is rounded to a whole number of steps.
    duration_s : float
        Simulated time, s.
    gradient : {"true", "printed"}
        Pair-term direction of the law (see protocols.control.apf).
    record_every : int
        Record one sample per this many steps (the first and the last are always kept).

    Returns
    -------
    Trajectory
    """
    q = np.array(q0_m, dtype=np.float64)
    p = np.array(p0_mps, dtype=np.float64)
    if not dt_s > 0.0 or duration_s < 0.0 or record_every < 1:
        raise ValueError("need dt_s > 0, duration_s >= 0 and record_every >= 1")
    n_steps = round(duration_s / dt_s)
    accel, diss = _field(link, gradient), _dissipation(link)
    keep = set(range(0, n_steps + 1, record_every)) | {n_steps}
    ts, qs, ps, parts, dis = [], [], [], [], []
    dissipated = 0.0
    for k in range(n_steps + 1):
        if k in keep:
            hp = hamiltonian_parts(q, p, link)
            ts.append(k * dt_s)
            qs.append(q.copy())
            ps.append(p.copy())
            parts.append((hp.pairwise, hp.kinetic, hp.boundary))
            dis.append(dissipated)
        if k == n_steps:
            break
        q, p, dd = rk4_step(q, p, dt_s, accel, diss)
        dissipated += dd
    arr = np.asarray(parts, dtype=np.float64).reshape(-1, 3)
    return Trajectory(
        t_s=np.asarray(ts),
        q_m=np.asarray(qs).reshape(len(ts), -1, 3),
        p_mps=np.asarray(ps).reshape(len(ts), -1, 3),
        H=arr.sum(axis=1),
        pairwise=arr[:, 0].copy(),
        kinetic=arr[:, 1].copy(),
        boundary=arr[:, 2].copy(),
        dissipated=np.asarray(dis),
    )


def link_basis(link: Link) -> FloatArray:
    """Orthonormal rows (e, e2, e3) with e along v_hat (the walls are parallel to e)."""
    e = link.v_hat_mps / link.speed_hat_mps
    helper = np.eye(3)[int(np.argmin(np.abs(e)))]
    e2 = np.cross(e, helper)
    e2 /= np.linalg.norm(e2)
    basis: FloatArray = np.vstack((e, e2, np.cross(e, e2)))
    return basis


def cross_section_box(link: Link) -> FloatArray:
    """Bounds (2, 2) of the set A's cross-section in the (e2, e3) coordinates of
    :func:`link_basis`: rows are (min, max). Four linear programs; ValueError if A is empty.
    """
    basis = link_basis(link)
    a_ub = link.wall_unit_normals @ basis[1:].T  # walls in (e2, e3) coordinates
    b_ub = link.wall_offsets_m - link.d_hat_b_m
    box = np.empty((2, 2))
    for k in range(2):
        for row, sign in ((0, 1.0), (1, -1.0)):
            c = np.zeros(2)
            c[k] = sign
            res = linprog(c, A_ub=a_ub, b_ub=b_ub, bounds=[(None, None)] * 2, method="highs")
            if res.status != 0:
                raise ValueError("the set A (d_in >= d_hat_b for every wall) is empty or unbounded")
            box[row, k] = float(res.x[k])
    return box


def sample_in_set_A(
    link: Link,
    length_m: npt.ArrayLike,
    rng: np.random.Generator,
    *,
    box: FloatArray | None = None,
    max_rounds: int = 1000,
) -> FloatArray:
    """Positions uniform in the set A over slabs ``0 <= e.q <= length_m`` along v_hat.

    ``length_m`` has one entry per position wanted (shape (n,)); returns (n, 3). ``box`` is
    :func:`cross_section_box` if already known.
    """
    lengths = np.atleast_1d(np.asarray(length_m, dtype=np.float64))
    n = lengths.shape[0]
    basis = link_basis(link)
    bx = cross_section_box(link) if box is None else box
    cross = np.empty((n, 2))
    todo = np.arange(n)
    for _ in range(max_rounds):
        cand = rng.uniform(bx[0], bx[1], size=(todo.size, 2))
        d = wall_distances_m(cand @ basis[1:], link)
        ok = (d >= link.d_hat_b_m - 1e-9).all(axis=1)
        cross[todo[ok]] = cand[ok]
        todo = todo[~ok]
        if todo.size == 0:
            along = rng.uniform(0.0, lengths)
            out: FloatArray = along[:, None] * basis[0] + cross @ basis[1:]
            return out
    raise ValueError("could not sample the set A (is it degenerate?)")


def random_states(
    link: Link, n: int, seed: int, *, length_m: float | None = None, speed_error_mps: float = 1.0
) -> tuple[FloatArray, FloatArray]:
    """Seeded initial states: n positions uniform in the set A, velocities v_hat + N(0, s^2).

    ``length_m`` (along v_hat) defaults to ``n * r*`` (about one vehicle per r* of link).
    """
    rng = np.random.default_rng(seed)
    length = length_m if length_m is not None else n * link.r_star_m
    q = sample_in_set_A(link, np.full(n, length), rng)
    p = link.v_hat_mps + speed_error_mps * rng.standard_normal((n, 3))
    return q, p
