"""``skylane link check``: the safety constants, lambda and certified capacity of a link file.

Works on a link document or a network document; for a network every link is reported and
every junction gets its transition kappa, gamma and verdict (needs a ramp or not). With
``--airframe NAME`` (repeatable) each link is also analysed under that airframe's fitted
closed loop (:mod:`skylane.analysis.certify`): lambda, the growth of H after an entry, the
simulated entries' H peak against c*, the verdict and what margin restores the guarantee.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click
import numpy as np
from rich.console import Console
from rich.table import Table

from protocols.control import entry, safety
from protocols.control.lam import LambdaEstimate, estimate_lambda
from protocols.document import frames
from protocols.document.link import Link, Network
from skylane.analysis.airframes import DOUBLE_INTEGRATOR, NAMES
from skylane.analysis.certify import AirframeAnalysis, JunctionAnalysis, analyse_network
from skylane.analysis.design import Grid, design
from skylane.analysis.design_report import baseline, design_json, empirical, print_design
from skylane.certificate.options import certificate_options, write_report
from skylane.certificate.provenance import load_document
from skylane.commands.options import shown

DEFAULT_ENTRY_SPEED_ERROR_MPS = 2.0


@dataclass(frozen=True)
class LinkReport:
    """Everything ``link check`` says about one link."""

    link: Link
    constants: safety.SafetyConstants
    lam: LambdaEstimate
    kappa: float
    gamma: float
    m_max: int
    certified_per_hour: float
    best_period_s: float
    best_m: int
    best_per_hour: float

    def as_json(self) -> dict[str, Any]:
        c = self.constants
        return {
            "link": self.link.link_id,
            "c1_star": c.c1_star,
            "c2_star": c.c2_star,
            "c3_star": c.c3_star,
            "c_star": c.c_star,
            "printed": dict(c.printed),
            "explanations": dict(c.explanations),
            "r_star_m": c.r_star_m,
            "lambda_s": {
                "max": self.lam.max_s,
                "p90": self.lam.p90_s,
                "median": self.lam.median_s,
                "trials": self.lam.trials,
            },
            "entry_kappa": self.kappa,
            "entry_gamma": self.gamma,
            "period_s": self.link.entry_period_s,
            "m_max": self.m_max,
            "certified_per_hour": self.certified_per_hour,
            "best": {
                "period_s": self.best_period_s if self.best_m > 0 else None,
                "m_max": self.best_m,
                "per_hour": self.best_per_hour,
            },
        }


def report_link(link: Link, *, trials: int, seed: int, entry_speed_error_mps: float) -> LinkReport:
    """Compute a :class:`LinkReport` (entry groups: speed error bound given, pairwise >= r*)."""
    constants = safety.safety_constants(link)
    lam = estimate_lambda(link, trials=trials, seed=seed)
    kappa = 0.5 * entry_speed_error_mps**2  # entrants are inside the set A: no wall potential
    gamma = 0.0  # entrants are placed at least r* apart: no pair potential
    m = entry.m_max(kappa, gamma, constants.c_star, lam.max_s, link.entry_period_s)
    best_t, best_m, best_rate = entry.best_period(kappa, gamma, constants.c_star, lam.max_s)
    return LinkReport(
        link=link,
        constants=constants,
        lam=lam,
        kappa=kappa,
        gamma=gamma,
        m_max=m,
        certified_per_hour=m * 3600.0 / link.entry_period_s,
        best_period_s=best_t,
        best_m=best_m,
        best_per_hour=best_rate,
    )


def junction_reports(network: Network, reports: dict[str, LinkReport]) -> list[dict[str, Any]]:
    """Transition kappa, gamma, M_max and verdict for every junction of ``network``."""
    out = []
    for up_id, down_id in network.junctions:
        up, down = network.links[up_id], network.links[down_id]
        # compare the two desired velocities in one frame: the downstream v_hat in up's frame
        v_hat_down_in_up = frames.link_to_link_vectors(down.v_hat_mps[None, :], down, up)[0]
        tr = entry.transition(
            up,
            down,
            lambda_s=reports[down_id].lam.max_s,
            period_s=down.entry_period_s,
            v_hat2_in_link1_mps=v_hat_down_in_up,
        )
        out.append(
            {
                "from": up_id,
                "to": down_id,
                "kappa": tr.kappa,
                "gamma": tr.gamma,
                "m_max": tr.m_max,
                "verdict": tr.verdict,
                "ramps_needed": tr.ramps_needed,
                "suggested_v_hat_mps": (
                    None if tr.suggested_v_hat_mps is None else list(tr.suggested_v_hat_mps)
                ),
            }
        )
    return out


def _load(path: Path) -> Network:
    """A network, or a one-link network for a link file (decided by the document's schema)."""
    doc = load_document(path)  # a signed link too, by its payload (the certificate checks it)
    if isinstance(doc, Network):
        return doc
    return Network(name=doc.network, links={doc.link_id: doc})


def _fmt(x: float, digits: int = 4) -> str:
    return "n/a" if not np.isfinite(x) else f"{x:.{digits}f}"


def _print_tables(
    console: Console, reports: dict[str, LinkReport], junctions: list[dict[str, Any]]
) -> None:
    for rep in reports.values():
        c = rep.constants
        t = Table(title=f"link {rep.link.link_id} ({rep.link.network} v{rep.link.version})")
        t.add_column("quantity")
        t.add_column("computed", justify="right")
        t.add_column("paper prints", justify="right")
        t.add_column("note")
        notes: list[str] = []
        for key, label in (
            ("c1_star", "c1* = psi(||d_min||_s)"),
            ("c2_star", "c2* = 1/2 v_tilde^2"),
            ("c3_star", "c3* = psi_b(d_b_min)"),
            ("c_star", "c* = min(c1*, c2*, c3*)"),
        ):
            printed = c.printed.get(key)
            explanation = c.explanations.get(key, "")
            if explanation:
                notes.append(explanation)
            t.add_row(
                label,
                _fmt(getattr(c, key)),
                "-" if printed is None else _fmt(printed),
                f"[{len(notes)}]" if explanation else "",
            )
        t.add_row("r* (m)", _fmt(c.r_star_m, 3), "", "equilibrium spacing ||q||_s = d_hat")
        lam = rep.lam
        t.add_row(
            "lambda (s)",
            _fmt(lam.max_s, 3),
            "",
            f"max of {lam.trials} trials; p90 {_fmt(lam.p90_s, 3)}, median {_fmt(lam.median_s, 3)}",
        )
        t.add_row(
            f"M_max at T = {rep.link.entry_period_s:g} s",
            str(rep.m_max),
            "2 (Table 1)",
            f"kappa = {rep.kappa:g}, gamma = {rep.gamma:g}",
        )
        t.add_row("certified sUAS/hour", _fmt(rep.certified_per_hour, 1), "360 (Table 1)", "")
        t.add_row(
            "best T",
            f"{_fmt(rep.best_period_s, 1)} s",
            "",
            f"M = {rep.best_m}: {_fmt(rep.best_per_hour, 1)} sUAS/hour",
        )
        console.print(t)
        for number, note in enumerate(notes, start=1):
            console.print(f"  [{number}] {note}", highlight=False, markup=False)
    if junctions:
        jt = Table(title="junctions")
        for col in ("from", "to", "kappa", "gamma", "M_max", "verdict", "suggested v_hat (m/s)"):
            jt.add_column(col)
        for j in junctions:
            sug = j["suggested_v_hat_mps"]
            jt.add_row(
                j["from"],
                j["to"],
                _fmt(j["kappa"], 3),
                _fmt(j["gamma"], 3),
                str(j["m_max"]),
                j["verdict"],
                "-" if sug is None else "[" + ", ".join(f"{v:.1f}" for v in sug) + "]",
            )
        console.print(jt)


@click.group()
def link() -> None:
    """Inspect link and network protocol files."""


@link.command("check")
@click.argument("file", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of tables.")
@shown(
    "--trials",
    type=click.IntRange(min=1),
    default=64,
    help="Randomised initial configurations for the lambda estimate (Prop. 1).",
)
@shown("--seed", type=int, default=0, help="Seed of the lambda trials.")
@shown("--entry-speed-error-mps", type=click.FloatRange(min=0.0),
       default=DEFAULT_ENTRY_SPEED_ERROR_MPS,
       help="Bound on |p - v_hat| of entering vehicles; kappa = 1/2 of its square.")  # fmt: skip
@click.option("--airframe", "airframes", multiple=True, type=click.Choice(NAMES),
              help="Also analyse every link under this airframe's fitted closed loop"
                   " (repeatable): lambda, H growth, entries, verdict, margins.")  # fmt: skip
@shown("--entry-copies", type=click.IntRange(min=0), default=8,
       help="With --airframe: copies of each link's own entries flown for H's peak.")  # fmt: skip
@shown("--entry-duration-s", type=click.FloatRange(min=0.0, min_open=True), default=200.0,
       help="With --airframe: simulated time of each copy of the entries, s.")  # fmt: skip
@certificate_options
def check(
    file: Path, as_json: bool, trials: int, seed: int, entry_speed_error_mps: float,
    airframes: tuple[str, ...], entry_copies: int, entry_duration_s: float, **report: Any,
) -> None:  # fmt: skip
    """Validate FILE (a link, network or signed link document) and report its safety constants.

    Prints c1*, c2*, c3*, c* (computed and as printed in the paper, with why they differ),
    r*, the lambda estimate with its spread, M_max at the file's entry period and at the best
    period, the certified sUAS per hour, and for a network every junction's kappa, gamma and
    verdict. A bad file prints one `FILE: field: reason` line per problem and exits 2.
    With --report DIR it also writes the link certificate there (docs/certificate.md).

    With --airframe (double-integrator, arduplane, arducopter, px4-multicopter,
    px4-fixed-wing) the same trials are flown by that airframe's executor, autopilot and
    model (the SITL's fitted loops): lambda, the growth max H(t)/H(t0) after an entry, Prop. 3
    with c*/growth (certified M and sUAS/hour), each link's own entries simulated (H's peak
    against c*, C1-C3), junction transitions, the verdict, and what restores the guarantee
    (a smaller M, a longer T, or a larger c* and the parameter that gives it).
    """
    network = _load(file)
    reports = {
        lid: report_link(lnk, trials=trials, seed=seed, entry_speed_error_mps=entry_speed_error_mps)
        for lid, lnk in network.links.items()
    }
    junctions = junction_reports(network, reports)
    analyses = analyse_network(
        dict(network.links), _junction_velocities(network), airframes, trials=trials,
        seed=seed, entry_speed_error_mps=entry_speed_error_mps, entry_copies=entry_copies,
        entry_duration_s=entry_duration_s,
    )  # fmt: skip
    if as_json:
        doc: dict[str, Any] = {"file": str(file), "network": network.name}
        if len(reports) == 1 and not junctions:
            doc.update(next(iter(reports.values())).as_json())
            doc["links"] = [next(iter(reports.values())).as_json()]
        else:
            first = next(iter(reports.values())).as_json()
            doc.update({k: first[k] for k in first if k != "link"})
            doc["links"] = [r.as_json() for r in reports.values()]
        doc["junctions"] = junctions
        if analyses:
            doc["airframes"] = {
                name: {
                    "links": [a.as_json() for a in per_link.values()],
                    "junctions": [j.as_json() for j in joins],
                }
                for name, (per_link, joins) in analyses.items()
            }
        click.echo(json.dumps(_finite(doc), indent=2, allow_nan=False, default=_json_default))
    else:
        console = Console()
        _print_tables(console, reports, junctions)
        for per_link, joins in analyses.values():
            _print_airframe(console, reports, per_link, joins)
    write_report(file, network, reports, junctions, trials=trials, seed=seed,
                 entry_speed_error_mps=entry_speed_error_mps, analyses=analyses,
                 **report)  # fmt: skip


def _junction_velocities(network: Network) -> list[tuple[str, str, Any]]:
    """(up, down, up's v_hat in down's frame) of every junction."""
    out = []
    for up, down in network.junctions:
        a, b = network.links[up], network.links[down]
        out.append((up, down, frames.link_to_link_vectors(a.v_hat_mps[None, :], a, b)[0]))
    return out


def _finite(obj: Any) -> Any:
    """``obj`` with every non-finite float as null (strict JSON)."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def _print_airframe(
    console: Console,
    reports: dict[str, LinkReport],
    per_link: dict[str, AirframeAnalysis],
    joins: list[JunctionAnalysis],
) -> None:
    """One table per link: the double integrator beside the airframe; then the junctions."""
    for lid, a in per_link.items():
        rep = reports[lid]
        name = a.airframe
        t = Table(title=f"link {lid} flown by {name} (fitted closed loop)")
        t.add_column("quantity")
        t.add_column(DOUBLE_INTEGRATOR, justify="right")
        t.add_column(name, justify="right")
        t.add_column("note")
        lam = a.lam.lam
        t.add_row("lambda (s)", _fmt(rep.lam.max_s, 3), _fmt(lam.max_s, 3),
                  f"p90 {_fmt(lam.p90_s, 2)}, median {_fmt(lam.median_s, 2)};"
                  f" {lam.at_horizon}/{lam.trials} rising at {lam.horizon_s:g} s")  # fmt: skip
        g = a.lam
        t.add_row("H growth max H(t)/H(t0)", "1 (dH/dt <= 0)", _fmt(g.growth_max, 3),
                  f"p90 {_fmt(g.growth_p90, 2)}, median {_fmt(g.growth_median, 2)}")  # fmt: skip
        c = a.constants.c_star
        t.add_row("c* / growth", _fmt(c), _fmt(c / max(a.lam.growth_max, 1.0)),
                  "the energy budget Prop. 3 may spend")  # fmt: skip
        t.add_row(f"M_max at T = {a.period_s:g} s", str(rep.m_max), str(a.m_max),
                  f"the link enters {a.m_link}")  # fmt: skip
        t.add_row("certified sUAS/hour at T", _fmt(rep.certified_per_hour, 1),
                  _fmt(a.m_max * 3600.0 / a.period_s, 1), "")  # fmt: skip
        cap = a.capacity
        t.add_row("best certified",
                  f"{_fmt(rep.best_per_hour, 1)}/h (T {_fmt(rep.best_period_s, 1)})",
                  f"{_fmt(cap.certified_per_hour, 1)}/h (T {_fmt(cap.certified_period_s, 1)})",
                  f"M = {rep.best_m} / {cap.certified_m}")  # fmt: skip
        n = len(a.entries)
        t.add_row("entries simulated: H peak", "", _fmt(a.entry_h_max, 3),
                  f"{a.entry_overshoot:.2f} x c* at t = {a.entry_h_max_t_s:.1f} s; {n} copies,"
                  f" {len(a.entry_violations)} broke C1-C3")  # fmt: skip
        console.print(t)
        style = "green" if a.holds else "red"
        console.print(f"  [{style}]{name}: {a.verdict}[/{style}]", highlight=False)
        if not a.holds:
            m = a.margins
            period = "none up to 600 s" if m.period_for_m_s is None else f"{m.period_for_m_s:g} s"
            console.print(
                f"  restores it: M <= {m.m_at_period} at T = {a.period_s:g} s; or T >= {period}"
                f" for M = {a.m_link}; or c* >= {m.c_star_needed:.3g} at T = "
                f"{m.c_star_period_s:.1f} s",
                highlight=False,
                markup=False,
            )
            for change in m.changes:
                console.print(f"    {change}", highlight=False, markup=False)
    if joins:
        jt = Table(title=f"junctions flown by {joins[0].airframe}")
        for col in ("from", "to", "kappa", "gamma", "M_max", "H peak / c*", "verdict"):
            jt.add_column(col)
        for j in joins:
            jt.add_row(j.up, j.down, _fmt(j.kappa, 3), _fmt(j.gamma, 3), str(j.m_max),
                       f"{j.h_max:.2f} / {j.c_star:.2f}", j.verdict)  # fmt: skip
        console.print(jt)


def _json_default(obj: object) -> object:
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _floats(text: str, option: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise click.BadParameter(f"{text!r}: expected numbers a,b,c", param_hint=option) from None
    if not values or min(values) <= 0.0:
        raise click.BadParameter(f"{text!r}: need at least one value, all > 0", param_hint=option)
    return values


@link.command("design")
@click.argument("tube", type=click.Path(path_type=Path))
@click.option("--airframe", "airframes", multiple=True, required=True, type=click.Choice(NAMES),
              help="An airframe that will fly the link (repeatable: every one must be"
                   " certified).")  # fmt: skip
@click.option("--d-min-m", type=click.FloatRange(min=0.0, min_open=True), required=True,
              help="The separation every pair must keep, m (C2).")  # fmt: skip
@click.option("--demand-per-hour", type=click.FloatRange(min=0.0, min_open=True), default=None,
              help="sUAS/hour the link must certify: the protocol meeting it with the largest"
                   " separation margin is chosen (without it: the most capacity).")  # fmt: skip
@click.option("--out", "out_path", type=click.Path(path_type=Path), default=None,
              help="Where to write the chosen protocol document  [default: TUBE's name"
                   " + -designed.json, in the current directory]")  # fmt: skip
@shown("--entry-speed-error-mps", type=click.FloatRange(min=0.0),
       default=DEFAULT_ENTRY_SPEED_ERROR_MPS, help="Bound on |p - v_hat| of entrants.")  # fmt: skip
@shown("--max-group", type=click.IntRange(min=1), default=16, help="Largest M per entry.")
@shown("--period-min-s", type=click.FloatRange(min=0.5), default=0.5,
       help="Shortest entry period T considered, s (`skylane demo` flies T >= 5).")  # fmt: skip
@shown("--speeds", type=click.IntRange(min=1), default=2,
       help="|v_hat| values tried: the c2*-best one and more in the airframes' range.")  # fmt: skip
@shown("--d-hat-m", "d_hat_m", default="8,10,15,20", help="d_hat values tried, m.")
@shown("--d-hat-b-m", "d_hat_b_m", default="10,15,20", help="d_hat_b values tried, m.")
@shown("--k-per-s", "k_per_s", default="0.1,0.3,0.5", help="K values tried, 1/s.")
@shown("--eps", "eps", default="0.5,0.9", help="eps values tried.")
@shown("--search-trials", type=click.IntRange(min=1), default=24,
       help="lambda trials per candidate and airframe in the search.")  # fmt: skip
@shown("--trials", type=click.IntRange(min=1), default=64,
       help="lambda trials of the best candidates' re-check and the confirmation.")  # fmt: skip
@shown("--confirm-copies", type=click.IntRange(min=1), default=4,
       help="Copies of the chosen protocol's entries flown by each airframe's loop.")  # fmt: skip
@shown("--confirm-s", type=click.FloatRange(min=1.0), default=300.0,
       help="Simulated seconds of each copy.")  # fmt: skip
@shown("--empirical-hours", type=click.FloatRange(min=0.0, min_open=True), default=0.05,
       help="Simulated hours per cell of the empirical capacity at the chosen T.")  # fmt: skip
@shown("--seed", type=int, default=0, help="Seed of the entries.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of tables.")
def design_command(
    tube: Path, airframes: tuple[str, ...], d_min_m: float, demand_per_hour: float | None,
    out_path: Path | None, entry_speed_error_mps: float, max_group: int, period_min_s: float,
    speeds: int,
    d_hat_m: str, d_hat_b_m: str, k_per_s: str, eps: str, search_trials: int, trials: int,
    confirm_copies: int, confirm_s: float, empirical_hours: float, seed: int, as_json: bool,
) -> None:  # fmt: skip
    """Design TUBE's protocol for the airframes: search v_hat, d_hat, d_hat_b, K, eps, T, M.

    TUBE is a link document: its walls, entrance, exit, origin, v_hat's direction, v_min,
    v_max and d_b_min are kept; the rest is searched on a grid (|v_hat| within every
    airframe's speeds). Each candidate must keep c1*, c3* > 0, an entry slot in the set A
    and a peak law acceleration every airframe's executor passes on; it is certified
    under every airframe's closed loop (Prop. 3 with that loop's lambda and c*/growth).
    Prints the Pareto set (certified capacity, separation margin r* - d_min, peak
    acceleration), re-checks the best with --trials, flies the chosen protocol's entries
    with every loop (C1-C3, H <= c*), prints certified beside empirical capacity, and
    writes the chosen protocol document (ready for `skylane protocol sign`).
    """
    network = _load(tube)
    if len(network.links) != 1:
        raise click.UsageError(f"{tube}: a network of {len(network.links)} links; give one link")
    tube_link = next(iter(network.links.values()))
    grid = Grid(
        speeds=speeds, d_hat_m=_floats(d_hat_m, "--d-hat-m"),
        d_hat_b_m=_floats(d_hat_b_m, "--d-hat-b-m"), K_per_s=_floats(k_per_s, "--k-per-s"),
        eps=_floats(eps, "--eps"),
    )  # fmt: skip
    err = Console(stderr=True)
    d = design(
        tube_link, airframes, d_min_m, demand_per_hour=demand_per_hour, grid=grid,
        entry_speed_error_mps=entry_speed_error_mps, max_group=max_group,
        search_trials=search_trials, confirm_trials=trials, confirm_copies=confirm_copies,
        confirm_duration_s=confirm_s, period_min_s=period_min_s,
        on_progress=lambda line: err.print(line, highlight=False, markup=False),
    )  # fmt: skip
    out = out_path if out_path is not None else Path(f"{tube.stem}-designed.json")
    out.write_text(json.dumps(d.document, indent=2) + "\n")
    emp = empirical(d, hours=empirical_hours, seed=seed,
                    entry_speed_error_mps=entry_speed_error_mps, max_group=max_group)  # fmt: skip
    base = baseline(tube_link, airframes, trials=trials)
    if as_json:
        doc = design_json(d, emp, base, str(out))
        click.echo(json.dumps(_finite(doc), indent=2, allow_nan=False, default=_json_default))
    else:
        print_design(Console(), d, emp, base, str(out))
