"""The demo's SITL side: the swarm's scenario events and the ground truth the report uses.

:class:`World` wraps a :class:`sitl.core.Sitl` (the same core in both modes: served over
UDP in real time, or stepped in lockstep by ``--fast``). After every physics tick it

* makes due vehicles appear upstream (airborne, armed, CRUISE: wings level at |v_hat| until
  their executors take them into GUIDED) and parks those ``park_after_m`` past the exit;
* samples the truth every ``sample_every`` ticks: positions and ground velocities of every
  vehicle inside the link, in the link frame, from the SITL's own state (not from any
  message), and keeps per-bin extremes: min pairwise separation, min/max speed, min wall
  distance, H (protocols.control.energy), plus C1-C3 violations, entries and exits, snapshots.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocols import Link
from protocols.control.energy import hamiltonian
from protocols.document.frames import geodetic_to_link, ned_to_link_vectors
from protocols.document.geometry import inside_tube
from sitl.config import OBSTACLES_OFF, SitlConfig, VehicleSpec
from sitl.core import Sitl
from sitl.firmware.autopilot import AutopilotConfig
from sitl.firmware.flavours import FLAVOURS
from sitl.mavlink_io import Geodesy
from sitl.sensors import ADSB_DEFAULT, SensorConfig
from skylane.demo.plan import ADSB_RANGE_M, AIRFRAME_PARAMS, Plan

_TOL = 1e-6


def sitl_config(plan: Plan) -> SitlConfig:
    """Every demo vehicle as an ArduPlane parked far away; they appear on schedule."""
    adsb = SensorConfig(
        rate_hz=ADSB_DEFAULT.rate_hz,
        latency_s=ADSB_DEFAULT.latency_s,
        noise_m=ADSB_DEFAULT.noise_m,
        noise_vel_mps=ADSB_DEFAULT.noise_vel_mps,
        range_m=ADSB_RANGE_M,
        max_targets=ADSB_DEFAULT.max_targets,
    )
    specs = []
    for k in range(plan.n_sitl):
        specs.append(
            VehicleSpec(
                FLAVOURS["arduplane"],
                k + 1,
                plan.park_enu_m(k),
                on_ground=True,
                adsb=adsb,
                obstacles=OBSTACLES_OFF,
                params=dict(AIRFRAME_PARAMS),
            )
        )
    return SitlConfig(
        Geodesy(*plan.home),
        tuple(specs),
        seed=plan.seed,
        autopilot=AutopilotConfig(prearm_delay_s=0.0),
        start_unix_s=plan.epoch_unix_s,
        faults=plan.fault_config,
    )


@dataclass
class Bin:
    """Extremes over one bin of simulated time (NaN when nobody, or one, was inside)."""

    t_s: float
    inside: int = 0
    min_sep_m: float = math.inf
    min_speed_mps: float = math.inf
    max_speed_mps: float = -math.inf
    min_wall_m: float = math.inf
    max_h: float = -math.inf

    def row(self) -> list[float | None]:
        def f(x: float) -> float | None:
            return None if not math.isfinite(x) else round(float(x), 5)

        return [
            round(self.t_s, 3),
            self.inside,
            f(self.min_sep_m),
            f(self.min_speed_mps),
            f(self.max_speed_mps),
            f(self.min_wall_m),
            f(self.max_h),
        ]


BIN_COLUMNS = ["t_s", "inside", "min_sep_m", "min_speed_mps", "max_speed_mps", "min_wall_m", "h"]


@dataclass
class Truth:
    """What the vehicles really did (the SITL's state), for the report."""

    bins: list[Bin] = field(default_factory=list)
    entered: dict[str, float] = field(default_factory=dict)  # vehicle -> first time inside
    exited: dict[str, float] = field(default_factory=dict)  # vehicle -> time parked past exit
    appeared: dict[str, float] = field(default_factory=dict)
    violations: list[dict[str, Any]] = field(default_factory=list)
    snapshots: list[dict[str, Any]] = field(default_factory=list)
    rogue_min_distance_m: float = math.inf
    rogue_entered_s: float | None = None
    speeds_after: dict[str, list[list[float]]] = field(default_factory=dict)  # vehicle -> [t, v]
    inside_at_end: list[str] = field(default_factory=list)

    def to_document(self) -> dict[str, Any]:
        return {
            "bin_columns": BIN_COLUMNS,
            "bins": [b.row() for b in self.bins],
            "entered": self.entered,
            "exited": self.exited,
            "appeared": self.appeared,
            "violations": self.violations,
            "snapshots": self.snapshots,
            "rogue_min_distance_m": (
                None if not math.isfinite(self.rogue_min_distance_m) else self.rogue_min_distance_m
            ),
            "rogue_entered_s": self.rogue_entered_s,
            "speeds": self.speeds_after,
            "inside_at_end": self.inside_at_end,
        }


class World:
    """Scenario events and truth around one :class:`Sitl` (call :meth:`after_tick`)."""

    def __init__(
        self,
        plan: Plan,
        sitl: Sitl,
        *,
        sample_every: int = 2,
        bin_s: float = 0.5,
        on_tick: Callable[[World], None] | None = None,
        appear_source: Callable[[], list[tuple[float, int]]] | None = None,
    ) -> None:
        self.plan = plan
        self.sitl = sitl
        self.geo = Geodesy(*plan.home)
        self.sample_every = sample_every
        self.bin_s = bin_s
        self.on_tick = on_tick
        self.truth = Truth()
        self.ids = [v.vehicle for v in plan.vehicles]
        if plan.rogue is not None:
            self.ids.append(plan.rogue.vehicle)
        self.rogue_index = plan.rogue.index if plan.rogue is not None else -1
        self.rogue_id = plan.rogue.vehicle if plan.rogue is not None else ""
        # (time, index): the rogue on its schedule; the others when their group is admitted
        self.appear: list[tuple[float, int]] = []
        if plan.rogue is not None:
            self.appear.append((plan.rogue.appear_s, plan.rogue.index))
        self.spawn = {v.index: v.q_spawn_m for v in plan.vehicles}
        if plan.rogue is not None:
            self.spawn[plan.rogue.index] = plan.rogue.q_spawn_m
        self.appear_source = appear_source
        self.active = np.zeros(plan.n_sitl, dtype=bool)
        self.ticks = 0
        self._bin: Bin | None = None
        self._open: set[tuple[str, str]] = set()  # violation episodes open now
        self._next_snapshot_s = plan.period_s
        self._next_speed_s = 0.0
        self._link: Link = plan.link

    # -- events ---------------------------------------------------------------------------
    def schedule(self, t_s: float, index: int) -> None:
        """Make vehicle ``index`` appear at its approach fix at simulated ``t_s``."""
        self.appear.append((t_s, index))

    def _appear(self, index: int, now: float) -> None:
        link = self.plan.link_at(now)
        q_m = self.spawn[index]
        rogue = self.plan.rogue if index == self.rogue_index else None
        if rogue is not None:
            speed = rogue.speed_mps
            course = math.radians(90.0 - rogue.course_deg)  # ENU math angle
        else:
            speed = link.speed_hat_mps
            course = math.radians(90.0 - link.yaw_deg)
        pos = self.plan.spawn_enu_m(q_m)
        vel = (speed * math.cos(course), speed * math.sin(course), 0.0)
        sw = self.sitl.swarm
        sw.set_state(index, pos, vel, on_ground=False, theta_enu_rad=course)
        sw.set_fixed_wing(index, airspeed_mps=speed, theta_enu_rad=course, alt_m=pos[2])
        ap = self.sitl.autopilots[index]
        ap.home_enu_m = (pos[0], pos[1], 0.0)
        ap.arm(now, force=True)
        # CRUISE (wings level at AIRSPEED_CRUISE = |v_hat|, holding altitude) until its
        # executor takes it into GUIDED: a GUIDED spawn loiters, and every moment the
        # executor takes to engage turns it off the link's course (the rogue's script
        # flies it from GUIDED)
        ap.request_mode(ap.flavour.mode("GUIDED" if rogue is not None else "CRUISE"), now)
        self.active[index] = True
        self.truth.appeared[self.ids[index]] = now

    def _park(self, index: int, now: float) -> None:
        sw = self.sitl.swarm
        sw.set_state(index, self.plan.park_enu_m(index), on_ground=True)
        self.sitl.autopilots[index].disarm(now, force=True)
        self.active[index] = False
        self.truth.exited.setdefault(self.ids[index], now)

    # -- per tick -------------------------------------------------------------------------
    def after_tick(self) -> None:
        now = self.sitl.time_s
        self.ticks += 1
        if self.appear_source is not None and self.ticks % 5 == 0:
            self.appear += self.appear_source()
        if self.appear:
            due = [e for e in self.appear if e[0] <= now]
            if due:
                self.appear = [e for e in self.appear if e[0] > now]
                for _, index in sorted(due):
                    if not self.active[index] and self.ids[index] not in self.truth.appeared:
                        self._appear(index, now)
        if self.ticks % self.sample_every == 0 and self.active.any():
            self._sample(now)
        if self.on_tick is not None:
            self.on_tick(self)

    def _link_states(self, idx: np.ndarray, link: Link) -> tuple[np.ndarray, np.ndarray]:
        sw = self.sitl.swarm
        enu = sw.pos_enu_m[idx]
        lat, lon, alt = self.geo.to_geodetic(enu[:, 0], enu[:, 1], enu[:, 2])
        q = np.asarray(geodetic_to_link(lat, lon, alt, link), dtype=float).reshape(-1, 3)
        v = sw.vel_enu_mps[idx]
        v_ned = np.column_stack([v[:, 1], v[:, 0], -v[:, 2]])
        p = np.asarray(ned_to_link_vectors(v_ned, link, lat_deg=lat, lon_deg=lon), dtype=float)
        return q, p.reshape(-1, 3)

    def _sample(self, now: float) -> None:
        link = self.plan.link_at(now)
        idx = np.flatnonzero(self.active)
        q, p = self._link_states(idx, link)
        # past the exit: park (and count as exited); the rogue once it is far from the tube
        x_exit = float(link.exit.b_m[0])
        for k, i in enumerate(idx.tolist()):
            if i == self.rogue_index:
                if abs(q[k, 1]) > 200.0:
                    self._park(i, now)
            elif q[k, 0] > x_exit + self.plan.park_after_m:
                self._park(i, now)
        if self.rogue_index >= 0 and self.active[self.rogue_index]:
            r = int(np.flatnonzero(idx == self.rogue_index)[0])
            others = np.delete(q, r, axis=0)
            if len(others):
                d = float(np.min(np.linalg.norm(others - q[r], axis=1)))
                self.truth.rogue_min_distance_m = min(self.truth.rogue_min_distance_m, d)
        inside = np.asarray(inside_tube(q, link), dtype=bool)
        ids = [self.ids[i] for i in idx[inside].tolist()]
        self.truth.inside_at_end = ids
        for vid in ids:
            if vid not in self.truth.entered:
                self.truth.entered[vid] = now
                if self.rogue_index >= 0 and vid == self.ids[self.rogue_index]:
                    self.truth.rogue_entered_s = now
        # the paper's metrics are over the admitted vehicles; the rogue is reported apart
        # (rogue_min_distance_m), and entered/exited above
        flying = [k for k, vid in enumerate(ids) if vid != self.rogue_id]
        ids = [ids[k] for k in flying]
        qi, pi = q[inside][flying], p[inside][flying]
        speed = np.linalg.norm(pi, axis=1)
        if self.plan.swap is not None and now >= self._next_speed_s:
            self._next_speed_s += 1.0
            for k, vid in enumerate(ids):
                if vid != self.rogue_id:
                    self.truth.speeds_after.setdefault(vid, []).append(
                        [round(now, 2), round(float(speed[k]), 3)]
                    )
        self._bin_update(now, link, ids, qi, pi, speed)
        if now >= self._next_snapshot_s:
            self._next_snapshot_s += self.plan.period_s
            self.truth.snapshots.append(
                {"t_s": round(now, 2), "ids": ids, "q_m": np.round(qi, 2).tolist()}
            )

    def _bin_update(
        self,
        now: float,
        link: Link,
        ids: list[str],
        q: np.ndarray,
        p: np.ndarray,
        speed: np.ndarray,
    ) -> None:
        if self._bin is None or now >= self._bin.t_s + self.bin_s:
            if self._bin is not None:
                self.truth.bins.append(self._bin)
            self._bin = Bin(self.bin_s * math.floor(now / self.bin_s))
        b = self._bin
        n = len(ids)
        b.inside = max(b.inside, n)
        if n == 0:
            return
        d_wall = link.wall_offsets_m[None, :] - q @ link.wall_unit_normals.T
        wall = d_wall.min(axis=1)
        b.min_speed_mps = min(b.min_speed_mps, float(speed.min()))
        b.max_speed_mps = max(b.max_speed_mps, float(speed.max()))
        b.min_wall_m = min(b.min_wall_m, float(wall.min()))
        b.max_h = max(b.max_h, float(hamiltonian(q, p, link)))
        nearest = np.full(n, math.inf)
        other = np.zeros(n, dtype=int)
        if n >= 2:
            diff = q[:, None, :] - q[None, :, :]
            dist = np.linalg.norm(diff, axis=2)
            np.fill_diagonal(dist, math.inf)
            other = dist.argmin(axis=1)
            nearest = dist[np.arange(n), other]
            b.min_sep_m = min(b.min_sep_m, float(nearest.min()))
        now_open: set[tuple[str, str]] = set()
        for k, vid in enumerate(ids):
            checks = (
                ("separation", nearest[k] < link.d_min_m - _TOL, nearest[k], link.d_min_m),
                (
                    "speed",
                    not link.v_min_mps - _TOL <= speed[k] <= link.v_max_mps + _TOL,
                    speed[k],
                    link.v_min_mps if speed[k] < link.v_min_mps else link.v_max_mps,
                ),
                ("boundary", wall[k] < link.d_b_min_m - _TOL, wall[k], link.d_b_min_m),
            )
            for kind, bad, value, limit in checks:
                if not bad:
                    continue
                now_open.add((kind, vid))
                if (kind, vid) not in self._open:
                    self.truth.violations.append(
                        {
                            "t_s": round(now, 3),
                            "kind": kind,
                            "vehicle": vid,
                            "other": ids[other[k]] if kind == "separation" else "",
                            "value": round(float(value), 4),
                            "limit": float(limit),
                            "source": "sitl truth",
                        }
                    )
        self._open = now_open

    def finish(self) -> Truth:
        if self._bin is not None:
            self.truth.bins.append(self._bin)
            self._bin = None
        return self.truth


class WorldSitl(Sitl):
    """A :class:`Sitl` that runs its :class:`World` after every tick."""

    world: World

    def tick(self) -> None:
        super().tick()
        self.world.after_tick()
