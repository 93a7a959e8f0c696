"""The executor's clock when it follows the autopilot's own time (``--clock autopilot``).

A SITL run faster than real time does not keep its nominal speed-up on a loaded host: a
starved ArduPilot at ``--speedup 10`` may realise 3x, then 10x again. An executor clocked by
the wall clock (even one scaled by the nominal speed-up) then sees telemetry as stale that is
fresh in the autopilot's time, and its rates, integrations and timeouts lose their meaning.
:class:`AutopilotClock` instead runs on the autopilot's ``time_boot_ms`` (GLOBAL_POSITION_INT,
ATTITUDE, SYSTEM_TIME carry it):

    now = T(last boot time received) + min(rate, max_extrapolation_rate) x (wall time since)

where ``T`` maps autopilot boot seconds to executor seconds (an offset fixed at the first
sample, so the executor keeps Unix-like seconds: its time starts at the wall clock's Unix
time and then advances as the autopilot's does), and ``rate`` is the measured rate of
autopilot time over wall time across the last ``window_wall_s`` of arrivals, bounded to
[``min_rate``, ``max_rate``]. So a starved SITL slows the executor's clock with it, and a SITL
that stops altogether still drives the executor's clock on at least ``min_rate`` x wall time:
its telemetry-loss failsafe (0.5 s of executor time) fires within 0.5 / ``min_rate`` s of
wall time at worst (10 s at 0.05x).

Past the last sample the clock is extrapolated no faster than ``max_extrapolation_rate``
(0.1x by default): a SITL whose simulation pauses (measured on this 2-core host: ArduPlane at
10x paused 65-75 ms of wall time right after GUIDED engagement, ArduCopters 0.44-1.2 s at
load 8-10, their own clocks with them) looks exactly like a stopped one until its next
message, and at the measured 9x a 55 ms pause would already be 0.5 s of extrapolated time.
A simulation owes nobody real time, so the clock only creeps on through a pause: a SITL that
has really stopped fails safe after 0.5 s / 0.1 = 5 s of wall time (``--clock wall`` keeps
the real aircraft's 0.5 s). Between samples executor time lags the autopilot by at most one
message period and catches up at the next one; everything the executor measures from one
sample to the next (telemetry ages, integrations, rates) is in the autopilot's seconds.

The wall time extrapolated over is only the time during which the executor was awake to see
that nothing arrived: each gap between two readings of the clock counts for at most
``max_gap_wall_s``, and only readings by the thread that feeds the clock (the one reading the
MAVLink link, the first to call :meth:`AutopilotClock.observe`) count: Zenoh's callback
threads read the clock too, and they kept reading while the asyncio loop that reads MAVLink
was descheduled, which counted as looking (a false stale telemetry failsafe, measured).
A stopped autopilot still drives the clock (the runner reads it at least
every 1 / rate_hz on its timer steps), but when the executor itself was descheduled, the
messages queued meanwhile are read before it concludes anything: its first reading after the
stall runs ahead of the autopilot by at most ``max_gap_wall_s`` x the extrapolation rate. For
the same reason the clock may step back by up to one extrapolation when the next sample shows
that the autopilot did not advance as extrapolated: it is not clamped to run forwards (a
clamp kept the overshoot, and an executor failed safe on fresh telemetry, measured).

A reboot (boot time going back by more than ``reboot_s``, e.g. a restarted SITL, or the 49.7
day wrap of ``time_boot_ms``) re-anchors the mapping so that executor time continues without
a jump. Samples that go back by less (messages of different types re-ordered on the wire)
are stamped but do not move the clock.

Pure: the wall time is an argument (``time.monotonic()`` at the edge), so this is tested
without sockets or sleeps. The Unix anchor is also an argument.

The module also names the system's two clocks, :func:`unix_s` and :func:`monotonic_s`: the
defaults the edges (``onboard.runner``, ``onboard.autopilot.mavlink_io``, ``onboard.startup``)
are injected with. Nothing else in ``onboard`` reads the time; a lockstep run injects its
simulated clock instead.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import dataclass


def unix_s() -> float:
    """The system's Unix time, s (the executor's clock of a real aircraft)."""
    return time.time()


def monotonic_s() -> float:
    """The system's monotonic time, s (timeouts, the watchdog, latencies)."""
    return time.monotonic()


