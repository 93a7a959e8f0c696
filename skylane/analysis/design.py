"""``skylane link design``: the protocol's free parameters searched for a tube and airframes.

Given a tube (a link document: its walls, entrance, exit, origin, direction of v_hat, speed
limits v_min/v_max and d_b_min), the airframes that will fly it, d_min and optionally a
demand, the search tries every combination of the free parameters on a grid,

    |v_hat| within every airframe's level-flight speeds and inside (v_min, v_max),
    d_hat, d_hat_b, K, eps,

and for each one (the candidate protocol):

1. constraints: c1* > 0 (||d_min||_s < d_hat, separation), c3* > 0 (d_b_min < d_hat_b,
   boundary), a non-empty set A with at least one entry slot r* apart, and the law's peak
   acceleration over the lambda trials (double integrator, ``search_trials``) within what
   every airframe's executor passes on (``Airframe.command_accel_max_mps2``);
2. for every airframe, lambda and the growth of H by the same trials flown by its loop
   (:func:`skylane.analysis.trials.airframe_lambda`);
3. the entry schedule (M, T) every airframe certifies (Prop. 3 with c*/growth, its lambda;
   M capped by the entry slots and ``max_group``; T on a 0.5 s grid from ``period_min_s``
   up to 600 s) with the most sUAS/hour: the candidate's certified capacity.

The Pareto set is over (certified capacity up, separation margin r* - d_min up, peak
acceleration down). The chosen protocol: with a demand, the candidate meeting it with the
largest separation margin (then the smallest peak acceleration); without one, the most
capacity. It is then confirmed: the best ``confirm_top`` of the Pareto set again with
``confirm_trials`` trials, the best of those chosen, and ``analyse_link`` for each airframe
with its entries flown by every loop (C1-C3, and H below c*: the loops carry state H does
not count, so the trials' certificate is checked on the entries themselves), M lowered or
T lengthened until every verdict holds.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from protocols.control.lam import GroupLaw, initial_groups, lambda_of_trajectories, simulate_groups
from protocols.control.potentials import sigma_norm_of_distance
from protocols.control.safety import safety_constants
from protocols.document.link import FloatArray, Link
from protocols.document.loader import link_to_document, parse_link
from protocols.errors import UserError
from skylane.analysis.airframes import Airframe, airframe
from skylane.analysis.certify import AirframeAnalysis, analyse_link
from skylane.analysis.trials import AirframeLambda, airframe_lambda, certified_m
from skylane.capacity.fastpath import entrance_lattice

PERIOD_STEP_S = 0.5
PERIOD_MAX_S = 600.0
SPEED_MARGIN_MPS = 0.5  # |v_hat| at least this far inside (v_min, v_max) and the airframes'


class DesignInfeasible(UserError):
    """No protocol on the grid satisfies the constraints."""


@dataclass(frozen=True)
class Grid:
    """The values searched per free parameter (|v_hat| as a count of evenly spaced speeds)."""

    speeds: int = 2
    d_hat_m: tuple[float, ...] = (8.0, 10.0, 15.0, 20.0)
    d_hat_b_m: tuple[float, ...] = (10.0, 15.0, 20.0)
    K_per_s: tuple[float, ...] = (0.1, 0.3, 0.5)
    eps: tuple[float, ...] = (0.5, 0.9)


@dataclass(frozen=True)
class Candidate:
    """One protocol on the grid and what the search found for it."""

    speed_mps: float
    d_hat_m: float
    d_hat_b_m: float
    K_per_s: float
    eps: float
    c_star: float = 0.0
    r_star_m: float = 0.0
    slots: int = 0
    peak_accel_mps2: float = math.inf
    lam: tuple[AirframeLambda, ...] = ()
    m: int = 0
    period_s: float = math.nan
    certified_per_hour: float = 0.0
    why_not: str = ""  # empty: feasible

    @property
    def feasible(self) -> bool:
        return not self.why_not

    def separation_margin_m(self, d_min_m: float) -> float:
        """r* - d_min: how far apart vehicles settle beyond the separation they must keep."""
        return self.r_star_m - d_min_m

    def as_json(self, d_min_m: float) -> dict[str, Any]:
        return {
            "v_hat_speed_mps": self.speed_mps, "d_hat_m": self.d_hat_m,
            "d_hat_b_m": self.d_hat_b_m, "K_per_s": self.K_per_s, "eps": self.eps,
            "c_star": self.c_star, "r_star_m": self.r_star_m, "slots": self.slots,
            "peak_accel_mps2": self.peak_accel_mps2 if math.isfinite(self.peak_accel_mps2)
            else None,
            "separation_margin_m": self.separation_margin_m(d_min_m),
            "lambda_s": {a.airframe: a.lam.max_s for a in self.lam},
            "growth": {a.airframe: a.growth_max for a in self.lam},
            "M": self.m, "T_s": self.period_s if math.isfinite(self.period_s) else None,
            "certified_per_hour": self.certified_per_hour, "why_not": self.why_not,
        }  # fmt: skip


@dataclass(frozen=True)
class Design:
    """The search's outcome: every candidate, the Pareto set, the chosen protocol confirmed."""

    tube: Link
    airframes: tuple[str, ...]
    d_min_m: float
    demand_per_hour: float | None
    candidates: list[Candidate]
    pareto: list[Candidate]
    chosen: Candidate
    link: Link
    confirm: dict[str, AirframeAnalysis] = field(default_factory=dict)

    @property
    def document(self) -> dict[str, Any]:
        """The chosen protocol as a ``skylane.link/1`` document (unsigned)."""
        return link_to_document(self.link)

    @property
    def meets_demand(self) -> bool:
        return self.demand_per_hour is None or self.chosen.certified_per_hour >= (
            self.demand_per_hour - 1e-9
        )


