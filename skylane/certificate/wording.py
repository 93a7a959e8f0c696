"""What both certificate pages say in words: the assumptions behind each number, number formats.

The HTML page and the Markdown twin print the same sentences from here, so the two never
disagree on what a number assumes.
"""

from __future__ import annotations

import math

from .model import CertificateInput, LinkSection


def num(x: float | None, digits: int = 4) -> str:
    """A finite number with ``digits`` decimals; ``n/a`` for None, NaN or infinity."""
    if x is None or not math.isfinite(x):
        return "n/a"
    return f"{x:.{digits}f}"


def rate(x: float | None) -> str:
    """sUAS per hour, whole."""
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.0f}"


def summary(cert: CertificateInput) -> list[str]:
    """One line per link: what is certified."""
    out = []
    for s in cert.links:
        lk = s.link
        di = s.airframes[0] if s.airframes else None
        best = "" if di is None else (
            f"; best certified period T = {num(di.best_period_s, 1)} s:"
            f" {rate(di.best_per_hour)} sUAS/h"
        )  # fmt: skip
        out.append(
            f"{lk.link_id} v{lk.version}: c* = {num(s.c_star)} (set by {s.binding}),"
            f" lambda = {num(s.lam.max_s, 3)} s, M_max = {s.m_max} per T = "
            f"{lk.entry_period_s:g} s: {rate(s.certified_per_hour)} sUAS/h certified{best}"
        )
    return out


def assumptions(cert: CertificateInput, s: LinkSection) -> list[tuple[str, str]]:
    """(number, the assumptions under which it holds) for one link."""
    o = cert.options
    e = float(o["entry_speed_error_mps"])
    lam = s.lam
    lk = s.link
    sizes = ", ".join(str(g) for g in lam.group_sizes)
    rows = [
        (
            "c1*, c2*, c3*, c*",
            "Theorem 1: while H <= c*, every pair stays at least d_min apart (C2), every speed "
            "stays in [v_min, v_max] (C1) and every vehicle at least d_b_min inside every wall "
            "(C3); for vehicles that each apply the APF law u exactly (the double integrator "
            "q' = p, p' = u), inside the tube, all flying this same protocol document.",
        ),
        (
            "r*",
            "geometry only: the spacing at which ||q_ij||_s = d_hat (the pair potential's "
            "minimum).",
        ),
        (
            "lambda",
            f"Prop. 1 (H(t) <= lambda H(t0) / (t - t0)) has no closed form: lambda is the max "
            f"over {lam.trials} simulated trials (seed {lam.seed}; groups of {sizes} vehicles "
            f"placed at random in the set A with H(t0) <= c*; RK4 at {lam.dt_s:g} s for "
            f"{lam.horizon_s:g} s). A sample maximum, not a proof: a configuration no trial "
            f"drew could need more. {lam.at_horizon} trial(s) were still rising at the horizon "
            f"(0: the horizon was long enough).",
        ),
        (
            "M_max and the certified rate",
            f"Prop. 3 (M kappa + M (M - 1) gamma <= c* (1 - lambda / T)) with the lambda above; "
            f"entrants inside the set A (no wall energy) with |p - v_hat| <= {e:g} m/s "
            f"(kappa = {s.kappa:g}) and pairwise at least r* apart (gamma = {s.gamma:g}); one "
            f"group every T = {lk.entry_period_s:g} s; nothing else in the link's energy "
            f"budget (no intruder, no vehicle outside the protocol).",
        ),
        (
            "certified curve",
            f"the same bound at each T, M also capped by the {s.entry_slots} entry slots "
            f"(points of A on the entrance face pairwise >= r* apart) and by "
            f"{o['max_group']} per group.",
        ),
    ]
    if float(o.get("report_hours", 0.0)) > 0.0:
        rows.append(
            (
                "empirical curve",
                f"the capacity study's lockstep simulation (skylane capacity): "
                f"{float(o['report_hours']):g} simulated hour(s) per (M, T) cell, RK4 at "
                f"{float(o['dt_s']):g} s (the best cells re-run at half the step), M entrants "
                f"every T on distinct entry slots with speed errors up to {e:g} m/s, seed "
                f"{o['seed']}; safe = no C1-C3 violation in the run. A measured rate, not a "
                f"guarantee; open markers are periods whose search stopped early (a safe rate, "
                f"maybe not the largest).",
            )
        )
    else:
        rows.append(("empirical curve", "not computed (--report-hours 0)."))
    for row in s.airframes:
        if row.assumptions:
            rows.append((row.name, "; ".join(row.assumptions) + "."))
    return rows


def junction_assumptions() -> str:
    """What a junction verdict assumes."""
    return (
        "protocols.control.entry.transition: vehicles handed from the upstream link's "
        "protocol to the downstream one's in their junction (both v_hat compared in the "
        "upstream frame), kappa and gamma of that hand-over, lambda and T of the downstream "
        "link; 'needs a ramp link' when no M >= 1 fits, ramps = the fewest intermediate links "
        "with equally spaced v_hat that make every leg admit M >= 1."
    )


