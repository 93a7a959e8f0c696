"""Writing flight logs: JSON Lines rotated by size, and the executor's tlog of its autopilot link.

:class:`FlightLogWriter` writes each record as one line. Lines are buffered in memory and
reach the operating system (a ``flush``) when the oldest unflushed one is ``flush_after_s``
old (0.5 s of wall time, checked at every write and by the runner's timer every 0.25 s) and
at once for an urgent record (a phase change, a failsafe, a protocol, a refusal), so a
process that dies (SIGKILL, a crash) loses at most the last second. A power cut can also
lose what the operating system had not yet written to the card: the file is ``fsync``-ed at
each rotation and on close only, since an ``fsync`` can block the event loop for tens of ms
on an SD card.

Rotation: when a file reaches ``max_bytes`` the next part opens beside it
(``NAME.jsonl``, ``NAME.1.jsonl``, ``NAME.2.jsonl``, ...), each beginning with its own
``header`` record (the schema, the flight id, the part number, and the context: autopilot,
protocols flown); only the newest ``keep`` parts are kept.

:class:`TlogWriter` writes every MAVLink frame sent to and received from the autopilot as a
tlog record (:mod:`protocols.wire.tlog`, the format MAVProxy writes), stamped with the
executor's clock, with the same flush rule.

A write that fails (disk full, card removed) turns the log off with one error line; the
executor flies on. A path that cannot be opened at start is a :class:`FlightLogUnavailable`
(one line, exit 2).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any, Self

from onboard.clock import monotonic_s, unix_s
from onboard.flightlog.schema import SCHEMA
from protocols.errors import UserError
from protocols.wire.tlog import tlog_record

log = logging.getLogger("skylane.onboard.flightlog")

DEFAULT_MAX_BYTES = 16 * 1024 * 1024
DEFAULT_KEEP = 8
FLUSH_AFTER_S = 0.5
#: the runner calls :meth:`flush_due` this often (wall s)
FLUSH_CHECK_S = 0.25


class FlightLogUnavailable(UserError, OSError):
    """A flight log or tlog path that cannot be opened (one line, exit 2)."""


def utc_stamp(unix_s: float) -> str:
    """``20261221T160500Z``: a file-name-safe UTC time."""
    return time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(unix_s))


def resolve_path(spec: str, vehicle: str, suffix: str, now_unix_s: float) -> Path:
    """Where a log goes: ``spec`` itself, or ``spec/<vehicle>-<utc><suffix>`` when ``spec`` is
    a directory (an existing one, or a path ending in ``/``). An existing file is never
    overwritten: ``-1``, ``-2``, ... is added to the name (a restarted service keeps both)."""
    path = Path(spec)
    if spec.endswith(("/", os.sep)) or path.is_dir():
        path = path / f"{vehicle}-{utc_stamp(now_unix_s)}{suffix}"
    candidate, n = path, 0
    while candidate.exists() or _part_path(candidate, 1).exists():
        n += 1
        candidate = path.with_name(f"{path.stem}-{n}{path.suffix}")
    return candidate


def check_writable(path: Path, what: str) -> None:
    """Make ``path``'s directory and check that a file can be created in it (before the run
    waits for anything), or raise :class:`FlightLogUnavailable`."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise FlightLogUnavailable(
            f"cannot create the {what} directory {path.parent}: a file is in the way"
        ) from None
    except OSError as exc:
        raise FlightLogUnavailable(
            f"cannot create the {what} directory {path.parent}: {exc.strerror or exc}"
        ) from None
    if path.is_dir() or not os.access(path.parent, os.W_OK | os.X_OK):
        why = "is a directory" if path.is_dir() else f"{path.parent} is not writable"
        raise FlightLogUnavailable(f"cannot write the {what} {path}: {why}")


def check_rotation(max_bytes: int, keep: int) -> None:
    """Refuse rotation options no log can keep to (:class:`FlightLogUnavailable`)."""
    if max_bytes < 4096 or keep < 1:
        raise FlightLogUnavailable(
            f"flight log rotation: max size {max_bytes} bytes (>= 4096) and {keep} files "
            "kept (>= 1)"
        )


def _part_path(base: Path, part: int) -> Path:
    return base if part == 0 else base.with_name(f"{base.stem}.{part}{base.suffix}")


def part_paths(base: Path) -> list[Path]:
    """The parts of a rotated log that exist, oldest first (``base`` is part 0)."""
    found = [(0, base)] if base.exists() else []
    prefix = base.stem + "."
    for p in base.parent.glob(f"{base.stem}.*{base.suffix}"):
        middle = p.name[len(prefix) : len(p.name) - len(base.suffix)]
        if p.name.startswith(prefix) and middle.isdigit():
            found.append((int(middle), p))
    return [p for _, p in sorted(found)]


def _open(path: Path, mode: str, what: str) -> IO[Any]:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if "b" in mode:
            return open(path, mode, buffering=1 << 16)
        return open(path, mode, buffering=1 << 16, encoding="ascii", newline="\n")
    except OSError as exc:
        raise FlightLogUnavailable(f"cannot open {what} {path}: {exc.strerror or exc}") from None