def speed_bounds(tube: Link, frames: Sequence[Airframe]) -> tuple[float, float]:
    """|v_hat| the tube's (v_min, v_max) and every airframe's speeds allow (with margins)."""
    lo = max([tube.v_min_mps + SPEED_MARGIN_MPS] + [f.speed_range_mps[0] for f in frames])
    hi = min([tube.v_max_mps - SPEED_MARGIN_MPS] + [f.speed_range_mps[1] for f in frames])
    for f in frames:
        if f.envelope_mps is not None:
            lo, hi = max(lo, f.envelope_mps[0] + SPEED_MARGIN_MPS), min(hi, f.envelope_mps[1])
    if lo > hi:
        names = ", ".join(f"{f.name} {f.speed_range_mps[0]:g}..{f.speed_range_mps[1]:g}"
                          for f in frames)  # fmt: skip
        raise DesignInfeasible(
            f"no |v_hat| fits the tube's {tube.v_min_mps:g}..{tube.v_max_mps:g} m/s and the"
            f" airframes' speeds ({names} m/s)"
        )
    return lo, hi


def _speeds(tube: Link, lo: float, hi: float, count: int) -> list[float]:
    """The speed that maximises c2* (the middle of [v_min, v_max], moved into [lo, hi]) and
    ``count - 1`` more spread inside [lo, hi] (c2* vanishes at its ends)."""
    middle = min(max(0.5 * (tube.v_min_mps + tube.v_max_mps), lo), hi)
    inner = [float(v) for v in np.linspace(lo, hi, count + 1)[1:-1]] if count > 1 else []
    return sorted({round(v, 2) for v in [middle, *inner]})


def candidate_link(tube: Link, c: Candidate, d_min_m: float) -> Link:
    """The tube with candidate ``c``'s parameters (v_hat along the tube's direction)."""
    doc = link_to_document(tube)
    direction = tube.v_hat_mps / np.linalg.norm(tube.v_hat_mps)
    doc.update(
        v_hat_mps=[round(float(v), 6) for v in direction * c.speed_mps],
        d_min_m=d_min_m, d_hat_m=c.d_hat_m, d_hat_b_m=c.d_hat_b_m, K_per_s=c.K_per_s,
        eps=c.eps,
    )  # fmt: skip
    if math.isfinite(c.period_s) and c.m > 0:
        doc.update(entry_period_s=c.period_s, entries_per_period=c.m)
    return parse_link(doc, "design")


