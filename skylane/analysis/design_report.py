"""What ``skylane link design`` prints and writes: the Pareto set, the chosen protocol, its
confirmation, certified against empirical capacity, and the comparison with the tube as given.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rich.console import Console
from rich.table import Table

from protocols.document.link import Link
from skylane.analysis.airframes import DOUBLE_INTEGRATOR, airframe
from skylane.analysis.capacity import AirframeCapacity, airframe_capacity
from skylane.analysis.certify import analyse_link
from skylane.analysis.design import Design

PAPER_PER_HOUR = 360.0
"""The paper's Table 1: M = 2 every T = 20 s."""


@dataclass(frozen=True)
class Baseline:
    """The tube document as given: its certified best per airframe (and the double integrator)."""

    double_integrator_per_hour: float
    per_airframe: dict[str, float]


def baseline(tube: Link, names: tuple[str, ...], *, trials: int) -> Baseline:
    """Certified best sUAS/h of ``tube`` as given, for the double integrator and each airframe."""
    di = analyse_link(tube, "double-integrator", trials=trials, entry_copies=0)
    per = {
        n: analyse_link(tube, n, trials=trials, entry_copies=0).capacity.certified_per_hour
        for n in names
        if n != DOUBLE_INTEGRATOR
    }
    return Baseline(di.capacity.certified_per_hour, per)


def empirical(
    design: Design, *, hours: float, seed: int, entry_speed_error_mps: float, max_group: int
) -> dict[str, AirframeCapacity]:
    """The largest safe M (up to ``max_group``) at the chosen T for each airframe (cells of
    ``hours``)."""
    link = design.link
    out = {}
    for a in design.chosen.lam:
        af = airframe(a.airframe, link)
        out[a.airframe] = airframe_capacity(
            link, af, [design.chosen.period_s], max_group=max_group,
            entry_speed_error_mps=entry_speed_error_mps,
            duration_s=hours * 3600.0, seed=seed, lam=a,
        )  # fmt: skip
    return out


def _ratio(x: float, base: float) -> str:
    return f"{x / base:.2f}x" if base > 0 else "n/a (0)"


def print_design(
    console: Console, d: Design, emp: dict[str, AirframeCapacity], base: Baseline, out: str
) -> None:
    """The Pareto set, the chosen protocol and how it compares."""
    t = Table(title=f"Pareto set for {d.tube.network}/{d.tube.link_id} flown by "
                    f"{', '.join(d.airframes)} (d_min {d.d_min_m:g} m)")  # fmt: skip
    for col in ("cert. /h", "M", "T s", "r*-d_min m", "|u| max", "|v_hat|", "d_hat",
                "d_hat_b", "K", "eps"):  # fmt: skip
        t.add_column(col, justify="right")
    for c in d.pareto:
        mark = "*" if _same(c, d) else ""
        t.add_row(f"{c.certified_per_hour:.0f}{mark}", str(c.m), f"{c.period_s:g}",
                  f"{c.separation_margin_m(d.d_min_m):.2f}", f"{c.peak_accel_mps2:.2f}",
                  f"{c.speed_mps:g}", f"{c.d_hat_m:g}", f"{c.d_hat_b_m:g}", f"{c.K_per_s:g}",
                  f"{c.eps:g}")  # fmt: skip
    console.print(t)
    feasible = sum(1 for c in d.candidates if c.feasible)
    console.print(f"{len(d.candidates)} candidates, {feasible} feasible, {len(d.pareto)} on the"
                  " Pareto set (* the chosen one, before its confirmation)")  # fmt: skip
    c = d.chosen
    console.print(
        f"chosen: |v_hat| {c.speed_mps:g} m/s, d_hat {c.d_hat_m:g} m, d_hat_b {c.d_hat_b_m:g} m,"
        f" K {c.K_per_s:g}/s, eps {c.eps:g}; M = {c.m} every T = {c.period_s:g} s:"
        f" certified {c.certified_per_hour:.0f} sUAS/h",
        highlight=False,
    )
    if d.demand_per_hour is not None:
        met = "meets" if d.meets_demand else "does NOT meet"
        console.print(f"  {met} the demand of {d.demand_per_hour:g}/h", highlight=False)
    for name, a in d.confirm.items():
        e = emp.get(name)
        best = e.empirical_best if e else None
        emp_txt = (
            "no safe cell"
            if best is None
            else (f"{best.per_hour:.0f}/h (largest safe M = {best.m} at T = {best.period_s:g} s)")
        )
        console.print(
            f"  {name}: lambda {a.lam.lam.max_s:.2f} s, growth {a.lam.growth_max:.2f};"
            f" {a.verdict}; empirical {emp_txt}",
            highlight=False,
            markup=False,
        )
    rate, di = c.certified_per_hour, base.double_integrator_per_hour
    others = "".join(f"; for {n} at {v:.0f}/h: {_ratio(rate, v)}"
                     for n, v in base.per_airframe.items())  # fmt: skip
    console.print(
        f"against the paper's {PAPER_PER_HOUR:.0f}/h: {_ratio(rate, PAPER_PER_HOUR)}; against"
        f" the tube as given, certified for the double integrator at {di:.0f}/h:"
        f" {_ratio(rate, di)}{others}",
        highlight=False,
    )
    console.print(f"wrote {out} (sign it with `skylane protocol sign {out} --key KEY --out"
                  f" SIGNED`)", highlight=False, markup=False)  # fmt: skip


def _same(c: Any, d: Design) -> bool:
    ch = d.chosen
    return (c.speed_mps, c.d_hat_m, c.d_hat_b_m, c.K_per_s, c.eps) == (
        ch.speed_mps, ch.d_hat_m, ch.d_hat_b_m, ch.K_per_s, ch.eps)  # fmt: skip


def design_json(
    d: Design, emp: dict[str, AirframeCapacity], base: Baseline, out: str
) -> dict[str, Any]:
    """Everything ``print_design`` says, as one JSON-ready object."""
    c = d.chosen
    return {
        "tube": d.tube.link_id,
        "airframes": list(d.airframes),
        "d_min_m": d.d_min_m,
        "demand_per_hour": d.demand_per_hour,
        "meets_demand": d.meets_demand,
        "candidates": len(d.candidates),
        "feasible": sum(1 for x in d.candidates if x.feasible),
        "pareto": [x.as_json(d.d_min_m) for x in d.pareto],
        "chosen": c.as_json(d.d_min_m),
        "confirm": {n: a.as_json() for n, a in d.confirm.items()},
        "empirical": {
            n: None if e.empirical_best is None else
            {"per_hour": e.empirical_best.per_hour, "M": e.empirical_best.m,
             "T_s": e.empirical_best.period_s, "h_max": e.empirical_best.h_max}
            for n, e in emp.items()
        },
        "baseline": {"paper_per_hour": PAPER_PER_HOUR,
                     "tube_double_integrator_per_hour": base.double_integrator_per_hour,
                     "tube_per_airframe": base.per_airframe},
        "document": out,
    }  # fmt: skip