def provenance_lines(cert: CertificateInput) -> list[tuple[str, str]]:
    """(label, value) rows of the document's identity."""
    p = cert.provenance
    sig = p.signature
    if p.key_id is not None:
        sig += f" (key id {p.key_id}"
        sig += f", trust store {p.trust_dir})" if p.trust_dir else "; give --trust DIR to verify)"
    return [
        ("document", f"{p.file_name} ({p.kind})"),
        ("canonical SHA-256 (RFC 8785)", p.document_sha256),
        ("file SHA-256", p.file_sha256),
        ("signature", sig),
        ("generated", f"{cert.generated_utc} by `{cert.command}`"),
    ]


CONSTANT_HEADER = ("quantity", "computed", "the paper prints", "why they differ")
AIRFRAME_HEADER = (
    "closed loop", "lambda (s)", "entries' H peak / c*", "certified at this T (sUAS/h)",
    "best certified (sUAS/h at T)", "empirical best (sUAS/h)",
)  # fmt: skip
JUNCTION_HEADER = (
    "from", "to", "closed loop", "kappa", "gamma", "M_max", "verdict", "ramps",
    "ramp v_hat (m/s)",
)  # fmt: skip


def constant_rows(s: LinkSection) -> list[tuple[str, str, str, str]]:
    """The safety-constant table of a link, then r*, lambda and the entry bound."""
    lk = s.link
    rows = [
        (c.label, num(c.computed), "-" if c.printed is None else num(c.printed), c.explanation)
        for c in s.constants
    ]
    lam = s.lam
    rows += [
        ("r* (m)", num(s.r_star_m, 3), "-", "the equilibrium spacing ||q||_s = d_hat"),
        (
            "lambda (s)", num(lam.max_s, 3), "-",
            f"max of {lam.trials} trials; p90 {num(lam.p90_s, 3)}, median "
            f"{num(lam.median_s, 3)}, min {num(lam.min_s, 3)}",
        ),
        (
            f"M_max at T = {lk.entry_period_s:g} s", str(s.m_max), "2 (Table 1)",
            f"kappa = {s.kappa:g}, gamma = {s.gamma:g}; the paper's own c* and lambda differ",
        ),
        (
            "certified sUAS/hour", rate(s.certified_per_hour), "360 (Table 1)",
            "M_max x 3600 / T",
        ),
    ]  # fmt: skip
    return rows


def airframe_rows(s: LinkSection) -> list[tuple[str, ...]]:
    """One row per analysed closed loop."""
    out = []
    for a in s.airframes:
        overshoot = (
            "not simulated (H non-increasing, Theorem 1)" if a.overshoot is None
            else f"{a.overshoot:.2f}"
        )  # fmt: skip
        out.append(
            (
                a.name,
                num(a.lambda_s, 3),
                overshoot,
                rate(a.certified_per_hour),
                f"{rate(a.best_per_hour)} at {num(a.best_period_s, 1)} s" if a.best_per_hour > 0
                else "none (M_max = 0 at every T tried)",
                "not simulated" if a.empirical_best_per_hour is None
                else rate(a.empirical_best_per_hour),
            )
        )  # fmt: skip
    return out


def link_parameters(s: LinkSection) -> list[tuple[str, str]]:
    """The protocol's parameters as the certificate lists them."""
    lk = s.link
    v = ", ".join(f"{x:g}" for x in lk.v_hat_mps)
    return [
        ("protocol SHA-256", s.protocol_sha256),
        ("v_hat (m/s, link frame)", f"[{v}] (|v_hat| = {lk.speed_hat_mps:g})"),
        ("speed range (m/s)", f"[{lk.v_min_mps:g}, {lk.v_max_mps:g}]"),
        ("d_min, d_hat (m)", f"{lk.d_min_m:g}, {lk.d_hat_m:g}"),
        ("d_b_min, d_hat_b (m)", f"{lk.d_b_min_m:g}, {lk.d_hat_b_m:g}"),
        ("K (1/s), eps", f"{lk.K_per_s:g}, {lk.eps:g}"),
        ("entry", f"{lk.entries_per_period} every {lk.entry_period_s:g} s"),
        ("next links", ", ".join(lk.next_links) or "none"),
    ]


def _tenth(v: float) -> str:
    return f"{0.0 if abs(v) < 0.05 else v:.1f}"  # no "-0.0"


def junction_table(cert: CertificateInput) -> list[tuple[str, ...]]:
    """One row per junction."""
    out = []
    for j in cert.junctions:
        sug = j.suggested_v_hat_mps
        out.append(
            (
                j.upstream, j.downstream, j.loop, num(j.kappa, 3), num(j.gamma, 3), str(j.m_max),
                j.verdict, "-" if j.ramps_needed is None else str(j.ramps_needed),
                "-" if sug is None else "[" + ", ".join(_tenth(v) for v in sug) + "]",
            )
        )  # fmt: skip
    return out