class _PeakLaw(GroupLaw):
    """GroupLaw recording the largest |u| it returns."""

    peak = 0.0

    def acceleration(self, q: FloatArray, p: FloatArray) -> FloatArray:
        u = super().acceleration(q, p)
        self.peak = max(self.peak, float(np.sqrt(np.einsum("gik,gik->gi", u, u)).max()))
        return u


def peak_acceleration(link: Link, *, trials: int, seed: int = 0) -> tuple[float, float]:
    """The double integrator's lambda and the law's peak |u| over ``trials`` (lam.py's)."""
    c_star = safety_constants(link).c_star
    rng = np.random.default_rng(seed)
    sizes = [(1, 2, 3, 4, 6)[k % 5] for k in range(trials)]
    q0, p0, active = initial_groups(link, sizes, c_star, rng)
    law = _PeakLaw(link, active)
    t_s, hs = simulate_groups(q0, p0, law, dt_s=0.05, horizon_s=6.0 / link.K_per_s)
    lam, _ = lambda_of_trajectories(t_s, hs)
    return float(lam.max()), law.peak


def schedule(
    kappa: float, c_star: float, lams: Sequence[AirframeLambda], cap: int,
    period_min_s: float = PERIOD_STEP_S,
) -> tuple[int, float, float]:  # fmt: skip
    """(M, T, sUAS/h) every airframe certifies with the most sUAS/hour (M <= cap, T on the
    0.5 s grid from ``period_min_s``)."""
    best = (0, math.nan, 0.0)
    first = math.ceil(period_min_s / PERIOD_STEP_S - 1e-9) * PERIOD_STEP_S
    for t in np.arange(max(first, PERIOD_STEP_S), PERIOD_MAX_S + 1e-9, PERIOD_STEP_S):
        period = round(float(t), 6)
        m = min([cap] + [certified_m(kappa, 0.0, c_star, a, period) for a in lams])
        rate = m * 3600.0 / period
        if rate > best[2] + 1e-9:
            best = (m, period, rate)
    return best


def evaluate(
    tube: Link, c: Candidate, frames: Sequence[Airframe], d_min_m: float, *,
    kappa: float, max_group: int, trials: int, period_min_s: float = PERIOD_STEP_S,
) -> Candidate:  # fmt: skip
    """Constraints, lambda per airframe and the certified schedule of candidate ``c``."""
    if float(sigma_norm_of_distance(d_min_m, c.eps)) >= c.d_hat_m:
        return replace(c, why_not=f"||d_min||_s >= d_hat = {c.d_hat_m:g}: c1* = 0")
    if tube.d_b_min_m >= c.d_hat_b_m:
        return replace(c, why_not=f"d_b_min >= d_hat_b = {c.d_hat_b_m:g}: c3* = 0")
    try:
        link = candidate_link(tube, c, d_min_m)
    except UserError as exc:
        return replace(c, why_not=f"not a valid link: {exc}")
    constants = safety_constants(link)
    try:
        slots = entrance_lattice(link)[0].shape[0]
    except ValueError:
        slots = 0
    c = replace(c, c_star=constants.c_star, r_star_m=link.r_star_m, slots=slots)
    if slots < 1 or constants.c_star <= 0.0:
        return replace(c, why_not="the set A holds no entry slot")
    _, peak = peak_acceleration(link, trials=trials)
    c = replace(c, peak_accel_mps2=peak)
    limit = min(f.command_accel_max_mps2 for f in frames)
    if peak > limit:
        return replace(c, why_not=f"the law asks for {peak:.2f} m/s^2 > {limit:g} m/s^2")
    lams = tuple(airframe_lambda(link, airframe(f.name, link), trials=trials) for f in frames)
    m, period, rate = schedule(kappa, constants.c_star, lams, min(slots, max_group),
                               period_min_s)  # fmt: skip
    c = replace(c, lam=lams, m=m, period_s=period, certified_per_hour=rate)
    if m < 1:
        return replace(c, why_not=f"no period up to {PERIOD_MAX_S:g} s certifies one entrant")
    return c


