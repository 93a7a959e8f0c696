"""Sensing for the SITL: ADS-B reports and relative-position detections of other vehicles.

Pure functions of the swarm's state arrays (local ENU about home, metres, m/s) and an
injected ``numpy.random.Generator``; no clock and no I/O. The MAVLink side (ADSB_VEHICLE,
OBSTACLE_DISTANCE_3D) encodes what these return. Rates and latency are applied by the
caller with :class:`RateGate` and :class:`LatencyQueue`, driven by simulated time.

Noise model: independent Gaussian per axis with standard deviation ``noise_m`` (positions)
and ``noise_vel_mps`` (velocities); a report or detection is lost with probability
``dropout_p``. In :func:`adsb_reports_all` the position and velocity errors belong to the
transmitter (its GPS), so every receiver sees the same error for one broadcast.
Reports are ordered nearest first (ties by index) and cut to ``max_targets``, the way
ArduPilot's ADS-B list keeps the closest ADSB_LIST_MAX vehicles.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from protocols.document.link import FloatArray

IntArray = npt.NDArray[np.int64]
T = TypeVar("T")


@dataclass(frozen=True)
class SensorConfig:
    """One sensor's switch, rate, latency, noise, range and dropout (SI units)."""

    enabled: bool = True
    rate_hz: float = 2.0
    latency_s: float = 0.0
    noise_m: float = 0.0  # std of each position component
    noise_vel_mps: float = 0.0  # std of each velocity component
    range_m: float = 1000.0
    dropout_p: float = 0.0
    max_targets: int | None = None

    def __post_init__(self) -> None:
        if not (self.rate_hz > 0.0 and math.isfinite(self.rate_hz)):
            raise ValueError("rate_hz must be finite and > 0")
        if not (self.range_m > 0.0):
            raise ValueError("range_m must be > 0")
        for name in ("latency_s", "noise_m", "noise_vel_mps"):
            value = getattr(self, name)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"{name} must be finite and >= 0")
        if not 0.0 <= self.dropout_p <= 1.0:
            raise ValueError("dropout_p must be in [0, 1]")
        if self.max_targets is not None and self.max_targets < 0:
            raise ValueError("max_targets must be >= 0")


# ADS-B: uAvionix-class receivers report ~1-5 Hz; ArduPilot ADSB_LIST_MAX default 25.
ADSB_DEFAULT = SensorConfig(
    rate_hz=2.0, latency_s=0.2, noise_m=1.0, noise_vel_mps=0.2, range_m=5000.0, max_targets=25
)
# relative-position sensing (the paper's "relative distance sensing"): short range, fast
OBSTACLE_DEFAULT = SensorConfig(
    rate_hz=10.0, latency_s=0.05, noise_m=0.2, range_m=60.0, dropout_p=0.05, max_targets=None
)


@dataclass(frozen=True)
class AdsbReports:
    """ADS-B reports heard by one receiver: k other vehicles."""

    ids: IntArray  # (k,) vehicle indices
    pos_enu_m: FloatArray  # (k, 3) reported (noisy) absolute positions
    vel_enu_mps: FloatArray  # (k, 3) reported (noisy) ground velocities
    distance_m: FloatArray  # (k,) true distances (used for the range test)


@dataclass(frozen=True)
class Detections:
    """Relative positions of the k other vehicles one vehicle senses."""

    ids: IntArray  # (k,)
    rel_enu_m: FloatArray  # (k, 3) noisy position of the other minus own, ENU
    distance_m: FloatArray  # (k,) true distances


def _in_range(pos: FloatArray, i: int, cfg: SensorConfig) -> tuple[IntArray, FloatArray]:
    d = np.linalg.norm(pos - pos[i], axis=1)
    d[i] = np.inf
    ids = np.flatnonzero(d <= cfg.range_m)
    return _nearest(ids, d[ids], cfg.max_targets)


