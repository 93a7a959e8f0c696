"""The ground monitor: live per-link metrics and the alerts of issue 5 item 3, in one pass.

The clock is the ``now`` passed to every call (ground time, for staleness and admission),
while the dynamics use each state's own ``t_unix_s`` (so a SITL running faster than real time
is judged in its own time).

Per tick, every fresh vehicle's lat/lon/alt and NED velocity are converted once to ECEF
(exact), and each vehicle into the frame of the one link it is judged in by that link's
rotation and offset (:class:`protocols.document.link_table.LinkTable`; the vehicle's own
``q_link_m`` is not trusted). The link is the one its state claims if it is inside that
link's closed tube or between its entrance and exit (through a wall is a C3 violation, not a
goodbye), else the first link, in the network's order, whose tube holds it (candidates from
the links' ECEF boxes). Over the vehicles *inside* each link the monitor computes min pairwise
separation, min and max speed |p|, min wall distance d_in and H, all links in one call each
(:mod:`protocols.control.many_links`). So a tick costs O(vehicles), not vehicles x links.
Alerts, one per episode (:class:`~ground.alerts.AlertBook`):

* ``separation`` (C1): |q_ij| < d_min, one alert for each of the two vehicles;
* ``speed`` (C2): |p_i| outside [v_min, v_max] (design.md erratum 4);
* ``boundary`` (C3): some d_in < d_b_min;
* ``rogue``: inside a link without a grant for it (slot - tolerance <= now), and not handed
  over from a link it was authorised in whose ``next`` lists this one;
* ``stale``: no state for ``stale_after_s`` of ground time (unless it said EXITED);
* ``malfunction``: the vehicle's velocity changes in a way the APF law does not explain,
  for a sustained window (:mod:`ground.malfunction` documents the criterion,
  :mod:`ground.monitor.tracks` runs it on every vehicle at once); the law is taken on
  simultaneous positions, every vehicle's last state (lost or late ones too) carried at
  constant velocity to the newest one's time, every fresh vehicle (in any link or none) a
  neighbour.

A ground shard (``skylane ground --links``) judges only the links it owns (``owned``): every
vehicle it hears is assigned over the whole network's links as above (so two shards assign a
vehicle alike), and one inside another shard's link is a neighbour (of the law's
neighbours), counts as authorised there (a hand-over from it into an owned link is no rogue
entry) and is never this shard's separation, speed, boundary, rogue, malfunction or stale
case. A separation is judged between two vehicles inside the same link, so exactly one shard,
that link's owner, alerts a pair.

The alerts, metrics and views are those of the monitor before (link by link, kept as
``tests/ground/reference_monitor.py``); tests/ground/test_monitor_equivalence.py replays the
same states into both.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from dataclasses import replace
from typing import Any

import numpy as np

from protocols import Link
from protocols.control.many_links import (
    acceleration_in_own_links,
    energy_per_link,
    nearest_in_link,
    neighbour_pairs,
    same_link_pairs,
)
from protocols.document.frames import geodetic_to_ecef, geodetic_to_link, ned_to_link_vectors
from protocols.document.link import FloatArray
from protocols.document.link_table import LinkTable, ecef_velocities
from protocols.wire.state import VehicleState

from ..alerts import Alert, AlertBook
from .alerting import admitted, conditions, malfunctions, stale_alert
from .rows import ALT, LAT, LON, RX, VD, VN, T, VehicleRows
from .tracks import TrackBank
from .types import LinkMetrics, MonitorConfig, Snapshot, VehicleView

IntArray = np.ndarray[Any, np.dtype[np.intp]]


class Monitor:
    """Watches every vehicle of one network.

    Parameters
    ----------
    links : mapping of id to Link
        The links as currently broadcast (replace with :meth:`set_links` after a swap).
    config : MonitorConfig
    owned : collection of link ids, optional
        The links this monitor judges (a ground shard's); default every link.
    """

    def __init__(
        self,
        links: Mapping[str, Link],
        config: MonitorConfig | None = None,
        owned: Collection[str] | None = None,
    ) -> None:
        self.config = config or MonitorConfig()
        self.owned = None if owned is None else frozenset(owned)
        c = self.config
        self._criterion = replace(c.malfunction, max_gap_s=2.0 * c.stale_after_s + 1.0)
        self.book = AlertBook(c.clear_after_s)
        self._rows = VehicleRows()
        self._tracks = TrackBank(self._criterion, self._rows.capacity)
        self._grants: dict[tuple[str, str], float] = {}  # (vehicle, link) -> slot time
        self._resumed: set[tuple[str, str]] = set()  # grants kept through a restart
        self._retired_ok: dict[str, tuple[int, float]] = {}  # forgotten vehicles' last ok
        self._names: list[str] = []  # interned link ids (never shrinks)
        self._interned: dict[str, int] = {}
        self._now = 0.0
        self._links: dict[str, Link] = {}
        self._metrics: dict[str, LinkMetrics] = {}
        self._install(links)
        self._metrics = {lid: _empty(lk) for lid, lk in self._links.items()}

    # -- inputs -------------------------------------------------------------------------

    def _intern(self, link_id: str) -> int:
        k = self._interned.get(link_id)
        if k is None:
            k = self._interned[link_id] = len(self._names)
            self._names.append(link_id)
        return k

    def _install(self, links: Mapping[str, Link]) -> None:
        self._links = dict(links)
        self._ids = list(self._links)
        self._position = {lid: k for k, lid in enumerate(self._ids)}
        self._table = LinkTable.of(list(self._links.values()))
        interned = np.array([self._intern(lid) for lid in self._ids], dtype=np.intp)
        self._interned_of_pos = interned
        self._pos_of_interned = np.full(len(self._names), -1, dtype=np.intp)
        self._pos_of_interned[interned] = np.arange(len(interned))
        owned = self.owned
        self._owned_pos = np.array(
            [owned is None or lid in owned for lid in self._ids] + [False], dtype=bool
        )  # by position; the last entry (index -1) is "in no link"
        rows = self._rows
        for row in np.flatnonzero(rows.used):
            state = rows.states[row]
            assert state is not None
            rows.claim[row] = self._position.get(state.link, -1)

    def set_links(self, links: Mapping[str, Link]) -> None:
        """Judge by new protocols from now on (tracks restart: the law changed)."""
        self._install(links)
        self._tracks.clear()
        self._metrics = {lid: self._metrics.get(lid, _empty(lk)) for lid, lk in self._links.items()}

    def ingest(self, state: VehicleState, now: float) -> bool:
        """Take one decoded state received at ground time ``now``; False if it was older."""
        rows = self._rows
        row = rows.row_of.get(state.vehicle)
        if row is not None:
            known = rows.states[row]
            assert known is not None
            newer = state.seq > known.seq or state.t_unix_s > known.t_unix_s + 1.0
            if not newer:
                return False
        else:
            row = rows.new_row(state.vehicle)
            self._tracks.ensure_rows(rows.capacity)
            self._tracks.drop(np.array([row]))
            ok = self._retired_ok.pop(state.vehicle, None)
            if ok is not None:
                rows.ok_link[row], rows.ok_time[row] = ok
        rows.put(row, state, now, self._position.get(state.link, -1))
        return True

    def authorise(
        self, vehicle: str, link_id: str, slot_unix_s: float, *, resumed: bool = False
    ) -> None:
        """Record an admission grant: ``vehicle`` may be inside ``link_id`` from its slot.

        ``resumed``: a grant taken back from the journal after a restart; the vehicle may
        have entered on time long ago, so being inside later than the slot's tolerance is
        not a rogue entry (this ground did not see it enter)."""
        self._grants[(vehicle, link_id)] = slot_unix_s
        if resumed:
            self._resumed.add((vehicle, link_id))

    # -- queries ------------------------------------------------------------------------

    def hamiltonian(self, link_id: str) -> float:
        """H of the vehicles inside ``link_id`` at the last tick (0 when empty)."""
        h = self._metrics[link_id].hamiltonian if link_id in self._metrics else 0.0
        return 0.0 if math.isnan(h) else h

    def state_in(self, vehicle: str, link_id: str) -> tuple[FloatArray, FloatArray] | None:
        """A vehicle's last position (m) and velocity (m/s) in ``link_id``'s frame."""
        row = self._rows.row_of.get(vehicle)
        link = self._links.get(link_id)
        if row is None or link is None:
            return None
        s = self._rows.states[row]
        assert s is not None
        lat, lon, alt = np.array([s.lat_deg]), np.array([s.lon_deg]), np.array([s.alt_m])
        vel = np.array([s.vel_ned_mps], dtype=np.float64).reshape(-1, 3)
        q = geodetic_to_link(lat, lon, alt, link).reshape(-1, 3)
        p = ned_to_link_vectors(vel, link, lat_deg=lat, lon_deg=lon).reshape(-1, 3)
        return q[0], p[0]

    def flying_in(self, vehicle: str) -> str:
        """The link ``vehicle`` is inside with its authorisation, as of the last tick, else
        ``""`` (an executor restarted in flight asks again: its grant still stands)."""
        rows = self._rows
        row = rows.row_of.get(vehicle)
        if row is None or not rows.authorised[row] or self._stale(row):
            return ""
        return self._name(int(rows.link[row]))

    def metrics(self, link_id: str) -> LinkMetrics:
        return self._metrics[link_id]

    def in_view(self) -> int:
        """How many vehicles sent a state within ``stale_after_s`` (as of the last tick)."""
        rows = self._rows
        fresh = rows.used & (self._now - rows.num[:, RX] <= self.config.stale_after_s)
        return int(np.count_nonzero(fresh))

    def _judges(self, link_id: str) -> bool:
        return self.owned is None or link_id in self.owned

    def states(self) -> dict[str, VehicleState]:
        """Every known vehicle's last state (in the order they were first seen)."""
        rows = self._rows
        out: dict[str, VehicleState] = {}
        for row in rows.in_order(rows.used):
            state = rows.states[row]
            assert state is not None
            out[rows.vid[row]] = state
        return out

    def snapshot(self) -> Snapshot:
        rows = self._rows
        views = []
        for vid in sorted(rows.row_of):
            row = rows.row_of[vid]
            s = rows.states[row]
            assert s is not None
            views.append(
                VehicleView(
                    vid,
                    self._name(int(rows.link[row])),
                    s.link,
                    s.state,
                    float(np.linalg.norm(s.vel_ned_mps)),
                    self._now - float(rows.num[row, RX]),
                    self._stale(row),
                    bool(rows.authorised[row]),
                )
            )
        links = tuple(m for lid, m in self._metrics.items() if self._judges(lid))
        return Snapshot(self._now, links, tuple(views), tuple(self.book.history[-20:]))

    def _name(self, interned: int) -> str:
        return self._names[interned] if interned >= 0 else ""

    def _stale(self, row: int) -> bool:
        return bool(self._now - self._rows.num[row, RX] > self.config.stale_after_s)

    # -- the tick -----------------------------------------------------------------------

    def tick(self, now: float) -> list[Alert]:
        """Recompute everything at ground time ``now``; returns the alerts that open episodes."""
        self._now = now
        cfg = self.config
        rows = self._rows
        age = now - rows.num[:, RX]
        for row in np.flatnonzero(rows.used & (age > cfg.forget_after_s)):
            if rows.ok_link[row] >= 0:
                self._retired_ok[rows.vid[row]] = (int(rows.ok_link[row]), rows.ok_time[row])
            rows.free(int(row))
        self._tracks.drop(np.flatnonzero(~rows.used))
        stale = rows.used & (age > cfg.stale_after_s)
        alerts = []
        for row in rows.in_order(stale & ~rows.exited):
            if not self._owns_stale(int(row)):
                rows.link[row] = -1
                continue
            alerts.append(stale_alert(rows.vid[row], self._name(int(rows.link[row])), now,
                                         float(age[row]), cfg.stale_after_s))  # fmt: skip
            rows.link[row] = -1
        fresh = rows.in_order(rows.used & ~stale)
        alerts += self._judge(fresh, now)
        rows.sample_new[fresh] = False
        return self.book.observe(alerts, now)

    def _owns_stale(self, row: int) -> bool:
        """Whether a vehicle gone quiet is this monitor's case: the link it was last inside,
        else the link its state claims, is one this monitor judges (a vehicle in no link that
        claims none: only a monitor of every link)."""
        if self.owned is None:
            return True
        rows = self._rows
        link = self._name(int(rows.link[row]))
        state = rows.states[row]
        return (link or (state.link if state is not None else "")) in self.owned

    def _assign(self, x_ecef: FloatArray, claim: IntArray) -> IntArray:
        """The link (position) each vehicle is judged in, -1 for none: its claimed link if it
        is inside it or between its ends, else the first link whose tube holds it."""
        table = self._table
        link = np.full(len(x_ecef), -1, dtype=np.intp)
        claims = np.flatnonzero(claim >= 0)
        if len(claims):
            q = table.to_link(x_ecef[claims], claim[claims])
            ok = table.inside_tube(q, claim[claims]) | table.between_ends(q, claim[claims])
            link[claims[ok]] = claim[claims[ok]]
        rest = np.flatnonzero(link < 0)
        if len(rest):
            pt, lk = table.candidates(x_ecef[rest])
            held = table.inside_tube(table.to_link(x_ecef[rest[pt]], lk), lk)
            pt, lk = pt[held], lk[held]
            first = np.ones(len(pt), dtype=bool)
            first[1:] = pt[1:] != pt[:-1]  # sorted by point, then link: the first link
            link[rest[pt[first]]] = lk[first]
        return link

    def _judge(self, fresh: IntArray, now: float) -> list[Alert]:
        """Assign, measure and check the fresh vehicles (rows in listing order)."""
        rows, table = self._rows, self._table
        if len(fresh) == 0:
            self._metrics = {lid: _empty(lk) for lid, lk in self._links.items()}
            return []
        num = rows.num[fresh]
        x = geodetic_to_ecef(num[:, LAT], num[:, LON], num[:, ALT])
        v = ecef_velocities(num[:, VN : VD + 1], num[:, LAT], num[:, LON])
        pos = self._assign(x, rows.claim[fresh])
        rows.link[fresh] = np.where(pos >= 0, self._interned_of_pos[np.maximum(pos, 0)], -1)
        inside = np.flatnonzero(pos >= 0)
        # inside vehicles grouped by link (network order), listing order within a link
        inside = inside[np.argsort(pos[inside], kind="stable")]
        lk = pos[inside]
        q = table.to_link(x[inside], lk)
        p = table.vectors_to_link(v[inside], lk)
        speed = np.sqrt(np.add.reduce(p * p, axis=1))
        min_wall = table.wall_distances_m(q, lk).min(axis=1, initial=np.inf)
        t_all = rows.num[fresh, T]
        horizon = self.config.stale_after_s + 0.5
        dt = np.clip(t_all.max() - t_all, 0.0, horizon)
        used = np.unique(lk)
        still = float(np.max(np.maximum(table.r_star_m[used], table.d_min_m[used]), initial=0.0))
        moving = float(np.max(table.r_star_m[used], initial=0.0))
        pairs_now, pairs_carried = neighbour_pairs(x, v, dt, still, moving)
        slot = np.full(len(fresh), -1, dtype=np.intp)
        slot[inside] = np.arange(len(inside))
        in_link = same_link_pairs(pairs_now, slot, lk)
        nn, other = nearest_in_link(q, lk, in_link)
        energy = energy_per_link(table, q, p, lk, in_link)
        self._update_metrics(fresh[inside], lk, nn, speed, min_wall, energy)
        alerts = conditions(
            self._ids, table, rows.vid[fresh[inside]], lk, nn, other, speed, min_wall, now
        )
        alerts += self._motion(fresh, x, v, dt, inside, lk, p, pairs_carried, now)
        alerts.sort(key=lambda item: item[0])
        out = [a for _, a in alerts if self._judges(a.link)]
        out += self._rogues(fresh, pos, now)
        return out

    def _update_metrics(
        self,
        rows_in: IntArray,
        lk: IntArray,
        nn: FloatArray,
        speed: FloatArray,
        min_wall: FloatArray,
        energy: FloatArray,
    ) -> None:
        counts = np.bincount(lk, minlength=len(self._ids))
        starts = np.concatenate([[0], np.cumsum(counts)])
        vids = self._rows.vid[rows_in]
        for k, lid in enumerate(self._ids):
            link = self._links[lid]
            a, b = int(starts[k]), int(starts[k + 1])
            if a == b:
                self._metrics[lid] = _empty(link)
                continue
            self._metrics[lid] = LinkMetrics(
                lid,
                link.version,
                tuple(vids[a:b]),
                float(nn[a:b].min()) if b - a >= 2 else math.nan,
                float(speed[a:b].min()),
                float(speed[a:b].max()),
                float(min_wall[a:b].min()),
                float(energy[k]),
                link.d_min_m,
                link.v_min_mps,
                link.v_max_mps,
            )

    def _motion(
        self,
        fresh: IntArray,
        x: FloatArray,
        v: FloatArray,
        dt: FloatArray,
        inside: IntArray,
        lk: IntArray,
        p: FloatArray,
        pairs: IntArray,
        now: float,
    ) -> list[tuple[tuple[int, int, int, int], Alert]]:
        """One (t, p, u) sample per new state of a vehicle inside a link; judge its window."""
        rows = self._rows
        new = rows.sample_new[fresh[inside]] & self._owned_pos[lk]
        if not new.any():
            return []
        k = np.flatnonzero(new)
        k = k[np.argsort(fresh[inside[k]])]  # by row: the tracks' arrays read in order
        u = acceleration_in_own_links(self._table, x, v, dt, inside[k], lk[k], pairs)
        target = fresh[inside[k]]
        verdicts = self._tracks.add(target, lk[k], rows.num[target, T], p[k], u)
        return malfunctions(self._ids, rows.vid[target], lk[k], k, verdicts, now)

    def _rogues(self, fresh: IntArray, pos: IntArray, now: float) -> list[Alert]:
        rows, cfg = self._rows, self.config
        rows.authorised[fresh] = False
        inside = pos >= 0
        r = fresh[inside]
        lid_interned = self._interned_of_pos[pos[inside]]
        # seen again in the link it was authorised in (also after a gap: stale)
        same = (rows.ok_link[r] == lid_interned) & (now - rows.ok_time[r] <= cfg.forget_after_s)
        ok = same.copy()
        alerts = []
        # inside another shard's link: its owner judges the entry; for this monitor it is
        # authorised there (so a hand-over from it into an owned link is no rogue entry)
        ok |= ~self._owned_pos[pos[inside]]
        for k in np.flatnonzero(~ok):
            row = int(r[k])
            lid = self._ids[int(pos[inside][k])]
            prev_link = int(rows.ok_link[row])
            prev = (self._name(prev_link), float(rows.ok_time[row])) if prev_link >= 0 else None
            verdict = admitted(
                rows.vid[row], lid, now, cfg, self._grants, self._resumed, prev, self._links
            )
            if isinstance(verdict, Alert):
                alerts.append(verdict)
            else:
                ok[k] = True
        rows.authorised[r[ok]] = True
        rows.ok_link[r[ok]] = lid_interned[ok]
        rows.ok_time[r[ok]] = now
        return alerts


def _empty(link: Link) -> LinkMetrics:
    nan = math.nan
    return LinkMetrics(
        link.link_id,
        link.version,
        (),
        nan,
        nan,
        nan,
        nan,
        0.0,
        link.d_min_m,
        link.v_min_mps,
        link.v_max_mps,
    )
