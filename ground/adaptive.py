"""Adaptive admission: one link's lambda and kappa as its live traffic shows them, over a window.

The certificate's lambda and the requests' kappa hold for the model they were computed for.
:class:`LinkObserver` watches one link through the monitor's ticks (H of the vehicles
inside, who is inside, their states in the link frame) and keeps, over a sliding window of
``window_s`` of ground time:

* lambda observations: each *entry* (a tick where a vehicle is inside that was not at the
  tick before) opens a watch ``(t0, H(t0))``; until the next entry, or ``horizon_s``, every
  tick updates ``max (t - t0) H(t) / max(H(t0), h_floor)``
  (:func:`protocols.control.observed.decay_lambda`); a watch is kept when it closes after
  at least ``min_watch_s`` and the open one counts as it stands;
* kappa observations: for each vehicle granted by this ground, the kappa of the state it
  requested with and of the first state seen of it inside
  (:func:`protocols.control.observed.entry_kappa`).

:meth:`LinkObserver.estimate` gives the ``percentile`` of each over the window;
:meth:`LinkObserver.adapt` hands an :class:`ground.admission.Admission` the larger of its
certified lambda and the observed one, the observed kappa as a floor under each request's,
and stretches the entry period by Prop. 3 (:func:`protocols.control.observed.stretched_period`).
Every number only ever raises what the certificate assumed, so the adaptive admission never
grants more than the fixed one; when the bad observations leave the window it is the fixed
one again. Pure logic: time is the ``now`` passed in.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from protocols import Link
from protocols.control.observed import certified_rate_per_hour, entry_kappa
from protocols.document.link import FloatArray

from .admission import Admission

ADMISSION_MODES = ("fixed", "adaptive")
StateOf = Callable[[str], tuple[FloatArray, FloatArray] | None]  # vehicle -> (q, p), link frame


@dataclass(frozen=True)
class AdaptiveConfig:
    """How the traffic is read (ground time, seconds; energies as fractions of c*)."""

    window_s: float = 120.0
    percentile: float = 90.0
    h_floor_fraction: float = 0.05  # H(t0) below this fraction of c* counts as this much
    min_watch_s: float = 2.0  # shorter watches (two entries close together) say nothing
    horizon_s: float | None = None  # a watch ends after this (None: 6 / K, as lam.py)

    def __post_init__(self) -> None:
        if not (self.window_s > 0.0 and 0.0 <= self.percentile <= 100.0):
            raise ValueError("window_s must be > 0 and percentile in [0, 100]")
        if not (self.h_floor_fraction > 0.0 and self.min_watch_s >= 0.0):
            raise ValueError("h_floor_fraction must be > 0 and min_watch_s >= 0")


@dataclass(frozen=True)
class Estimate:
    """What the window shows now (NaN: no observation in it)."""

    t_unix_s: float
    lambda_s: float  # the percentile of the lambda observations
    kappa: float  # the percentile of the flown entry kappas
    kappa_excess: float  # the percentile of flown - requested kappa
    lambda_used_s: float  # max(certified, observed)
    kappa_used: float  # max(0, observed): the floor under every request's kappa
    rate_per_hour: float  # what Prop. 3 then certifies for the link's groups (gamma = 0)
    certified_rate_per_hour: float  # the same with the certified numbers
    observations: int  # lambda observations in the window


@dataclass
class _Watch:
    t0: float
    h0: float
    lam: float = 0.0
    last_t: float = -math.inf


class LinkObserver:
    """Reads one link's traffic and adapts its admission (see the module docstring)."""

    def __init__(
        self, link: Link, *, c_star: float, lambda_s: float, config: AdaptiveConfig | None = None
    ) -> None:
        self.config = config or AdaptiveConfig()
        self.link = link
        self.c_star = float(c_star)
        self.certified_lambda_s = float(lambda_s)
        self.h_floor = self.config.h_floor_fraction * self.c_star
        self.horizon_s = (
            self.config.horizon_s if self.config.horizon_s is not None else 6.0 / link.K_per_s
        )
        self._inside: frozenset[str] = frozenset()
        self._watch: _Watch | None = None
        self._lambdas: deque[tuple[float, float]] = deque()  # (t closed, lambda)
        self._kappas: deque[tuple[float, float, float]] = deque()  # (t, flown, requested)
        self._requested: dict[str, float] = {}  # vehicle -> kappa of its requested state
        self._seen: set[str] = set()  # vehicles whose entry kappa is taken

    def set_link(self, link: Link, *, c_star: float, lambda_s: float) -> None:
        """A new protocol for the link: judge against its numbers (observations stay)."""
        self.link, self.c_star, self.certified_lambda_s = link, float(c_star), float(lambda_s)
        self.h_floor = self.config.h_floor_fraction * self.c_star

    # -- inputs -------------------------------------------------------------------------

    def granted(self, vehicles: Sequence[str], q_m: FloatArray, p_mps: FloatArray) -> None:
        """The states a grant was judged on (one row per vehicle, link frame)."""
        kappas = entry_kappa(q_m, p_mps, self.link)
        for v, k in zip(vehicles, kappas.tolist(), strict=True):
            self._requested[v] = float(k)
            self._seen.discard(v)

    def observe(
        self,
        now: float,
        h: float,
        inside: Sequence[str],
        state_of: StateOf,
    ) -> None:
        """One monitor tick: H of the vehicles ``inside`` the link at ground time ``now``."""
        h = 0.0 if not math.isfinite(h) else float(h)
        now_inside = frozenset(inside)
        entered = now_inside - self._inside
        self._inside = now_inside
        w = self._watch
        if entered:  # this H holds the entrants' energy: the last watch ends before it
            self._close(now)
            self._watch = _Watch(now, h)
            for v in sorted(entered):
                self._entry_kappa(now, v, state_of)
        elif w is not None and now > w.t0:
            w.lam = max(w.lam, (now - w.t0) * max(h, 0.0) / max(w.h0, self.h_floor))
            w.last_t = now
            if now - w.t0 >= self.horizon_s or not now_inside:
                self._close(now)  # long enough, or nobody left: nothing decays any more
        self._expire(now)

    def _entry_kappa(self, now: float, vehicle: str, state_of: StateOf) -> None:
        if vehicle in self._seen or vehicle not in self._requested:
            return  # not granted here (a rogue, a hand-over): no request to compare with
        state = state_of(vehicle)
        if state is None:
            return
        self._seen.add(vehicle)
        flown = float(entry_kappa(state[0], state[1], self.link)[0])
        self._kappas.append((now, flown, self._requested.pop(vehicle)))

    def _close(self, now: float) -> None:
        w = self._watch
        self._watch = None
        if w is not None and w.last_t - w.t0 >= self.config.min_watch_s:
            self._lambdas.append((now, w.lam))

    def _expire(self, now: float) -> None:
        cut = now - self.config.window_s
        while self._lambdas and self._lambdas[0][0] < cut:
            self._lambdas.popleft()
        while self._kappas and self._kappas[0][0] < cut:
            self._kappas.popleft()

    # -- outputs ------------------------------------------------------------------------

    def estimate(self, now: float) -> Estimate:
        """The window's percentiles at ``now`` (the open watch counts as it stands)."""
        self._expire(now)
        q = self.config.percentile
        lams = [lam for _, lam in self._lambdas]
        w = self._watch
        if w is not None and w.last_t - w.t0 >= self.config.min_watch_s:
            lams.append(w.lam)
        lam = float(np.percentile(lams, q)) if lams else math.nan
        flown = [f for _, f, _ in self._kappas]
        excess = [f - r for _, f, r in self._kappas]
        kappa = float(np.percentile(flown, q)) if flown else math.nan
        kappa_excess = float(np.percentile(excess, q)) if excess else math.nan
        lam_used = max(self.certified_lambda_s, lam) if lams else self.certified_lambda_s
        kappa_used = max(0.0, kappa) if flown else 0.0
        m, t = int(self.link.entries_per_period), float(self.link.entry_period_s)
        return Estimate(
            now,
            lam,
            kappa,
            kappa_excess,
            lam_used,
            kappa_used,
            certified_rate_per_hour(m, kappa_used, 0.0, self.c_star, lam_used, t),
            certified_rate_per_hour(m, 0.0, 0.0, self.c_star, self.certified_lambda_s, t),
            len(lams),
        )

    def adapt(self, admission: Admission, now: float) -> Estimate:
        """Set ``admission``'s lambda, kappa floor and period stretching from :meth:`estimate`."""
        e = self.estimate(now)
        admission.adapt(lambda_s=e.lambda_used_s, kappa_floor=e.kappa_used)
        return e
