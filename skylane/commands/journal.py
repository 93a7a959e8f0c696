"""``skylane journal FILE``: list, filter and export what a ground's journal holds; and
where ``skylane ground`` keeps its journal (:func:`default_journal_path`, :func:`open_journal`)."""

from __future__ import annotations

import contextlib
import math
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import click

from skylane.commands.options import CommandError


def parse_time(text: str, option: str) -> float:
    """Unix seconds, or an ISO 8601 date-time (UTC unless it says otherwise)."""
    try:
        value = float(text)
    except ValueError:
        try:
            when = datetime.fromisoformat(text.replace("Z", "+00:00"))
        except ValueError:
            raise CommandError(
                f"{option} {text!r}: give Unix seconds or an ISO 8601 time such as "
                "2026-12-21T16:04:41Z"
            ) from None
        if when.tzinfo is None:
            when = when.replace(tzinfo=UTC)
        return when.timestamp()
    if not math.isfinite(value):
        raise CommandError(f"{option} {text!r}: not a finite time")
    return value


def default_journal_path(network_path: Path, net: str) -> Path:
    """``$SKYLANE_STATE_DIR`` (else ``$XDG_STATE_HOME/skylane``, else ``~/.local/state/skylane``)
    ``/<net>-<8 hex of the network file's absolute path>.journal``: one journal per network
    file, so two networks (or two copies) never share one."""
    import hashlib
    import os

    base = os.environ.get("SKYLANE_STATE_DIR") or os.path.join(
        os.environ.get("XDG_STATE_HOME") or os.path.expanduser("~/.local/state"), "skylane"
    )
    digest = hashlib.sha256(str(network_path.resolve()).encode()).hexdigest()[:8]
    return Path(base) / f"{net}-{digest}.journal"


def open_journal(path: Path | None, off: bool, network_path: Path, net: str) -> Any:
    """The journal file, locked (a second ground on it: one line, exit 2), or none."""
    if off:
        if path is not None:
            raise CommandError("ground: --journal and --no-journal together")
        return contextlib.nullcontext()
    from ground.journal.sqlite_io import JournalFile

    path = path or default_journal_path(network_path, net)
    return JournalFile(path, net)


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path), metavar="FILE")
@click.option("--vehicle", default=None, help="Only events about this vehicle (its own, or "
              "an admission of a group it is in).")  # fmt: skip
@click.option("--link", default=None, help="Only events about this link.")
@click.option("--kind", "kinds", multiple=True, metavar="KIND",
              help="Only events of this kind (repeatable): ground_start, ground_stop, "
              "protocol, route, admission_request, admission_decision, alert, alert_cleared, "
              "operator.")  # fmt: skip
@click.option("--since", default=None, metavar="TIME",
              help="From this time on (Unix s or ISO 8601, UTC by default).")  # fmt: skip
@click.option("--until", default=None, metavar="TIME", help="Up to this time.")
@click.option("--format", "fmt", type=click.Choice(["text", "jsonl", "csv"]), default="text",
              show_default=True, help="text: one line each; jsonl: JSON Lines with every "
              "field (the protocol bytes too); csv: the flat columns, doc as JSON.")  # fmt: skip
@click.option("--out", "out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write to this file instead of stdout.")  # fmt: skip
def journal(
    file: Path,
    vehicle: str | None,
    link: str | None,
    kinds: tuple[str, ...],
    since: str | None,
    until: str | None,
    fmt: str,
    out: Path | None,
) -> None:
    """List the events of the ground journal FILE (``skylane ground --journal FILE``), or
    export them as JSON Lines or CSV. Safe while a ground is writing it (read-only).

    Examples: ``skylane journal ground.journal --vehicle uav001``,
    ``skylane journal ground.journal --kind admission_decision --format csv --out grants.csv``.
    """
    from ground.journal import export
    from ground.journal.events import KINDS, EventFilter
    from ground.journal.sqlite_io import read_events

    unknown = [k for k in kinds if k not in KINDS]
    if unknown:
        raise CommandError(f"--kind {unknown[0]!r}: not a journal kind (one of {', '.join(KINDS)})")
    where = EventFilter(
        vehicle=vehicle,
        link=link,
        kinds=tuple(kinds),
        since_unix_s=None if since is None else parse_time(since, "--since"),
        until_unix_s=None if until is None else parse_time(until, "--until"),
    )
    events = read_events(file, where)
    if fmt == "csv":
        text = export.csv_text(events)
    else:
        rows = export.json_lines(events) if fmt == "jsonl" else export.lines(events)
        text = "".join(line + "\n" for line in rows)
    if out is None:
        click.echo(text, nl=False)
        if fmt == "text":
            click.echo(f"{len(events)} event(s)", err=True)
    else:
        out.write_text(text)
        click.echo(f"{len(events)} event(s) written to {out}", err=True)
