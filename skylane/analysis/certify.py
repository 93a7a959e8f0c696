"""One link under one airframe's loop: lambda, H overshoot, verdict, margins, capacity.

Prop. 3 assumes the double integrator, for which H never grows. Under an airframe's loop H
can grow after an entry: by at most ``growth`` = max_t H(t)/H(t0) over the trials
(:mod:`skylane.analysis.trials`). With that factor the argument of Prop. 3 goes through
unchanged on a smaller energy budget: if H is at most B_k just after the k-th entry, it
stays below growth x B_k until the next, falls to lambda B_k / T by then, and the entry
adds at most B = M kappa + M (M - 1) gamma; so H stays below c* for ever when

    growth (M kappa + M (M - 1) gamma) <= c* (1 - lambda / T),

i.e. Prop. 3 with c* / growth in place of c* and the airframe's lambda. For the double
integrator growth = 1 and this is today's condition, to the bit. For a lagging loop the
argument assumes more than the trials show: H is not the loop's whole state (the executor's
speed and climb references, the bank, the velocity targets carry energy H does not count),
so entries arriving while the previous ones are mid-transient can push H higher than
isolated groups do. The verdict therefore also needs the simulated entries to stay below
c*; ``skylane link design`` found such a case (docs/paper-notes.md).

The verdict also flies the link's own entries (M = entries_per_period every entry_period_s,
speed errors up to e) with the loop (:mod:`skylane.analysis.streams`) and compares H's peak
with c*. Margins say what restores the guarantee: the largest M at the link's T, the
shortest T for its M, and the c* it needs (and which protocol parameter gives it: d_hat for
c1*, v_hat centred in [v_min, v_max] for c2*, d_hat_b for c3*). A changed parameter changes
lambda too: ``skylane link design`` re-checks what it proposes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from protocols.control import entry
from protocols.control.potentials import psi, sigma_norm_of_distance
from protocols.control.safety import SafetyConstants, safety_constants
from protocols.document.link import Link
from skylane.analysis.airframes import Airframe, airframe
from skylane.analysis.capacity import airframe_capacity
from skylane.analysis.streams import StreamResult, fly_entries
from skylane.analysis.trials import AirframeLambda, airframe_lambda, certified_m, fly_groups
from skylane.capacity.fastpath import entrance_lattice

PERIOD_MAX_S = 600.0
"""Longest entry period searched for a margin or a best period, s."""


@dataclass(frozen=True)
class Margins:
    """What restores the guarantee at the link's entries (None: nothing of that kind does).

    ``m_at_period``: the largest M certified at the link's T. ``period_for_m_s``: the
    shortest T certifying the link's M. ``c_star_needed``: the c* that certifies the link's M
    at ``c_star_period_s`` (the link's T when T > lambda, else 2 lambda: no c* helps at
    T <= lambda). ``changes``: for each safety constant below ``c_star_needed``, the protocol
    parameter and value that raise it there.
    """

    m_at_period: int
    period_for_m_s: float | None
    c_star_needed: float
    c_star_period_s: float
    changes: tuple[str, ...]


@dataclass(frozen=True)
class Capacity:
    """Certified (and, if simulated, empirical) sUAS/hour with the airframe's loop."""

    certified_per_hour: float
    certified_m: int
    certified_period_s: float
    empirical_per_hour: float | None = None
    empirical_m: int | None = None
    empirical_period_s: float | None = None
    cells: tuple[StreamResult, ...] = ()


