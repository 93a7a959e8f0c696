"""The journal's events as text: one line each for a person, JSON Lines, CSV.

Pure: events in, strings out (``skylane journal`` writes them). JSON Lines carry every
field (:meth:`Event.to_record`); CSV has the flat columns and ``doc`` as a JSON cell, the
payload left out (its sha256 is in a protocol's doc).
"""

from __future__ import annotations

import csv
import io
import json
import time
from collections.abc import Iterable, Iterator

from .events import Event

CSV_COLUMNS = ("seq", "t_unix_s", "utc", "kind", "vehicle", "link", "doc")


def utc(t_unix_s: float) -> str:
    """``2026-12-21T16:04:41.123Z``."""
    whole = int(t_unix_s)
    ms = round((t_unix_s - whole) * 1000)
    if ms == 1000:
        whole, ms = whole + 1, 0
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(whole)) + f".{ms:03d}Z"


def summary(e: Event) -> str:
    """The few words that say what the event was."""
    d = e.doc
    if e.kind == "protocol":
        return f"v{d.get('version')} ({d.get('why', '')}) sha256 {str(d.get('sha256', ''))[:12]}"
    if e.kind == "route":
        return f"{','.join(d.get('links', []))} (route v{d.get('version')})"
    if e.kind == "admission_request":
        return f"group {','.join(d.get('vehicles', []))}" if "vehicles" in d else "bad request"
    if e.kind == "admission_decision":
        verdict = "granted" if d.get("granted") else "refused"
        slot = d.get("slot_unix_s")
        at = f" slot {utc(slot)}" if verdict == "granted" and slot is not None else ""
        return f"{verdict}{at}: {d.get('reason', '')}"
    if e.kind in ("alert", "alert_cleared"):
        return f"{d.get('kind', '')}: {d.get('reason', '')}".rstrip(": ")
    if e.kind == "operator":
        return f"{d.get('action', '')} {'ok' if d.get('ok') else 'refused'}"
    if e.kind == "ground_start":
        resumed = "resumed" if d.get("resumed") else "new journal"
        return f"{d.get('network', '')} ({resumed}) versions {d.get('versions', {})}"
    if e.kind == "ground_stop":
        return str(d.get("reason", ""))
    return json.dumps(d, sort_keys=True)[:120]


def lines(events: Iterable[Event]) -> Iterator[str]:
    """One readable line per event."""
    for e in events:
        who = " ".join(x for x in (e.vehicle, e.link) if x) or "-"
        yield f"{e.seq:6d} {utc(e.t_unix_s)} {e.kind:18s} {who:16s} {summary(e)}"


def json_lines(events: Iterable[Event]) -> Iterator[str]:
    """One JSON object per line (``seq``, ``t_unix_s``, ``kind``, ``vehicle``, ``link``,
    ``doc``, ``payload``)."""
    for e in events:
        yield json.dumps(e.to_record(), sort_keys=True, separators=(",", ":"))


def csv_text(events: Iterable[Event]) -> str:
    """CSV with a header row (:data:`CSV_COLUMNS`)."""
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for e in events:
        w.writerow([e.seq, repr(e.t_unix_s), utc(e.t_unix_s), e.kind, e.vehicle, e.link,
                    e.doc_json()])  # fmt: skip
    return out.getvalue()
