"""The demo's admission section: what adaptive admission read and granted, and its plots.

``report.json``'s ``admission`` (:func:`section`): the mode, the certified lambda, the
observer's reading over time (:data:`skylane.demo.fast.READING_COLUMNS`: observed and used
lambda and kappa, the rate Prop. 3 then certifies, the gust speed), the SITL truth's H and
vehicles inside per bin, and the grants. In fixed mode the same reading is taken (a shadow
observer) and used for nothing, so two runs of one seed can be laid side by side:
:func:`plot_run` draws one, :func:`plot_comparison` and :func:`comparison_markdown` two
(``skylane demo --admission both``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from protocols.control.safety import safety_constants
from skylane.demo.plan import Plan


def section(plan: Plan, results: dict[str, Any]) -> dict[str, Any] | None:
    """``report.json``'s ``admission`` from a ``--fast`` run's results (None without one)."""
    ground = results.get("ground") or {}
    world = results.get("world") or {}
    if not ground.get("reading_columns"):
        return None
    cols = world.get("bin_columns", [])
    k_t, k_in, k_h = (cols.index(c) for c in ("t_s", "inside", "h")) if cols else (0, 1, 6)
    truth = [[r[k_t], r[k_in], r[k_h]] for r in world.get("bins", [])]
    grants = [[a["t_s"], round(float(a["slot_unix_s"]) - plan.epoch_unix_s, 3),
               len(a.get("vehicles", []))]
              for a in ground.get("admissions", []) if a.get("granted")]  # fmt: skip
    reading, rcols = ground["reading"], ground["reading_columns"]
    wind = plan.extra.get("wind")
    return {
        "mode": ground.get("admission_mode", "fixed"),
        "certified_lambda_s": ground.get("certified_lambda_s"),
        "c_star": float(safety_constants(plan.link).c_star),
        "wind": wind,
        "reading_columns": rcols,
        "reading": reading,
        "truth_columns": ["t_s", "inside", "h"],
        "truth": truth,
        "grant_columns": ["asked_s", "slot_s", "vehicles"],
        "grants": grants,
        "max_lambda_s": _max(reading, rcols, "lambda_s"),
        "max_kappa": _max(reading, rcols, "kappa"),
        "min_rate_per_hour": _min(reading, rcols, "rate_per_hour"),
        "max_inside": max((r[1] for r in truth), default=0),
    }


def _column(rows: list[list[Any]], cols: list[str], name: str) -> np.ndarray:
    k = cols.index(name)
    return np.array([np.nan if r[k] is None else float(r[k]) for r in rows], dtype=float)


def _max(rows: list[list[Any]], cols: list[str], name: str) -> float | None:
    a = _column(rows, cols, name) if rows else np.array([])
    a = a[np.isfinite(a)]
    return round(float(a.max()), 4) if a.size else None


def _min(rows: list[list[Any]], cols: list[str], name: str) -> float | None:
    a = _column(rows, cols, name) if rows else np.array([])
    a = a[np.isfinite(a)]
    return round(float(a.min()), 4) if a.size else None


def _granted_per_hour(sec: dict[str, Any], t: np.ndarray, window_s: float = 120.0) -> np.ndarray:
    """Vehicles granted with a slot in the ``window_s`` before each time, per hour."""
    slots = np.array([g[1] for g in sec["grants"] for _ in range(int(g[2]))], dtype=float)
    if slots.size == 0:
        return np.zeros_like(t)
    counts = np.array([np.count_nonzero((slots > x - window_s) & (slots <= x)) for x in t])
    out: np.ndarray = counts * 3600.0 / window_s
    return out


def _panels(axes: Any, sec: dict[str, Any], colour: str, label: str, *, used: bool) -> None:
    r, rc = sec["reading"], sec["reading_columns"]
    t = _column(r, rc, "t_s")
    ax_rate, ax_lam, ax_h = axes
    if used:
        ax_rate.plot(t, _column(r, rc, "rate_per_hour"), color=colour, lw=1.4,
                     label=f"{label}: rate Prop. 3 certifies with what it reads")  # fmt: skip
    else:
        ax_rate.plot(t, _column(r, rc, "certified_rate_per_hour"), color=colour, lw=1.4,
                     label=f"{label}: certified rate (what it grants by)")  # fmt: skip
    ax_rate.plot(t, _granted_per_hour(sec, t), color=colour, lw=0.9, ls=":",
                 label=f"{label}: entry slots granted, per h over the last 120 s")  # fmt: skip
    ax_lam.plot(t, _column(r, rc, "lambda_s"), color=colour, lw=1.0,
                label=f"{label}: observed lambda (p90 over the window)")  # fmt: skip
    if used:
        ax_lam.plot(t, _column(r, rc, "lambda_used_s"), color=colour, lw=1.6, ls="--",
                    label=f"{label}: lambda it admits with")  # fmt: skip
    tr = np.array(sec["truth"], dtype=float).reshape(-1, 3)
    ax_h.plot(tr[:, 0], tr[:, 2], color=colour, lw=1.0, label=f"{label}: H (SITL truth)")


def _decorate(fig: Any, axes: Any, secs: list[dict[str, Any]]) -> None:
    ax_rate, ax_lam, ax_h = axes
    sec = secs[0]
    c_star, lam_cert = sec["c_star"], sec["certified_lambda_s"]
    ax_rate.set(ylabel="vehicles / h", title="Granted rate")
    ax_rate.set_ylim(bottom=0)
    ax_lam.axhline(lam_cert, color="k", ls=":", lw=1.0, label=f"certified lambda {lam_cert:.3g} s")
    ax_lam.set(
        ylabel="lambda [s]", yscale="log", title="lambda from the decay of H after each entry"
    )
    ax_h.axhline(c_star, color="r", ls="--", lw=1.0, label=f"c* = {c_star:.4g}")
    ax_h.set(xlabel="simulated time [s]", ylabel="H", title="Hamiltonian of the link")
    r, rc = sec["reading"], sec["reading_columns"]
    t, gust = _column(r, rc, "t_s"), _column(r, rc, "gust_mps")
    if np.nanmax(gust, initial=0.0) > 0:
        twin = ax_h.twinx()
        twin.fill_between(t, gust, color="0.6", alpha=0.25, lw=0)
        twin.set_ylabel("gust [m/s] (grey)")
        twin.set_ylim(bottom=0)
    for ax in axes:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.07, 1.0), frameon=False)
        ax.grid(alpha=0.3)
    fig.tight_layout()


def plot_run(sec: dict[str, Any], path: Path) -> None:
    """One run's rate, lambda and H over time (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(12, 8), sharex=True)
    _panels(axes, sec, "C0", sec["mode"], used=sec["mode"] == "adaptive")
    _decorate(fig, axes, [sec])
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_comparison(fixed: dict[str, Any], adaptive: dict[str, Any], path: Path) -> None:
    """The fixed and the adaptive run of one seed on the same axes (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(12.5, 8.5), sharex=True)
    _panels(axes, fixed["admission"], "C3", "fixed", used=False)
    _panels(axes, adaptive["admission"], "C0", "adaptive", used=True)
    _decorate(fig, axes, [adaptive["admission"], fixed["admission"]])
    wind = adaptive["admission"].get("wind") or {}
    what = (f"gusts up to {wind['peak_mps']:g} m/s, {wind['start_s']:g}-{wind['end_s']:g} s, "
            f"seed {wind['seed']}") if wind else "no wind"  # fmt: skip
    fig.suptitle(f"Fixed and adaptive admission, same scenario ({what})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _row(name: str, r: dict[str, Any]) -> str:
    a = r.get("admission") or {}

    def f(x: Any, fmt: str) -> str:
        return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)

    return (
        f"| {name} | {r['entered']} | {f(r.get('min_separation_m'), '.2f')} | "
        f"{f(r.get('max_hamiltonian'), '.3g')} / {r['c_star']:.4g} | "
        f"{f(r.get('min_wall_distance_m'), '.2f')} | {f(r.get('min_speed_mps'), '.2f')} - "
        f"{f(r.get('max_speed_mps'), '.2f')} | {len(r['violations'])} | "
        f"{f(a.get('min_rate_per_hour'), '.0f')} | {f(a.get('max_lambda_s'), '.3g')} | "
        f"{a.get('max_inside', '-')} |"
    )


def comparison_markdown(fixed: dict[str, Any], adaptive: dict[str, Any], command: str) -> str:
    """The two runs side by side (Markdown)."""
    return "\n".join([
        "# Fixed and adaptive admission, one scenario",
        "",
        f"`{command}`",
        "",
        "| admission | entered | min separation [m] | max H / c* | min wall distance [m] | "
        "speed [m/s] | violations | least rate certified [/h] | max observed lambda [s] | "
        "most inside |",
        "|---|---|---|---|---|---|---|---|---|---|",
        _row("fixed", fixed),
        _row("adaptive", adaptive),
        "",
        "Least rate certified: fixed, the rate Prop. 3 would certify with what the traffic "
        "showed (a shadow reading, not used); adaptive, the rate it admitted by.",
        "",
        "![fixed and adaptive admission](adaptive-admission.png)",
        "",
    ])  # fmt: skip
