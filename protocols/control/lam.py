"""Estimate Prop. 1's lambda: H(t) <= lambda H(t0) / (t - t0) (design.md section 2 item 8).

lambda has no closed form, so it is estimated by simulation: over randomised initial
configurations of a fixed group in the set A with H(t0) <= c*, each trial gives
``max_t (t - t0) H(t) / H(t0)`` and the estimate reports the max, p90 and median over trials.

Trials: a group of M vehicles (M cycling through ``group_sizes``) is placed uniformly in the
set A over a slab of ``M r* / 2`` along v_hat, redrawn while its pair energy exceeds 0.9 c*;
the energy left up to a uniformly drawn level H0 in [V_p, c*] goes into Gaussian velocity
deviations. All trials run in one (trials, M_max, 3) array, vehicles interacting only within
their own trial (the same as placing trials infinitely far apart along v_hat), with RK4 at
``dt_s`` up to ``horizon_s``.

Defaults: ``dt_s = 0.05`` s (lambda moves by ~1e-4 relative against dt = 0.01 s; the test
bounds it at 1e-3, tests/protocols/test_lambda.py) and ``horizon_s = 6 / K`` (60 s for
K = 0.1). Measured for Table 1 over 256 trials: every max of (t - t0) H(t)/H(t0) falls
before t = 10 s (median 5 s = 1/(2K)) and the ratio is below 2e-5 at 80 s; a trial still
at its max at the horizon is counted in ``at_horizon``. 64 trials of the paper's link take
about 0.6 s on this machine (``skylane link check``'s default).

Closed form to check against: one vehicle with no potentials has H = H0 exp(-2 K t), so
lambda = max_t t exp(-2 K t) = 1 / (2 K e).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from protocols.control.neighbours import IntArray
from protocols.control.potentials import log_cosh
from protocols.control.safety import safety_constants
from protocols.control.sim import cross_section_box, rk4_step, sample_in_set_A
from protocols.document.link import FloatArray, Link

DEFAULT_GROUP_SIZES = (1, 2, 3, 4, 6)
DEFAULT_DT_S = 0.05
PAIR_ENERGY_CAP = 0.9  # a trial's pair energy may use at most this fraction of c*
SLAB_PER_VEHICLE = 0.5  # a trial of M vehicles starts in a slab of M * 0.5 r* along v_hat


@dataclass(frozen=True)
class LambdaEstimate:
    """lambda estimate (s) over ``trials`` simulated groups.

    ``min_s`` is the smallest trial value (>= 1/(2 K e) for exact dynamics, since
    dH/dt >= -2 K H). ``at_horizon`` counts trials whose (t - t0) H(t) / H(t0) was still
    rising at the end of ``horizon_s`` (their value is a lower bound; 0: horizon long enough).
    """

    max_s: float
    p90_s: float
    median_s: float
    trials: int
    horizon_s: float
    dt_s: float
    group_sizes: tuple[int, ...]
    seed: int
    min_s: float
    at_horizon: int


class GroupLaw:
    """The law and H for G independent groups of up to M vehicles, states (G, M, 3).

    Vehicles interact only within their group (the same as groups infinitely far apart
    along v_hat); ``active`` (G, M) marks the slots holding a vehicle. Pairs are the M(M-1)/2
    slot pairs, scattered back with a fixed incidence matrix (one matmul).
    """

    def __init__(self, link: Link, active: npt.ArrayLike) -> None:
        self.link = link
        act = np.asarray(active, dtype=bool)
        m = act.shape[1]
        self.iu, self.ju = np.triu_indices(m, 1)
        inc = np.zeros((m, self.iu.size))
        inc[self.iu, np.arange(self.iu.size)] = -1.0  # force on i is -w q_ij
        inc[self.ju, np.arange(self.iu.size)] = 1.0
        self.incidence = inc
        self.pair_on = (act[:, self.iu] & act[:, self.ju]).astype(np.float64)
        self.on = act.astype(np.float64)[:, :, None]
        self.normals = link.wall_unit_normals
        self.offsets = link.wall_offsets_m

    def _geometry(self, q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        lk = self.link
        d = q[:, self.iu] - q[:, self.ju]
        r2 = np.einsum("gpk,gpk->gp", d, d)
        s = np.sqrt(1.0 + lk.eps * r2)
        x = r2 / (s + 1.0) - lk.d_hat_m
        np.minimum(x, 0.0, out=x)
        xb = self.offsets - q @ self.normals.T - lk.d_hat_b_m
        np.minimum(xb, 0.0, out=xb)
        return d, s, x, xb

    def acceleration(self, q: FloatArray, p: FloatArray) -> FloatArray:
        """u of every slot (G, M, 3); 0 for inactive slots."""
        d, s, x, xb = self._geometry(q)
        w = np.tanh(x) / s * self.pair_on
        u: FloatArray = self.incidence @ (w[:, :, None] * d)
        u += np.tanh(xb) @ self.normals
        u -= self.link.K_per_s * (p - self.link.v_hat_mps)
        u *= self.on
        return u

    def energies(self, q: FloatArray, p: FloatArray) -> FloatArray:
        """(pairwise, kinetic, boundary) energy of every group, shape (G, 3)."""
        _, _, x, xb = self._geometry(q)
        pair = (log_cosh(x) * self.pair_on).sum(axis=1)
        dv = (p - self.link.v_hat_mps) * self.on
        kin = 0.5 * np.einsum("gik,gik->g", dv, dv)
        bnd = (log_cosh(xb) * self.on).sum(axis=(1, 2))
        out: FloatArray = np.stack((pair, kin, bnd), axis=1)
        return out


def initial_groups(
    link: Link,
    sizes: list[int],
    c_star: float,
    rng: np.random.Generator,
    *,
    max_rounds: int = 200,
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]]:
    """Positions and velocities (G, M_max, 3) and the active mask (G, M_max) of every trial."""
    g, m_max = len(sizes), max(sizes)
    size = np.asarray(sizes)
    active = np.arange(m_max)[None, :] < size[:, None]
    law = GroupLaw(link, active)
    box = cross_section_box(link)
    q = np.zeros((g, m_max, 3))
    p = np.tile(link.v_hat_mps, (g, m_max, 1))
    pending = np.arange(g)
    for _ in range(max_rounds):
        slots = active[pending]
        lengths = np.broadcast_to(
            (size[pending] * SLAB_PER_VEHICLE * link.r_star_m)[:, None], slots.shape
        )
        fresh = q[pending]
        fresh[slots] = sample_in_set_A(link, lengths[slots], rng, box=box)
        q[pending] = fresh
        pair = law.energies(q, p)[pending, 0]
        pending = pending[pair > PAIR_ENERGY_CAP * c_star]
        if pending.size == 0:
            break
    else:
        raise ValueError("could not draw groups whose pair energy is below c*")
    vp = law.energies(q, p)[:, 0]
    h0 = rng.uniform(vp, c_star)
    dev = rng.standard_normal((g, m_max, 3)) * active[:, :, None]
    norm2 = np.einsum("gik,gik->g", dev, dev)
    scale = np.sqrt(2.0 * np.maximum(h0 - vp, 0.0) / np.where(norm2 > 0.0, norm2, 1.0))
    p = p + dev * scale[:, None, None]
    return q, p, active


def lambda_of_trajectories(t_s: FloatArray, h: FloatArray) -> tuple[FloatArray, IntArray]:
    """Per trial ``max_t t H(t) / H(0)`` and its argmax sample, from samples ``h`` (T, G)."""
    ratio = t_s[:, None] * h / h[0][None, :]
    return ratio.max(axis=0), ratio.argmax(axis=0)


def simulate_groups(
    q0: FloatArray,
    p0: FloatArray,
    law: GroupLaw,
    *,
    dt_s: float,
    horizon_s: float,
) -> tuple[FloatArray, FloatArray]:
    """RK4 of independent groups; returns sample times (T,) and H of every group (T, G)."""
    n_steps = round(horizon_s / dt_s)
    q, p = q0.copy(), p0.copy()
    hs = np.empty((n_steps + 1, q.shape[0]))
    hs[0] = law.energies(q, p).sum(axis=1)
    for k in range(1, n_steps + 1):
        q, p, _ = rk4_step(q, p, dt_s, law.acceleration, _no_dissipation)
        hs[k] = law.energies(q, p).sum(axis=1)
    t_s: FloatArray = np.arange(n_steps + 1, dtype=np.float64) * dt_s
    return t_s, hs


def _no_dissipation(p: FloatArray) -> float:
    return 0.0


def estimate_lambda(
    link: Link,
    *,
    trials: int = 64,
    seed: int = 0,
    group_sizes: tuple[int, ...] = DEFAULT_GROUP_SIZES,
    horizon_s: float | None = None,
    dt_s: float = DEFAULT_DT_S,
) -> LambdaEstimate:
    """Estimate lambda (s) of ``link`` by simulating ``trials`` random groups (seeded).

    Parameters
    ----------
    link : Link
    trials : int
        Number of initial configurations (>= 1).
    seed : int
        Seed of numpy's default generator; equal seeds give equal estimates.
    group_sizes : tuple of int
        Vehicles per trial, cycled over the trials.
    horizon_s : float, optional
        Simulated time per trial, s (default 6 / K).
    dt_s : float
        RK4 step, s.

    Returns
    -------
    LambdaEstimate
    """
    trial = seeded_trials(link, trials, seed, group_sizes, horizon_s)
    law = GroupLaw(link, trial.active)
    t_s, hs = simulate_groups(trial.q0, trial.p0, law, dt_s=dt_s, horizon_s=trial.horizon_s)
    return estimate_of(t_s, hs, trial, dt_s=dt_s, seed=seed)


@dataclass(frozen=True)
class SeededTrials:
    """The initial groups of :func:`estimate_lambda` (and of any other loop flown over the
    same trials: skylane.analysis.trials), with the horizon and c* they were drawn for."""

    q0: FloatArray
    p0: FloatArray
    active: npt.NDArray[np.bool_]
    horizon_s: float
    c_star: float
    group_sizes: tuple[int, ...]
    trials: int


def seeded_trials(
    link: Link,
    trials: int,
    seed: int,
    group_sizes: tuple[int, ...] = DEFAULT_GROUP_SIZES,
    horizon_s: float | None = None,
) -> SeededTrials:
    """``trials`` seeded groups (sizes cycled over ``group_sizes``) in the set A with
    H(t0) <= c*; the horizon defaults to 6 / K. Raises ValueError for no trial or c* <= 0."""
    if trials < 1 or not group_sizes or min(group_sizes) < 1:
        raise ValueError("need trials >= 1 and group sizes >= 1")
    horizon = 6.0 / link.K_per_s if horizon_s is None else float(horizon_s)
    c_star = safety_constants(link).c_star
    if not c_star > 0.0:
        raise ValueError(f"c* = {c_star} <= 0: no initial configuration is admissible")
    rng = np.random.default_rng(seed)
    sizes = [group_sizes[k % len(group_sizes)] for k in range(trials)]
    q0, p0, active = initial_groups(link, sizes, c_star, rng)
    return SeededTrials(q0, p0, active, horizon, c_star, tuple(group_sizes), trials)


def estimate_of(
    t_s: FloatArray, hs: FloatArray, trial: SeededTrials, *, dt_s: float, seed: int
) -> LambdaEstimate:
    """The estimate from the trials' energies ``hs`` (steps x trials) at times ``t_s``."""
    lam, arg = lambda_of_trajectories(t_s, hs)
    return LambdaEstimate(
        max_s=float(lam.max()),
        p90_s=float(np.percentile(lam, 90)),
        median_s=float(np.median(lam)),
        trials=trial.trials,
        horizon_s=trial.horizon_s,
        dt_s=dt_s,
        group_sizes=trial.group_sizes,
        seed=seed,
        min_s=float(lam.min()),
        at_horizon=int(np.count_nonzero(arg == len(t_s) - 1)),
    )