@dataclass(frozen=True)
class AirframeAnalysis:
    """``link check --airframe``'s findings for one link and one airframe."""

    link_id: str
    airframe: str
    constants: SafetyConstants
    lam: AirframeLambda
    kappa: float
    gamma: float
    period_s: float
    m_link: int
    m_max: int
    entry_h_max: float
    entry_h_max_t_s: float
    entry_violations: tuple[str, ...]
    holds: bool
    verdict: str
    margins: Margins
    capacity: Capacity
    entries: tuple[StreamResult, ...] = field(default=(), repr=False)

    @property
    def growth(self) -> float:
        return self.lam.growth_max

    @property
    def entry_overshoot(self) -> float:
        """Peak H of the simulated entries over c* (above 1: c* exceeded)."""
        return self.entry_h_max / self.constants.c_star

    def as_json(self) -> dict[str, Any]:
        lam = self.lam.lam
        m = self.margins
        cap = self.capacity
        return {
            "link": self.link_id,
            "airframe": self.airframe,
            "c_star": self.constants.c_star,
            "binding": self.constants.binding,
            "lambda_s": {"max": lam.max_s, "p90": lam.p90_s, "median": lam.median_s,
                         "trials": lam.trials, "at_horizon": lam.at_horizon},
            "growth": {"max": self.lam.growth_max, "p90": self.lam.growth_p90,
                       "median": self.lam.growth_median},
            "kappa": self.kappa,
            "gamma": self.gamma,
            "period_s": self.period_s,
            "m_link": self.m_link,
            "m_max": self.m_max,
            "entry_h_max": self.entry_h_max,
            "entry_h_max_t_s": self.entry_h_max_t_s,
            "entry_overshoot": self.entry_overshoot,
            "entry_violations": list(self.entry_violations),
            "holds": self.holds,
            "verdict": self.verdict,
            "margins": {"m_at_period": m.m_at_period, "period_for_m_s": m.period_for_m_s,
                        "c_star_needed": m.c_star_needed,
                        "c_star_needed_at_period_s": m.c_star_period_s,
                        "changes": list(m.changes)},
            "capacity": {"certified_per_hour": cap.certified_per_hour,
                         "certified_m": cap.certified_m,
                         "certified_period_s": cap.certified_period_s,
                         "empirical_per_hour": cap.empirical_per_hour,
                         "empirical_m": cap.empirical_m,
                         "empirical_period_s": cap.empirical_period_s},
        }  # fmt: skip


def _period_for(
    m: int, kappa: float, gamma: float, c_star: float, lam: AirframeLambda
) -> float | None:
    """Shortest T (0.1 s grid, up to PERIOD_MAX_S) certifying ``m`` entrants; None: none does."""
    budget = max(lam.growth_max, 1.0) * (m * kappa + m * (m - 1) * gamma)
    if budget >= c_star:
        return None
    t = lam.lam.max_s / (1.0 - budget / c_star)
    t = math.ceil(t * 10.0 - 1e-9) / 10.0
    while certified_m(kappa, gamma, c_star, lam, t) < m:
        t = round(t + 0.1, 1)
    return t if t <= PERIOD_MAX_S else None


def _acosh_exp(c: float) -> float:
    """t >= 0 with log cosh t = c."""
    return math.acosh(math.exp(min(c, 700.0)))


def _changes(link: Link, constants: SafetyConstants, needed: float) -> tuple[str, ...]:
    """Parameter values raising each safety constant below ``needed`` up to it."""
    out = []
    if constants.c1_star < needed:
        sig = float(sigma_norm_of_distance(link.d_min_m, link.eps))
        out.append(f"c1* {constants.c1_star:.3g} -> {needed:.3g}: d_hat >= "
                   f"{sig + _acosh_exp(needed):.2f} m (now {link.d_hat_m:g})")  # fmt: skip
    if constants.c2_star < needed:
        room = math.sqrt(2.0 * needed)
        lo, hi = link.v_min_mps + room, link.v_max_mps - room
        if lo <= hi:
            out.append(f"c2* {constants.c2_star:.3g} -> {needed:.3g}: |v_hat| in "
                       f"[{lo:.2f}, {hi:.2f}] m/s (now {link.speed_hat_mps:g})")  # fmt: skip
        else:
            out.append(f"c2* {constants.c2_star:.3g} -> {needed:.3g}: needs v_max - v_min >= "
                       f"{2 * room:.2f} m/s (now {link.v_max_mps - link.v_min_mps:g})")  # fmt: skip
    if constants.c3_star < needed:
        d_hat_b = link.d_b_min_m + _acosh_exp(needed)
        out.append(f"c3* {constants.c3_star:.3g} -> {needed:.3g}: d_hat_b >= "
                   f"{d_hat_b:.2f} m (now {link.d_hat_b_m:g})")  # fmt: skip
    return tuple(out)


