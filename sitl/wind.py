"""Gusty wind: a steady wind plus seeded discrete "1 - cosine" gusts, a pure function of time.

The swarm's physics (:mod:`sitl.models`) carries one spatially uniform wind vector (ENU, m/s)
for every vehicle; :class:`Gusts` says what it is at each simulated time, and
:meth:`sitl.core.Sitl.tick` sets it before each physics step. A gust is the discrete gust of
the flying-qualities standards (MIL-F-8785C's "1 - cosine" shape)::

    w(t) = A / 2 (1 - cos(2 pi (t - t_g) / L))  for t_g <= t <= t_g + L, else 0

along a horizontal direction drawn per gust. Gust onsets are a seeded Poisson process of
mean spacing ``mean_gap_s`` inside ``[start_s, end_s]``; each gust's length L is uniform in
``length_s`` and its peak A is ``peak_mps`` times a uniform draw in [0.5, 1] times the
envelope at its onset, which ramps linearly from 0 at ``start_s`` to 1 over ``ramp_s``
and back to 0 at ``end_s``: conditions worsen, hold, and recover. Gusts may overlap (they
add). Everything is drawn once from ``seed`` when :class:`Gusts` is built, so the same
config gives the same wind at every time, in any order of evaluation.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

from protocols.document.link import FloatArray


@dataclass(frozen=True)
class GustConfig:
    """Where, when and how strong the gusts are (SI units, simulated seconds)."""

    peak_mps: float
    start_s: float = 0.0
    end_s: float = math.inf
    ramp_s: float = 0.0
    mean_gap_s: float = 8.0
    length_s: tuple[float, float] = (6.0, 16.0)
    mean_enu_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    seed: int = 0

    def __post_init__(self) -> None:
        lo, hi = self.length_s
        for name, value in (("peak_mps", self.peak_mps), ("ramp_s", self.ramp_s)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if not self.mean_gap_s > 0.0 or not 0.0 < lo <= hi:
            raise ValueError("mean_gap_s must be > 0 and 0 < length_s[0] <= length_s[1]")
        if not self.start_s <= self.end_s:
            raise ValueError(f"start_s {self.start_s} is after end_s {self.end_s}")


def parse_gusts(
    text: str, *, duration_s: float, seed: int, ramp_s: float | None = None
) -> GustConfig:
    """``PEAK[@START-END]`` (m/s, simulated s) as a :class:`GustConfig`; the ramps in and
    out take ``ramp_s`` each (default a quarter of the window). ``3`` gusts up to 3 m/s over
    the whole run, ``3@60-300`` between 60 s and 300 s. Raises ValueError naming the
    problem."""
    m = re.fullmatch(r"\s*([0-9.]+)\s*(?:@\s*([0-9.]+)\s*-\s*([0-9.]+)\s*)?", text)
    if m is None:
        raise ValueError(f"{text!r}: expected PEAK_MPS[@START_S-END_S], e.g. 3@60-300")
    try:
        peak = float(m.group(1))
        start = float(m.group(2)) if m.group(2) else 0.0
        end = float(m.group(3)) if m.group(3) else duration_s
    except ValueError:
        raise ValueError(f"{text!r}: not numbers") from None
    if not 0.0 < peak <= 20.0:
        raise ValueError(f"{text!r}: the peak gust must be in (0, 20] m/s")
    if not start < end:
        raise ValueError(f"{text!r}: the window must end after it starts")
    ramp = 0.25 * (end - start) if ramp_s is None else float(ramp_s)
    if not 0.0 <= ramp <= 0.5 * (end - start):
        raise ValueError(f"{text!r}: the ramp ({ramp:g} s) must be in [0, half the window]")
    return GustConfig(peak, start, end, ramp_s=ramp, seed=seed)


@dataclass(frozen=True)
class Gusts:
    """The wind of a :class:`GustConfig` at any time: :meth:`at` (ENU, m/s)."""

    config: GustConfig
    onsets_s: FloatArray = field(init=False, repr=False)
    lengths_s: FloatArray = field(init=False, repr=False)
    vectors_mps: FloatArray = field(init=False, repr=False)  # (G, 3): peak times direction

    def __post_init__(self) -> None:
        c = self.config
        rng = np.random.default_rng([c.seed, 0x6775_7374])  # "gust": apart from other streams
        onsets: list[float] = []
        if c.peak_mps > 0.0:
            t = c.start_s
            horizon = min(c.end_s, c.start_s + 86_400.0)  # an open window: one day of gusts
            while True:
                t += float(rng.exponential(c.mean_gap_s))
                if t >= horizon:
                    break
                onsets.append(t)
        g = len(onsets)
        on = np.asarray(onsets, dtype=np.float64)
        lengths = rng.uniform(c.length_s[0], c.length_s[1], size=g)
        heading = rng.uniform(0.0, 2.0 * math.pi, size=g)
        peak = c.peak_mps * rng.uniform(0.5, 1.0, size=g) * self.envelope(on)
        vec = np.zeros((g, 3))
        vec[:, 0] = peak * np.cos(heading)
        vec[:, 1] = peak * np.sin(heading)
        object.__setattr__(self, "onsets_s", on)
        object.__setattr__(self, "lengths_s", lengths)
        object.__setattr__(self, "vectors_mps", vec)

    def envelope(self, t_s: FloatArray | float) -> FloatArray:
        """The gusts' strength (0..1) at ``t_s``: ramps in, holds, ramps out."""
        c = self.config
        t = np.asarray(t_s, dtype=np.float64)
        if c.ramp_s <= 0.0:
            out: FloatArray = ((t >= c.start_s) & (t <= c.end_s)).astype(np.float64)
            return out
        up = np.clip((t - c.start_s) / c.ramp_s, 0.0, 1.0)
        down = np.clip((c.end_s - t) / c.ramp_s, 0.0, 1.0)
        out = np.minimum(up, down)
        return out

    def at(self, t_s: float) -> FloatArray:
        """Wind (3,) at simulated ``t_s``, m/s ENU: the mean plus every gust blowing then."""
        phase = (t_s - self.onsets_s) / self.lengths_s
        live = (phase >= 0.0) & (phase <= 1.0)
        out = np.array(self.config.mean_enu_mps, dtype=np.float64)
        if live.any():
            shape = 0.5 * (1.0 - np.cos(2.0 * math.pi * phase[live]))
            out += shape @ self.vectors_mps[live]
        return out

    def speed_series(self, t_s: FloatArray) -> FloatArray:
        """|wind - mean| (m/s) at each time of ``t_s`` (for plots and reports)."""
        mean = np.asarray(self.config.mean_enu_mps, dtype=np.float64)
        out: FloatArray = np.array([float(np.linalg.norm(self.at(float(t)) - mean)) for t in t_s])
        return out
