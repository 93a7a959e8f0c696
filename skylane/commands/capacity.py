"""``skylane capacity FILE``: certified (Prop. 3) and empirical (simulated) capacity of a link.

With ``--airframe NAME`` both are computed under that airframe's fitted closed loop
(:mod:`skylane.analysis.capacity`) instead of the paper's double integrator.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import click
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

import protocols
from protocols.document.link import Link
from skylane.analysis.airframes import DOUBLE_INTEGRATOR, NAMES, airframe
from skylane.analysis.capacity import AirframeCapacity, airframe_capacity
from skylane.capacity.study import (
    PAPER_POINT,
    Certified,
    Empirical,
    cell_json,
    certified,
    empirical,
    parse_periods,
)
from skylane.commands.options import path_option, shown


def _load_link(path: Path) -> Link:
    doc = protocols.load_document(path)
    if isinstance(doc, protocols.Network):
        if len(doc.links) != 1:
            raise click.UsageError(
                f"{path}: a network of {len(doc.links)} links; give one link document"
            )
        return next(iter(doc.links.values()))
    return doc


def plot(cert: Certified, emp: Empirical, out: Path, title: str) -> None:
    """One PNG: certified and empirical sUAS/hour against T, unsafe cells and the paper."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5), dpi=120)
    ts = [r["T_s"] for r in cert.rows]
    # M = 0 (T <= lambda) has no place on a log axis: a gap in the curve
    ys = [r["per_hour"] if r["per_hour"] > 0 else float("nan") for r in cert.rows]
    ax.plot(ts, ys, "s-", ms=3, label="certified (Prop. 3)", color="tab:blue")
    pts = [
        (r["T_s"], r["per_hour_safe"])
        for r in emp.per_period
        if r["M_safe"] > 0 and not r["pruned"]
    ]
    if pts:
        ax.plot(
            *zip(*pts, strict=True),
            "o-",
            color="tab:green",
            ms=4,
            label="empirical: largest safe M (search resolved)",
        )
    low = [
        (r["T_s"], r["per_hour_safe"]) for r in emp.per_period if r["M_safe"] > 0 and r["pruned"]
    ]
    if low:
        ax.plot(
            *zip(*low, strict=True),
            "o",
            mfc="none",
            color="tab:green",
            ms=4,
            label="empirical: safe M verified (pruned: cannot beat the best)",
        )
    bad = [c for c in emp.cells if not c.safe]
    if bad:
        ax.plot(
            [c.period_s for c in bad],
            [c.per_hour for c in bad],
            "x",
            color="tab:red",
            label="simulated unsafe cell",
        )
    ax.plot(
        [PAPER_POINT["T_s"]],
        [PAPER_POINT["per_hour"]],
        "*",
        ms=14,
        color="black",
        label="paper (T = 20 s, 360/h)",
    )
    ax.set_yscale("log")
    ax.set_ylim(bottom=10.0)
    ax.set_xlabel("entry period T (s)")
    ax.set_ylabel("sUAS per hour")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def _best(c: Any) -> dict[str, Any] | None:
    if c is None:
        return None
    return {"per_hour": c.per_hour, "M": c.m, "T_s": c.period_s}


