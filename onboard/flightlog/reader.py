"""Reading flight logs back: files -> checked records, or one line saying what is wrong.

:func:`read_flight_log` reads one flight: the files given, each extended by the parts it
was rotated into (``NAME.1.jsonl``, ...), in part order. It refuses, with a
:class:`FlightLogError` (one line, exit 2): a file that is not a flight log (its first line
is not a ``skylane.flightlog`` header), another schema version, a record that is not a JSON
object with ``kind`` and ``t`` or lacks a field its kind must have, files of two flights.
A last line cut short (the executor died mid-write; the writer flushes whole lines but a
full buffer can be written in the middle of one) is dropped with a note instead.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from onboard.flightlog.schema import REQUIRED, SCHEMA, SCHEMA_PREFIX
from onboard.flightlog.writer_io import part_paths
from protocols.errors import UserError

#: a header line longer than this is not one (its file is not read further)
MAX_HEADER_BYTES = 1 << 20


class FlightLogError(UserError, ValueError):
    """Not a readable ``skylane.flightlog/1`` file (one line, exit 2)."""


@dataclass
class FlightLog:
    """One flight's records, in file order."""

    files: list[Path]
    header: dict[str, Any]
    records: list[dict[str, Any]]
    notes: list[str] = field(default_factory=list)


def _files(paths: Sequence[str | Path]) -> list[Path]:
    files: list[Path] = []
    for spec in paths:
        path = Path(spec)
        if path.is_dir():
            raise FlightLogError(f"{path}: is a directory; give a flight log file (*.jsonl)")
        parts = part_paths(path)  # part 0 may have been rotated away: the later ones then
        if not parts:
            raise FlightLogError(f"{path}: no such file")
        files += [p for p in parts if p not in files]
    return files


def _not_a_log(path: Path, why: str) -> FlightLogError:
    return FlightLogError(f"{path}: not a skylane flight log ({why})")


def _header(path: Path, line: str) -> dict[str, Any]:
    try:
        first = json.loads(line)
    except ValueError:
        raise _not_a_log(path, "its first line is not JSON") from None
    if not isinstance(first, dict) or not isinstance(first.get("schema"), str):
        raise _not_a_log(path, "its first record has no schema")
    schema = first["schema"]
    if not schema.startswith(SCHEMA_PREFIX):
        raise _not_a_log(path, f"schema {schema!r}")
    if schema != SCHEMA:
        raise FlightLogError(f"{path}: flight log schema {schema}; this skylane reads {SCHEMA}")
    _check(path, 1, first)
    if first["kind"] != "header":
        raise _not_a_log(path, f"its first record is a {first['kind']!r}, not a header")
    return first


def _check(path: Path, number: int, record: Any) -> None:
    where = f"{path}:{number}"
    if not isinstance(record, dict):
        raise FlightLogError(f"{where}: a record must be a JSON object")
    kind, t = record.get("kind"), record.get("t")
    if not isinstance(kind, str):
        raise FlightLogError(f"{where}: record without a kind")
    if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t):
        raise FlightLogError(f"{where}: {kind!r} record without a time t")
    missing = [f for f in REQUIRED.get(kind, ()) if f not in record]
    if missing:
        raise FlightLogError(f"{where}: {kind!r} record without {', '.join(missing)}")


def read_file(path: Path) -> tuple[dict[str, Any], list[dict[str, Any]], list[str]]:
    """(header, records including the header, notes) of one file. The first line is checked
    before the rest is read, so a large file that is not a flight log is not read whole."""
    try:
        with path.open("rb") as f:
            first = f.readline(MAX_HEADER_BYTES)
            if first.strip():
                _header(path, first.decode("utf-8"))  # or raise, the rest unread
            data = first + f.read()
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise _not_a_log(path, "it is not UTF-8 text") from None
    except OSError as exc:
        raise FlightLogError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except FlightLogError:
        if first.endswith(b"\n") or not first.startswith(b'{"kind":"header"'):
            raise
        raise FlightLogError(f"{path}: only a truncated header: no record to read") from None
    lines = text.split("\n")
    complete = text.endswith("\n")
    if complete:
        lines.pop()  # the empty string after the last newline
    if not lines or not lines[0].strip():
        raise _not_a_log(path, "it is empty")
    notes: list[str] = []
    header = _header(path, lines[0])
    records = [header]
    for number, line in enumerate(lines[1:], start=2):
        last = number == len(lines)
        try:
            record = json.loads(line)
        except ValueError:
            if last and not complete:
                notes.append(f"{path}: last line {number} truncated (the executor stopped "
                              f"mid-write); read up to line {number - 1}")  # fmt: skip
                break
            raise FlightLogError(f"{path}:{number}: not a JSON record") from None
        _check(path, number, record)
        records.append(record)
    return header, records, notes


def read_flight_log(paths: Sequence[str | Path]) -> FlightLog:
    """Read one flight from ``paths`` (each extended by its rotated parts), checked.

    Raises
    ------
    FlightLogError
        See the module docstring.
    """
    files = _files(paths)
    if not files:
        raise FlightLogError("no flight log file given")
    loaded = [(p, *read_file(p)) for p in files]
    loaded.sort(key=lambda item: item[1].get("part", 0))
    first_header = loaded[0][1]
    flight = first_header.get("flight")
    started = first_header.get("started_unix_s")
    records: list[dict[str, Any]] = []
    notes: list[str] = []
    for path, header, recs, file_notes in loaded:
        if (header.get("flight"), header.get("started_unix_s")) != (flight, started):
            raise FlightLogError(
                f"{path}: a part of another flight ({header.get('flight')!r} started at "
                f"{header.get('started_unix_s')}) than {loaded[0][0]}"
            )
        records += recs
        notes += file_notes
    if first_header.get("part", 0) != 0:
        notes.append(f"starts at part {first_header['part']}: the earlier parts were rotated away")
    return FlightLog([p for p, *_ in loaded], first_header, records, notes)