def pareto(cands: Sequence[Candidate], d_min_m: float) -> list[Candidate]:
    """The feasible candidates no other beats on capacity, separation margin and peak |u|."""
    feas = [c for c in cands if c.feasible]

    def key(c: Candidate) -> tuple[float, float, float]:
        return (c.certified_per_hour, c.separation_margin_m(d_min_m), -c.peak_accel_mps2)

    front = []
    for c in feas:
        kc = key(c)
        dominated = any(
            all(a >= b for a, b in zip(key(o), kc, strict=True)) and key(o) != kc for o in feas
        )
        if not dominated:
            front.append(c)
    return sorted(front, key=lambda c: (-c.certified_per_hour, -c.r_star_m))


def _rank(c: Candidate, d_min_m: float, demand: float | None) -> tuple[float, ...]:
    """The choice's order: with a demand, meeting it, then margin, then low peak |u|, then
    capacity; without one, capacity, then margin, then low peak |u|."""
    margin, accel = c.separation_margin_m(d_min_m), -c.peak_accel_mps2
    if demand is not None:
        meets = float(c.certified_per_hour >= demand - 1e-9)
        return (meets, margin if meets else c.certified_per_hour, accel, c.certified_per_hour)
    return (c.certified_per_hour, margin, accel)


def choose(front: Sequence[Candidate], d_min_m: float, demand: float | None) -> Candidate:
    """With a demand: the one meeting it with the most margin (if none does, the most
    capacity); without one: the most capacity."""
    return max(front, key=lambda c: _rank(c, d_min_m, demand))


def design(
    tube: Link,
    names: Sequence[str],
    d_min_m: float,
    *,
    demand_per_hour: float | None = None,
    grid: Grid = Grid(),
    entry_speed_error_mps: float = 2.0,
    max_group: int = 16,
    search_trials: int = 24,
    confirm_trials: int = 64,
    confirm_copies: int = 4,
    confirm_duration_s: float = 300.0,
    confirm_top: int = 6,
    period_min_s: float = PERIOD_STEP_S,
    on_progress: Callable[[str], None] | None = None,
) -> Design:
    """Search, choose and confirm a protocol for ``tube`` (see the module docstring).

    Raises
    ------
    DesignInfeasible
        When the airframes cannot share a speed in the tube, or no candidate is feasible.
    """
    frames = [airframe(n, tube) for n in names]
    lo, hi = speed_bounds(tube, frames)
    kappa = 0.5 * entry_speed_error_mps**2
    speeds = _speeds(tube, lo, hi, grid.speeds)
    combos = list(itertools.product(speeds, grid.d_hat_m, grid.d_hat_b_m, grid.K_per_s,
                                    grid.eps))  # fmt: skip
    cands = []
    for k, (v, dh, dhb, gain, eps) in enumerate(combos, start=1):
        c = evaluate(tube, Candidate(v, dh, dhb, gain, eps), frames, d_min_m, kappa=kappa,
                     max_group=max_group, trials=search_trials,
                     period_min_s=period_min_s)  # fmt: skip
        cands.append(c)
        if on_progress is not None:
            found = f"{c.certified_per_hour:.0f}/h" if c.feasible else c.why_not
            on_progress(f"candidate {k}/{len(combos)}: |v_hat| {v:g}, d_hat {dh:g},"
                        f" d_hat_b {dhb:g}, K {gain:g}, eps {eps:g}: {found}")  # fmt: skip
    front = pareto(cands, d_min_m)
    if not front:
        reasons = sorted({c.why_not.split(":")[0] for c in cands})
        raise DesignInfeasible(f"no feasible protocol on the grid ({'; '.join(reasons)})")
    chosen, link, confirm = _confirm(tube, front, names, d_min_m, demand_per_hour, kappa,
                                     confirm_trials, confirm_copies, confirm_duration_s,
                                     entry_speed_error_mps, confirm_top, period_min_s,
                                     on_progress)  # fmt: skip
    return Design(tube, tuple(names), d_min_m, demand_per_hour, cands, front, chosen, link,
                  confirm)  # fmt: skip


