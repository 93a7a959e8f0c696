"""The airframe-aware analysis (``link check --airframe``, skylane/analysis/) as certificate rows.

Each :class:`skylane.analysis.certify.AirframeAnalysis` becomes an :class:`AirframeRow`
beside the double integrator's: its lambda, the simulated entries' H peak over c*, Prop. 3
with that loop's lambda and c* / growth (certified at the link's T, and over the entry
periods: the certified curve) and, in its assumptions, the verdict and what restores the
guarantee. Each junction analysis becomes a :class:`JunctionRow` naming the loop.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

from protocols.control import entry

from .model import AirframeRow, Curve, JunctionRow, LinkSection


def airframe_row(a: Any, periods_s: Sequence[float], cap: int) -> AirframeRow:
    """One link's analysis under one airframe (an ``AirframeAnalysis``) as a row."""
    lam = a.lam.lam
    growth = max(float(a.lam.growth_max), 1.0)
    budget = a.constants.c_star / growth
    ms = [min(entry.m_max(a.kappa, a.gamma, budget, lam.max_s, t), cap) for t in periods_s]
    curve = Curve(
        tuple(periods_s), tuple(m * 3600.0 / t for m, t in zip(ms, periods_s, strict=True))
    )
    cap_ = a.capacity
    notes = [
        f"the lambda trials and the entries flown by {a.airframe}'s executor, autopilot "
        f"emulation and fitted model (skylane/analysis, `link check --airframe`): lambda "
        f"{lam.max_s:.3f} s (max of {lam.trials} trials), H grows up to {growth:.2f}x its "
        f"value at an entry, so Prop. 3 spends c* / {growth:.2f} = {budget:.3f}",
        f"{len(a.entries)} simulated copies of the link's own entries: H peak "
        f"{a.entry_h_max:.3f} at t = {a.entry_h_max_t_s:.1f} s ({a.entry_overshoot:.2f} x c*), "
        f"{len(a.entry_violations)} broke C1-C3",
        f"verdict: {a.verdict}",
    ]
    if not a.holds:
        m = a.margins
        period = "none up to 600 s" if m.period_for_m_s is None else f"{m.period_for_m_s:g} s"
        notes.append(
            f"restores it: M <= {m.m_at_period} at T = {a.period_s:g} s; or T >= {period} for "
            f"M = {a.m_link}; or c* >= {m.c_star_needed:.3g} at T = {m.c_star_period_s:.1f} s"
            + ("".join(f"; {c}" for c in m.changes))
        )
    return AirframeRow(
        name=f"{a.airframe} (closed loop)",
        lambda_s=float(lam.max_s),
        certified_per_hour=a.m_max * 3600.0 / a.period_s,
        best_period_s=float(cap_.certified_period_s),
        best_per_hour=float(cap_.certified_per_hour),
        lambda_trials_s=(),
        overshoot=float(a.entry_overshoot) if a.entries else None,
        certified=curve,
        empirical=None,
        empirical_best_per_hour=cap_.empirical_per_hour,
        assumptions=tuple(notes),
    )


def append_analyses(
    sections: Sequence[LinkSection],
    junctions: list[JunctionRow],
    analyses: Mapping[str, tuple[Mapping[str, Any], Sequence[Any]]],
    periods_s: Sequence[float],
    max_group: int,
) -> None:
    """Add every airframe's rows to ``sections`` and its junctions to ``junctions``."""
    by_id = {s.link.link_id: s for s in sections}
    for per_link, joins in analyses.values():
        for lid, a in per_link.items():
            s = by_id[lid]
            s.airframes.append(airframe_row(a, periods_s, min(s.entry_slots, max_group)))
        for j in joins:
            junctions.append(
                JunctionRow(
                    upstream=j.up, downstream=j.down, kappa=j.kappa, gamma=j.gamma,
                    m_max=j.m_max, verdict=f"{j.verdict} (H peak {j.h_max:.2f}, c* "
                    f"{j.c_star:.2f})", ramps_needed=None, suggested_v_hat_mps=None,
                    loop=f"{j.airframe} (closed loop)",
                )
            )  # fmt: skip


def add_empirical(
    sections: Sequence[LinkSection],
    analyses: Mapping[str, tuple[Mapping[str, Any], Sequence[Any]]],
    periods_s: Sequence[float],
    *,
    max_group: int,
    entry_speed_error_mps: float,
    hours: float,
    seed: int,
) -> None:
    """Fly each airframe row's empirical capacity curve (``skylane capacity --airframe``'s
    search, skylane/analysis/capacity.py) and put it on the row; links the analysis shared
    (equal in everything it reads) share one search."""
    from skylane.analysis.airframes import airframe
    from skylane.analysis.capacity import airframe_capacity

    by_id = {s.link.link_id: s for s in sections}
    done: dict[tuple[str, int], Any] = {}
    for name, (per_link, _) in analyses.items():
        for lid, a in per_link.items():
            s = by_id[lid]
            key = (name, id(a.lam))
            if key not in done:
                done[key] = airframe_capacity(
                    s.link, airframe(name, s.link), list(periods_s), max_group=max_group,
                    entry_speed_error_mps=entry_speed_error_mps, duration_s=hours * 3600.0,
                    seed=seed, lam=a.lam,
                )  # fmt: skip
            cap = done[key]
            rows = cap.empirical
            curve = Curve(
                tuple(r["T_s"] for r in rows),
                tuple(r["per_hour_safe"] for r in rows),
                tuple(not r["pruned"] for r in rows),
            )
            best = cap.empirical_best
            label = f"{a.airframe} (closed loop)"
            for k, row in enumerate(s.airframes):
                if row.name == label and row.empirical is None:
                    s.airframes[k] = replace(
                        row,
                        empirical=curve,
                        empirical_best_per_hour=None if best is None else best.per_hour,
                        assumptions=(
                            *row.assumptions,
                            f"empirical curve: the loop flown over (M, T) cells for {hours:g} "
                            f"h each (skylane/analysis/capacity.py), M entrants every T with "
                            f"speed errors up to {entry_speed_error_mps:g} m/s, seed {seed}; "
                            f"safe = no C1-C3 violation in the run",
                        ),
                    )
                    break