def _detected(
    pos: FloatArray, i: int, cfg: SensorConfig, rng: np.random.Generator
) -> tuple[IntArray, FloatArray]:
    """The others within range of ``i`` (nearest first) that survive the dropouts."""
    ids, d = _in_range(pos, i, cfg)
    keep = _keep(ids.size, cfg, rng)
    return ids[keep], d[keep]


def _nearest(ids: IntArray, d: FloatArray, k: int | None) -> tuple[IntArray, FloatArray]:
    order = np.lexsort((ids, d))  # nearest first, ties by index: deterministic
    if k is not None:
        order = order[:k]
    return ids[order].astype(np.int64), d[order]


def _keep(n: int, cfg: SensorConfig, rng: np.random.Generator) -> npt.NDArray[np.bool_]:
    if cfg.dropout_p <= 0.0:
        return np.ones(n, dtype=bool)
    keep: npt.NDArray[np.bool_] = rng.random(n) >= cfg.dropout_p
    return keep


def _noise(shape: tuple[int, ...], std: float, rng: np.random.Generator) -> FloatArray:
    if std <= 0.0:
        return np.zeros(shape)
    out: FloatArray = rng.normal(0.0, std, size=shape)
    return out


def adsb_reports(
    pos_enu_m: FloatArray,
    vel_enu_mps: FloatArray,
    i: int,
    cfg: SensorConfig,
    rng: np.random.Generator,
) -> AdsbReports:
    """ADS-B reports that vehicle ``i`` hears from every other vehicle within ``cfg.range_m``.

    Parameters
    ----------
    pos_enu_m, vel_enu_mps : (N, 3) arrays
        True positions (m) and ground velocities (m/s) of all vehicles.
    i : int
        The receiver.
    cfg : SensorConfig
        Range, noise, dropout and ``max_targets``; ``enabled=False`` gives no reports.
    rng : numpy Generator
        Source of noise and dropouts (draws only for the reports in range).
    """
    pos = np.asarray(pos_enu_m, dtype=np.float64)
    vel = np.asarray(vel_enu_mps, dtype=np.float64)
    if not cfg.enabled:
        return _empty_adsb()
    ids, d = _detected(pos, i, cfg, rng)
    k = ids.size
    return AdsbReports(
        ids,
        pos[ids] + _noise((k, 3), cfg.noise_m, rng),
        vel[ids] + _noise((k, 3), cfg.noise_vel_mps, rng),
        d,
    )


def adsb_reports_all(
    pos_enu_m: FloatArray,
    vel_enu_mps: FloatArray,
    cfg: SensorConfig,
    rng: np.random.Generator,
    receivers: npt.ArrayLike | None = None,
) -> list[AdsbReports]:
    """ADS-B reports for several receivers from one round of broadcasts (one KD-tree query).

    Each transmitter's broadcast carries one position and velocity error, shared by every
    receiver; dropouts are per (receiver, transmitter) pair. ``receivers`` defaults to all
    vehicles; the result is in the order of ``receivers``.
    """
    pos = np.asarray(pos_enu_m, dtype=np.float64)
    vel = np.asarray(vel_enu_mps, dtype=np.float64)
    n = pos.shape[0]
    rx = np.arange(n) if receivers is None else np.asarray(receivers, dtype=np.int64)
    if not cfg.enabled or n == 0:
        return [_empty_adsb() for _ in range(rx.size)]
    sent_pos = pos + _noise((n, 3), cfg.noise_m, rng)
    sent_vel = vel + _noise((n, 3), cfg.noise_vel_mps, rng)
    row, ids, d = _pairs(pos, rx, cfg)
    keep = _keep(ids.size, cfg, rng)
    row, ids, d = row[keep], ids[keep], d[keep]
    cuts = _cuts(row, rx.size)
    p_all, v_all = sent_pos[ids], sent_vel[ids]
    return [
        AdsbReports(ids[a:b], p_all[a:b], v_all[a:b], d[a:b])
        for a, b in itertools.pairwise(cuts.tolist())
    ]


