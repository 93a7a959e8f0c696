"""A seeded model of a bad radio link: loss, delay with jitter, duplication and reordering.

Pure: no clock, no socket. The transports that inject faults (``sitl.udp_io`` on the MAVLink
path, ``onboard.zenoh_io`` on the Zenoh state path) pass every packet with its arrival time to
:meth:`FaultModel.admit` and deliver what it returns at the times it says.

Per packet, in this order (one random draw each, so a seed and the sequence of calls decide
everything):

1. **loss**: dropped with probability ``loss``;
2. **duplication**: with probability ``duplicate`` a second copy follows, with its own delay;
3. **delay with jitter**: each copy is delivered ``delay_ms + U(0, jitter_ms)`` after arrival
   (uniform: a bounded spread of mean ``jitter_ms / 2``, no negative delays to clip). Jitter
   alone already reorders packets that arrive closer together than ``jitter_ms``;
4. **reorder**: with probability ``reorder`` a copy is *held back* until the next packet of the
   stream has been scheduled and is delivered just after it (``hold_max_ms`` bounds the wait
   when no next packet comes: :meth:`FaultModel.release`). This is a separate knob because
   jitter never swaps packets spaced wider than ``jitter_ms`` (a 20 Hz telemetry stream under
   50 ms of jitter stays in order); ``reorder`` swaps neighbours whatever their spacing.

Times are seconds on whatever clock the caller uses (the demo's shims use simulated time, so
a 50 ms jitter is 50 simulated ms at any speed-up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

from protocols.errors import UserError

P = TypeVar("P")

#: a held-back packet is delivered this long after the packet it lets pass, s
_AFTER_S = 1e-6


class FaultConfigError(UserError, ValueError):
    """A fault setting outside its range (one line at the command line)."""


@dataclass(frozen=True)
class FaultConfig:
    """What the link does to packets; every field 0 is a perfect link.

    Attributes
    ----------
    loss, duplicate, reorder : float
        Probabilities in [0, 1] per packet.
    delay_ms, jitter_ms : float
        Fixed delay and the width of the uniform extra delay, ms (>= 0, finite).
    hold_max_ms : float
        Longest a reordered packet waits for a successor, ms (> 0).
    seed : int
        Seed of the draws (with the stream key of :class:`FaultModel`).
    """

    loss: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    hold_max_ms: float = 200.0
    seed: int = 0

    def __post_init__(self) -> None:
        problems = []
        for name in ("loss", "duplicate", "reorder"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and 0.0 <= float(value) <= 1.0):
                problems.append(f"{name} must be a probability in [0, 1], not {value!r}")
        for name in ("delay_ms", "jitter_ms", "hold_max_ms"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0.0):
                problems.append(f"{name} must be a finite number >= 0, not {value!r}")
        if not problems and self.hold_max_ms == 0.0:
            problems.append("hold_max_ms must be > 0")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            problems.append(f"seed must be an integer >= 0, not {self.seed!r}")
        if problems:
            raise FaultConfigError("fault injection: " + "; ".join(problems))

    @property
    def active(self) -> bool:
        """Whether the link does anything to packets."""
        return any((self.loss, self.delay_ms, self.jitter_ms, self.duplicate, self.reorder))

    def describe(self) -> str:
        """``loss 0.2, jitter 50 ms, ...`` for log lines and reports."""
        parts = [
            f"loss {self.loss:g}" if self.loss else "",
            f"delay {self.delay_ms:g} ms" if self.delay_ms else "",
            f"jitter {self.jitter_ms:g} ms" if self.jitter_ms else "",
            f"duplicate {self.duplicate:g}" if self.duplicate else "",
            f"reorder {self.reorder:g}" if self.reorder else "",
        ]
        text = ", ".join(p for p in parts if p)
        return f"{text} (seed {self.seed})" if text else "none"


@dataclass
class FaultCounters:
    """What a model did so far (packets)."""

    admitted: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    delivered: int = 0  # copies scheduled for delivery (admitted - dropped + duplicated)
    delay_sum_s: float = 0.0  # over delivered copies, for the mean
    delay_max_s: float = 0.0

    def add(self, other: FaultCounters) -> FaultCounters:
        """The sum of two counters (for totals over several streams)."""
        return FaultCounters(
            self.admitted + other.admitted,
            self.dropped + other.dropped,
            self.duplicated + other.duplicated,
            self.reordered + other.reordered,
            self.delivered + other.delivered,
            self.delay_sum_s + other.delay_sum_s,
            max(self.delay_max_s, other.delay_max_s),
        )

    def to_document(self) -> dict[str, float]:
        mean = self.delay_sum_s / self.delivered if self.delivered else 0.0
        return {
            "admitted": self.admitted,
            "dropped": self.dropped,
            "duplicated": self.duplicated,
            "reordered": self.reordered,
            "delivered": self.delivered,
            "loss_fraction": round(self.dropped / self.admitted, 5) if self.admitted else 0.0,
            "delay_mean_ms": round(1e3 * mean, 3),
            "delay_max_ms": round(1e3 * self.delay_max_s, 3),
        }


class FaultModel(Generic[P]):
    """One direction of one link under ``config``.

    Parameters
    ----------
    config : FaultConfig
    stream : tuple of int
        Distinguishes independent links with the same seed (vehicle index, direction, ...):
        the draws come from ``SeedSequence([seed, *stream])``.
    """

    def __init__(self, config: FaultConfig, stream: tuple[int, ...] = ()) -> None:
        self.config = config
        self.counters = FaultCounters()
        self._rng = np.random.default_rng(np.random.SeedSequence([config.seed, *stream]))
        self._delay_s = config.delay_ms * 1e-3
        self._jitter_s = config.jitter_ms * 1e-3
        self._hold_max_s = config.hold_max_ms * 1e-3
        self._held: list[tuple[float, float, P]] = []  # (arrival, own delivery time, packet)

    @property
    def holding(self) -> bool:
        """Whether a reordered packet waits for its successor (see :meth:`release`)."""
        return bool(self._held)

    def _schedule(self, t_s: float) -> float:
        jitter = self._jitter_s * float(self._rng.random()) if self._jitter_s > 0 else 0.0
        return t_s + self._delay_s + jitter

    def _count(self, t_s: float, at_s: float) -> None:
        c = self.counters
        c.delivered += 1
        c.delay_sum_s += at_s - t_s
        c.delay_max_s = max(c.delay_max_s, at_s - t_s)

    def admit(self, t_s: float, packet: P) -> list[tuple[float, P]]:
        """The deliveries caused by ``packet`` arriving at ``t_s``: (time, packet) pairs.

        Every time is >= ``t_s``. The list may be empty (lost, or held back for reordering),
        hold two copies (duplicated), and include an earlier packet that was held back and
        now follows this one.
        """
        cfg, c, rng = self.config, self.counters, self._rng
        expired = self.release(t_s)  # held past hold_max_ms: out before this one
        c.admitted += 1
        if cfg.loss > 0 and float(rng.random()) < cfg.loss:
            c.dropped += 1
            return []
        copies = 1
        if cfg.duplicate > 0 and float(rng.random()) < cfg.duplicate:
            copies = 2
            c.duplicated += 1
        out: list[tuple[float, P]] = []
        hold: list[tuple[float, float, P]] = []
        for _ in range(copies):
            at = self._schedule(t_s)
            if cfg.reorder > 0 and float(rng.random()) < cfg.reorder:
                hold.append((t_s, at, packet))
                c.reordered += 1
            else:
                out.append((at, packet))
                self._count(t_s, at)
        if out and self._held:
            last = max(at for at, _ in out)
            for arrived, own, held in self._held:
                at = max(own, last + _AFTER_S)
                out.append((at, held))
                self._count(arrived, at)
            self._held = []
        self._held += hold
        out = expired + out
        out.sort(key=lambda d: d[0])
        return out

    def release(self, t_s: float) -> list[tuple[float, P]]:
        """Held-back packets whose ``hold_max_ms`` has run out by ``t_s`` (no successor came)."""
        limit = self._hold_max_s - 1e-9  # a timer set for hold_max_ms may fire a hair early
        due = [h for h in self._held if t_s - h[0] >= limit]
        if not due:
            return []
        self._held = [h for h in self._held if t_s - h[0] < limit]
        out = []
        for arrived, own, packet in due:
            at = max(own, arrived + self._hold_max_s)
            out.append((at, packet))
            self._count(arrived, at)
        return out


def total(counters: list[FaultCounters]) -> FaultCounters:
    """The sum of several streams' counters."""
    result = FaultCounters()
    for c in counters:
        result = result.add(c)
    return result
