"""The demo's report: ``report.json``, ``report.md`` and the paper's plots.

Metrics come from what the vehicles really did: the SITL's own state (positions and ground
velocities of every vehicle inside the link, sampled every other physics tick, see
:mod:`skylane.demo.world`). The ground monitor's live view (computed from the states the
executors published over Zenoh) is reported beside them as a cross-check, and its alerts
are the ``alerts`` list (with the executors' own alerts).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from protocols.control.safety import safety_constants
from skylane.demo.admission_report import plot_run
from skylane.demo.admission_report import section as admission_section
from skylane.demo.plan import Plan

VIOLATION_KINDS = ("separation", "speed", "boundary")


def _col(rows: list[list[Any]], columns: list[str], name: str) -> np.ndarray:
    k = columns.index(name)
    return np.array([np.nan if r[k] is None else float(r[k]) for r in rows], dtype=float)


def _nan_min(a: np.ndarray) -> float | None:
    a = a[np.isfinite(a)]
    return float(a.min()) if a.size else None


def _nan_max(a: np.ndarray) -> float | None:
    a = a[np.isfinite(a)]
    return float(a.max()) if a.size else None


def summarise(plan: Plan, results: dict[str, Any]) -> dict[str, Any]:
    """report.json's content from the processes' results."""
    world = results.get("world") or {}
    ground = results.get("ground") or {}
    link = plan.link
    consts = safety_constants(link)
    rows, cols = world.get("bins", []), world.get("bin_columns", [])
    stats = world.get("stats", {})
    simulated_s = float(stats.get("sim_s", plan.duration_s))
    rogue_id = plan.rogue.vehicle if plan.rogue is not None else ""
    entered = {v: t for v, t in world.get("entered", {}).items() if v != rogue_id}
    exited = {v: t for v, t in world.get("exited", {}).items() if v != rogue_id and v in entered}
    inside_end = [v for v in world.get("inside_at_end", []) if v != rogue_id]
    unaccounted = sorted(set(entered) - set(exited) - set(inside_end))
    alerts = list(ground.get("alerts", []))
    monitor_violations = [
        {
            "t_s": a.get("rx_s"),
            "kind": a.get("kind"),
            "vehicle": a.get("vehicle"),
            "other": a.get("other", ""),
            "value": a.get("value"),
            "limit": a.get("limit"),
            "source": "ground monitor",
        }
        for a in alerts
        if a.get("kind") in VIOLATION_KINDS
        and not (rogue_id and a.get("vehicle") == rogue_id)  # its own, not the protocol's
    ]
    violations = [v for v in world.get("violations", []) if v.get("vehicle") != rogue_id]
    violations += monitor_violations
    mrows, mcols = ground.get("metrics", []), ground.get("metric_columns", [])
    monitor: dict[str, Any] = {}
    if mrows:
        monitor = {
            "min_separation_m": _nan_min(_col(mrows, mcols, "min_sep_m")),
            "min_speed_mps": _nan_min(_col(mrows, mcols, "min_speed_mps")),
            "max_speed_mps": _nan_max(_col(mrows, mcols, "max_speed_mps")),
            "min_wall_distance_m": _nan_min(_col(mrows, mcols, "min_wall_m")),
            "max_hamiltonian": _nan_max(_col(mrows, mcols, "h")),
        }
    vehicles: dict[str, Any] = {}
    for h in range(plan.hosts):
        vehicles.update((results.get(f"host{h}") or {}).get("vehicles", {}))
    joins = [
        v["protocol_after_wall_s"] for v in vehicles.values() if v.get("protocol_after_wall_s")
    ]
    failsafes = {k: v["failsafe"] for k, v in vehicles.items() if v.get("failsafe")}
    report: dict[str, Any] = {
        "mode": plan.mode,
        "link": plan.link_id,
        "network": plan.network,
        "simulated_s": round(simulated_s, 3),
        "wall_s": round(float(results.get("wall_s", math.nan)), 2),
        "speedup": plan.speedup,
        "vehicles_per_period": plan.per_period,
        "period_s": plan.period_s,
        "entered": len(entered),
        "exited": len(exited),
        "in_link_at_end": len(inside_end),
        "unaccounted": unaccounted,
        "rate_per_hour": round(3600.0 * len(entered) / simulated_s, 1) if simulated_s else 0.0,
        "min_separation_m": _nan_min(_col(rows, cols, "min_sep_m")) if rows else None,
        "min_speed_mps": _nan_min(_col(rows, cols, "min_speed_mps")) if rows else None,
        "max_speed_mps": _nan_max(_col(rows, cols, "max_speed_mps")) if rows else None,
        "min_wall_distance_m": _nan_min(_col(rows, cols, "min_wall_m")) if rows else None,
        "max_hamiltonian": _nan_max(_col(rows, cols, "h")) if rows else None,
        "d_min_m": link.d_min_m,
        "v_min_mps": link.v_min_mps,
        "v_max_mps": link.v_max_mps,
        "d_b_min_m": link.d_b_min_m,
        "c_star": float(consts.c_star),
        "violations": violations,
        "alerts": alerts,
        "metrics_source": "SITL truth (vehicle state inside the link, every 40 ms simulated)",
        "monitor": monitor,
        "failsafes": failsafes,
        "late_joiner_max_s": max(joins) if joins else None,
        "admissions": len(ground.get("admissions", [])),
        "sitl": stats,
        "startup_wall_s": results.get("startup_wall_s"),
        # the SITL's truth once per period: where each vehicle inside was, link frame, m
        # (the replay of the run's picture is checked against them, tests/web)
        "snapshots": world.get("snapshots", []),
    }
    if plan.faults is not None:
        report["faults"] = _fault_summary(plan, stats, vehicles, failsafes)
    if results.get("chaos"):
        report["chaos"] = results["chaos"]["timeline"]
    if plan.rogue is not None:
        t_in = world.get("rogue_entered_s")
        rogue_alerts = [
            a for a in alerts if a.get("kind") == "rogue" and a.get("vehicle") == rogue_id
        ]
        first = min((float(a["rx_s"]) for a in rogue_alerts), default=None)
        report["rogue"] = {
            "vehicle": rogue_id,
            "entered_s": t_in,
            "first_alert_s": first,
            "alert_delay_s": (first - t_in) if first is not None and t_in is not None else None,
            "min_distance_to_others_m": world.get("rogue_min_distance_m"),
        }
    if plan.swap is not None:
        report["swap"] = _swap_summary(plan, world, results.get("swap_reply"))
    adm = admission_section(plan, results)
    if adm is not None:
        report["admission"] = adm
    return report


def _fault_summary(
    plan: Plan, stats: dict[str, Any], vehicles: dict[str, Any], failsafes: dict[str, str]
) -> dict[str, Any]:
    """What the fault injection did: MAVLink counters (the SITL's UDP edge) and Zenoh ones
    (summed over the executors' received states)."""
    cfg = plan.fault_config
    mav = stats.get("faults") or {}
    zenoh: dict[str, float] = {}
    for v in vehicles.values():
        for key, value in (v.get("zenoh_faults") or {}).items():
            zenoh[key] = zenoh.get(key, 0) + value
    if zenoh:  # the ratios do not add up: recompute them from the sums
        n = max(zenoh["delivered"], 1)
        zenoh["loss_fraction"] = round(zenoh["dropped"] / max(zenoh["admitted"], 1), 5)
        zenoh["delay_mean_ms"] = round(
            sum((v.get("zenoh_faults") or {}).get("delay_mean_ms", 0.0)
                * (v.get("zenoh_faults") or {}).get("delivered", 0) for v in vehicles.values())
            / n, 3,
        )  # fmt: skip
        zenoh["delay_max_ms"] = max(
            (v.get("zenoh_faults") or {}).get("delay_max_ms", 0.0) for v in vehicles.values()
        )
    return {
        "config": cfg.describe() if cfg is not None else "none",
        "settings": plan.faults,
        "mavlink_from_vehicles": mav.get("from_vehicles"),
        "mavlink_to_vehicles": mav.get("to_vehicles"),
        "zenoh_states": zenoh or None,
        "stale_states": sum(int(v.get("stale_states") or 0) for v in vehicles.values()),
        "failsafes": len(failsafes),
        "held_steps": sum(int(v.get("held_steps") or 0) for v in vehicles.values()),
        "stream_requests": sum(int(v.get("stream_requests") or 0) for v in vehicles.values()),
    }


def _swap_summary(plan: Plan, world: dict[str, Any], reply: Any) -> dict[str, Any]:
    assert plan.swap is not None
    target = float(np.linalg.norm(plan.swap.v_hat_mps))
    settle_s = 45.0
    final: dict[str, float] = {}
    for vid, samples in world.get("speeds", {}).items():
        after = [(t, v) for t, v in samples if t >= plan.swap.at_s]
        if after and after[-1][0] - after[0][0] >= settle_s and after[0][0] <= plan.swap.at_s + 5:
            final[vid] = after[-1][1]
    return {
        "at_s": plan.swap.at_s,
        "v_hat_mps": list(plan.swap.v_hat_mps),
        "reply": reply,
        "target_speed_mps": target,
        "settle_s": settle_s,
        "final_speed_mps": final,
        "max_error_mps": max((abs(v - target) for v in final.values()), default=None),
    }


def write_report(
    plan: Plan, results: dict[str, Any], out: Path, *, plots: bool = True
) -> dict[str, Any]:
    """Write report.json, report.md and the plots into ``out``; return the summary."""
    report = summarise(plan, results)
    (out / "report.json").write_text(json.dumps(report, indent=1, default=str))
    figures = make_plots(plan, results, out) if plots else []
    if plots and report.get("admission"):
        plot_run(report["admission"], out / "admission.png")
        figures.append("admission.png")
    (out / "report.md").write_text(markdown(report, figures))
    return report


def make_plots(plan: Plan, results: dict[str, Any], out: Path) -> list[str]:
    """The paper's figures as PNG files in ``out``; returns their names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    world = results.get("world") or {}
    ground = results.get("ground") or {}
    rows, cols = world.get("bins", []), world.get("bin_columns", [])
    if not rows:
        return []
    link = plan.link
    t = _col(rows, cols, "t_s")
    mrows, mcols = ground.get("metrics", []), ground.get("metric_columns", [])
    names = []

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        names.append(name)

    fig, ax = plt.subplots(figsize=(8, 3.6))
    ax.plot(t, _col(rows, cols, "min_sep_m"), lw=1.2, label="min pairwise separation (SITL truth)")
    if mrows:
        ax.plot(_col(mrows, mcols, "t_s"), _col(mrows, mcols, "min_sep_m"), lw=0.6, alpha=0.7,
                label="ground monitor (published states)")  # fmt: skip
    ax.axhline(link.d_min_m, color="r", ls="--", label=f"d_min = {link.d_min_m:g} m")
    ax.axhline(link.r_star_m, color="g", ls=":", label=f"r* = {link.r_star_m:.2f} m")
    ax.set(xlabel="time [s]", ylabel="separation [m]", title="Minimum pairwise separation")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8)
    save(fig, "separation.png")

    fig, ax = plt.subplots(figsize=(8, 3.6))
    ax.plot(t, _col(rows, cols, "min_speed_mps"), lw=1.2, label="min speed")
    ax.plot(t, _col(rows, cols, "max_speed_mps"), lw=1.2, label="max speed")
    ax.axhline(link.v_min_mps, color="r", ls="--", label=f"v_min = {link.v_min_mps:g} m/s")
    ax.axhline(link.v_max_mps, color="r", ls="-.", label=f"v_max = {link.v_max_mps:g} m/s")
    ax.set(xlabel="time [s]", ylabel="|p| [m/s]", title="Minimum and maximum speed in the link")
    ax.legend(fontsize=8)
    save(fig, "speed.png")

    c_star = float(safety_constants(link).c_star)
    fig, ax = plt.subplots(figsize=(8, 3.6))
    ax.plot(t, _col(rows, cols, "h"), lw=1.2, label="H (SITL truth)")
    if mrows:
        ax.plot(_col(mrows, mcols, "t_s"), _col(mrows, mcols, "h"), lw=0.6, alpha=0.7,
                label="H (ground monitor)")  # fmt: skip
    ax.axhline(c_star, color="r", ls="--", label=f"c* = {c_star:.4g}")
    ax.set(xlabel="time [s]", ylabel="H", title="Hamiltonian of the vehicles in the link")
    ax.legend(fontsize=8)
    save(fig, "hamiltonian.png")

    snaps = world.get("snapshots", [])
    if snaps:
        pick = (
            snaps
            if len(snaps) <= 12
            else [snaps[i] for i in np.linspace(0, len(snaps) - 1, 12).round().astype(int)]
        )
        ncol = 3
        nrow = math.ceil(len(pick) / ncol)
        fig, axes = plt.subplots(
            nrow, ncol, figsize=(11, 1.6 * nrow + 0.6), sharex=True, sharey=True, squeeze=False
        )
        x_exit = float(link.exit.b_m[0])
        y_wall = float(link.wall_offsets_m.max())
        for ax, snap in zip(axes.flat, pick, strict=False):
            q = np.array(snap["q_m"], dtype=float).reshape(-1, 3)
            ax.axhspan(-y_wall, y_wall, color="0.93")
            ax.axhspan(-y_wall + link.d_hat_b_m, y_wall - link.d_hat_b_m, color="0.85")
            if len(q):
                ax.scatter(q[:, 0], q[:, 1], s=8, c="C0")
            ax.set_title(f"t = {snap['t_s']:.0f} s ({len(q)} inside)", fontsize=8)
            ax.set_xlim(0, x_exit)
            ax.set_ylim(-y_wall - 5, y_wall + 5)
        for ax in axes.flat[len(pick) :]:
            ax.axis("off")
        fig.supxlabel("x along the link [m]")
        fig.supylabel("y [m]")
        fig.suptitle(f"Configurations every {plan.period_s:g} s (tube |y| <= {y_wall:g} m, "
                     f"set A shaded darker)", fontsize=10)  # fmt: skip
        save(fig, "snapshots.png")
    return names


def _fmt(x: Any, digits: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{digits}g}" if abs(x) < 1e4 else f"{x:.0f}"
    return str(x)


#: the report's optional paragraphs: (key of report.json, its text from that value)
_PARAGRAPHS: tuple[tuple[str, Callable[[Any], str]], ...] = (
    ("late_joiner_max_s", lambda t: f"Every executor joined after the broadcast; the slowest "
     f"had the protocol {t:.3f} s (wall) after its Zenoh session opened."),
    ("rogue", lambda g: f"Rogue {g['vehicle']}: entered at {_fmt(g['entered_s'])} s, first "
     f"rogue alert at {_fmt(g['first_alert_s'])} s (delay {_fmt(g['alert_delay_s'])} s); "
     f"closest approach to another vehicle {_fmt(g['min_distance_to_others_m'])} m."),
    ("swap", lambda s: f"Protocol swap at {s['at_s']:g} s to v_hat = {s['v_hat_mps']}: final "
     f"speeds of the vehicles flying {s['settle_s']:g} s after it within "
     f"{_fmt(s['max_error_mps'])} m/s of {s['target_speed_mps']:g}."),
)  # fmt: skip


def markdown(r: dict[str, Any], figures: list[str]) -> str:
    mon = r.get("monitor") or {}
    lines = [
        f"# skylane demo: link {r['link']} of {r['network']} ({r['mode']})",
        "",
        f"{_fmt(r['simulated_s'], 4)} s simulated in {_fmt(r['wall_s'], 4)} s of wall time "
        f"(speed-up {r['speedup']:g}); {r['vehicles_per_period']} vehicles per "
        f"{r['period_s']:g} s.",
        "",
        f"Metrics: {r['metrics_source']}, admitted vehicles only; the ground monitor's view "
        "(from the published states, a rogue included) beside them.",
        "",
        "| | SITL truth | ground monitor | bound |",
        "|---|---|---|---|",
        f"| min separation [m] | {_fmt(r['min_separation_m'])} | "
        f"{_fmt(mon.get('min_separation_m'))} | >= {r['d_min_m']:g} |",
        f"| min speed [m/s] | {_fmt(r['min_speed_mps'])} | {_fmt(mon.get('min_speed_mps'))} "
        f"| >= {r['v_min_mps']:g} |",
        f"| max speed [m/s] | {_fmt(r['max_speed_mps'])} | {_fmt(mon.get('max_speed_mps'))} "
        f"| <= {r['v_max_mps']:g} |",
        f"| min wall distance [m] | {_fmt(r['min_wall_distance_m'])} | "
        f"{_fmt(mon.get('min_wall_distance_m'))} | >= {r['d_b_min_m']:g} |",
        f"| max H | {_fmt(r['max_hamiltonian'])} | {_fmt(mon.get('max_hamiltonian'))} | "
        f"<= c* = {r['c_star']:.4g} |",
        "",
        f"Entered {r['entered']}, exited {r['exited']}, in the link at the end "
        f"{r['in_link_at_end']} ({r['rate_per_hour']:g} per hour entered). "
        f"Violations: {len(r['violations'])}. Alerts: {len(r['alerts'])}.",
        "",
    ]
    for key, paragraph in _PARAGRAPHS:
        if r.get(key) is not None:
            lines += [paragraph(r[key]), ""]
    if r.get("faults"):
        f = r["faults"]
        lines += [f"Fault injection: {f['config']} on the MAVLink path (the SITL's UDP edge, "
                  "both directions) and on the vehicle states the executors receive over Zenoh.",
                  "", "| path | packets | dropped | duplicated | reordered | delay mean / max "
                  "[ms] |", "|---|---|---|---|---|---|"]  # fmt: skip
        for name, key in (("MAVLink from vehicles", "mavlink_from_vehicles"),
                          ("MAVLink to vehicles", "mavlink_to_vehicles"),
                          ("Zenoh states", "zenoh_states")):  # fmt: skip
            c = f.get(key)
            if c:
                lines.append(
                    f"| {name} | {c['admitted']} | {c['dropped']} "
                    f"({100 * c['loss_fraction']:.1f}%) | {c['duplicated']} | {c['reordered']} "
                    f"| {c['delay_mean_ms']:.1f} / {c['delay_max_ms']:.1f} |"
                )
        lines += ["", f"States dropped by the executors as duplicate or out of order: "
                  f"{f['stale_states']}; executor steps holding their last setpoints (own "
                  f"telemetry late): {f.get('held_steps', 0)}; telemetry streams asked for "
                  f"again: {f.get('stream_requests', 0)}; failsafes: {f['failsafes']}.",
                  ""]  # fmt: skip
    if r.get("chaos"):
        lines += ["Chaos (kill -9 and restart, skylane.demo.chaos): what happened when.", "",
                  "| simulated s | wall s | part | event |", "|---|---|---|---|"]  # fmt: skip
        for c in r["chaos"]:
            shown = ("sim_s", "wall_s", "wall_unix_s", "part", "event")  # in their columns
            more = ", ".join(f"{k} {v}" for k, v in c.items() if k not in shown)
            lines.append(f"| {c['sim_s']} | {c['wall_s']} | {c['part']} | {c['event']}"
                         f"{' (' + more + ')' if more else ''} |")  # fmt: skip
        lines.append("")
    for v in r["violations"][:20]:
        lines.append(f"- violation {v['kind']} {v['vehicle']} at {v['t_s']} s: {v['value']} "
                     f"(limit {v['limit']}, {v['source']})")  # fmt: skip
    kinds: dict[str, int] = {}
    for a in r["alerts"]:
        kinds[a.get("kind", "?")] = kinds.get(a.get("kind", "?"), 0) + 1
    if kinds:
        lines += ["", "Alerts by kind: " + ", ".join(f"{k} {n}" for k, n in sorted(kinds.items()))]
    lines.append("")
    for f in figures:
        lines += [f"![{f}]({f})", ""]
    return "\n".join(lines)
