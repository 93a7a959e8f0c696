"""Certified and empirical capacity of a link under an airframe's closed loop.

Certified: per entry period T, Prop. 3 with the airframe's lambda and c* / growth
(:func:`skylane.analysis.certify.certified_m`), kappa = e^2 / 2, gamma = 0, capped by the
entry slots and ``max_group`` (as ``skylane.capacity.study.certified``).

Empirical: cells (M, T) flown by the loop (:func:`skylane.analysis.streams.fly_entries`),
searched per T upward in M (1, 2, 4, ... then bisection between the largest safe and the
smallest unsafe M), a cell skipped when it cannot beat the best safe throughput found so far;
every pending T in one vectorised batch per round. A cell is safe when no C1-C3 violation
happened over its duration.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from protocols.control.safety import safety_constants
from protocols.document.link import Link
from skylane.analysis.airframes import Airframe
from skylane.analysis.streams import StreamResult, fly_entries
from skylane.analysis.trials import AirframeLambda, airframe_lambda, certified_m
from skylane.capacity.fastpath import entrance_lattice


@dataclass(frozen=True)
class AirframeCapacity:
    """Capacity of one link flown by one airframe (rows are JSON-ready dicts)."""

    airframe: str
    lam: AirframeLambda
    c_star: float
    kappa: float
    slots: int
    slots_searched: int  # the largest M tried: min(slots, max_group)
    certified: list[dict[str, float]]  # T_s, M, per_hour
    empirical: list[dict[str, Any]]  # T_s, M_safe, per_hour_safe, M_first_unsafe, pruned
    cells: list[StreamResult]

    @property
    def certified_best(self) -> dict[str, float]:
        best = {"per_hour": 0.0, "M": 0, "T_s": math.nan}
        for r in self.certified:
            if r["per_hour"] > best["per_hour"] + 1e-9:
                best = dict(r)
        return best

    @property
    def empirical_best(self) -> StreamResult | None:
        safe = [c for c in self.cells if c.safe]
        return max(safe, key=lambda c: (c.per_hour, -c.period_s)) if safe else None


def airframe_capacity(
    link: Link,
    af: Airframe,
    periods_s: Sequence[float],
    *,
    max_group: int,
    entry_speed_error_mps: float,
    duration_s: float,
    seed: int,
    trials: int = 64,
    lam: AirframeLambda | None = None,
    on_round: Callable[[str], None] | None = None,
) -> AirframeCapacity:
    """Certified and empirical capacity of ``link`` under ``af`` (see the module docstring)."""
    lam = airframe_lambda(link, af, trials=trials, seed=0) if lam is None else lam
    c_star = safety_constants(link).c_star
    kappa = 0.5 * entry_speed_error_mps**2
    slots = entrance_lattice(link)[0].shape[0]
    top = min(slots, max_group)
    certified = []
    for t in periods_s:
        m = min(certified_m(kappa, 0.0, c_star, lam, t), top)
        certified.append({"T_s": float(t), "M": m, "per_hour": m * 3600.0 / t})
    lo = {t: 0 for t in periods_s}
    hi = {t: top + 1 for t in periods_s}
    pruned = {t: False for t in periods_s}
    cells: list[StreamResult] = []
    best = 0.0
    rnd = 0
    while True:
        todo = []
        for t in periods_s:
            if pruned[t] or hi[t] - lo[t] <= 1:
                continue
            if (hi[t] - 1) * 3600.0 / t <= best + 1e-9:
                pruned[t] = True
                continue
            m = min(max(2 * lo[t], 1), top) if hi[t] > top else (lo[t] + hi[t]) // 2
            need = math.floor(best * t / 3600.0 + 1e-9) + 1  # the least M that beats the best
            m = max(m, need)
            if m < hi[t]:
                todo.append((m, float(t)))
        if not todo:
            break
        rnd += 1
        if on_round is not None:
            on_round(f"round {rnd}: {len(todo)} cells")
        results = fly_entries(af, link, todo, duration_s=duration_s,
                              entry_speed_error_mps=entry_speed_error_mps, seed=seed)  # fmt: skip
        for (m, t), r in zip(todo, results, strict=True):
            cells.append(r)
            if r.safe:
                lo[t] = max(lo[t], m)
                best = max(best, r.per_hour)
            else:
                hi[t] = min(hi[t], m)
    empirical = [
        {
            "T_s": float(t),
            "M_safe": lo[t],
            "per_hour_safe": lo[t] * 3600.0 / t,
            "M_first_unsafe": hi[t] if hi[t] <= top else None,
            "pruned": pruned[t],
        }
        for t in periods_s
    ]
    return AirframeCapacity(af.name, lam, c_star, kappa, slots, top, certified, empirical, cells)