def _print(console: Console, cert: Certified, emp: Empirical, wall_s: float) -> None:
    t = Table(title="capacity per entry period")
    for col in (
        "T (s)",
        "certified M",
        "certified /h",
        "empirical M safe",
        "empirical /h",
        "first unsafe M",
        "note",
    ):
        t.add_column(col, justify="right")
    for cr, er in zip(cert.rows, emp.per_period, strict=True):
        unsafe = er["M_first_unsafe"]
        why = ""
        if unsafe is not None:
            cell = next(c for c in emp.cells if c.m == unsafe and c.period_s == er["T_s"])
            v = cell.violation
            assert v is not None
            why = f"{v.constraint} at t = {v.t_s:.1f} s ({v.value:.3g} vs {v.limit:g})"
        elif er["pruned"]:
            why = "pruned"
        t.add_row(
            f"{cr['T_s']:g}",
            str(cr["M"]),
            f"{cr['per_hour']:.0f}",
            str(er["M_safe"]),
            f"{er['per_hour_safe']:.0f}",
            "-" if unsafe is None else str(unsafe),
            why,
        )
    console.print(t)
    cb = cert.best
    console.print(
        f"lambda = {cert.lambda_s:.3f} s, c* = {cert.c_star:.4f}, kappa = {cert.kappa:g},"
        f" gamma = {cert.gamma:g}, entry slots at r*: {cert.slots}"
    )
    console.print(
        f"certified best: {cb['per_hour']:.0f} sUAS/h (M = {cb['M']}, T = {cb['T_s']:g} s)"
    )
    if emp.best is not None:
        b = emp.best
        console.print(
            f"empirical best (safe, confirmed at dt/2): {b.per_hour:.0f} sUAS/h"
            f" (M = {b.m}, T = {b.period_s:g} s)"
        )
    else:
        console.print("empirical best: no safe cell")
    for c in emp.confirm:
        a, h = c["dt"], c["half_dt"]
        console.print(
            f"  M = {a['m']}, T = {a['period_s']:g}: dt = {a['dt_s']:g} s"
            f" {'safe' if a['safe'] else 'UNSAFE'} (min speed {a['min_speed_mps']:.2f},"
            f" max {a['max_speed_mps']:.2f}, wall {a['min_wall_m']:.2f} m);"
            f" dt = {h['dt_s']:g} s {'safe' if h['safe'] else 'UNSAFE'}"
            f" (min speed {h['min_speed_mps']:.2f}, max {h['max_speed_mps']:.2f},"
            f" wall {h['min_wall_m']:.2f} m)"
        )
    console.print(f"{len(emp.cells)} cells simulated; wall time {wall_s:.1f} s")


@click.command("capacity")
@click.argument("file", type=click.Path(path_type=Path))
@shown(
    "--periods-s",
    default="1:40",
    help="Entry periods T: START:STOP[:STEP] (stop included) or a,b,c.",
)
@shown("--max-group", type=click.IntRange(min=1), default=16, help="Largest group M per entry.")
@shown(
    "--entry-speed-error-mps",
    type=click.FloatRange(min=0.0),
    default=2.0,
    help="Bound on |p - v_hat| of entrants (kappa = e^2 / 2).",
)
@click.option(
    "--hours",
    type=click.FloatRange(min=0.0, min_open=True),
    default=None,
    help="Simulated hours per cell  [default: 1; 0.1 with --airframe other than the double"
    " integrator, whose loop steps at the executor's 20 Hz]",
)
@shown(
    "--dt-s",
    type=click.FloatRange(min=0.0, min_open=True),
    default=0.5,
    help="RK4 step of the simulation (best cells re-run at dt/2).",
)
@shown("--seed", type=int, default=0, help="Seed of the entries.")
@shown("--workers", type=click.IntRange(min=1), default=2,
       help="Worker processes for the simulation.")  # fmt: skip