def margins(
    link: Link, constants: SafetyConstants, lam: AirframeLambda, kappa: float, gamma: float,
    m: int, period_s: float,
) -> Margins:  # fmt: skip
    """What certifies ``m`` entrants every ``period_s`` (see :class:`Margins`)."""
    c_star = constants.c_star
    at = period_s if period_s > lam.lam.max_s else 2.0 * lam.lam.max_s
    budget = max(lam.growth_max, 1.0) * (m * kappa + m * (m - 1) * gamma)
    needed = budget / (1.0 - lam.lam.max_s / at)
    return Margins(
        m_at_period=certified_m(kappa, gamma, c_star, lam, period_s),
        period_for_m_s=_period_for(m, kappa, gamma, c_star, lam),
        c_star_needed=needed,
        c_star_period_s=at,
        changes=_changes(link, constants, needed),
    )


def _capacity(
    link: Link, frame: Airframe, lam: AirframeLambda, best: tuple[float, int, float],
    periods: Sequence[float], hours: float, max_group: int, error_mps: float, seed: int,
) -> Capacity:  # fmt: skip
    rate, m, period = best
    if not periods:
        return Capacity(rate, m, period)
    emp = airframe_capacity(link, frame, periods, max_group=max_group,
                            entry_speed_error_mps=error_mps, duration_s=hours * 3600.0,
                            seed=seed, lam=lam)  # fmt: skip
    b = emp.empirical_best
    return Capacity(rate, m, period, None if b is None else b.per_hour,
                    None if b is None else b.m, None if b is None else b.period_s,
                    tuple(emp.cells))  # fmt: skip


