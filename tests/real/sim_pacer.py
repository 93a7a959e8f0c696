"""Keep several ArduPilot SITLs on one simulated time (they share no clock).

Each SITL runs as fast as it gets the CPU, up to its ``SIM_SPEEDUP``. Vehicles that fly in
one world (the copters of tests/real/test_arducopter.py) are judged on a common wall-clock
grid, and each executor sees the others' states on its own autopilot's clock: when one SITL
realises 9x and another 5x, their simulated times drift apart by seconds within seconds of
wall time, and a copter whose simulation runs ahead flies into the one in front of it
(measured at 10x on this 2-core host: 3.2 m/s speed errors as the potential field pushed).

:class:`Pacer` closes that loop from the test: every ``period_s`` of wall time it compares the
simulated time each instance has advanced since :meth:`Pacer.start` (its latest
GLOBAL_POSITION_INT's ``time_boot_ms`` on the test's own MAVLink link, extrapolated at its
current speed-up to now, by one sample period at most) and slows each instance that is
ahead of the slowest one::

    SIM_SPEEDUP_i = nominal x clip(1 - lead_i / horizon_s, min_fraction, 1)

rounded to steps of nominal / 8 (a PARAM_SET only when the step changes, and once a second
again in case UDP lost one). A proportional law leaves the leaders a steady lead of
``horizon_s x (1 - r / nominal)`` when the slowest realises only ``r``: 0.25 s at r = nominal / 2.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

from ardupilot_kit import ArduPilot


@dataclass
class Pacer:
    """A thread that paces ``aps`` to one simulated time (``start`` / ``stop``)."""

    aps: list[ArduPilot]
    nominal: float
    horizon_s: float = 0.5
    min_fraction: float = 0.125
    period_s: float = 0.05
    max_lead_s: float = 0.0  # the largest lead seen (simulated seconds, after the first second)
    sets: int = 0  # PARAM_SETs sent
    _b0: list[float] = field(default_factory=list)
    _speed: list[float] = field(default_factory=list)
    _sent_wall: list[float] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def start(self) -> Pacer:
        latest = [ap.g.latest() for ap in self.aps]
        assert all(s is not None for s in latest), "every instance streams its position"
        now = time.monotonic()
        self._b0 = [s.boot_s + self._ahead(self.nominal, now - s.wall_s) for s in latest if s]
        self._speed = [self.nominal] * len(self.aps)
        self._sent_wall = [now] * len(self.aps)
        self._t0 = now
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)

    def leads(self, now: float) -> list[float]:
        """Simulated seconds each instance has advanced beyond the slowest since start."""
        progress = []
        for ap, b0, speed in zip(self.aps, self._b0, self._speed, strict=True):
            s = ap.g.latest()
            assert s is not None
            progress.append(s.boot_s + self._ahead(speed, now - s.wall_s) - b0)
        slowest = min(progress)
        return [p - slowest for p in progress]

    @staticmethod
    def _ahead(speed: float, age_wall_s: float) -> float:
        """Simulated time since a sample ``age_wall_s`` old: at most one sample period (0.1 s,
        10 Hz), since a SITL that paused (0.4-1.2 s measured) has not advanced meanwhile."""
        return min(speed * max(age_wall_s, 0.0), 0.1)

    def _run(self) -> None:
        step = self.nominal / 8.0
        while not self._stop.wait(self.period_s):
            now = time.monotonic()
            leads = self.leads(now)
            if now - self._t0 > 1.0:
                self.max_lead_s = max(self.max_lead_s, *leads)
            for k, (ap, lead) in enumerate(zip(self.aps, leads, strict=True)):
                fraction = min(max(1.0 - lead / self.horizon_s, self.min_fraction), 1.0)
                speed = max(round(self.nominal * fraction / step) * step, step)
                if speed != self._speed[k] or now - self._sent_wall[k] > 1.0:
                    g = ap.g
                    g.send(g.mav.param_set_encode(ap.sysid, 1, b"SIM_SPEEDUP", speed, 9))
                    self._speed[k] = speed
                    self._sent_wall[k] = now
                    ap.speedup = speed
                    self.sets += 1