@shown("--airframe", "airframe_name", type=click.Choice(NAMES), default=DOUBLE_INTEGRATOR,
       help="The closed loop flying the link: the paper's double integrator or a"
            " fitted autopilot loop (then --dt-s, --workers, --plot are not used).")  # fmt: skip
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
@path_option("--plot", "plot_path", help="Write a PNG of both curves and the paper's point.")
def capacity(
    file: Path,
    periods_s: str,
    max_group: int,
    entry_speed_error_mps: float,
    hours: float | None,
    dt_s: float,
    seed: int,
    workers: int,
    airframe_name: str,
    as_json: bool,
    plot_path: Path | None,
) -> None:
    """Certified (Prop. 3) and empirical (lockstep simulation) capacity of the link in FILE.

    For each entry period T: the largest M that Prop. 3 certifies (lambda as `link check`
    estimates it, kappa = e^2 / 2 for the entry speed error e, gamma = 0 for entrants at
    least r* apart) and the largest M that a simulation of --hours per cell keeps free of
    C1-C3 violations (searched upward in M, cells that cannot beat the best skipped), the
    best safe cells re-run at half the step.

    With --airframe NAME (arduplane, arducopter, px4-multicopter, px4-fixed-wing) the
    certified M uses that loop's lambda and c* / growth (`link check --airframe`), and the
    cells are flown by its executor, autopilot and model at 20 Hz (one vectorised batch per
    search round, no half-step re-run).
    """
    start = time.perf_counter()
    try:
        periods = parse_periods(periods_s)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--periods-s") from None
    if airframe_name != DOUBLE_INTEGRATOR:
        _airframe_capacity(file, periods, airframe_name, max_group, entry_speed_error_mps,
                           0.1 if hours is None else hours, seed, as_json, start)  # fmt: skip
        return
    hours = 1.0 if hours is None else hours
    bad = [t for t in periods if abs(t / dt_s - round(t / dt_s)) > 1e-6]
    if bad:
        raise click.BadParameter(
            f"every period must be a multiple of --dt-s {dt_s:g} (not {bad[0]:g})",
            param_hint="--periods-s",
        )
    link = _load_link(file)
    err = Console(stderr=True)
    cert = certified(
        link, periods, entry_speed_error_mps=entry_speed_error_mps, max_group=max_group
    )
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f}%"),
        TimeElapsedColumn(),
        console=err,
        transient=True,
        disable=not err.is_terminal,
    ) as bar:
        task = bar.add_task("capacity", total=1.0)

        def on_round(label: str, frac: float) -> None:
            bar.update(task, description=label, completed=frac)

        emp = empirical(
            link,
            periods,
            max_group=max_group,
            entry_speed_error_mps=entry_speed_error_mps,
            duration_s=hours * 3600.0,
            dt_s=dt_s,
            seed=seed,
            workers=workers,
            on_round=on_round,
        )
    wall_s = time.perf_counter() - start
    if plot_path is not None:
        plot(
            cert,
            emp,
            plot_path,
            f"{link.network}/{link.link_id}: entry speed error"
            f" <= {entry_speed_error_mps:g} m/s, {hours:g} h per cell",
        )
    if as_json:
        doc = {
            "file": str(file),
            "link": link.link_id,
            "options": {
                "periods_s": periods,
                "max_group": max_group,
                "entry_speed_error_mps": entry_speed_error_mps,
                "hours": hours,
                "dt_s": dt_s,
                "seed": seed,
            },
            "lambda_s": cert.lambda_s,
            "c_star": cert.c_star,
            "kappa": cert.kappa,
            "gamma": cert.gamma,
            "entry_slots": cert.slots,
            "paper": PAPER_POINT,
            "certified_best": cert.best,
            "empirical_best": _best(emp.best),
            "certified": cert.rows,
            "empirical": emp.per_period,
            "grid": [cell_json(c) for c in emp.cells],
            "confirm_half_dt": emp.confirm,
            "wall_time_s": wall_s,
        }
        click.echo(json.dumps(_clean(doc), indent=2, allow_nan=False))
    else:
        _print(Console(), cert, emp, wall_s)


