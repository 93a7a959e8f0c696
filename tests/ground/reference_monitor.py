"""The ground monitor as it was before issue 16 item 4: every vehicle in every link's frame.

Kept verbatim (only its imports changed: the types are ground.monitor's) as the reference
that tests/ground/test_monitor_equivalence.py replays the same states into beside
ground.monitor.Monitor. Its tick costs O(vehicles x links).

The original module docstring follows.

The ground monitor: live per-link metrics and the alerts of issue 5 item 3.

Arrays in, metrics and alerts out; the clock is the ``now`` passed to every call (ground
time, for staleness and admission), while the dynamics use each state's own ``t_unix_s``
(so a SITL running faster than real time is judged in its own time).

Per tick and per link, from every fresh vehicle's lat/lon/alt and NED velocity converted to
the link frame (protocols.document.frames; the vehicle's own ``q_link_m`` is not trusted):
vehicles *inside* are those in the closed tube (protocols.document.geometry.inside_tube); over them
the monitor computes min pairwise separation (cKDTree nearest neighbour), min and max speed
|p|, min wall distance d_in and H (protocols.control.energy). Alerts, one per episode
(:class:`~ground.alerts.AlertBook`):

* ``separation`` (C1): |q_ij| < d_min, one alert for each of the two vehicles;
* ``speed`` (C2): |p_i| outside [v_min, v_max] (design.md erratum 4);
* ``boundary`` (C3): some d_in < d_b_min;
* ``rogue``: inside a link without a grant for it (slot - tolerance <= now), and not handed
  over from a link it was authorised in whose ``next`` lists this one;
* ``stale``: no state for ``stale_after_s`` of ground time (unless it said EXITED);
* ``malfunction``: the vehicle's velocity changes in a way the APF law does not explain,
  for a sustained window (:mod:`ground.malfunction` documents the criterion); the law is
  taken on simultaneous positions, every vehicle's last state (lost or late ones too)
  carried at constant velocity to the newest one's time.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from ground.alerts import Alert, AlertBook
from ground.malfunction import MotionTrack
from ground.monitor import LinkMetrics, MonitorConfig, Snapshot, VehicleView
from protocols import Link
from protocols.control.apf import acceleration
from protocols.control.energy import hamiltonian
from protocols.document.frames import geodetic_to_link, ned_to_link_vectors
from protocols.document.geometry import inside_tube
from protocols.document.link import FloatArray
from protocols.wire.state import VehicleState

Field = Callable[[FloatArray, FloatArray, Link], FloatArray]
#: Geodesy round trips move numbers by ~1e-9; a vehicle exactly on a bound is not in breach.
_TOL = 1e-6
Energy = Callable[[FloatArray, FloatArray, Link], float]


def _apf(q: FloatArray, p: FloatArray, link: Link) -> FloatArray:
    u: FloatArray = acceleration(q, p, link)
    return u


def _hamiltonian(q: FloatArray, p: FloatArray, link: Link) -> float:
    return float(hamiltonian(q, p, link))


@dataclass
class _Vehicle:
    state: VehicleState
    rx_s: float
    fresh_sample: bool = True
    link: str = ""
    q_m: FloatArray | None = None
    p_mps: FloatArray | None = None
    authorised: bool = False


class ReferenceMonitor:
    """Watches every vehicle of one network (the monitor as it was, link by link).

    Parameters
    ----------
    links : mapping of id to Link
        The links as currently broadcast (replace with :meth:`set_links` after a swap).
    config : MonitorConfig
    acceleration, hamiltonian : callables, optional
        The APF law and H (protocols.control.apf.acceleration,
        protocols.control.energy.hamiltonian).
    """

    def __init__(
        self,
        links: Mapping[str, Link],
        config: MonitorConfig | None = None,
        *,
        acceleration: Field = _apf,
        hamiltonian: Energy = _hamiltonian,
    ) -> None:
        self.config = config or MonitorConfig()
        self._links = dict(links)
        self._accel = acceleration
        self._energy = hamiltonian
        self._vehicles: dict[str, _Vehicle] = {}
        self._tracks: dict[str, MotionTrack] = {}
        self._grants: dict[tuple[str, str], float] = {}  # (vehicle, link) -> slot time
        self._ok_inside: dict[str, tuple[str, float]] = {}
        self._resumed: set[tuple[str, str]] = set()  # grants kept through a restart
        self._metrics: dict[str, LinkMetrics] = {
            lid: self._empty(lk) for lid, lk in self._links.items()
        }
        self.book = AlertBook(self.config.clear_after_s)
        c = self.config
        self._criterion = replace(c.malfunction, max_gap_s=2.0 * c.stale_after_s + 1.0)
        self._now = 0.0

    # -- inputs -------------------------------------------------------------------------

    def set_links(self, links: Mapping[str, Link]) -> None:
        """Judge by new protocols from now on (tracks restart: the law changed)."""
        self._links = dict(links)
        self._tracks.clear()
        self._metrics = {
            lid: self._metrics.get(lid, self._empty(lk)) for lid, lk in self._links.items()
        }

    def ingest(self, state: VehicleState, now: float) -> bool:
        """Take one decoded state received at ground time ``now``; False if it was older."""
        known = self._vehicles.get(state.vehicle)
        if known is not None:
            newer = state.seq > known.state.seq or state.t_unix_s > known.state.t_unix_s + 1.0
            if not newer:
                return False
        self._vehicles[state.vehicle] = _Vehicle(state, now)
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
        v = self._vehicles.get(vehicle)
        link = self._links.get(link_id)
        if v is None or link is None:
            return None
        q, p = self._to_link(link, [v.state])
        return q[0], p[0]

    def flying_in(self, vehicle: str) -> str:
        """The link ``vehicle`` is inside with its authorisation, as of the last tick, else
        ``""`` (an executor restarted in flight asks again: its grant still stands)."""
        v = self._vehicles.get(vehicle)
        return v.link if v is not None and v.authorised and not self._is_stale(v) else ""

    def metrics(self, link_id: str) -> LinkMetrics:
        return self._metrics[link_id]

    def snapshot(self) -> Snapshot:
        views = []
        for vid, v in sorted(self._vehicles.items()):
            speed = float(np.linalg.norm(v.state.vel_ned_mps))
            age = self._now - v.rx_s
            views.append(
                VehicleView(
                    vid,
                    v.link,
                    v.state.link,
                    v.state.state,
                    speed,
                    age,
                    self._is_stale(v),
                    v.authorised,
                )
            )
        return Snapshot(
            self._now, tuple(self._metrics.values()), tuple(views), tuple(self.book.history[-20:])
        )

    # -- the tick -----------------------------------------------------------------------

    def tick(self, now: float) -> list[Alert]:
        """Recompute everything at ground time ``now``; returns the alerts that open episodes."""
        self._now = now
        cfg = self.config
        alerts: list[Alert] = []
        for vid, v in list(self._vehicles.items()):
            if now - v.rx_s > cfg.forget_after_s:
                del self._vehicles[vid]
                self._tracks.pop(vid, None)
        fresh = {vid: v for vid, v in self._vehicles.items() if not self._is_stale(v)}
        for vid, v in self._vehicles.items():
            if vid not in fresh and v.state.state != "EXITED":
                alerts.append(
                    Alert(
                        "stale",
                        vid,
                        v.link,
                        now,
                        f"no state from {vid} for {now - v.rx_s:.2f} s "
                        f"(limit {cfg.stale_after_s:g} s)",
                        now - v.rx_s,
                        cfg.stale_after_s,
                    )
                )
                v.link = ""
        self._assign(fresh)
        for lid, link in self._links.items():
            alerts += self._check_link(lid, link, fresh, now)
        alerts += self._check_rogues(fresh, now)
        for v in fresh.values():
            v.fresh_sample = False
        return self.book.observe(alerts, now)

    def _is_stale(self, v: _Vehicle) -> bool:
        return self._now - v.rx_s > self.config.stale_after_s

    def _to_link(self, link: Link, states: list[VehicleState]) -> tuple[FloatArray, FloatArray]:
        lat = np.array([s.lat_deg for s in states])
        lon = np.array([s.lon_deg for s in states])
        alt = np.array([s.alt_m for s in states])
        vel = np.array([s.vel_ned_mps for s in states], dtype=np.float64).reshape(-1, 3)
        q = geodetic_to_link(lat, lon, alt, link).reshape(-1, 3)
        p = ned_to_link_vectors(vel, link, lat_deg=lat, lon_deg=lon).reshape(-1, 3)
        return q, p

    def _assign(self, fresh: dict[str, _Vehicle]) -> None:
        """Which link each fresh vehicle is in: its claimed one if so, else the first."""
        ids = list(fresh)
        for v in fresh.values():
            v.link = ""
        if not ids:
            return
        states = [fresh[i].state for i in ids]
        for lid, link in self._links.items():
            q, p = self._to_link(link, states)
            inside = inside_tube(q, link)
            # A vehicle that says it flies this link and is between its entrance and exit
            # but through a wall is still judged here: that is a C3 violation, not a goodbye.
            ends = np.all(q @ link.entrance.A.T <= link.entrance.b_m, axis=1) & np.all(
                q @ link.exit.A.T <= link.exit.b_m, axis=1
            )
            for k, vid in enumerate(ids):
                v = fresh[vid]
                claims = v.state.link == lid
                if (inside[k] or (claims and ends[k])) and (not v.link or claims):
                    v.link, v.q_m, v.p_mps = lid, q[k], p[k]

    def _check_link(
        self, lid: str, link: Link, fresh: dict[str, _Vehicle], now: float
    ) -> list[Alert]:
        ids = [vid for vid, v in fresh.items() if v.link == lid]
        alerts: list[Alert] = []
        if not ids:
            self._metrics[lid] = self._empty(link)
            return alerts
        q = np.array([fresh[i].q_m for i in ids], dtype=np.float64)
        p = np.array([fresh[i].p_mps for i in ids], dtype=np.float64)
        speed = np.linalg.norm(p, axis=1)
        d_wall = link.wall_offsets_m[None, :] - q @ link.wall_unit_normals.T
        min_wall = d_wall.min(axis=1)
        nn = np.full(len(ids), np.inf)
        nn_idx = np.zeros(len(ids), dtype=int)
        if len(ids) >= 2:
            dist, idx = cKDTree(q).query(q, k=2)
            nn, nn_idx = dist[:, 1], idx[:, 1]
        self._metrics[lid] = LinkMetrics(
            lid,
            link.version,
            tuple(ids),
            float(nn.min()) if len(ids) >= 2 else math.nan,
            float(speed.min()),
            float(speed.max()),
            float(min_wall.min()),
            self._energy(q, p, link),
            link.d_min_m,
            link.v_min_mps,
            link.v_max_mps,
        )
        for k, vid in enumerate(ids):
            if nn[k] < link.d_min_m - _TOL:
                other = ids[nn_idx[k]]
                alerts.append(
                    Alert(
                        "separation",
                        vid,
                        lid,
                        now,
                        f"{vid} is {nn[k]:.2f} m from {other} in {lid} (d_min {link.d_min_m:g} m)",
                        nn[k],
                        link.d_min_m,
                        other,
                    )
                )
            if not link.v_min_mps - _TOL <= speed[k] <= link.v_max_mps + _TOL:
                alerts.append(
                    Alert(
                        "speed",
                        vid,
                        lid,
                        now,
                        f"{vid} flies {speed[k]:.2f} m/s in {lid} (allowed "
                        f"[{link.v_min_mps:g}, {link.v_max_mps:g}] m/s)",
                        speed[k],
                        link.v_min_mps if speed[k] < link.v_min_mps else link.v_max_mps,
                    )
                )
            if min_wall[k] < link.d_b_min_m - _TOL:
                alerts.append(
                    Alert(
                        "boundary",
                        vid,
                        lid,
                        now,
                        f"{vid} is {min_wall[k]:.2f} m from a wall of {lid} "
                        f"(d_b_min {link.d_b_min_m:g} m)",
                        min_wall[k],
                        link.d_b_min_m,
                    )
                )
        alerts += self._check_motion(lid, link, ids, q, p, fresh)
        return alerts

    def _check_motion(
        self,
        lid: str,
        link: Link,
        ids: list[str],
        q: FloatArray,
        p: FloatArray,
        fresh: dict[str, _Vehicle],
    ) -> list[Alert]:
        """Append one (t, p, u) sample per new state and judge each vehicle's window."""
        updated = [k for k, vid in enumerate(ids) if fresh[vid].fresh_sample]
        if not updated:
            return []
        # Neighbours include every fresh vehicle near the link, not only those inside.
        others = [vid for vid, v in fresh.items() if v.link != lid]
        qa, pa = q, p
        if others:
            qo, po = self._to_link(link, [fresh[o].state for o in others])
            qa, pa = np.vstack([q, qo]), np.vstack([p, po])
        # the law on simultaneous positions: every state (lost and late ones alike) carried
        # at constant velocity to the newest state's time (at most stale_after_s + 0.5 s),
        # so that the pair forces see where the neighbours are, not where they were
        t_all = np.array([fresh[v].state.t_unix_s for v in [*ids, *others]])
        horizon = self.config.stale_after_s + 0.5
        dt = np.clip(t_all.max() - t_all, 0.0, horizon)
        u = self._accel(qa + pa * dt[:, None], pa, link)[: len(ids)]
        alerts = []
        for k in updated:
            vid = ids[k]
            t = fresh[vid].state.t_unix_s
            tr = self._tracks.get(vid)
            if tr is None or not tr.continues(lid, t):
                tr = self._tracks[vid] = MotionTrack(lid, self._criterion)
            verdict = tr.add(t, p[k], u[k])
            if verdict is not None and verdict.sustained:
                alerts.append(
                    Alert(
                        "malfunction",
                        vid,
                        lid,
                        self._now,
                        f"{vid} does not follow the protocol of {lid}: over "
                        f"{verdict.span_s:.1f} s its velocity changed by {verdict.dv_mps:.2f} "
                        f"m/s where the law gives {verdict.explained_mps:.2f} m/s (unexplained "
                        f"{verdict.residual_mps2:.2f} m/s^2, limit {verdict.limit_mps2:.2f})",
                        verdict.residual_mps2,
                        verdict.limit_mps2,
                    )
                )
        return alerts

    def _check_rogues(self, fresh: dict[str, _Vehicle], now: float) -> list[Alert]:
        cfg = self.config
        alerts = []
        for vid, v in fresh.items():
            v.authorised = False
            if not v.link:
                continue
            lid = v.link
            ok = False
            slot = self._grants.get((vid, lid))
            early = slot is not None and now < slot - cfg.early_entry_tolerance_s
            late = slot is not None and now > slot + cfg.late_entry_tolerance_s
            if slot is not None and not early and (not late or (vid, lid) in self._resumed):
                ok = True
            prev = self._ok_inside.get(vid)
            if prev is not None and prev[0] == lid and now - prev[1] <= cfg.forget_after_s:
                ok = True  # seen again in the link it was authorised in (after a gap: stale)
            elif prev is not None and now - prev[1] <= cfg.handover_grace_s:
                prev_link = self._links.get(prev[0])
                if prev_link is not None and lid in prev_link.next_links:
                    ok = True
            if ok:
                self._ok_inside[vid] = (lid, now)
                v.authorised = True
                continue
            why = "without admission"
            if slot is not None and early:
                why = f"{slot - now:.1f} s before its slot"
            elif slot is not None and late:
                why = f"{now - slot:.1f} s after its slot (the grant expired)"
            alerts.append(Alert("rogue", vid, lid, now, f"{vid} is inside {lid} {why}"))
        return alerts

    @staticmethod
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
