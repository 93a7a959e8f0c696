"""The monitor's vehicles as rows of arrays: each last state's numbers where a tick reads them.

:meth:`VehicleRows.put` (on every state the monitor takes) writes the numbers the tick needs
into one row of preallocated arrays (position, NED velocity, time, arrival, claimed link),
so that a tick reads every vehicle with slices instead of a Python loop over states. Rows of
forgotten vehicles are reused; ``order`` keeps the order in which the vehicles were first
seen (the order the monitor lists them in, as a dict keeps its keys).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from protocols.wire.state import VehicleState

IntArray = np.ndarray[Any, np.dtype[np.intp]]

# columns of ``num``
LAT, LON, ALT, VN, VE, VD, T, RX = range(8)


class VehicleRows:
    """Vehicles by row. Link columns hold indices: ``claim`` into the current links (-1: none
    of them), ``link`` and ``ok_link`` into the monitor's interned link names (-1: none)."""

    def __init__(self, rows: int = 64) -> None:
        self.row_of: dict[str, int] = {}
        self.states: list[VehicleState | None] = []
        self._free: list[int] = []
        self._next_order = 0
        self._cap = 0
        self._alloc(rows)

    def _alloc(self, rows: int) -> None:
        old = self._cap

        def grown(name: str, shape: tuple[int, ...], fill: Any, dtype: Any) -> None:
            new = np.full(shape, fill, dtype=dtype)
            if old:
                new[:old] = getattr(self, name)
            setattr(self, name, new)

        grown("used", (rows,), False, bool)
        grown("num", (rows, 8), np.nan, np.float64)
        grown("claim", (rows,), -1, np.intp)
        grown("exited", (rows,), False, bool)
        grown("sample_new", (rows,), False, bool)
        grown("order", (rows,), 0, np.int64)
        grown("link", (rows,), -1, np.intp)
        grown("authorised", (rows,), False, bool)
        grown("ok_link", (rows,), -1, np.intp)
        grown("ok_time", (rows,), np.nan, np.float64)
        grown("vid", (rows,), None, object)
        self.states += [None] * (rows - old)
        self._free += list(range(rows - 1, old - 1, -1))
        self._cap = rows

    @property
    def capacity(self) -> int:
        return self._cap

    def new_row(self, vehicle: str) -> int:
        """A row for a vehicle not seen (or forgotten) before: listed last."""
        if not self._free:
            self._alloc(2 * self._cap)
        row = self._free.pop()
        self.row_of[vehicle] = row
        self.vid[row] = vehicle
        self.used[row] = True
        self.order[row] = self._next_order
        self._next_order += 1
        self.link[row], self.authorised[row] = -1, False
        self.ok_link[row], self.ok_time[row] = -1, np.nan
        return row

    def put(self, row: int, state: VehicleState, rx_s: float, claim: int) -> None:
        """The vehicle's new last state, received at ground time ``rx_s``."""
        self.states[row] = state
        n, e, d = state.vel_ned_mps
        self.num[row] = (state.lat_deg, state.lon_deg, state.alt_m, n, e, d, state.t_unix_s, rx_s)
        self.claim[row] = claim
        self.exited[row] = state.state == "EXITED"
        self.sample_new[row] = True

    def free(self, row: int) -> None:
        vehicle = self.vid[row]
        del self.row_of[vehicle]
        self.states[row] = None
        self.vid[row] = None
        self.used[row] = False
        self.sample_new[row] = False
        self._free.append(row)

    def in_order(self, mask: np.ndarray[Any, np.dtype[np.bool_]]) -> IntArray:
        """The rows of ``mask`` in the order their vehicles were first seen."""
        rows = np.flatnonzero(mask)
        out: IntArray = rows[np.argsort(self.order[rows], kind="stable")]
        return out
