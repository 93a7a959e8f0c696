"""``skylane demo --fast``: the same scenario in lockstep, in one process, without sockets.

The same pieces as the transports mode, stepped together on the SITL's simulated clock:
the SITL core (:class:`skylane.demo.world.WorldSitl`: ArduPlane emulation, physics, ADS-B,
appear/park events, truth), one :class:`onboard.runner.Runner` per vehicle (its
``tick``: the executor's pure step, the ArduPlane adapter, its MAVLink encoder and decoder,
fed the SITL's datagrams in memory), and the ground's :class:`ground.station.GroundStation`
(broadcaster, admission, monitor) fed the executors' encoded states. Only the transports are
replaced: :class:`Bus` stands in for Zenoh (protocols, routes, states, alerts, admission
queries), and a list of bytes for each UDP socket. Deterministic for a seed.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from ground.adaptive import Estimate, LinkObserver
from ground.network import single_link_network
from ground.station import GroundStation, estimate_lambda_s
from ground.web.picture import StationPicture
from ground.web.recording import Recorder
from onboard.config import RunnerConfig
from onboard.ports import ZenohInbox
from onboard.runner import Runner
from onboard.state import Phase
from onboard.types import AdmissionRequest, Alert, NeighbourObservation, ProtocolOffer
from protocols.wire.state import VehicleState, decode
from sitl.wind import GustConfig, Gusts
from skylane.demo.hosts import at_fix, group_request, waiting_link
from skylane.demo.plan import Plan
from skylane.demo.types import Progress
from skylane.demo.web import web_for_demo
from skylane.demo.world import World, WorldSitl, sitl_config
from skylane.lockstep import MEMORY_ENDPOINT, LockstepHarness

STEP_S = 0.05  # executor step (the telemetry rate the executor asks for: 20 Hz)


@dataclass
class FakeZio:
    """What :class:`onboard.zenoh_io.ZenohIO` gives a runner (an :class:`onboard.ports.ZenohPort`),
    delivered by the :class:`Bus`."""

    bus: Bus
    vehicle: str
    protocols: list[ProtocolOffer] = field(default_factory=list)
    neighbours: list[NeighbourObservation] = field(default_factory=list)
    route: tuple[str, ...] | None = None
    watched: set[str] = field(default_factory=set)

    def drain(self) -> ZenohInbox:
        p, n, r = self.protocols, self.neighbours, self.route
        self.protocols, self.neighbours, self.route = [], [], None
        return ZenohInbox(p, n, r, self.bus.now())

    def granted(self, now_unix_s: float) -> frozenset[str]:
        return frozenset()

    def watch_links(self, link_ids: Sequence[str]) -> None:
        for lid in link_ids:
            if lid not in self.watched:
                self.watched.add(lid)
                self.protocols += self.bus.protocols(lid)

    def publish_state(self, state: VehicleState) -> None:
        self.bus.state(state.encode())

    def publish_alert(self, alert: Alert) -> None:
        self.bus.alerts.append(
            {"rx_s": round(self.bus.sim(), 3), "schema": "skylane.alert/1", "kind": alert.kind,
             "vehicle": self.vehicle, "link": alert.link, "reason": alert.reason}
        )  # fmt: skip

    def request_admission(self, request: AdmissionRequest) -> None:
        """Not used: the group's admission client asks (see skylane.demo.hosts)."""