def analyse_link(
    link: Link,
    af: Airframe | str,
    *,
    trials: int = 64,
    seed: int = 0,
    entry_speed_error_mps: float = 2.0,
    entry_copies: int = 8,
    entry_duration_s: float = 200.0,
    lambda_horizon_s: float | None = None,
    lam: AirframeLambda | None = None,
    empirical_periods_s: Sequence[float] = (),
    empirical_hours: float = 0.1,
    max_group: int = 16,
) -> AirframeAnalysis:
    """Analyse ``link`` flown by airframe ``af`` (an :class:`Airframe` or a name).

    Parameters
    ----------
    link : Link
    af : Airframe or str
        The airframe (``skylane.analysis.airframes.NAMES``).
    trials, seed : int
        The lambda trials (as ``link check``'s).
    entry_speed_error_mps : float
        Bound e on |p - v_hat| of entrants; kappa = e^2 / 2, gamma = 0 (slots >= r* apart).
    entry_copies : int
        Independent copies of the link's own entry stream flown for the H peak (0: none).
    entry_duration_s : float
        Simulated time of each copy, s.
    lambda_horizon_s : float, optional
        Horizon of the lambda trials (default 6 / K).
    lam : AirframeLambda, optional
        Reuse these trials' lambda and growth (already flown for this link and airframe).
    empirical_periods_s : sequence of float
        If given, the empirical capacity over these periods (cells of ``empirical_hours``,
        M up to ``max_group``: :func:`skylane.analysis.capacity.airframe_capacity`).

    Returns
    -------
    AirframeAnalysis
    """
    frame = airframe(af, link) if isinstance(af, str) else af
    constants = safety_constants(link)
    c_star = constants.c_star
    if lam is None:
        lam = airframe_lambda(link, frame, trials=trials, seed=seed, horizon_s=lambda_horizon_s)
    kappa, gamma = 0.5 * entry_speed_error_mps**2, 0.0
    period, m_link = link.entry_period_s, link.entries_per_period
    m = certified_m(kappa, gamma, c_star, lam, period)
    best_t, best_m, best_rate = entry.best_period(
        kappa, gamma, c_star / max(lam.growth_max, 1.0), lam.lam.max_s, period_max_s=PERIOD_MAX_S
    )
    entries: list[StreamResult] = []
    if entry_copies > 0 and m_link > 0:
        entries = fly_entries(
            frame, link, [(m_link, period)] * entry_copies, duration_s=entry_duration_s,
            entry_speed_error_mps=entry_speed_error_mps, seed=seed, stop_on_violation=False,
            step_s=0.1 if frame.is_double_integrator else None,
        )  # fmt: skip
    peak = max(entries, key=lambda r: r.h_max) if entries else None
    h_max = peak.h_max if peak else 0.0
    violations = tuple(
        f"{r.violation.constraint} at t = {r.violation.t_s:.1f} s ({r.violation.value:.3g} vs "
        f"{r.violation.limit:g})"
        for r in entries
        if r.violation is not None
    )
    reasons = []
    lo, hi = frame.speed_range_mps
    if not lo <= link.speed_hat_mps <= hi:
        reasons.append(
            f"{frame.name} flies {lo:g}..{hi:g} m/s in level flight, not |v_hat| ="
            f" {link.speed_hat_mps:g} m/s"
        )
    if m < m_link:
        reasons.append(
            f"certified M_max = {m} < {m_link} at T = {period:g} s (lambda {lam.lam.max_s:.1f} s,"
            f" H grows up to {lam.growth_max:.2f}x after an entry)"
        )
    if h_max > c_star:
        reasons.append(f"simulated entries: H peaks at {h_max:.2f} > c* = {c_star:.2f}")
    if violations:
        reasons.append(f"{len(violations)} of {len(entries)} simulated copies broke C1-C3")
    holds = not reasons
    verdict = (
        f"holds: M = {m_link} every {period:g} s certified (M_max = {m}), H peak "
        f"{h_max:.2f} <= c* = {c_star:.2f}"
        if holds
        else "does not hold: " + "; ".join(reasons)
    )
    return AirframeAnalysis(
        link_id=link.link_id,
        airframe=frame.name,
        constants=constants,
        lam=lam,
        kappa=kappa,
        gamma=gamma,
        period_s=period,
        m_link=m_link,
        m_max=m,
        entry_h_max=h_max,
        entry_h_max_t_s=peak.h_max_t_s if peak else 0.0,
        entry_violations=violations,
        holds=holds,
        verdict=verdict,
        margins=margins(link, constants, lam, kappa, gamma, m_link, period),
        capacity=_capacity(
            link,
            frame,
            lam,
            (best_rate, best_m, best_t),
            empirical_periods_s,
            empirical_hours,
            max_group,
            entry_speed_error_mps,
            seed,
        ),
        entries=tuple(entries),
    )


@dataclass(frozen=True)
class JunctionAnalysis:
    """A junction L1 -> L2 under the downstream link's airframe analysis.

    ``m_max``: Prop. 3 at the junction (kappa = 1/2 |v_hat1 - v_hat2|^2, gamma =
    1/2 psi2(d_hat1)) with L2's airframe lambda and c2* / growth. ``h_max``: the peak of L2's
    H when L2's M entrants arrive together at L2's entrance flying L1's v_hat (simulated with
    the loop for ``horizon_s``), against L2's c*.
    """

    up: str
    down: str
    airframe: str
    kappa: float
    gamma: float
    m_max: int
    m_link: int
    h_max: float
    c_star: float
    verdict: str

    def as_json(self) -> dict[str, Any]:
        return {
            "from": self.up, "to": self.down, "airframe": self.airframe, "kappa": self.kappa,
            "gamma": self.gamma, "m_max": self.m_max, "m_link": self.m_link,
            "h_max": self.h_max, "c_star": self.c_star, "overshoot": self.h_max / self.c_star,
            "verdict": self.verdict,
        }  # fmt: skip


