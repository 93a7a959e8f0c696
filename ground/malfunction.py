"""Does a vehicle fly its link's protocol? A robust test on its own state track.

The statistic is the velocity change the APF law does not explain. Over a window of W
seconds of the vehicle's samples (t_k, p_k, u_k), with u_k the law's acceleration for its
state and its neighbours' at t_k (protocols.control.apf.acceleration),

    r = (p(t) - p(t - W)) - ∫ u dt        (trapezoid over the samples)

Integrating the law instead of differentiating the track keeps the noise of velocity
differences out (no 1/dt gain), so |r|/W needs no filtering. A compliant vehicle whose
autopilot follows u with a lag tau leaves about tau |du/dt| ≈ tau K |u| of it; one that
ignores the law (holds its speed off v_hat, turns away) leaves |mean u|, which grows with its
velocity error, which the law would have shrunk at rate K. The vehicle is flagged when

    |r| / W > abs_mps2 + rel * mean|u|

holds at every sample for ``hold_s`` (one noisy window is not an episode); once flagged it
stays flagged until the residual drops below ``release`` times the limit (hysteresis, so a
persistent fault is one episode). Because a real autopilot follows u with a lag (ArduPlane's
airspeed loop takes seconds), u is also passed through first-order lags ``lags_s`` and the
lag that explains the track best is used: a vehicle is compliant if *some* plausible lag of
the law explains its motion. Windows where the
law asks more than an airframe gives (max |u| > ``max_command_mps2``, e.g. right after an
entry far from v_hat) are not judged, because there a compliant vehicle saturates. The track
restarts when the vehicle changes link, or its samples have a gap longer than ``max_gap_s``.

:class:`MotionTrack` is the test on one vehicle, written to be read; the monitor runs it on
every vehicle at once with :class:`ground.monitor.tracks.TrackBank`, which gives the same
verdicts (tests/ground/test_monitor_tracks.py compares them sample by sample).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from protocols.document.link import FloatArray


@dataclass(frozen=True)
class MalfunctionCriterion:
    """Thresholds of the test; times are the vehicle's own (its states' ``t_unix_s``)."""

    window_s: float = 3.0
    hold_s: float = 1.0
    abs_mps2: float = 0.25
    rel: float = 0.25
    max_command_mps2: float = 3.0
    max_gap_s: float = 2.0
    #: actuation lags (first order, s) a compliant autopilot may have; 0 = none
    lags_s: tuple[float, ...] = (0.0, 1.0, 2.0, 4.0)
    #: once flagged, the episode lasts until the residual is below this share of the limit
    release: float = 0.7


@dataclass(frozen=True)
class Verdict:
    """The outcome of one judged window."""

    residual_mps2: float
    limit_mps2: float
    span_s: float
    dv_mps: float
    explained_mps: float
    sustained: bool


class MotionTrack:
    """The samples of one vehicle in one link, and the running judgement."""

    def __init__(self, link_id: str, criterion: MalfunctionCriterion) -> None:
        self.link_id = link_id
        self.criterion = criterion
        self._samples: deque[tuple[float, FloatArray, FloatArray, FloatArray]] = deque()
        self._lagged: FloatArray | None = None  # (n_lags, 3) u through each candidate lag
        self._flagged_since: float | None = None
        self._alerting = False

    def continues(self, link_id: str, t_s: float) -> bool:
        """Whether a sample at ``t_s`` in ``link_id`` belongs to this track."""
        if link_id != self.link_id:
            return False
        return not self._samples or t_s - self._samples[-1][0] <= self.criterion.max_gap_s

    def add(self, t_s: float, p_mps: FloatArray, u_mps2: FloatArray) -> Verdict | None:
        """Add a sample (time s, velocity m/s, law's acceleration m/s^2, link frame).

        Returns the verdict on the window ending here, or None when it is not judged (too
        short, out of order, or the law saturates an airframe).
        """
        c = self.criterion
        if self._samples and t_s <= self._samples[-1][0]:
            return None
        u = np.array(u_mps2, dtype=np.float64)
        lags = np.array(c.lags_s, dtype=np.float64)
        if self._lagged is None or not self._samples:
            self._lagged = np.tile(u, (len(lags), 1))
        else:
            dt = t_s - self._samples[-1][0]
            with np.errstate(divide="ignore"):
                gain = np.where(lags > 0, 1.0 - np.exp(-dt / np.maximum(lags, 1e-12)), 1.0)
            self._lagged = self._lagged + gain[:, None] * (u - self._lagged)
        self._samples.append((t_s, np.array(p_mps, dtype=np.float64), u, self._lagged.copy()))
        while t_s - self._samples[0][0] > c.window_s:
            self._samples.popleft()
        span = t_s - self._samples[0][0]
        if span < 0.8 * c.window_s:
            return None
        ts = np.array([s[0] for s in self._samples])
        us = np.array([s[2] for s in self._samples])
        u_norm = np.linalg.norm(us, axis=1)
        if u_norm.max() > c.max_command_mps2:
            self._flagged_since, self._alerting = None, False
            return None
        # the velocity change each candidate lag of the law explains; the best one counts
        lagged = np.array([s[3] for s in self._samples])  # (k, n_lags, 3)
        explained_all = np.trapezoid(lagged, ts, axis=0)  # (n_lags, 3)
        dv = self._samples[-1][1] - self._samples[0][1]
        misses = np.linalg.norm(dv - explained_all, axis=1)
        best = int(np.argmin(misses))
        explained = explained_all[best]
        residual = float(misses[best]) / span
        limit = c.abs_mps2 + c.rel * float(u_norm.mean())
        threshold = c.release * limit if self._alerting else limit
        if residual <= threshold:
            self._flagged_since, self._alerting = None, False
        elif self._flagged_since is None:
            self._flagged_since = t_s
        sustained = self._flagged_since is not None and t_s - self._flagged_since >= c.hold_s
        self._alerting = sustained
        return Verdict(
            residual,
            limit,
            span,
            float(np.linalg.norm(dv)),
            float(np.linalg.norm(explained)),
            sustained,
        )
