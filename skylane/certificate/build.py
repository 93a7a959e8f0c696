"""`link check`'s reports and the capacity study -> a :class:`CertificateInput`.

The double-integrator row of every link comes from the :class:`LinkReport` that
``skylane link check`` computed (skylane/commands/link.py), so the certificate prints the
numbers the tables print. Beside it: every lambda trial (the same trials again, from the
report's seed, for the histogram), the certified curve over the entry periods (Prop. 3 with
that lambda) and, unless ``hours`` is 0, the empirical curve of the capacity study
(skylane/capacity/study.py). Rows of other closed loops are appended to
``LinkSection.airframes`` by whoever computes them.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping, Sequence
from datetime import UTC, datetime
from typing import Any, Protocol

import numpy as np

from protocols.control import entry, safety
from protocols.control.lam import (
    GroupLaw,
    LambdaEstimate,
    initial_groups,
    lambda_of_trajectories,
    simulate_groups,
)
from protocols.document.link import Link, Network
from protocols.document.loader import link_to_document
from protocols.wire.certificate import protocol_sha256
from skylane.capacity import study
from skylane.capacity.fastpath import entrance_lattice

from .airframes import add_empirical, append_analyses
from .model import (
    DOUBLE_INTEGRATOR,
    AirframeRow,
    CertificateInput,
    ConstantRow,
    Curve,
    JunctionRow,
    LinkSection,
    Provenance,
)

CONSTANT_LABELS = (
    ("c1_star", "c1* = psi(||d_min||_s)"),
    ("c2_star", "c2* = 1/2 v_tilde^2"),
    ("c3_star", "c3* = psi_b(d_b_min)"),
    ("c_star", "c* = min(c1*, c2*, c3*)"),
)
#: the paper's Table 1 values of what the certificate prints beside the computed ones
PAPER_TABLE_1 = {"m_max": 2, "per_hour": 360.0}


class LinkReportLike(Protocol):
    """The fields of ``skylane.commands.link.LinkReport`` the certificate reads."""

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


def lambda_trials(link: Link, lam: LambdaEstimate) -> tuple[float, ...]:
    """Every trial's value of the estimate ``lam`` (the same trials, from its seed).

    Raises
    ------
    ValueError
        If the trials do not reproduce ``lam.max_s`` (the estimate changed underneath).
    """
    c_star = safety.safety_constants(link).c_star
    rng = np.random.default_rng(lam.seed)
    sizes = [lam.group_sizes[k % len(lam.group_sizes)] for k in range(lam.trials)]
    q0, p0, active = initial_groups(link, sizes, c_star, rng)
    t_s, hs = simulate_groups(
        q0, p0, GroupLaw(link, active), dt_s=lam.dt_s, horizon_s=lam.horizon_s
    )
    values, _ = lambda_of_trajectories(t_s, hs)
    if not np.isclose(values.max(), lam.max_s, rtol=1e-9, atol=0.0):
        raise ValueError(
            f"{link.link_id}: the lambda trials give max {values.max()} s, not {lam.max_s} s"
        )
    return tuple(float(v) for v in values)


def certified_curve(
    link: Link, lam_s: float, kappa: float, gamma: float, periods_s: Sequence[float],
    max_group: int,
) -> tuple[Curve, int]:  # fmt: skip
    """Prop. 3's rate per period, M capped by the entry slots and ``max_group``; and the slots."""
    c_star = safety.safety_constants(link).c_star
    slots = int(entrance_lattice(link)[0].shape[0])
    cap = min(slots, max_group)
    ms = [min(entry.m_max(kappa, gamma, c_star, lam_s, t), cap) for t in periods_s]
    rates = tuple(m * 3600.0 / t for m, t in zip(ms, periods_s, strict=True))
    return Curve(tuple(periods_s), rates), slots


def empirical_curve(emp: study.Empirical) -> Curve:
    """The capacity study's largest safe M per period (pruned periods: lower bounds)."""
    rows = emp.per_period
    return Curve(
        tuple(r["T_s"] for r in rows),
        tuple(r["per_hour_safe"] for r in rows),
        tuple(not r["pruned"] for r in rows),
    )


