"""The journal on disk: one SQLite file (stdlib ``sqlite3``, WAL mode), and its lock.

Schema (version :data:`ground.journal.events.SCHEMA_VERSION`, kept in ``meta``)::

    CREATE TABLE meta   (key TEXT PRIMARY KEY, value TEXT NOT NULL);
        -- schema: "skylane.journal/1", version: "1", network: "<net>", created_unix_s
    CREATE TABLE events (seq      INTEGER PRIMARY KEY AUTOINCREMENT,
                         t_unix_s REAL NOT NULL,     -- ground clock
                         kind     TEXT NOT NULL,     -- ground.journal.events.KINDS
                         vehicle  TEXT NOT NULL DEFAULT '',
                         link     TEXT NOT NULL DEFAULT '',
                         doc      TEXT NOT NULL,     -- JSON object, sorted keys
                         payload  BLOB);             -- a protocol's published bytes
    indexes on kind, vehicle, link, t_unix_s

Each :meth:`JournalFile.append` is one transaction committed with ``synchronous=FULL``
before it returns, so an event the ground acted on survives ``kill -9`` and a power cut
(WAL: the commit is an append to ``FILE-wal`` and an fsync). Readers (``skylane journal``)
open the file read-only and see every committed event, even while a ground runs.

One writer: the ground holds an exclusive ``flock`` on ``FILE.lock`` for as long as it runs
(released by the kernel when the process dies, however it dies); a second ground on the
same journal gets :class:`JournalLocked` (one line, exit 2).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import sqlite3
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from protocols.errors import UserError

from .events import JOURNAL_SCHEMA, SCHEMA_VERSION, Event, EventFilter

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS events (
    seq      INTEGER PRIMARY KEY AUTOINCREMENT,
    t_unix_s REAL NOT NULL,
    kind     TEXT NOT NULL,
    vehicle  TEXT NOT NULL DEFAULT '',
    link     TEXT NOT NULL DEFAULT '',
    doc      TEXT NOT NULL,
    payload  BLOB
);
CREATE INDEX IF NOT EXISTS events_kind ON events(kind);
CREATE INDEX IF NOT EXISTS events_vehicle ON events(vehicle);
CREATE INDEX IF NOT EXISTS events_link ON events(link);
CREATE INDEX IF NOT EXISTS events_t ON events(t_unix_s);
"""
_COLUMNS = "seq, t_unix_s, kind, vehicle, link, doc, payload"


class JournalError(UserError):
    """The journal cannot be opened, read or written (one line naming the file)."""


class JournalLocked(JournalError):
    """Another ground is running on this journal."""


def _row_event(row: tuple[Any, ...]) -> Event:
    seq, t, kind, vehicle, link, doc, payload = row
    return Event(int(seq), float(t), str(kind), str(vehicle), str(link), json.loads(doc),
                 None if payload is None else bytes(payload))  # fmt: skip


def _check_schema(conn: sqlite3.Connection, path: Path) -> dict[str, str]:
    try:
        meta = dict(conn.execute("SELECT key, value FROM meta").fetchall())
    except sqlite3.DatabaseError as exc:
        raise JournalError(f"{path}: not a skylane journal ({exc})") from None
    if meta.get("schema", "").split("/")[0] != "skylane.journal":
        raise JournalError(f"{path}: not a skylane journal (no schema in its meta table)")
    version = int(meta.get("version", "0"))
    if version > SCHEMA_VERSION:
        raise JournalError(
            f"{path}: journal schema version {version} is newer than this skylane's "
            f"({SCHEMA_VERSION}); upgrade skylane to read it"
        )
    return meta


