"""Every vehicle's malfunction track at once: :class:`ground.malfunction.MotionTrack` as arrays.

One row per vehicle (the rows of :class:`ground.monitor.rows.VehicleRows`). A row keeps what
a :class:`~ground.malfunction.MotionTrack` keeps, so that :meth:`TrackBank.add` judges a new
sample of many vehicles in a few numpy calls and gives the same verdicts:

* the link of the track, the last sample's time, the law's u through each candidate lag
  (``lagged``), when the residual first went over the limit and whether it is alerting;
* the samples of the window in a ring (time, velocity, |u| and the running trapezoid of the
  lagged u up to that sample), doubled when a window holds more samples than the ring: the
  trapezoid over a window is then the running integral at its newest sample minus the one
  at its oldest (the same sum, in another order: equal to the rounding).

The criterion, its thresholds and its reasoning are :mod:`ground.malfunction`'s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from protocols.document.link import FloatArray

from ..malfunction import MalfunctionCriterion

IntArray = np.ndarray[Any, np.dtype[np.intp]]
BoolArray = np.ndarray[Any, np.dtype[np.bool_]]


@dataclass(frozen=True)
class Verdicts:
    """The outcome of :meth:`TrackBank.add` for each of its rows (values where ``judged``)."""

    judged: BoolArray
    sustained: BoolArray
    residual_mps2: FloatArray
    limit_mps2: FloatArray
    span_s: FloatArray
    dv_mps: FloatArray
    explained_mps: FloatArray


def _rising(r: IntArray) -> bool:
    return bool(np.all(r[1:] > r[:-1]))


def _norm(v: FloatArray) -> FloatArray:
    """|v| over the last axis, summed as numpy.linalg.norm sums it."""
    out: FloatArray = np.sqrt(np.add.reduce(v * v, axis=-1))
    return out


class TrackBank:
    """Motion tracks of up to ``rows`` vehicles (grows on demand)."""

    def __init__(self, criterion: MalfunctionCriterion, rows: int = 64, samples: int = 8) -> None:
        self.criterion = criterion
        self._lags = np.array(criterion.lags_s, dtype=np.float64)
        self._rows = 0
        self._slots = samples
        self._alloc(rows)

    def _alloc(self, rows: int) -> None:
        old = self._rows
        nl, s = len(self._lags), self._slots

        def grown(name: str, shape: tuple[int, ...], fill: Any, dtype: Any = np.float64) -> None:
            new = np.full(shape, fill, dtype=dtype)
            if old:
                new[:old] = getattr(self, name)
            setattr(self, name, new)

        grown("has", (rows,), False, bool)
        grown("link", (rows,), -1, np.intp)
        grown("last_t", (rows,), np.nan)
        grown("lagged", (rows, nl, 3), 0.0)
        grown("cum_last", (rows, nl, 3), 0.0)
        grown("flagged", (rows,), np.nan)
        grown("alerting", (rows,), False, bool)
        grown("written", (rows,), 0, np.intp)
        grown("t", (rows, s), np.nan)
        grown("p", (rows, s, 3), 0.0)
        grown("un", (rows, s), 0.0)
        grown("cum", (rows, s, nl, 3), 0.0)
        self._rows = rows

    def ensure_rows(self, rows: int) -> None:
        if rows > self._rows:
            self._alloc(max(rows, 2 * self._rows))

    def drop(self, rows: IntArray) -> None:
        """Forget the tracks of ``rows`` (a vehicle forgotten, a row reused)."""
        self.has[rows] = False

    def clear(self) -> None:
        """Forget every track (new protocols: the law changed)."""
        self.has[:] = False

    def _grow_slots(self) -> None:
        """Double the ring, keeping each row's last samples in order."""
        s, s2 = self._slots, 2 * self._slots
        rows = np.arange(self._rows)
        arrays = {n: getattr(self, n) for n in ("t", "p", "un", "cum")}
        fresh = {
            "t": np.full((self._rows, s2), np.nan),
            "p": np.zeros((self._rows, s2, 3)),
            "un": np.zeros((self._rows, s2)),
            "cum": np.zeros((self._rows, s2, len(self._lags), 3)),
        }
        for back in range(1, s + 1):
            k = self.written - back  # the sample written ``back`` writes ago
            ok = k >= 0
            r, kk = rows[ok], k[ok]
            for name, new in fresh.items():
                new[r, kk % s2] = arrays[name][r, kk % s]
        for name, new in fresh.items():
            setattr(self, name, new)
        self._slots = s2

    def add(
        self, rows: IntArray, link: IntArray, t_s: FloatArray, p_mps: FloatArray, u_mps2: FloatArray
    ) -> Verdicts:
        """One sample (time s, velocity m/s, the law's u m/s^2, link frame) for each row, in
        ``link``; as :meth:`MotionTrack.add` after :meth:`MotionTrack.continues` (a row whose
        track is in another link, or whose last sample is more than ``max_gap_s`` old,
        starts a new track)."""
        c = self.criterion
        m = len(rows)
        out = Verdicts(
            np.zeros(m, bool), np.zeros(m, bool), *(np.full(m, np.nan) for _ in range(5))
        )
        if m == 0:
            return out
        last = self.last_t[rows]
        restart = ~self.has[rows] | (self.link[rows] != link) | (t_s - last > c.max_gap_s)
        if restart.any():
            r = rows[restart]
            self.has[r], self.link[r] = True, link[restart]
            self.last_t[r], self.flagged[r], self.alerting[r] = np.nan, np.nan, False
            self.written[r], self.t[r], self.cum_last[r] = 0, np.nan, 0.0
            last = self.last_t[rows]
        act = ~(t_s <= last)  # out of order: not taken (NaN last: the first sample)
        if not act.any():
            return out
        if act.all():
            r, t, p, u = rows, t_s, p_mps, u_mps2
        else:
            r, t, p, u = rows[act], t_s[act], p_mps[act], u_mps2[act]
        # rows r[0]..r[-1] in order (the usual tick: every row): slices, not gathers
        ix: Any = slice(r[0], r[-1] + 1) if r[-1] - r[0] + 1 == len(r) and _rising(r) else r
        first = np.isnan(last[act])
        prev = self.lagged[ix]
        dt = np.where(first, 0.0, t - last[act])
        lags = self._lags
        with np.errstate(divide="ignore"):
            gain = np.where(lags > 0, 1.0 - np.exp(-dt[:, None] / np.maximum(lags, 1e-12)), 1.0)
        new = prev + gain[:, :, None] * (u[:, None, :] - prev)
        new[first] = u[first][:, None, :]
        cum = self.cum_last[ix] + (0.5 * dt)[:, None, None] * (prev + new)
        cum[first] = 0.0
        window = c.window_s
        while True:
            flat = r * self._slots + self.written[ix] % self._slots  # (row, slot) in the ring
            held = t - self.t.reshape(-1)[flat] <= window  # that sample is still in its window
            if not held.any():
                break
            self._grow_slots()
        n_flat = self._rows * self._slots
        self.t.reshape(-1)[flat], self.un.reshape(-1)[flat] = t, _norm(u)
        self.p.reshape(n_flat, 3)[flat] = p
        self.cum.reshape(n_flat, len(lags), 3)[flat] = cum
        self.written[ix] += 1
        self.last_t[ix], self.lagged[ix], self.cum_last[ix] = t, new, cum
        times = self.t[ix]
        inside = t[:, None] - times <= window
        count = np.count_nonzero(inside, axis=1)
        # the window is the ``count`` latest samples (chronological in the ring): its oldest
        oldest = r * self._slots + (self.written[ix] - count) % self._slots
        span = t - self.t.reshape(-1)[oldest]
        long_enough = span >= 0.8 * window
        un = self.un[ix]
        u_max = np.max(un, axis=1, where=inside, initial=-np.inf)
        u_mean = np.sum(un, axis=1, where=inside) / count
        saturated = long_enough & (u_max > c.max_command_mps2)
        self.flagged[r[saturated]], self.alerting[r[saturated]] = np.nan, False
        judged = long_enough & ~saturated
        j = np.flatnonzero(judged)
        if len(j) == 0:
            return out
        rj, oj, tj = r[j], oldest[j], t[j]
        explained_all = cum[j] - self.cum.reshape(n_flat, len(lags), 3)[oj]  # (k, lags, 3)
        dv = p[j] - self.p.reshape(n_flat, 3)[oj]
        misses = _norm(dv[:, None, :] - explained_all)
        best = np.argmin(misses, axis=1)
        picked = np.arange(len(j))
        residual = misses[picked, best] / span[j]
        limit = c.abs_mps2 + c.rel * u_mean[j]
        threshold = np.where(self.alerting[rj], c.release * limit, limit)
        fine = residual <= threshold
        flagged = np.where(fine, np.nan, self.flagged[rj])
        flagged = np.where(~fine & np.isnan(flagged), tj, flagged)
        sustained = ~np.isnan(flagged) & (tj - flagged >= c.hold_s)
        self.flagged[rj], self.alerting[rj] = flagged, sustained
        at = np.flatnonzero(act)[j]
        out.judged[at], out.sustained[at] = True, sustained
        out.residual_mps2[at], out.limit_mps2[at], out.span_s[at] = residual, limit, span[j]
        out.dv_mps[at] = _norm(dv)
        out.explained_mps[at] = _norm(explained_all[picked, best])
        return out