def obstacle_relative(
    pos_enu_m: FloatArray, i: int, cfg: SensorConfig, rng: np.random.Generator
) -> Detections:
    """Noisy relative positions (ENU, m) of the other vehicles within ``cfg.range_m`` of ``i``.

    The range test uses the true distance; each detection is dropped with ``dropout_p``;
    the survivors get independent N(0, noise_m^2) noise per axis. Convert to the body FRD
    frame of OBSTACLE_DISTANCE_3D with :func:`enu_to_body_frd`.
    """
    pos = np.asarray(pos_enu_m, dtype=np.float64)
    if not cfg.enabled:
        return _empty_detections()
    ids, d = _detected(pos, i, cfg, rng)
    return Detections(ids, pos[ids] - pos[i] + _noise((ids.size, 3), cfg.noise_m, rng), d)


def obstacle_relative_all(
    pos_enu_m: FloatArray,
    cfg: SensorConfig,
    rng: np.random.Generator,
    receivers: npt.ArrayLike | None = None,
) -> list[Detections]:
    """:func:`obstacle_relative` for several vehicles with one KD-tree query."""
    pos = np.asarray(pos_enu_m, dtype=np.float64)
    n = pos.shape[0]
    rx = np.arange(n) if receivers is None else np.asarray(receivers, dtype=np.int64)
    if not cfg.enabled or n == 0:
        return [_empty_detections() for _ in range(rx.size)]
    row, ids, d = _pairs(pos, rx, cfg)
    keep = _keep(ids.size, cfg, rng)
    row, ids, d = row[keep], ids[keep], d[keep]
    rel = pos[ids] - pos[rx[row]] + _noise((ids.size, 3), cfg.noise_m, rng)
    cuts = _cuts(row, rx.size)
    return [Detections(ids[a:b], rel[a:b], d[a:b]) for a, b in itertools.pairwise(cuts.tolist())]


def _pairs(
    pos: FloatArray, rx: IntArray, cfg: SensorConfig
) -> tuple[IntArray, IntArray, FloatArray]:
    """Every (receiver row, other vehicle, distance) within range, vectorised.

    Sorted by receiver row, then distance, then index, and cut to ``max_targets`` per row:
    the same lists :func:`_in_range` gives one receiver at a time.
    """
    n = pos.shape[0]
    tree = cKDTree(pos)
    row_of = np.full(n, -1, dtype=np.int64)
    row_of[rx] = np.arange(rx.size)
    if cfg.max_targets is not None and cfg.max_targets + 1 < n:
        # k nearest per receiver straight from the tree (ties exactly at the cut are broken by
        # the tree, deterministically); self is among them at distance 0
        k = cfg.max_targets + 1
        _, idx = tree.query(pos[rx], k=k, distance_upper_bound=cfg.range_m)
        row = np.repeat(np.arange(rx.size, dtype=np.int64), k)
        dst = idx.reshape(-1).astype(np.int64)
        ok = (dst < n) & (dst != rx[row])
        row, dst = row[ok], dst[ok]
        src = rx[row]
    else:
        pairs = tree.query_pairs(cfg.range_m, output_type="ndarray")
        src = np.concatenate([pairs[:, 0], pairs[:, 1]]).astype(np.int64)
        dst = np.concatenate([pairs[:, 1], pairs[:, 0]]).astype(np.int64)
        row = row_of[src]
        heard = row >= 0
        row, dst, src = row[heard], dst[heard], src[heard]
    d = np.linalg.norm(pos[dst] - pos[src], axis=1)
    order = np.lexsort((dst, d, row))
    row, dst, d = row[order], dst[order], d[order]
    if cfg.max_targets is not None:
        starts = _cuts(row, rx.size)[:-1]
        rank = np.arange(row.size) - starts[row]
        keep = rank < cfg.max_targets
        row, dst, d = row[keep], dst[keep], d[keep]
    return row, dst, d