@dataclass(frozen=True)
class ClockConfig:
    """Bounds of the measured rate and its window.

    Parameters
    ----------
    max_rate : float
        Upper bound of autopilot seconds per wall second (the SITL's nominal speed-up, 1 for a
        real aircraft): arrival bursts after the executor itself was descheduled would
        otherwise measure a rate the autopilot never ran at.
    min_rate : float
        Lower bound: a stopped autopilot still advances the clock this fast, so the
        telemetry-loss failsafe fires within a bounded wall time.
    window_wall_s : float
        Wall seconds of arrivals the rate is measured over.
    min_span_wall_s : float
        Least wall span of arrivals before a measured rate replaces the initial one (1x,
        bounded): a real aircraft's rate, and for a SITL an under-estimate, which makes the
        clock jump forward at the next sample rather than run ahead of the autopilot.
    reboot_s : float
        A boot time this far below the latest is a reboot (re-anchor), less is re-ordering.
    max_gap_wall_s : float
        The most wall time one gap between readings of the clock is extrapolated over (set it
        a little above the runner's timer period, 1 / rate_hz).
    max_extrapolation_rate : float
        The fastest the clock runs past the last sample (autopilot s per wall s).
    """

    max_rate: float = 1.0
    min_rate: float = 0.05
    window_wall_s: float = 2.0
    min_span_wall_s: float = 0.2
    reboot_s: float = 1.0
    max_gap_wall_s: float = 0.125
    max_extrapolation_rate: float = 0.1

    def __post_init__(self) -> None:
        if not (0.0 < self.min_rate <= self.max_rate and math.isfinite(self.max_rate)):
            raise ValueError(
                f"need 0 < min_rate <= max_rate < inf, got {self.min_rate}, {self.max_rate}"
            )
        positive = (self.window_wall_s, self.min_span_wall_s, self.reboot_s, self.max_gap_wall_s,
                    self.max_extrapolation_rate)  # fmt: skip
        if not all(x > 0.0 for x in positive):
            raise ValueError(
                "window_wall_s, min_span_wall_s, reboot_s, max_gap_wall_s and "
                "max_extrapolation_rate must be positive"
            )


class AutopilotClock:
    """Executor seconds (Unix-anchored) that advance with the autopilot's boot time.

    Parameters
    ----------
    anchor_unix_s : float
        The executor time at ``anchor_wall_s`` (the Unix time at start, in production).
    anchor_wall_s : float
        The wall time (monotonic seconds) of the anchor.
    config : ClockConfig
    """

    def __init__(
        self, anchor_unix_s: float, anchor_wall_s: float, config: ClockConfig | None = None
    ) -> None:
        self.config = config or ClockConfig()
        self._base_s = float(anchor_unix_s)  # executor time at boot time _boot0_s
        self._boot0_s: float | None = None  # None until the first sample: runs at 1x
        self._anchor_wall_s = float(anchor_wall_s)
        self._last_boot_s = -math.inf
        self._rate = min(max(1.0, self.config.min_rate), self.config.max_rate)
        self._history: collections.deque[tuple[float, float]] = collections.deque()
        self._read_wall_s = float(anchor_wall_s)  # last reading of the clock (or sample)
        self._credited_wall_s = 0.0  # wall time extrapolated over since the last sample
        self._owner: int | None = None  # the thread that observes (its readings count)
        self.reboots = 0

    @property
    def rate(self) -> float:
        """The current estimate of autopilot seconds per wall second (bounded)."""
        return self._rate

    @property
    def synced(self) -> bool:
        """Whether an autopilot time has been received (else the clock runs at 1x)."""
        return self._boot0_s is not None

    def stamp(self, boot_s: float) -> float:
        """Executor time of the autopilot boot time ``boot_s`` (a sample's own time)."""
        if self._boot0_s is None:
            return self._base_s
        return self._base_s + (boot_s - self._boot0_s)

    def observe(self, boot_s: float, wall_s: float) -> float:
        """Take a message's ``time_boot_ms / 1000`` that arrived at ``wall_s``.

        Returns the sample's executor time (:meth:`stamp` after any re-anchoring).
        """
        if self._owner is None:
            self._owner = threading.get_ident()
        if not math.isfinite(boot_s):
            return self.now(wall_s)
        cfg = self.config
        if self._boot0_s is None or boot_s < self._last_boot_s - cfg.reboot_s:
            # first sample, or a reboot: map this boot time to the executor time now
            if self._boot0_s is not None:
                self.reboots += 1
            self._base_s = self.now(wall_s)
            self._boot0_s = boot_s
            self._history.clear()  # the rate estimate carries over a reboot
        elif boot_s <= self._last_boot_s:
            return self.stamp(boot_s)  # re-ordered or repeated: stamped, the clock stays
        self._last_boot_s = boot_s
        self._read_wall_s = wall_s
        self._credited_wall_s = 0.0
        history = self._history
        history.append((wall_s, boot_s))
        while len(history) > 2 and history[0][0] < wall_s - cfg.window_wall_s:
            history.popleft()
        span_wall = wall_s - history[0][0]
        if span_wall >= cfg.min_span_wall_s:
            measured = (boot_s - history[0][1]) / span_wall
            self._rate = min(max(measured, cfg.min_rate), cfg.max_rate)
        return self.stamp(boot_s)

    def now(self, wall_s: float) -> float:
        """Executor time at ``wall_s`` (a reading: it credits the gap since the last one)."""
        if self._boot0_s is None:
            return self._base_s + (wall_s - self._anchor_wall_s)
        gap = wall_s - self._read_wall_s
        if gap > 0.0 and self._owner in (None, threading.get_ident()):
            self._credited_wall_s += min(gap, self.config.max_gap_wall_s)
            self._read_wall_s = wall_s
        rate = min(self._rate, self.config.max_extrapolation_rate)
        return self.stamp(self._last_boot_s) + rate * self._credited_wall_s