class Bus:
    """In-memory stand-in for Zenoh between the runners and the ground station."""

    def __init__(self, plan: Plan, station: GroundStation, now: Any) -> None:
        self.shadow: LinkObserver | None = None  # fixed admission: what adaptive would read
        self.plan = plan
        self.station = station
        self.now = now
        self.zios: dict[str, FakeZio] = {}
        self.alerts: list[dict[str, Any]] = []
        self.admissions: list[dict[str, Any]] = []

    def sim(self) -> float:
        return float(self.now() - self.plan.epoch_unix_s)

    def protocols(self, link_id: str) -> list[ProtocolOffer]:
        out = []
        for key, payload in self.station.protocol_publications():
            if key.split("/")[-2] == link_id:
                out.append(ProtocolOffer(self.now(), key, json.loads(payload)))
        return out

    def publish(self, pubs: list[tuple[str, bytes]]) -> None:
        for key, payload in pubs:
            parts = key.split("/")
            if parts[2] == "link":
                for z in self.zios.values():
                    if parts[3] in z.watched:
                        z.protocols.append(ProtocolOffer(self.now(), key, json.loads(payload)))
            elif parts[2] == "alert":
                self.alerts.append({"rx_s": round(self.sim(), 3), **json.loads(payload)})

    def state(self, payload: bytes) -> None:
        self.station.on_state(payload)
        s = decode(payload)
        obs = NeighbourObservation(
            "zenoh", s.vehicle, self.now(), lat_deg=s.lat_deg, lon_deg=s.lon_deg,
            alt_m=s.alt_m, vel_ned_mps=s.vel_ned_mps,
        )  # fmt: skip
        for vid, z in self.zios.items():
            if vid != s.vehicle:
                z.neighbours.append(obs)

    def admit(self, link_id: str, request: dict[str, Any]) -> dict[str, Any]:
        reply = json.loads(self.station.on_admission(link_id, json.dumps(request).encode()))
        self.admissions.append({"t_s": round(self.sim(), 3), **reply})
        if self.shadow is not None and reply.get("granted"):
            q, p = np.asarray(request["q_m"]), np.asarray(request["p_mps"])
            self.shadow.granted(reply["vehicles"], q, p)
        return dict(reply)


@dataclass
class _Group:
    members: list[int]  # plan vehicle indices
    slot_unix_s: float | None = None
    retry_s: float = 0.0
    released: bool = False


