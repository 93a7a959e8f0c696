"""One simulated clock shared by the demo's processes, driven by the SITL.

The SITL process (the only one that advances physics) writes its simulated time and the
monotonic wall time of that write into a small memory-mapped file after every tick; the
ground and the executors read it. Between writes a reader extrapolates at the speed-up,
but never more than ``max_ahead_s`` of simulated time past the last write: when the SITL
stalls (2 cores, many processes), every clock stalls with it, so a hiccup cannot make an
executor believe its telemetry went stale. ``CLOCK_MONOTONIC`` is system-wide on Linux,
so all processes share the wall time base.

Pacing: every other process writes, from its own loop, the simulated time it has reached
into its beat slot (:meth:`SharedClock.beat`); the SITL does not run more than a small budget
ahead of the slowest beat (:meth:`SharedClock.slowest`). Real time x speed-up when the
machine keeps up; when a process is starved (2 cores shared with everything else) simulated
time waits for it instead of the process missing its deadlines.

Layout (little endian): seq u64 (odd while writing), sim_s f64, mono_s f64, then eight f64
status slots the SITL fills for the progress bar (entered, exited, active, lag, ...), then
sixteen f64 beat slots.
"""

from __future__ import annotations

import mmap
import os
import struct
import time
from pathlib import Path

_HEAD = struct.Struct("<Qdd")
_SLOTS = 8
_STATUS = struct.Struct(f"<{_SLOTS}d")
BEATS = 16
_BEAT = struct.Struct("<d")
_BEATS_AT = _HEAD.size + _STATUS.size
SIZE = _BEATS_AT + BEATS * _BEAT.size


def create(path: Path) -> None:
    """A fresh clock file at simulated t = 0 (before any process maps it)."""
    with Path(path).open("wb") as f:
        f.write(b"\0" * SIZE)


class SharedClock:
    """Reader (and, with ``writer=True``, writer) of the shared simulated clock.

    Parameters
    ----------
    path : Path
        The file; the writer creates it.
    epoch_unix_s : float
        Unix time of simulated t = 0 (what ``now_unix_s`` adds).
    speedup : float
        Simulated seconds per wall second, for extrapolation between writes.
    max_ahead_s : float
        Most simulated time a reader extrapolates past the last write.
    """

    def __init__(
        self,
        path: Path,
        epoch_unix_s: float,
        speedup: float,
        *,
        writer: bool = False,
        max_ahead_s: float = 0.05,
    ) -> None:
        self.path = Path(path)
        self.epoch_unix_s = float(epoch_unix_s)
        self.speedup = float(speedup)
        self.max_ahead_s = float(max_ahead_s)
        self.writer = writer
        if writer and (not self.path.exists() or self.path.stat().st_size != SIZE):
            create(self.path)
        fd = os.open(self.path, os.O_RDWR)
        try:
            access = mmap.ACCESS_WRITE
            self._map = mmap.mmap(fd, SIZE, access=access)
        finally:
            os.close(fd)
        self._seq = 0
        self._last = (0.0, time.monotonic())

    # -- writer ---------------------------------------------------------------------------
    def publish(self, sim_s: float, status: tuple[float, ...] = ()) -> None:
        """Write the SITL's simulated time now (and up to eight status numbers)."""
        # slice assignment is one copy; struct.pack_into zero-fills first, which a reader
        # could see as a valid-looking all-zero header
        self._seq += 1
        h = _HEAD.size
        self._map[0:h] = _HEAD.pack(2 * self._seq - 1, sim_s, time.monotonic())
        if status:
            values = (list(status) + [0.0] * _SLOTS)[:_SLOTS]
            self._map[h : h + _STATUS.size] = _STATUS.pack(*values)
        self._map[0:h] = _HEAD.pack(2 * self._seq, sim_s, time.monotonic())

    # -- readers --------------------------------------------------------------------------
    def _read(self) -> tuple[float, float]:
        for _ in range(100):
            seq, sim_s, mono_s = _HEAD.unpack_from(self._map, 0)
            if seq % 2 == 0 and (seq > 0 or self._last[0] == 0.0):
                seq2 = _HEAD.unpack_from(self._map, 0)[0]
                if seq2 == seq:
                    self._last = (sim_s, mono_s)
                    return sim_s, mono_s
        return self._last

    def sim_s(self) -> float:
        """Simulated seconds since t = 0 (extrapolated, capped)."""
        sim_s, mono_s = self._read()
        ahead = (time.monotonic() - mono_s) * self.speedup
        return sim_s + min(max(ahead, 0.0), self.max_ahead_s)

    def now_unix_s(self) -> float:
        """The executors' and the ground's clock: Unix seconds on simulated time."""
        return self.epoch_unix_s + self.sim_s()

    def beat(self, slot: int, sim_s: float | None = None) -> None:
        """This process has caught up with simulated ``sim_s`` (default: its clock now)."""
        at = _BEATS_AT + slot * _BEAT.size
        self._map[at : at + _BEAT.size] = _BEAT.pack(self.sim_s() if sim_s is None else sim_s)

    def slowest(self, slots: int) -> float:
        """The least simulated time reached by beat slots 0 .. slots-1."""
        if slots <= 0:
            return float("inf")
        return min(
            float(_BEAT.unpack_from(self._map, _BEATS_AT + k * _BEAT.size)[0]) for k in range(slots)
        )

    def status(self) -> tuple[float, ...]:
        return tuple(_STATUS.unpack_from(self._map, _HEAD.size))

    def close(self) -> None:
        self._map.close()
