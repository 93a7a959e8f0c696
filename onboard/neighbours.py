"""The neighbour table: sightings from ADS-B, relative sensing and Zenoh, fused by id and age.

Pure: a frozen table in, a frozen table out. Each (source, id) keeps its newest sighting;
sightings older than ``max_age_s`` are dropped. The same aircraft seen by two sources (say
ADS-B and its own Zenoh state) must not repel twice, so positions closer than ``merge_m`` are
merged, keeping the freshest.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from onboard.types import NeighbourObservation
from protocols.document.frames import geodetic_to_link, ned_to_link_vectors
from protocols.document.link import FloatArray, Link


@dataclass(frozen=True)
class NeighbourTable:
    """Newest sighting per ``source:id``."""

    entries: Mapping[str, NeighbourObservation] = field(
        default_factory=lambda: MappingProxyType({})
    )

    def __len__(self) -> int:
        return len(self.entries)


def update(
    table: NeighbourTable,
    observations: Iterable[NeighbourObservation],
    now_s: float,
    *,
    max_age_s: float,
    ignore_keys: frozenset[str] = frozenset(),
) -> NeighbourTable:
    """Insert newer sightings and drop stale ones.

    Parameters
    ----------
    table : NeighbourTable
    observations : iterable of NeighbourObservation
        Arrived since the last update, any order.
    now_s : float
        Current time, s (same clock as the sightings).
    max_age_s : float
        Sightings older than this are dropped, s.
    ignore_keys : frozenset of str
        ``source:id`` keys that are this vehicle itself (its own Zenoh state, its ADS-B out).
    """
    observations = list(observations)
    if not observations and not table.entries:
        return table
    entries = dict(table.entries)
    for obs in observations:
        if obs.key in ignore_keys:
            continue
        old = entries.get(obs.key)
        if old is None or obs.t_s >= old.t_s:
            entries[obs.key] = obs
    fresh = {k: o for k, o in entries.items() if now_s - o.t_s <= max_age_s}
    return NeighbourTable(MappingProxyType(fresh))


def positions_in_link(
    table: NeighbourTable,
    own_q_m: FloatArray,
    link: Link,
    now_s: float,
    *,
    merge_m: float = 1.0,
) -> FloatArray:
    """Neighbour positions in ``link``'s frame at ``now_s``, shape (k, 3), merged across sources.

    Absolute sightings are converted with :func:`protocols.document.frames.geodetic_to_link`;
    relative
    ones are added to own position ``own_q_m`` (own position when the sighting was made is
    approximated by the current one, an error of own speed x sighting age). Sightings with a
    velocity are propagated to ``now_s`` (constant velocity).
    """
    obs = sorted(table.entries.values(), key=lambda o: -o.t_s)  # freshest first for merging
    if not obs:
        return np.zeros((0, 3))
    absolute = [o for o in obs if o.lat_deg is not None]
    relative = [o for o in obs if o.lat_deg is None and o.rel_ned_m is not None]
    parts: list[FloatArray] = []
    ages: list[float] = []
    if absolute:
        q = geodetic_to_link(
            np.array([o.lat_deg for o in absolute]),
            np.array([o.lon_deg for o in absolute]),
            np.array([o.alt_m for o in absolute]),
            link,
        )
        q = np.asarray(q, dtype=np.float64).reshape(-1, 3)
        vel = np.array(
            [o.vel_ned_mps if o.vel_ned_mps is not None else (0.0,) * 3 for o in absolute]
        )
        age = np.array([now_s - o.t_s for o in absolute])
        q = q + np.asarray(ned_to_link_vectors(vel, link)).reshape(-1, 3) * age[:, None]
        parts.append(q)
        ages += list(age)
    if relative:
        rel = np.array([o.rel_ned_m for o in relative], dtype=np.float64)
        q_rel = own_q_m[None, :] + np.asarray(ned_to_link_vectors(rel, link)).reshape(-1, 3)
        parts.append(q_rel)
        ages += [now_s - o.t_s for o in relative]
    q_all = np.concatenate(parts, axis=0)
    order = np.argsort(np.array(ages), kind="stable")
    q_all = q_all[order]
    kept: list[FloatArray] = []
    for q_i in q_all:
        if all(float(np.linalg.norm(q_i - k)) >= merge_m for k in kept):
            kept.append(q_i)
    return np.array(kept, dtype=np.float64).reshape(-1, 3)


def positions_as_floats(
    table: NeighbourTable,
    own_q_m: tuple[float, float, float],
    link: Link,
    now_s: float,
    *,
    merge_m: float = 1.0,
) -> tuple[tuple[float, float, float], ...]:
    """:func:`positions_in_link` as tuples of floats (an executor step's form; nothing to
    convert when the table is empty, the common step)."""
    if not table.entries:
        return ()
    q = positions_in_link(table, np.array(own_q_m), link, now_s, merge_m=merge_m)
    return tuple((x, y, z) for x, y, z in q.tolist())


def sources_seen(table: NeighbourTable) -> set[str]:
    """Sources with at least one fresh sighting."""
    return {o.source for o in table.entries.values()}


class StateOrder:
    """Per-sender order and age of received vehicle states (the Zenoh state path).

    A lossy link duplicates and reorders states, and delays them by varying amounts. Each
    state carries its sender's time stamp ``t_unix_s`` (the time of the telemetry it was
    made from) and a counter ``seq``. :meth:`accept` drops a state that is not newer than
    the newest one seen from its sender (a duplicate or an overtaken one), and says *when*
    the position was valid on the receiver's clock, without trusting the sender's clock:
    the offset ``rx - t_unix_s`` is the clock skew plus the delay; its minimum over the
    last ``window`` states is the skew plus the smallest delay, so a state is dated
    ``t_unix_s + min offset`` (never later than its arrival, never earlier than
    ``max_extra_s`` before it). The neighbour's prediction (:func:`positions_in_link`) then
    covers the time it spent in transit. Not thread-safe: the caller holds its lock.
    """

    def __init__(self, window: int = 64, max_extra_s: float = 1.0) -> None:
        self.window = window
        self.max_extra_s = max_extra_s
        self._last: dict[str, tuple[float, int]] = {}
        self._offsets: dict[str, deque[float]] = {}
        self.stale = 0  # states dropped as duplicate or out of order

    def accept(self, sender: str, t_stamp_s: float, seq: int, rx_s: float) -> float | None:
        """The time (receiver's clock, s) the state's position was valid, or None to drop it.

        A sender whose stamps jump back by more than 10 s (a restart with a stepped clock)
        starts afresh rather than being ignored for that long.
        """
        last = self._last.get(sender)
        if last is not None and (t_stamp_s, seq) <= last and t_stamp_s > last[0] - 10.0:
            self.stale += 1
            return None
        if last is not None and t_stamp_s <= last[0] - 10.0:
            self._offsets.pop(sender, None)
        self._last[sender] = (t_stamp_s, seq)
        offsets = self._offsets.setdefault(sender, deque(maxlen=self.window))
        offsets.append(rx_s - t_stamp_s)
        dated = t_stamp_s + min(offsets)
        return min(max(dated, rx_s - self.max_extra_s), rx_s)


@dataclass
class SightingTally:
    """Neighbour sightings received per ``source:id``, their gaps, and the steps without them.

    The evidence that an executor hears the others (the runner logs :meth:`summary` every few
    seconds): a neighbour missing there is one it never heard; ``missing`` counts the steps at
    which a neighbour heard before was not in the table (so not in the potential field).
    Times are the executor-clock times at which the runner drained the sightings, so a gap
    also grows while the executor itself stalls; ``missing`` does not.
    """

    counts: dict[str, int] = field(default_factory=dict)
    last_s: dict[str, float] = field(default_factory=dict)
    gap_s: dict[str, float] = field(default_factory=dict)  # longest since the last summary
    steps_n: dict[str, int] = field(default_factory=dict)  # steps since the last summary
    missing_n: dict[str, int] = field(default_factory=dict)  # ... without it in the table

    def add(self, observations: Iterable[NeighbourObservation], now_s: float) -> None:
        """Count the sightings drained at ``now_s`` (executor clock, s)."""
        arrived: dict[str, int] = {}
        for obs in observations:
            arrived[obs.key] = arrived.get(obs.key, 0) + 1
        for key, n in arrived.items():
            self.counts[key] = self.counts.get(key, 0) + n
            last = self.last_s.get(key)
            if last is not None:
                self.gap_s[key] = max(self.gap_s.get(key, 0.0), now_s - last)
            self.last_s[key] = now_s

    def step(self, in_table: Iterable[str]) -> None:
        """One executor step whose neighbour table held the ``source:id`` keys ``in_table``."""
        present = set(in_table)
        for key in self.counts:
            self.steps_n[key] = self.steps_n.get(key, 0) + 1
            if key not in present:
                self.missing_n[key] = self.missing_n.get(key, 0) + 1

    def summary(self, now_s: float) -> str:
        """``zenoh:v2 n=412 gap 0.31 s age 0.05 s missing 0/50 steps, ...`` (keys sorted) or
        ``none``: ``n`` counts every sighting so far, ``gap`` is the longest gap between two
        and ``missing`` the steps without it in the table, both since the previous summary
        (which this one starts afresh), ``age`` the time since the last sighting, s."""
        parts = [
            f"{key} n={self.counts[key]} gap {self.gap_s.get(key, 0.0):.2f} s "
            f"age {now_s - self.last_s[key]:.2f} s "
            f"missing {self.missing_n.get(key, 0)}/{self.steps_n.get(key, 0)} steps"
            for key in sorted(self.counts)
        ]
        self.gap_s, self.steps_n, self.missing_n = {}, {}, {}
        return ", ".join(parts) or "none"