def run_fast(plan: Plan, out: Path, progress: Any = None, web: str | None = None) -> dict[str, Any]:
    """Run ``plan`` in lockstep; the same result dictionary as the transports mode."""
    t0_wall = time.monotonic()
    config = sitl_config(plan)
    gusts = gusts_of(plan)
    if gusts is not None:
        config = replace(config, wind=gusts)
    harness = LockstepHarness(lambda sink: WorldSitl(config, sink=sink), plan.epoch_unix_s)
    sitl = harness.sitl
    world = World(plan, sitl)
    sitl.world = world
    now = harness.now

    link = plan.link
    station = GroundStation(
        single_link_network(link),
        clock=now,
        routes={v.vehicle: (link.link_id,) for v in plan.vehicles},
        lambda_for=lambda lk: estimate_lambda_s(lk, trials=8),
        admission=str(plan.extra.get("admission", "fixed")),
    )
    bus = Bus(plan, station, now)
    observer = station.observers.get(link.link_id)
    if observer is None:  # fixed: the same reading, shown beside it, used for nothing
        c_star, lam = station.constants(link)
        observer = bus.shadow = LinkObserver(link, c_star=c_star, lambda_s=lam)
    reading: list[list[Any]] = []
    runners: dict[int, Runner] = {}
    records: dict[str, dict[str, Any]] = {}
    done_at: dict[int, float] = {}
    groups: dict[int, _Group] = {}
    for v in plan.vehicles:
        groups.setdefault(v.group, _Group([])).members.append(v.index)
    pending = sorted(plan.vehicles, key=lambda v: v.start_s)
    metrics: list[list[Any]] = []
    next_ground = 0.0
    swapped = None

    meeting: dict[int, RunnerConfig] = {}
    picture = StationPicture(station)
    with (
        Recorder(out / "run", picture, plan.epoch_unix_s) as recorder,
        web_for_demo(picture, web, out),
    ):
        while sitl.time_s < plan.duration_s - 1e-9:
            t = sitl.time_s
            while pending and pending[0].start_s <= t:  # an executor starts: meet its autopilot
                v = pending.pop(0)
                harness.attach(v.index)
                meeting[v.index] = RunnerConfig(
                    mavlink=MEMORY_ENDPOINT, vehicle=v.vehicle, network=plan.network
                )
                records[v.vehicle] = {
                    "vehicle": v.vehicle,
                    "phases": [],
                    "started_s": t,
                    "decisions": [],
                    "protocol_after_wall_s": None,
                    "failsafe": "",
                }
            for k, rc in list(meeting.items()):
                if harness.meet(k):  # what onboard.startup.start does once the autopilot answers
                    zio = FakeZio(bus, rc.vehicle)
                    bus.zios[rc.vehicle] = zio
                    r = harness.runner(k, rc, zio)
                    r.config = replace(r.config, require_grant=True, **_no_own_admission(r))
                    if hasattr(r.state, "admission_asked_s"):
                        r.state = replace(r.state, admission_asked_s=now())
                    zio.route = (link.link_id,)  # the route the ground publishes for every vehicle
                    runners[k] = r
                    del meeting[k]
            sitl.advance(STEP_S)
            harness.exchange()
            for k, r in list(runners.items()):
                r.tick()
                rec = records[r.cfg.vehicle]
                ph = str(r.state.phase)
                if not rec["phases"] or rec["phases"][-1][1] != ph:
                    rec["phases"].append((round(sitl.time_s, 3), ph))
                    if r.state.phase is Phase.FAILSAFE:
                        rec["failsafe"] = f"{r.state.failsafe_kind}: {r.state.failsafe_reason}"
                if rec["protocol_after_wall_s"] is None and link.link_id in r.state.cache.links:
                    rec["protocol_after_wall_s"] = 0.0
                if r.state.phase is Phase.EXITED:
                    done_at.setdefault(k, sitl.time_s)
                    if sitl.time_s - done_at[k] >= 2.0:
                        del runners[k]
                        harness.detach(k)
                        bus.zios.pop(r.cfg.vehicle, None)
            harness.exchange()
            for g in groups.values():
                _admission_step(plan, g, runners, bus, world, records, now)
            if sitl.time_s >= next_ground:
                next_ground = sitl.time_s + 0.1
                bus.publish(station.tick())
                if bus.shadow is not None:
                    m = station.monitor.metrics(link.link_id)
                    state_of = partial(station.monitor.state_in, link_id=link.link_id)
                    bus.shadow.observe(now(), m.hamiltonian, m.vehicles, state_of)
                if len(metrics) % 5 == 0:
                    reading.append(_reading(sitl.time_s, observer.estimate(now()), gusts))
                recorder.maybe(now())
                m = station.snapshot().links[0]
                metrics.append([round(sitl.time_s, 3), len(m.vehicles), m.min_separation_m,
                                m.min_speed_mps, m.max_speed_mps, m.min_wall_distance_m,
                                m.hamiltonian, m.version])  # fmt: skip
            if plan.swap is not None and swapped is None and sitl.time_s >= plan.swap.at_s:
                reply, pubs = station.on_swap(link.link_id, json.dumps(plan.swapped_doc()).encode())
                bus.publish(pubs)
                swapped = json.loads(reply)
            if progress is not None and world.ticks % 250 == 0:
                tr = world.truth
                inside = tr.bins[-1].inside if tr.bins else 0
                progress(Progress(sitl.time_s, plan.duration_s, time.monotonic() - t0_wall,
                                  len(tr.entered), len(tr.exited), inside,
                                  len(tr.violations)))  # fmt: skip
    wall = time.monotonic() - t0_wall
    truth = world.finish().to_document()
    truth["stats"] = {"sim_s": sitl.time_s, "wall_s": wall, "realtime_factor": sitl.time_s / wall}
    ground = {
        "metric_columns": ["t_s", "inside", "min_sep_m", "min_speed_mps", "max_speed_mps",
                           "min_wall_m", "h", "version"],
        "metrics": [[None if isinstance(x, float) and math.isnan(x) else x for x in row]
                    for row in metrics],
        "alerts": bus.alerts,
        "admissions": bus.admissions,
        "admission_mode": (station.adaptive and "adaptive") or "fixed",
        "reading_columns": list(READING_COLUMNS),
        "reading": reading,
        "certified_lambda_s": observer.certified_lambda_s,
    }  # fmt: skip
    return {"world": truth, "ground": ground, "host0": {"vehicles": records}, "swap_reply": swapped}