class JournalFile:
    """The ground's journal, opened for writing (a context manager; holds the lock).

    Parameters
    ----------
    path : Path
        The SQLite file (created with its folder if missing).
    network : str
        The network the ground serves; a journal of another network is refused.

    Raises
    ------
    JournalLocked
        Another process holds the journal.
    JournalError
        The file is not a journal, has a newer schema, or belongs to another network.
    """

    def __init__(self, path: Path, network: str) -> None:
        self.path = Path(path)
        self._mutex = threading.Lock()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._lock_fd = os.open(f"{self.path}.lock", os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise JournalError(f"{self.path}: cannot open the journal: {exc.strerror}") from None
        try:
            fcntl.flock(self._lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.pread(self._lock_fd, 64, 0).decode(errors="replace").strip()
            os.close(self._lock_fd)
            who = f" (pid {holder})" if holder else ""
            raise JournalLocked(
                f"{self.path}: another ground is running on this journal{who}; "
                "stop it first or give another --journal FILE"
            ) from None
        os.ftruncate(self._lock_fd, 0)
        os.pwrite(self._lock_fd, str(os.getpid()).encode(), 0)
        try:
            self._conn = self._open(network)
        except BaseException:
            self._release()
            raise

    def _open(self, network: str) -> sqlite3.Connection:
        try:
            conn = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=FULL")
            fresh = not conn.execute(
                "SELECT name FROM sqlite_master WHERE type='table' AND name='meta'"
            ).fetchone()
            if fresh:
                conn.executescript(_SCHEMA)
                conn.executemany(
                    "INSERT INTO meta(key, value) VALUES (?, ?)",
                    [("schema", JOURNAL_SCHEMA), ("version", str(SCHEMA_VERSION)),
                     ("network", network), ("created_unix_s", repr(time.time()))],
                )  # fmt: skip
            meta = _check_schema(conn, self.path)
        except sqlite3.DatabaseError as exc:
            raise JournalError(f"{self.path}: not a usable SQLite journal: {exc}") from None
        if meta.get("network", network) != network:
            conn.close()
            raise JournalError(
                f"{self.path}: journal of network {meta['network']!r}, this ground serves "
                f"{network!r}; give another --journal FILE"
            )
        return conn

    def __enter__(self) -> JournalFile:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def append(self, event: Event) -> Event:
        """Write ``event`` and commit (durable when this returns); the event with its seq.

        Raises
        ------
        JournalError
            The write failed (disk full, file removed...): the caller must not act on it.
        """
        with self._mutex:
            try:
                cur = self._conn.execute(
                    "INSERT INTO events(t_unix_s, kind, vehicle, link, doc, payload) "
                    "VALUES (?, ?, ?, ?, ?, ?)",
                    (event.t_unix_s, event.kind, event.vehicle, event.link, event.doc_json(),
                     event.payload),
                )  # fmt: skip
            except sqlite3.Error as exc:
                raise JournalError(f"{self.path}: cannot write the journal: {exc}") from None
            return replace(event, seq=int(cur.lastrowid or 0))

    def events(self) -> list[Event]:
        with self._mutex:
            rows = self._conn.execute(f"SELECT {_COLUMNS} FROM events ORDER BY seq").fetchall()
        return [_row_event(r) for r in rows]

    def close(self) -> None:
        with self._mutex:
            with contextlib.suppress(sqlite3.Error):
                self._conn.close()
            self._release()

    def _release(self) -> None:
        if self._lock_fd >= 0:
            with contextlib.suppress(OSError):
                fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
                os.close(self._lock_fd)
            self._lock_fd = -1


def read_events(path: Path, where: EventFilter | None = None) -> list[Event]:
    """Every event of the journal at ``path`` that matches ``where``, read-only (a ground
    may be writing it meanwhile).

    Raises
    ------
    JournalError
        No such file, or not a journal.
    """
    path = Path(path)
    if not path.is_file():
        raise JournalError(f"{path}: no such journal")
    try:
        conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    except sqlite3.Error as exc:
        raise JournalError(f"{path}: cannot open: {exc}") from None
    try:
        _check_schema(conn, path)
        sql, args = f"SELECT {_COLUMNS} FROM events", []
        clauses = []
        f = where or EventFilter()
        if f.link is not None:
            clauses.append("link = ?")
            args.append(f.link)
        if f.kinds:
            clauses.append(f"kind IN ({','.join('?' * len(f.kinds))})")
            args += list(f.kinds)
        if f.since_unix_s is not None:
            clauses.append("t_unix_s >= ?")
            args.append(f.since_unix_s)
        if f.until_unix_s is not None:
            clauses.append("t_unix_s <= ?")
            args.append(f.until_unix_s)
        if clauses:
            sql += " WHERE " + " AND ".join(clauses)
        rows = conn.execute(sql + " ORDER BY seq", args).fetchall()
    except sqlite3.DatabaseError as exc:
        raise JournalError(f"{path}: not a skylane journal ({exc})") from None
    finally:
        conn.close()
    return [e for e in map(_row_event, rows) if f.matches(e)]