def _airframe_capacity(
    file: Path,
    periods: list[float],
    name: str,
    max_group: int,
    entry_speed_error_mps: float,
    hours: float,
    seed: int,
    as_json: bool,
    start: float,
) -> None:
    """``capacity --airframe``: certified and empirical capacity under the airframe's loop."""
    link = _load_link(file)
    af = airframe(name, link)
    step = af.control_period_s
    bad = [t for t in periods if abs(t / step - round(t / step)) > 1e-6]
    if bad:
        raise click.BadParameter(
            f"every period must be a multiple of the executor's step {step:g} s (not {bad[0]:g})",
            param_hint="--periods-s",
        )
    err = Console(stderr=True)
    res = airframe_capacity(
        link, af, periods, max_group=max_group, entry_speed_error_mps=entry_speed_error_mps,
        duration_s=hours * 3600.0, seed=seed,
        on_round=lambda label: err.print(f"{name}: {label}", highlight=False),
    )  # fmt: skip
    wall_s = time.perf_counter() - start
    if as_json:
        best = res.empirical_best
        doc = {
            "file": str(file),
            "link": link.link_id,
            "airframe": name,
            "options": {"periods_s": periods, "max_group": max_group, "hours": hours,
                        "entry_speed_error_mps": entry_speed_error_mps, "seed": seed},
            "lambda_s": res.lam.lam.max_s,
            "growth": res.lam.growth_max,
            "c_star": res.c_star,
            "kappa": res.kappa,
            "entry_slots": res.slots,
            "certified_best": res.certified_best,
            "empirical_best": None if best is None else
            {"per_hour": best.per_hour, "M": best.m, "T_s": best.period_s},
            "certified": res.certified,
            "empirical": res.empirical,
            "grid": [_stream_json(c) for c in res.cells],
            "wall_time_s": wall_s,
        }  # fmt: skip
        click.echo(json.dumps(_clean(doc), indent=2, allow_nan=False))
    else:
        _print_airframe(Console(), res, wall_s)


def _stream_json(c: Any) -> dict[str, Any]:
    v = c.violation
    return {
        "m": c.m, "period_s": c.period_s, "safe": c.safe, "per_hour": c.per_hour,
        "violation": None if v is None else
        {"constraint": v.constraint, "t_s": v.t_s, "value": v.value, "limit": v.limit},
        "h_max": c.h_max, "entered": c.entered, "exited": c.exited,
        "min_separation_m": c.min_separation_m, "min_speed_mps": c.min_speed_mps,
        "max_speed_mps": c.max_speed_mps, "min_wall_m": c.min_wall_m,
    }  # fmt: skip


def _print_airframe(console: Console, res: AirframeCapacity, wall_s: float) -> None:
    t = Table(title=f"capacity per entry period, flown by {res.airframe}")
    for col in ("T (s)", "certified M", "certified /h", "empirical M safe", "empirical /h",
                "first unsafe M", "note"):  # fmt: skip
        t.add_column(col, justify="right")
    for cr, er in zip(res.certified, res.empirical, strict=True):
        unsafe = er["M_first_unsafe"]
        why = "pruned" if er["pruned"] else ""
        if unsafe is not None:
            cell = next(c for c in res.cells if c.m == unsafe and c.period_s == er["T_s"])
            v = cell.violation
            assert v is not None
            why = f"{v.constraint} at t = {v.t_s:.1f} s ({v.value:.3g} vs {v.limit:g})"
        first = "-" if unsafe is None else str(unsafe)
        t.add_row(f"{cr['T_s']:g}", str(cr["M"]), f"{cr['per_hour']:.0f}", str(er["M_safe"]),
                  f"{er['per_hour_safe']:.0f}", first, why)  # fmt: skip
    console.print(t)
    console.print(
        f"lambda = {res.lam.lam.max_s:.3f} s, H growth = {res.lam.growth_max:.3f},"
        f" c* = {res.c_star:.4f} (c*/growth = {res.c_star / max(res.lam.growth_max, 1.0):.4f}),"
        f" kappa = {res.kappa:g}, entry slots at r*: {res.slots}"
    )
    cb = res.certified_best
    console.print(
        f"certified best: {cb['per_hour']:.0f} sUAS/h (M = {cb['M']}, T = {cb['T_s']:g} s)"
    )
    b = res.empirical_best
    if b is None:
        console.print("empirical best: no safe cell")
    else:
        console.print(f"empirical best (safe): {b.per_hour:.0f} sUAS/h (M = {b.m},"
                      f" T = {b.period_s:g} s; H peak {b.h_max:.2f})")  # fmt: skip
    console.print(f"{len(res.cells)} cells simulated; wall time {wall_s:.1f} s")


def _clean(obj: Any) -> Any:
    """The document with every non-finite float as null (strict JSON)."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