def section(
    rep: LinkReportLike,
    *,
    periods_s: Sequence[float],
    max_group: int,
    entry_speed_error_mps: float,
    hours: float,
    empirical_periods_s: Sequence[float],
    dt_s: float,
    seed: int,
    workers: int,
) -> LinkSection:
    """One link's section, its double-integrator row filled in."""
    c = rep.constants
    link = rep.link
    constants = tuple(
        ConstantRow(
            key, label, float(getattr(c, key)), c.printed.get(key), c.explanations.get(key, "")
        )
        for key, label in CONSTANT_LABELS
    )
    curve, slots = certified_curve(link, rep.lam.max_s, rep.kappa, rep.gamma, periods_s, max_group)
    emp_curve, emp_best = None, None
    if hours > 0.0:
        emp = study.empirical(
            link,
            list(empirical_periods_s),
            max_group=max_group,
            entry_speed_error_mps=entry_speed_error_mps,
            duration_s=hours * 3600.0,
            dt_s=dt_s,
            seed=seed,
            workers=workers,
        )
        emp_curve = empirical_curve(emp)
        emp_best = None if emp.best is None else emp.best.per_hour
    row = AirframeRow(
        name=DOUBLE_INTEGRATOR,
        lambda_s=rep.lam.max_s,
        certified_per_hour=rep.certified_per_hour,
        best_period_s=rep.best_period_s,
        best_per_hour=rep.best_per_hour,
        lambda_trials_s=lambda_trials(link, rep.lam),
        overshoot=None,
        certified=curve,
        empirical=emp_curve,
        empirical_best_per_hour=emp_best,
        assumptions=(
            "each vehicle is the double integrator q' = p, p' = u and flies u exactly "
            "(no lag, no saturation, no wind)",
        ),
    )
    return LinkSection(
        link=link,
        protocol_sha256=protocol_sha256(link_to_document(link)),
        constants=constants,
        binding=c.binding,
        c_star=c.c_star,
        r_star_m=c.r_star_m,
        lam=rep.lam,
        kappa=rep.kappa,
        gamma=rep.gamma,
        m_max=rep.m_max,
        certified_per_hour=rep.certified_per_hour,
        entry_slots=slots,
        airframes=[row],
    )


def junction_rows(junctions: Sequence[Mapping[str, Any]]) -> list[JunctionRow]:
    """``link check``'s junction dicts as rows."""
    return [
        JunctionRow(
            upstream=j["from"],
            downstream=j["to"],
            kappa=float(j["kappa"]),
            gamma=float(j["gamma"]),
            m_max=int(j["m_max"]),
            verdict=str(j["verdict"]),
            ramps_needed=j["ramps_needed"],
            suggested_v_hat_mps=(
                None if j["suggested_v_hat_mps"] is None else tuple(j["suggested_v_hat_mps"])
            ),
        )
        for j in junctions
    ]


def generated_utc(clock: Callable[[], float] = time.time) -> str:
    """Now in UTC, or ``SOURCE_DATE_EPOCH`` when set (reproducible builds' convention)."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    t = float(epoch) if epoch and epoch.strip().isdigit() else clock()
    return datetime.fromtimestamp(t, UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def certificate_input(
    network: Network,
    reports: Mapping[str, LinkReportLike],
    junctions: Sequence[Mapping[str, Any]],
    provenance: Provenance,
    *,
    options: Mapping[str, Any],
    command: str,
    hours: float,
    periods_s: Sequence[float],
    empirical_periods_s: Sequence[float],
    max_group: int,
    dt_s: float,
    workers: int,
    when_utc: str | None = None,
    analyses: Mapping[str, tuple[Mapping[str, Any], Sequence[Any]]] | None = None,
    airframe_hours: float = 0.0,
) -> CertificateInput:
    """The whole certificate of ``network`` from ``link check``'s reports and junctions.

    ``analyses``: ``skylane.analysis.certify.analyse_network``'s result (``--airframe``),
    appended as airframe rows and junction rows (:mod:`skylane.certificate.airframes`),
    with their empirical curves flown for ``airframe_hours`` per cell (0: none).
    """
    sections = [
        section(
            rep,
            periods_s=periods_s,
            max_group=max_group,
            entry_speed_error_mps=float(options["entry_speed_error_mps"]),
            hours=hours,
            empirical_periods_s=empirical_periods_s,
            dt_s=dt_s,
            seed=int(options["seed"]),
            workers=workers,
        )
        for rep in reports.values()
    ]
    rows = junction_rows(junctions)
    if analyses:
        append_analyses(sections, rows, analyses, periods_s, max_group)
        if airframe_hours > 0.0:
            add_empirical(
                sections, analyses, empirical_periods_s, max_group=max_group,
                entry_speed_error_mps=float(options["entry_speed_error_mps"]),
                hours=airframe_hours, seed=int(options["seed"]),
            )  # fmt: skip
    return CertificateInput(
        network=network.name,
        provenance=provenance,
        links=sections,
        junctions=rows,
        options=dict(options),
        generated_utc=when_utc or generated_utc(),
        command=command,
    )
