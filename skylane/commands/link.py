"""``skylane link check``: the safety constants, lambda and certified capacity of a link file.

Works on a link document or a network document; for a network every link is reported and
every junction gets its transition kappa, gamma and verdict (needs a ramp or not).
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

import protocols
from protocols.control import entry, safety
from protocols.control.lam import LambdaEstimate, estimate_lambda
from protocols.document import frames
from protocols.document.link import Link, Network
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
    doc = protocols.load_document(path)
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
def check(file: Path, as_json: bool, trials: int, seed: int, entry_speed_error_mps: float) -> None:
    """Validate FILE (a link or network document) and report its safety constants.

    Prints c1*, c2*, c3*, c* (computed and as printed in the paper, with why they differ),
    r*, the lambda estimate with its spread, M_max at the file's entry period and at the best
    period, the certified sUAS per hour, and for a network every junction's kappa, gamma and
    verdict. A bad file prints one `FILE: field: reason` line per problem and exits 2.
    """
    network = _load(file)
    reports = {
        lid: report_link(lnk, trials=trials, seed=seed, entry_speed_error_mps=entry_speed_error_mps)
        for lid, lnk in network.links.items()
    }
    junctions = junction_reports(network, reports)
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
        click.echo(json.dumps(doc, indent=2, allow_nan=False, default=_json_default))
    else:
        _print_tables(Console(), reports, junctions)


def _json_default(obj: object) -> object:
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