class _FlushedFile:
    """A buffered file flushed once its oldest unflushed write is ``flush_after_s`` old."""

    what = "log"

    def __init__(self, path: Path, mode: str, wall: Callable[[], float], flush_after_s: float):
        self.path = path
        self.wall = wall
        self.flush_after_s = flush_after_s
        self._f: IO[Any] | None = _open(path, mode, self.what)
        self._pending_since: float | None = None
        self.failed = ""

    @property
    def open(self) -> bool:
        return self._f is not None

    def _wrote(self, urgent: bool) -> None:
        now = self.wall()
        if self._pending_since is None:
            self._pending_since = now
        if urgent or now - self._pending_since >= self.flush_after_s:
            self.flush()

    def flush(self) -> None:
        """Hand what is buffered to the operating system."""
        if self._f is None:
            return
        try:
            self._f.flush()
        except OSError as exc:
            self._fail(exc)
        self._pending_since = None

    def flush_due(self) -> None:
        """Flush if the oldest unflushed write is ``flush_after_s`` old (the runner's timer)."""
        since = self._pending_since
        if since is not None and self.wall() - since >= self.flush_after_s:
            self.flush()

    def _fail(self, exc: OSError) -> None:
        self.failed = f"{exc.strerror or exc}"
        log.error("%s %s: write failed (%s): %s off, the executor flies on", self.what,
                  self.path, self.failed, self.what)  # fmt: skip
        f, self._f = self._f, None
        if f is not None:
            with contextlib.suppress(OSError):
                f.close()

    def close(self) -> None:
        """Flush, ``fsync`` and close (idempotent)."""
        f = self._f
        if f is None:
            return
        try:
            f.flush()
            os.fsync(f.fileno())
            f.close()
        except OSError as exc:
            self._fail(exc)
        self._f = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FlightLogWriter(_FlushedFile):
    """A ``skylane.flightlog/1`` JSON Lines file, rotated (see the module docstring).

    Parameters
    ----------
    path : Path
        Part 0; later parts go beside it. An existing file there is overwritten, and its
        rotated parts are deleted (``skylane onboard`` never names an existing file).
    header : dict
        The header's fields (flight, vehicle, network, ...); ``schema``, ``part`` and ``t``
        are added, and :attr:`context` (filled by the recorder) is merged in at each part.
    clock : callable
        The executor's clock (the header's ``t``).
    """

    what = "flight log"

    def __init__(
        self,
        path: Path,
        header: dict[str, Any],
        *,
        clock: Callable[[], float] = unix_s,
        max_bytes: int = DEFAULT_MAX_BYTES,
        keep: int = DEFAULT_KEEP,
        wall: Callable[[], float] = monotonic_s,
        flush_after_s: float = FLUSH_AFTER_S,
    ) -> None:
        check_rotation(max_bytes, keep)
        for stale in part_paths(path)[1:]:  # the parts of a log this one overwrites
            with contextlib.suppress(OSError):
                stale.unlink()
        super().__init__(path, "w", wall, flush_after_s)
        self.base = path
        self.header = header
        self.context: dict[str, Any] = {}
        self.clock = clock
        self.max_bytes = max_bytes
        self.keep = keep
        self.part = 0
        self.size = 0
        self.records = 0
        self._write_header()

    def _write_header(self) -> None:
        header = {"kind": "header", "t": self.clock(), "schema": SCHEMA, "part": self.part,
                  **self.header, **self.context}  # fmt: skip
        self.write(header, urgent=True)

    def write(self, record: dict[str, Any] | str, urgent: bool = False) -> None:
        """Append one record, or one already encoded as a JSON object without its newline
        (never raises: a failed write turns the log off)."""
        f = self._f
        if f is None:
            return
        if isinstance(record, str):
            line = record
        else:
            try:
                line = json.dumps(record, separators=(",", ":"), allow_nan=False)
            except ValueError:  # a NaN or infinity somewhere: null, not invalid JSON
                line = json.dumps(_finite(record), separators=(",", ":"))
        try:
            f.write(line + "\n")
        except OSError as exc:
            self._fail(exc)
            return
        self.size += len(line) + 1  # ASCII (json.dumps escapes the rest)
        self.records += 1
        if self.size >= self.max_bytes:
            self._rotate()
        else:
            self._wrote(urgent)

    def _rotate(self) -> None:
        self.close()
        if self.failed:
            return
        self.part += 1
        path = _part_path(self.base, self.part)
        try:
            self._f = _open(path, "w", self.what)
        except FlightLogUnavailable as exc:
            self._fail(OSError(str(exc)))
            return
        self.path = path
        self.size = 0
        self._pending_since = None
        old = _part_path(self.base, self.part - self.keep)
        if self.part - self.keep >= 0:
            with contextlib.suppress(OSError):
                old.unlink()
        self._write_header()


def _finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


class TlogWriter(_FlushedFile):
    """The autopilot link's frames, both directions, as tlog records (``tap`` each frame)."""

    what = "tlog"

    def __init__(
        self,
        path: Path,
        *,
        clock: Callable[[], float] = unix_s,
        wall: Callable[[], float] = monotonic_s,
        flush_after_s: float = FLUSH_AFTER_S,
    ) -> None:
        super().__init__(path, "wb", wall, flush_after_s)
        self.clock = clock
        self.frames = 0

    def tap(self, frame: bytes) -> None:
        """Record one frame as sent or received now (never raises)."""
        f = self._f
        if f is None:
            return
        try:
            f.write(tlog_record(self.clock(), frame))
        except OSError as exc:
            self._fail(exc)
            return
        self.frames += 1
        self._wrote(False)