def _confirm(
    tube: Link, front: Sequence[Candidate], names: Sequence[str], d_min_m: float,
    demand: float | None, kappa: float, trials: int, copies: int, duration_s: float,
    error_mps: float, top: int, period_min_s: float,
    on_progress: Callable[[str], None] | None,
) -> tuple[Candidate, Link, dict[str, AirframeAnalysis]]:  # fmt: skip
    """The ``top`` best of the Pareto set again with ``trials`` trials (the search's few
    trials miss lambda's tail), the best of them chosen, then its entries flown by every
    loop until every verdict holds (M lowered when they break c* or C1-C3)."""
    ranked = sorted(front, key=lambda c: _rank(c, d_min_m, demand), reverse=True)
    redone = []
    for c in ranked[: max(top, 1)]:
        link = candidate_link(tube, c, d_min_m)
        lams = tuple(airframe_lambda(link, airframe(n, link), trials=trials) for n in names)
        m, period, rate = schedule(kappa, c.c_star, lams, c.m, period_min_s)
        redone.append(replace(c, lam=lams, m=m, period_s=period, certified_per_hour=rate))
        if on_progress is not None:
            on_progress(f"re-checked with {trials} trials: |v_hat| {c.speed_mps:g}, d_hat"
                        f" {c.d_hat_m:g}, d_hat_b {c.d_hat_b_m:g}, K {c.K_per_s:g}, eps"
                        f" {c.eps:g}: {rate:.0f}/h (M = {m}, T = {period:g} s)")  # fmt: skip
    usable = [c for c in redone if c.m >= 1]
    if not usable:
        raise DesignInfeasible(f"no protocol of the Pareto set certifies one entrant with"
                               f" {trials} trials")  # fmt: skip
    chosen = choose(usable, d_min_m, demand)
    for _ in range(8):
        link = candidate_link(tube, chosen, d_min_m)
        confirm = {
            a.airframe: analyse_link(
                link,
                a.airframe,
                trials=trials,
                entry_speed_error_mps=error_mps,
                entry_copies=copies,
                entry_duration_s=duration_s,
                lam=a,
            )
            for a in chosen.lam
        }
        if on_progress is not None:
            on_progress(f"confirm M = {chosen.m}, T = {chosen.period_s:g} s: "
                        + "; ".join(f"{n} {a.verdict}" for n, a in confirm.items()))  # fmt: skip
        if all(a.holds for a in confirm.values()):
            return chosen, link, confirm
        # H went over c* (or C1-C3 broke) in the simulated entries: the loop's hidden state
        # (speed references, bank, climb) carries energy H does not count from one entry to
        # the next. Fly fewer per entry or the same further apart, whichever certifies more
        fewer = schedule(kappa, chosen.c_star, chosen.lam, chosen.m - 1, period_min_s)
        later = schedule(kappa, chosen.c_star, chosen.lam, chosen.m,
                         max(period_min_s, 1.25 * chosen.period_s))  # fmt: skip
        m, period, rate = max(fewer, later, key=lambda s: s[2])
        if m < 1:
            break
        chosen = replace(chosen, m=m, period_s=period, certified_per_hour=rate)
    raise DesignInfeasible(
        f"the chosen protocol (|v_hat| {chosen.speed_mps:g}, d_hat {chosen.d_hat_m:g},"
        f" d_hat_b {chosen.d_hat_b_m:g}, K {chosen.K_per_s:g}, eps {chosen.eps:g}) was not"
        " confirmed by its simulated entries"
    )