def _cuts(row: IntArray, n_rows: int) -> IntArray:
    """Start offsets of each row in a row-sorted array, plus the total (n_rows + 1,)."""
    cuts: IntArray = np.zeros(n_rows + 1, dtype=np.int64)
    np.cumsum(np.bincount(row, minlength=n_rows), out=cuts[1:])
    return cuts


def _empty_adsb() -> AdsbReports:
    return AdsbReports(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))


def _empty_detections() -> Detections:
    return Detections(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0))


def enu_to_ned(vectors_enu: npt.ArrayLike) -> FloatArray:
    """ENU vectors (..., 3) -> NED (north, east, down)."""
    v = np.asarray(vectors_enu, dtype=np.float64)
    out: FloatArray = np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)
    return out


def enu_to_body_frd(
    vectors_enu: npt.ArrayLike, yaw_enu_rad: float, pitch_rad: float = 0.0, roll_rad: float = 0.0
) -> FloatArray:
    """Rotate ENU vectors (k, 3) into the body FRD frame (forward, right, down).

    ``yaw_enu_rad`` is CCW from east (compass yaw psi = pi/2 - yaw); pitch (nose up) and roll
    (right wing down) are the usual aerospace 3-2-1 Euler angles.
    """
    psi = math.pi / 2.0 - yaw_enu_rad
    cps, sps = math.cos(psi), math.sin(psi)
    cth, sth = math.cos(pitch_rad), math.sin(pitch_rad)
    cph, sph = math.cos(roll_rad), math.sin(roll_rad)
    # direction cosine matrix NED -> body for 3-2-1 (yaw, pitch, roll)
    dcm = np.array(
        [
            [cth * cps, cth * sps, -sth],
            [sph * sth * cps - cph * sps, sph * sth * sps + cph * cps, sph * cth],
            [cph * sth * cps + sph * sps, cph * sth * sps - sph * cps, cph * cth],
        ]
    )
    out: FloatArray = enu_to_ned(vectors_enu) @ dcm.T
    return out


class LatencyQueue(Generic[T]):
    """Delivers items ``latency_s`` of simulated time after they were measured (FIFO)."""

    def __init__(self, latency_s: float) -> None:
        if not (latency_s >= 0.0 and math.isfinite(latency_s)):
            raise ValueError("latency_s must be finite and >= 0")
        self.latency_s = float(latency_s)
        self._items: deque[tuple[float, T]] = deque()

    def push(self, measured_s: float, item: T) -> None:
        """Queue ``item`` measured at simulated time ``measured_s`` (s)."""
        self._items.append((measured_s + self.latency_s, item))

    def pop_ready(self, now_s: float) -> list[T]:
        """Items due at ``now_s`` (release time <= now), oldest first."""
        out = []
        while self._items and self._items[0][0] <= now_s:
            out.append(self._items.popleft()[1])
        return out

    def __len__(self) -> int:
        return len(self._items)


class RateGate:
    """True once per period of ``rate_hz`` in simulated time; missed periods are skipped.

    Sample k is due at ``phase_s + k / rate_hz``; counting k keeps the schedule exact.
    """

    def __init__(self, rate_hz: float, phase_s: float = 0.0) -> None:
        if not (rate_hz > 0.0 and math.isfinite(rate_hz)):
            raise ValueError("rate_hz must be finite and > 0")
        self.period_s = 1.0 / rate_hz
        self.phase_s = float(phase_s)
        self._k = 0

    def due(self, now_s: float) -> bool:
        """Whether a sample is due at ``now_s``; if so, schedule the next one after now."""
        if now_s + 1e-9 < self.phase_s + self._k * self.period_s:
            return False
        self._k = math.floor((now_s - self.phase_s) / self.period_s + 1e-9) + 1
        return True