READING_COLUMNS = (
    "t_s",
    "lambda_s",
    "lambda_used_s",
    "kappa",
    "kappa_excess",
    "kappa_used",
    "rate_per_hour",
    "certified_rate_per_hour",
    "lambda_observations",
    "gust_mps",
)


def _reading(t_s: float, e: Estimate, gusts: Gusts | None) -> list[Any]:
    """One row of what the observer reads (READING_COLUMNS; NaN as None)."""
    gust = 0.0
    if gusts is not None:
        gust = float(np.linalg.norm(gusts.at(t_s) - gusts.config.mean_enu_mps))
    row = [
        t_s,
        e.lambda_s,
        e.lambda_used_s,
        e.kappa,
        e.kappa_excess,
        e.kappa_used,
        e.rate_per_hour,
        e.certified_rate_per_hour,
        e.observations,
        gust,
    ]
    return [
        None
        if isinstance(x, float) and not math.isfinite(x)
        else round(x, 4)
        if isinstance(x, float)
        else x
        for x in row
    ]


def gusts_of(plan: Plan) -> Gusts | None:
    """The plan's ``--wind`` gusts (``Plan.extra["wind"]``: GustConfig fields), else None."""
    doc = plan.extra.get("wind")
    if not doc:
        return None
    fields = {
        **doc,
        "length_s": tuple(doc.get("length_s", (6.0, 16.0))),
        "mean_enu_mps": tuple(doc.get("mean_enu_mps", (0.0, 0.0, 0.0))),
    }
    return Gusts(GustConfig(**fields))


def _no_own_admission(r: Runner) -> dict[str, Any]:
    return {"admission_retry_s": math.inf} if hasattr(r.config, "admission_retry_s") else {}


def _admission_step(
    plan: Plan,
    g: _Group,
    runners: dict[int, Runner],
    bus: Bus,
    world: World,
    records: dict[str, dict[str, Any]],
    now: Any,
) -> None:
    """The group admission client of :class:`skylane.demo.hosts.Host`, stepped."""
    if g.released or any(k not in runners for k in g.members):
        return
    rs = [runners[k] for k in g.members]
    members = [plan.vehicles[k] for k in g.members]
    t = now()
    if g.slot_unix_s is None:
        links = [waiting_link(r, t) for r in rs]
        if t - plan.epoch_unix_s < max(g.retry_s, min(v.appear_s for v in members)):
            return
        if any(lk is None for lk in links):
            return
        link = links[0]
        assert link is not None
        request, etas = group_request(link, members, rs, t)
        decision = bus.admit(link.link_id, request)
        for r in rs:
            records[r.cfg.vehicle]["decisions"].append(decision)
        if not decision.get("granted"):
            g.retry_s = t - plan.epoch_unix_s + 2.0
            return
        g.slot_unix_s = float(decision["slot_unix_s"])
        for v, eta in zip(members, etas, strict=True):
            world.schedule(max(g.slot_unix_s - plan.epoch_unix_s - eta, world.sitl.time_s), v.index)
    done = True
    for r in rs:
        link = r.state.cache.active(plan.link_id, t)
        if plan.link_id in r.state.granted:
            continue
        if link is not None and at_fix(r, link):
            r.state = replace(r.state, granted=r.state.granted | {link.link_id})
            records[r.cfg.vehicle]["depart_s"] = round(t - plan.epoch_unix_s, 3)
            records[r.cfg.vehicle]["slot_s"] = round(g.slot_unix_s - plan.epoch_unix_s, 3)
        else:
            done = False
    g.released = done
