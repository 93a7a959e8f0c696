"""The certificate's flags: ``link check --report DIR`` (and companions, and what they run),
``ground --certificate FILE``.

Light at import (click only): the analysis, matplotlib and the renderers load when a report
is asked for.
"""

from __future__ import annotations

import shlex
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import click

from protocols.errors import UserError

F = TypeVar("F", bound=Callable[..., Any])

DEFAULT_REPORT_HOURS = 0.1
DEFAULT_REPORT_PERIODS = "2:40:2"
CERTIFIED_PERIODS = "1:120:0.5"
MAX_GROUP = 16
DT_S = 0.5
WORKERS = 2


class ReportOptionError(UserError, ValueError):
    """A report flag that cannot be used (one line naming it)."""


def certificate_options(f: F) -> F:
    """Add ``--report``, ``--report-hours``, ``--report-periods-s`` and ``--trust``."""
    options = [
        click.option(
            "--report", "report_dir", type=click.Path(path_type=Path, file_okay=False),
            default=None, metavar="DIR",
            help="Write the link certificate into DIR: FILE's stem .html (self-contained: "
            "figures inline) and .md with its figures in <stem>-figures/ (docs/certificate.md).",
        ),
        click.option(
            "--report-hours", type=click.FloatRange(min=0.0), default=DEFAULT_REPORT_HOURS,
            show_default=True,
            help="With --report: simulated hours per (M, T) cell of the empirical capacity "
            "curve (as `skylane capacity --hours`); 0 leaves it out.",
        ),
        click.option(
            "--report-airframe-hours", type=click.FloatRange(min=0.0), default=0.0,
            show_default=True,
            help="With --report and --airframe: simulated hours per cell of each airframe's "
            "empirical curve (as `skylane capacity --airframe`; minutes per airframe at "
            "0.1 h); 0 leaves them out.",
        ),
        click.option(
            "--report-periods-s", default=DEFAULT_REPORT_PERIODS, show_default=True,
            help="With --report: entry periods of the empirical curve, START:STOP[:STEP] or "
            "a,b,c (s, multiples of 0.5 s).",
        ),
        click.option(
            "--trust", "trust_dir", type=click.Path(path_type=Path, file_okay=False),
            default=None, metavar="DIR",
            help="With --report and a signed FILE: verify its signature with this trust "
            "store (<key_id>.pub files) and say so in the certificate.",
        ),
    ]  # fmt: skip
    for option in reversed(options):
        f = option(f)
    return f


def certificate_option(f: F) -> F:
    """``skylane ground --certificate FILE`` (repeatable): the parameter ``certificate_paths``."""
    return click.option(
        "--certificate", "certificate_paths", type=click.Path(path_type=Path, dir_okay=False),
        multiple=True, metavar="FILE",
        help="A link certificate (`skylane link check --report`: its .html or .md; "
        "repeatable): its sha256 is published on skylane/<net>/link/<link>/certificate "
        "beside each protocol it covers (docs/certificate.md); a protocol that no given "
        "certificate covers gets a null reference.",
    )(f)  # fmt: skip


def _command(file: Path) -> str:
    """The command line that made this report: the command's arguments and every option not
    at its default (directories as DIR); ``skylane link check FILE`` outside click."""
    ctx = click.get_current_context(silent=True)
    if ctx is None:
        return shlex.join(["skylane", "link", "check", str(file)])
    args = ["skylane", *ctx.command_path.split()[1:]]
    for param in ctx.command.params:
        value = ctx.params.get(param.name or "")
        if isinstance(param, click.Argument):
            args.append(str(value))
            continue
        if value is None or value is False or value == () or value == param.default:
            continue
        flag = param.opts[0]
        if param.name in ("report_dir", "trust_dir"):
            args += [flag, "DIR"]
        elif isinstance(param, click.Option) and param.is_flag:
            args.append(flag)
        else:
            for v in value if isinstance(value, tuple) else (value,):
                args += [flag, f"{v:g}" if isinstance(v, float) else str(v)]
    return shlex.join(args)


def write_report(
    file: Path,
    network: Any,
    reports: Mapping[str, Any],
    junctions: Sequence[Mapping[str, Any]],
    *,
    trials: int,
    seed: int,
    entry_speed_error_mps: float,
    report_dir: Path | None,
    report_hours: float,
    report_airframe_hours: float,
    report_periods_s: str,
    trust_dir: Path | None,
    analyses: Mapping[str, Any] | None = None,
) -> None:
    """Build and write the certificate of ``link check``'s results (nothing without a DIR)."""
    if report_dir is None:
        if trust_dir is not None:
            raise ReportOptionError(
                "--trust DIR needs --report DIR (it verifies for the certificate)"
            )
        return
    from skylane.capacity.study import parse_periods

    from .build import certificate_input
    from .provenance import describe
    from .write import write_certificate

    try:
        periods = parse_periods(report_periods_s)
    except ValueError as exc:
        raise ReportOptionError(f"--report-periods-s: {exc}") from None
    bad = [t for t in periods if abs(t / DT_S - round(t / DT_S)) > 1e-6]
    if bad:
        raise ReportOptionError(f"--report-periods-s: {bad[0]:g} is not a multiple of {DT_S} s")
    options = {
        "trials": trials,
        "seed": seed,
        "entry_speed_error_mps": entry_speed_error_mps,
        "report_hours": report_hours,
        "report_airframe_hours": report_airframe_hours,
        "report_periods_s": report_periods_s,
        "max_group": MAX_GROUP,
        "dt_s": DT_S,
    }
    start = time.perf_counter()
    provenance = describe(file, trust_dir)
    if report_hours > 0.0:
        click.echo(
            f"skylane link check: simulating the empirical capacity of {len(reports)} link(s) "
            f"({report_hours:g} h per cell)...",
            err=True,
        )
    cert = certificate_input(
        network,
        reports,
        junctions,
        provenance,
        options=options,
        command=_command(file),
        hours=report_hours,
        periods_s=parse_periods(CERTIFIED_PERIODS),
        empirical_periods_s=periods,
        max_group=MAX_GROUP,
        dt_s=DT_S,
        workers=WORKERS,
        analyses=analyses,
        airframe_hours=report_airframe_hours,
    )
    written = write_certificate(cert, report_dir, file.stem)
    click.echo(
        f"certificate: {written.html} (sha256 {written.html_sha256}), {written.markdown}, "
        f"{len(written.figures)} figures; {time.perf_counter() - start:.1f} s",
        err=True,
    )
