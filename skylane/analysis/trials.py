"""Prop. 1's lambda and the energy growth of H under an airframe's closed loop, by trials.

The trials are ``protocols.control.lam``'s: the same randomised groups in the set A with
H(t0) <= c* (``initial_groups``, same seed, same draws), flown by the airframe's loop
(:mod:`skylane.analysis.closed_loop`) instead of the double integrator. From each trial's
H(t):

- lambda: ``max_t (t - t0) H(t) / H(t0)``, Prop. 1's constant as ``lam.py`` defines it;
- growth: ``max_t H(t) / H(t0)``, 1 for the double integrator (dH/dt = -K sum |dv|^2 <= 0)
  and above 1 when the loop lags the law (the realised acceleration no longer dissipates).

For the double integrator the trials go through ``lam.simulate_groups`` itself, so the
estimate is today's ``estimate_lambda`` to the bit (tests/skylane/test_link_airframe.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocols.control import entry
from protocols.control.lam import (
    DEFAULT_DT_S,
    DEFAULT_GROUP_SIZES,
    GroupLaw,
    LambdaEstimate,
    estimate_of,
    seeded_trials,
    simulate_groups,
)
from protocols.document.link import FloatArray, Link
from skylane.analysis.airframes import Airframe
from skylane.analysis.closed_loop import make_loop


@dataclass(frozen=True)
class AirframeLambda:
    """lambda (s) and the energy growth max_t H(t)/H(t0) over the trials of one airframe."""

    airframe: str
    lam: LambdaEstimate
    growth_max: float
    growth_p90: float
    growth_median: float


def fly_groups(
    af: Airframe,
    link: Link,
    q0: FloatArray,
    p0: FloatArray,
    active: np.ndarray,
    *,
    dt_s: float,
    horizon_s: float,
) -> tuple[FloatArray, FloatArray]:
    """Fly independent groups (G, M, 3) with ``af``'s loop; sample times (T,) and H (T, G).

    The double integrator is integrated by RK4 at ``dt_s`` (``lam.simulate_groups``); an
    airframe's executor steps every ``af.control_period_s`` and its H is sampled there
    (``dt_s`` is then not used).
    """
    law = GroupLaw(link, active)
    if af.is_double_integrator:
        return simulate_groups(q0, p0, law, dt_s=dt_s, horizon_s=horizon_s)
    g, m, _ = q0.shape
    loop = make_loop(af, link)
    loop.add(q0.reshape(-1, 3).copy(), p0.reshape(-1, 3).copy())
    step = af.control_period_s
    n_steps = round(horizon_s / step)
    hs = np.empty((n_steps + 1, g))

    def accel(q: FloatArray, p: FloatArray) -> FloatArray:
        u: FloatArray = law.acceleration(q.reshape(g, m, 3), p.reshape(g, m, 3)).reshape(-1, 3)
        return u

    for k in range(n_steps + 1):
        q, p = loop.q.reshape(g, m, 3), loop.p.reshape(g, m, 3)
        hs[k] = law.energies(q, p).sum(axis=1)
        if k == n_steps:
            break
        loop.control(accel(loop.q, loop.p), k * step)
        loop.advance(step, accel)
    t_s: FloatArray = np.arange(n_steps + 1, dtype=np.float64) * step
    return t_s, hs


def airframe_lambda(
    link: Link,
    af: Airframe,
    *,
    trials: int = 64,
    seed: int = 0,
    group_sizes: tuple[int, ...] = DEFAULT_GROUP_SIZES,
    horizon_s: float | None = None,
    dt_s: float = DEFAULT_DT_S,
) -> AirframeLambda:
    """lambda and energy growth of ``link`` flown by ``af`` over ``trials`` seeded groups.

    Parameters as :func:`protocols.control.lam.estimate_lambda` (the same trials).
    """
    trial = seeded_trials(link, trials, seed, group_sizes, horizon_s)
    t_s, hs = fly_groups(af, link, trial.q0, trial.p0, trial.active, dt_s=dt_s,
                         horizon_s=trial.horizon_s)  # fmt: skip
    growth = hs.max(axis=0) / hs[0]
    est = estimate_of(t_s, hs, trial, seed=seed,
                      dt_s=dt_s if af.is_double_integrator else af.control_period_s)  # fmt: skip
    return AirframeLambda(
        airframe=af.name,
        lam=est,
        growth_max=float(growth.max()),
        growth_p90=float(np.percentile(growth, 90)),
        growth_median=float(np.median(growth)),
    )


def certified_m(
    kappa: float, gamma: float, c_star: float, lam: AirframeLambda, period_s: float
) -> int:
    """Prop. 3's M_max with the airframe's lambda and c* / growth (module docstring)."""
    return entry.m_max(kappa, gamma, c_star / max(lam.growth_max, 1.0), lam.lam.max_s, period_s)
