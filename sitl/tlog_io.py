"""Telemetry logs: one file per vehicle of (big-endian uint64 µs since the epoch, frame) records.

This is the format MAVProxy writes and pymavlink's ``mavlogdump.py`` reads. Writes are
buffered; :meth:`Tlog.close` flushes (the server closes every tlog on shutdown).
"""

from __future__ import annotations

from pathlib import Path
from typing import BinaryIO


class Tlog:
    """An append-only tlog file."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._f: BinaryIO | None = open(path, "wb", buffering=1 << 16)  # noqa: SIM115

    def write(self, records: bytes) -> None:
        if self._f is not None:
            self._f.write(records)

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


def open_tlog(path: Path) -> Tlog:
    return Tlog(path)