def analyse_junction(
    up: Link,
    down: Link,
    down_analysis: AirframeAnalysis,
    v_hat_up_in_down_mps: Any,
    *,
    seed: int = 0,
    horizon_s: float = 60.0,
) -> JunctionAnalysis:
    """The junction ``up`` -> ``down`` with ``down_analysis``'s airframe (see the class).

    ``v_hat_up_in_down_mps`` is up's v_hat in down's frame (the entrants' velocity).
    """
    v_up = np.asarray(v_hat_up_in_down_mps, dtype=np.float64).reshape(3)
    dv = v_up - down.v_hat_mps
    kappa = 0.5 * float(dv @ dv)
    gamma = 0.5 * float(psi(up.d_hat_m, down.d_hat_m))
    c_star = down_analysis.constants.c_star
    lam = down_analysis.lam
    m = certified_m(kappa, gamma, c_star, lam, down.entry_period_s)
    m_link = max(down.entries_per_period, 1)
    slots, _ = entrance_lattice(down)
    pick = np.random.default_rng(seed).choice(slots.shape[0], size=min(m_link, slots.shape[0]),
                                              replace=False)  # fmt: skip
    q0 = slots[pick][None]
    p0 = np.tile(v_up, (1, q0.shape[1], 1))
    frame = airframe(down_analysis.airframe, down)
    _, hs = fly_groups(frame, down, q0, p0, np.ones(q0.shape[:2], dtype=bool), dt_s=0.05,
                       horizon_s=horizon_s)  # fmt: skip
    h_max = float(hs.max())
    bad = []
    if m < m_link:
        bad.append(f"M_max = {m} < {m_link}")
    if h_max > c_star:
        bad.append(f"H peaks at {h_max:.2f} > c* = {c_star:.2f}")
    verdict = f"ok (M_max = {m})" if not bad else "needs a ramp or a longer T: " + "; ".join(bad)
    return JunctionAnalysis(up.link_id, down.link_id, frame.name, kappa, gamma, m, m_link,
                            h_max, c_star, verdict)  # fmt: skip


def _shape_key(link: Link) -> tuple[object, ...]:
    """What the analysis of a link depends on (not its id, version, origin or validity)."""
    arrays = (link.walls.A, link.walls.b_m, link.entrance.A, link.entrance.b_m, link.exit.A,
              link.exit.b_m, link.v_hat_mps)  # fmt: skip
    return (
        *(a.tobytes() for a in arrays),
        link.v_max_mps, link.v_min_mps, link.d_min_m, link.d_hat_m, link.d_b_min_m,
        link.d_hat_b_m, link.K_per_s, link.eps, link.entry_period_s, link.entries_per_period,
    )  # fmt: skip


def analyse_network(
    links: dict[str, Link],
    junctions: list[tuple[str, str, Any]],
    names: tuple[str, ...],
    **kw: Any,
) -> dict[str, tuple[dict[str, AirframeAnalysis], list[JunctionAnalysis]]]:
    """Every link (and junction) of a network under every airframe in ``names``.

    ``junctions`` are (up id, down id, up's v_hat in down's frame). ``kw`` go to
    :func:`analyse_link`. Links equal in everything the analysis reads share one analysis
    (renamed). Returns, per airframe name, the analyses by link id and the junctions'.
    """
    out: dict[str, tuple[dict[str, AirframeAnalysis], list[JunctionAnalysis]]] = {}
    for name in names:
        done: dict[tuple[object, ...], AirframeAnalysis] = {}
        per_link: dict[str, AirframeAnalysis] = {}
        for lid, lnk in links.items():
            key = _shape_key(lnk)
            if key not in done:
                done[key] = analyse_link(lnk, name, **kw)
            per_link[lid] = replace(done[key], link_id=lid)
        seed = int(kw.get("seed", 0))
        joins = [
            analyse_junction(links[up], links[down], per_link[down], v_up, seed=seed)
            for up, down, v_up in junctions
        ]
        out[name] = (per_link, joins)
    return out
