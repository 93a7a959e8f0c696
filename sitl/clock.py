"""Simulation clocks: lockstep (the scenario advances time) and real time with a speed-up.

Both offer ``now_s()`` (simulated seconds). A server loop keeps a :class:`FixedStepper` and
asks it how many whole physics steps are due at ``clock.now_s()``; with the
:class:`LockstepClock` nothing happens until the scenario calls ``advance``, so runs are
reproducible; with the :class:`RealtimeClock` simulated time runs at ``speedup`` times the
wall clock (``time.monotonic``, injectable for tests).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Protocol


class Clock(Protocol):
    """What every sitl component reads: simulated time in seconds."""

    def now_s(self) -> float: ...


class LockstepClock:
    """Simulated time that moves only when the scenario calls :meth:`advance`.

    Listeners (``add_listener``) are called with the new time after every advance; an
    asyncio server can use one to set an Event and step the physics.
    """

    def __init__(self, start_s: float = 0.0) -> None:
        if not math.isfinite(start_s):
            raise ValueError("start_s must be finite")
        self._start_s = float(start_s)
        # time is kept as start + sum of advances in exactly that order: deterministic
        self._elapsed_s = 0.0
        self._listeners: list[Callable[[float], None]] = []

    def now_s(self) -> float:
        return self._start_s + self._elapsed_s

    def advance(self, dt_s: float) -> float:
        """Move time forward by ``dt_s`` >= 0 seconds; returns the new time."""
        if not (dt_s >= 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be finite and >= 0, got {dt_s!r}")
        self._elapsed_s += dt_s
        now = self.now_s()
        for listener in tuple(self._listeners):
            listener(now)
        return now

    def advance_to(self, t_s: float) -> float:
        """Move time forward to ``t_s`` (no-op if already there or later)."""
        return self.advance(max(0.0, t_s - self.now_s()))

    def add_listener(self, callback: Callable[[float], None]) -> Callable[[], None]:
        """Call ``callback(now_s)`` after each advance; returns a function that removes it."""
        self._listeners.append(callback)

        def remove() -> None:
            if callback in self._listeners:
                self._listeners.remove(callback)

        return remove


class RealtimeClock:
    """Simulated time = start + speedup x (wall time since construction).

    Parameters
    ----------
    speedup : float
        Simulated seconds per wall second (> 0).
    start_s : float
        Simulated time at construction.
    monotonic : callable
        Wall clock in seconds (default ``time.monotonic``; inject a fake in tests).
    """

    def __init__(
        self,
        speedup: float = 1.0,
        start_s: float = 0.0,
        *,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        self._monotonic = monotonic
        self._check(speedup)
        self._speedup = float(speedup)
        self._base_sim_s = float(start_s)
        self._base_wall_s = monotonic()

    @staticmethod
    def _check(speedup: float) -> None:
        if not (speedup > 0.0 and math.isfinite(speedup)):
            raise ValueError(f"speedup must be finite and > 0, got {speedup!r}")

    @property
    def speedup(self) -> float:
        return self._speedup

    def set_speedup(self, speedup: float) -> None:
        """Change the speed-up without a jump in simulated time."""
        self._check(speedup)
        now_wall = self._monotonic()
        self._base_sim_s += (now_wall - self._base_wall_s) * self._speedup
        self._base_wall_s = now_wall
        self._speedup = float(speedup)

    def now_s(self) -> float:
        return self._base_sim_s + (self._monotonic() - self._base_wall_s) * self._speedup

    def wall_delay_s(self, sim_t_s: float) -> float:
        """Wall seconds until simulated time reaches ``sim_t_s`` (0 if already past)."""
        return max(0.0, (sim_t_s - self.now_s()) / self._speedup)


class FixedStepper:
    """Counts fixed physics steps of ``dt_s``; its time is ``start_s + ticks * dt_s``.

    Counting integer ticks (instead of summing dt) keeps the step grid exact, so the same
    clock readings always give the same number of steps.
    """

    # tolerance on "whole steps due" so that ten advances of 0.1 s make 50 steps of 0.02 s
    _EPS = 1e-9

    def __init__(self, dt_s: float, start_s: float = 0.0) -> None:
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
        self.dt_s = float(dt_s)
        self.start_s = float(start_s)
        self.ticks = 0

    @property
    def time_s(self) -> float:
        return self.start_s + self.ticks * self.dt_s

    def due(self, now_s: float) -> int:
        """Number of whole steps needed to bring the stepper up to ``now_s`` (>= 0)."""
        target = math.floor((now_s - self.start_s) / self.dt_s + self._EPS)
        return max(0, target - self.ticks)

    def advance(self, n: int = 1) -> float:
        """Record ``n`` steps taken; returns the new time."""
        if n < 0:
            raise ValueError("n must be >= 0")
        self.ticks += n
        return self.time_s
