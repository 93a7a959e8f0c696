"""Executors of the demo: one :class:`onboard.runner.Runner` per vehicle, several per process.

Each executor is exactly what ``skylane onboard`` runs (``onboard.startup.start``): its own
MAVLink connection (UDP to its SITL vehicle), its own Zenoh session (protocols, route,
neighbour states in; its state and alerts out) and its own state machine; only the event
loop (and the process) is shared. The clock is the SITL's simulated time
(:mod:`skylane.demo.clock`), so the executors run at the SITL's speed-up.

Admission (design.md section 4, ``skylane/<net>/admission/<link>``): the executors are
started with ``require_grant``; a group's admission client predicts where and when each
member will cross the entrance (the entering law of :mod:`onboard.guidance`, integrated
forward), asks the ground for the group, waits upstream (the autopilot loiters) until the
slot minus the predicted time to the entrance, and then hands the grant to the members'
state machines. A denial is retried.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from onboard.config import RunnerConfig
from onboard.flightlog.writer_io import resolve_path
from onboard.guidance import GuidanceConfig, entering_acceleration, own_in_link
from onboard.runner import Runner
from onboard.startup import start
from onboard.state import Phase
from onboard.zenoh_io import ZenohIO, ZenohNotYetReachable
from protocols import Link
from protocols.document.geometry import inside_tube
from protocols.wire import topics
from skylane.demo.clock import SharedClock
from skylane.demo.plan import Plan, VehiclePlan

log = logging.getLogger("skylane.demo.orchestrator.exec")
POLL_WALL_S = 0.02


def predict_entry(
    q_m: np.ndarray, p_mps: np.ndarray, link: Link, cfg: GuidanceConfig, dt_s: float = 0.1
) -> tuple[np.ndarray, np.ndarray, float]:
    """Where, how fast and after how long (s) the entering law brings a vehicle to x = 0.

    A double integrator under :func:`onboard.guidance.entering_acceleration` (the law the
    executor flies while ENTERING), from the vehicle's current link-frame state.
    """
    q, p = np.array(q_m, dtype=float), np.array(p_mps, dtype=float)
    if np.all(link.entrance.A @ q <= link.entrance.b_m):
        return q, p, 0.0
    t = 0.0
    while t < 300.0:
        u = entering_acceleration(q, p, link, cfg)
        p = p + u * dt_s
        q = q + p * dt_s
        t += dt_s
        if np.all(link.entrance.A @ q <= link.entrance.b_m):
            return q, p, t
    return q, p, math.inf


def waiting_link(r: Runner, now_unix_s: float) -> Link | None:
    """The first link of ``r``'s route if it waits for a grant with route and protocol."""
    st = r.state
    if st.phase is not Phase.WAITING or not st.route:
        return None
    return st.cache.active(st.route[0], now_unix_s)


def group_request(
    link: Link, members: list[VehiclePlan], runners: list[Runner], now_unix_s: float
) -> tuple[dict[str, Any], list[float]]:
    """The group's admission request (predicted entry states from the approach fixes at the
    link's speed) and each member's time from its fix to the entrance, s."""
    preds = []
    v_hat = np.asarray(link.v_hat_mps, dtype=float)
    for v, r in zip(members, runners, strict=True):
        preds.append(predict_entry(np.array(v.q_spawn_m), v_hat, link, r.config.guidance))
    etas = [t for _, _, t in preds]
    request = {
        "vehicle": runners[0].cfg.vehicle,
        "group": [r.cfg.vehicle for r in runners[1:]],
        "q_m": [np.round(q, 3).tolist() for q, _, _ in preds],
        "p_mps": [np.round(p, 3).tolist() for _, p, _ in preds],
        "earliest_unix_s": now_unix_s + max(etas),
    }
    return request, etas


def at_fix(r: Runner, link: Link) -> bool:
    """The vehicle is airborne and armed upstream of the entrance (it has appeared)."""
    st = r.state
    if st.telemetry is None or st.status is None or not st.status.armed:
        return False
    q, _, _ = own_in_link(st.telemetry, link)
    upstream = not np.all(link.entrance.A @ q <= link.entrance.b_m)
    return bool(upstream and float(np.linalg.norm(q)) < 2000.0)


@dataclass
class VehicleRecord:
    vehicle: str
    started_wall_s: float = 0.0
    joined_wall_s: float = 0.0  # its Zenoh session is open
    protocol_after_wall_s: float | None = None  # late joiner: joined -> protocol in cache
    start_to_protocol_wall_s: float | None = None  # executor start -> protocol in cache
    requested_s: list[float] = field(default_factory=list)
    decisions: list[dict[str, Any]] = field(default_factory=list)
    granted_s: float | None = None
    depart_s: float | None = None
    slot_s: float | None = None
    predicted_entry_m: list[float] | None = None
    phases: list[tuple[float, str]] = field(default_factory=list)
    failsafe: str = ""
    latency_ms: float | None = None
    resumed_s: float | None = None  # a restarted host handed it its grant inside the link
    error: str = ""
    neighbour_sources: dict[str, int] = field(default_factory=dict)  # most seen at once
    zenoh_faults: dict[str, float] | None = None  # what the fault injection did to its states
    stale_states: int = 0  # received states dropped as duplicate or out of order
    stream_requests: int = 0  # times the telemetry streams had to be asked for again
    held_steps: int = 0  # executor steps that held the last setpoints (own telemetry late)


class Host:
    """The executors of one host process (a slice of the plan's groups)."""

    def __init__(
        self, plan: Plan, host: int, clock: SharedClock, session: Any, run_dir: Path
    ) -> None:
        self.run_dir = run_dir
        self.plan = plan
        self.host = host
        self.clock = clock
        self.session = session  # the host's Zenoh session for admission requests
        self.records: dict[str, VehicleRecord] = {}
        self.stop = asyncio.Event()
        self.active: dict[str, Runner] = {}  # vehicle -> running executor
        # started before and killed (a chaos step): resume the groups already admitted
        marker = run_dir / f"started.host{host}"
        self.resumed = marker.exists()
        marker.write_text(str(time.time()))

    def caught_up_s(self) -> float:
        """Simulated time up to which every running executor has taken in its telemetry
        (what this process beats: a starved event loop holds the SITL back).

        On a lossy link (``--loss``) the telemetry the beat waits for may never come (the
        SITL would wait for ever), and taking in datagrams is cheap while the steps are not:
        there it is the time of each executor's last step (one runs at least every 0.1
        simulated s, telemetry or not), so a process too starved to step holds the SITL
        back before an executor's watchdog (1 s without a step) can fire.
        """
        now = self.sim_s()
        if self.plan.faults is not None:
            ticks = [r.last_tick_s for r in self.active.values() if r.last_tick_s > 0]
            return min([now, *(t - self.plan.epoch_unix_s for t in ticks)])
        times = [
            r.mav.store.telemetry.t_s - self.plan.epoch_unix_s
            for r in self.active.values()
            if r.mav.store.telemetry is not None
        ]
        return min([now, *times])

    def sim_s(self) -> float:
        return self.clock.sim_s()

    async def until_sim(self, t_s: float) -> None:
        while self.sim_s() < t_s and not self.stop.is_set():
            await asyncio.sleep(POLL_WALL_S)

    async def run(self) -> None:
        groups: dict[int, list[VehiclePlan]] = {}
        for v in self.plan.vehicles:
            if v.host == self.host:
                groups.setdefault(v.group, []).append(v)
        async with asyncio.TaskGroup() as tg:
            for members in groups.values():
                tg.create_task(self.fly_group(members))

    # ----------------------------------------------------------------------------- a group
    async def fly_group(self, members: list[VehiclePlan]) -> None:
        await self.until_sim(min(v.start_s for v in members))
        if self.stop.is_set():
            return
        async with contextlib.AsyncExitStack() as stack, asyncio.TaskGroup() as tg:
            runners: list[Runner] = []
            for v in members:
                rec = self.records.setdefault(v.vehicle, VehicleRecord(v.vehicle))
                try:
                    runner = await self._start(v, stack, rec)
                except Exception as exc:  # one vehicle that cannot start is reported, not fatal
                    rec.error = f"{type(exc).__name__}: {exc}"
                    log.exception("%s did not start", v.vehicle)
                    continue
                stop = asyncio.Event()
                self.active[v.vehicle] = runner
                tg.create_task(runner.run(stop))  # flying (and ticking) from now on
                tg.create_task(self._watch(runner, stop))
                runners.append(runner)
            if len(runners) == len(members):
                admitted = all((self.run_dir / "appear" / str(v.index)).exists() for v in members)
                if self.resumed and admitted:
                    tg.create_task(self._resume(runners, members))
                else:
                    tg.create_task(self._admit(runners, members))

    async def _start(
        self, v: VehiclePlan, stack: contextlib.AsyncExitStack, rec: VehicleRecord
    ) -> Runner:
        cfg = RunnerConfig(
            mavlink=f"udpout://127.0.0.1:{self.plan.mavlink_base_port + v.index}",
            vehicle=v.vehicle,
            network=self.plan.network,
            zenoh_connect=(self.plan.zenoh_endpoint,),
            route=(self.plan.link_id,),  # as `skylane onboard --route L1`; the ground's agrees
            # the runner's step timer and position-step throttle run on the wall clock: at
            # the speed-up, so that they are 10 Hz and 50 Hz of simulated time (a lost
            # position is then noticed 0.1 simulated s later, not 0.1 x speed-up)
            rate_hz=10.0 * self.plan.speedup,
            max_rate_hz=50.0 * self.plan.speedup,
            flight_log=self._flight_log(v.vehicle),
        )
        rec.started_wall_s = time.monotonic()
        # onboard.startup.start, with the Zenoh session opened off the event loop: a peer's
        # zenoh.open blocks for its scouting delay (0.5 s), which would starve the other
        # executors of this process of their telemetry for that long
        runner = await start(replace(cfg, zenoh=False), stack, clock=self.clock.now_unix_s)
        # the watchdog on the shared simulated clock: the world waits for the slowest process,
        # so a host starved by a loaded machine is not an executor whose loop froze
        runner.watchdog_clock = self.clock.now_unix_s
        zio = ZenohIO(
            cfg.network,
            cfg.vehicle,
            settings=self.plan.zenoh_settings(self.run_dir, "executor"),
            clock=self.clock.now_unix_s,
            faults=self.plan.fault_config,
        )
        runner.zio = await self._open_zenoh(stack, zio)
        rec.joined_wall_s = time.monotonic()
        runner.cfg = cfg
        runner.zio.watch_links(cfg.route)
        # Wait in WAITING for a grant. The group's admission client below asks for the whole
        # group at once; the executor's own per-vehicle request (if this onboard version has
        # one) is kept from firing, so that the ground sees one request per group.
        changes: dict[str, Any] = {"require_grant": True}
        if hasattr(runner.config, "admission_retry_s"):
            changes["admission_retry_s"] = math.inf
        runner.config = replace(runner.config, **changes)
        if hasattr(runner.state, "admission_asked_s"):
            runner.state = replace(runner.state, admission_asked_s=self.clock.now_unix_s())
        return runner

    async def _open_zenoh(
        self, stack: contextlib.AsyncExitStack, zio: ZenohIO, timeout_s: float = 60.0
    ) -> ZenohIO:
        """Open the executor's client session, dialling again while its hub is down (a
        ground or router killed by a chaos step when this executor starts), as
        ``onboard.startup`` does up to its connect timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                return await asyncio.to_thread(stack.enter_context, zio)
            except ZenohNotYetReachable:
                if time.monotonic() > deadline or self.stop.is_set():
                    raise
                await asyncio.sleep(0.2)

    def _flight_log(self, vehicle: str) -> str:
        """``skylane demo --out DIR`` (run_dir is DIR/run) -> DIR/flightlogs/<vehicle>.jsonl,
        over a previous run's; one this run wrote (a host killed and restarted) is kept."""
        path = self.run_dir.parent / "flightlogs" / f"{vehicle}.jsonl"
        run_started = (self.run_dir / "plan.json").stat().st_mtime
        if path.exists() and path.stat().st_mtime >= run_started:
            path = resolve_path(str(path), vehicle, ".jsonl", time.time())
        return str(path)

    async def _watch(self, runner: Runner, stop: asyncio.Event) -> None:
        """Record phases and the late-joiner latency; stop the executor after its exit."""
        rec = self.records[runner.cfg.vehicle]
        link_id = self.plan.link_id
        last = None
        done_s: float | None = None
        while not stop.is_set():
            if self.stop.is_set():
                stop.set()
                break
            now = self.sim_s()
            st = runner.state
            if rec.protocol_after_wall_s is None and link_id in st.cache.links:
                rec.protocol_after_wall_s = time.monotonic() - rec.joined_wall_s
                rec.start_to_protocol_wall_s = time.monotonic() - rec.started_wall_s
            counts: dict[str, int] = {}
            for key in st.neighbours.entries:
                src = key.split(":", 1)[0]
                counts[src] = counts.get(src, 0) + 1
            for src, n in counts.items():
                rec.neighbour_sources[src] = max(rec.neighbour_sources.get(src, 0), n)
            if st.phase != last:
                last = st.phase
                rec.phases.append((round(now, 3), str(st.phase)))
                if st.phase is Phase.FAILSAFE:
                    rec.failsafe = (
                        f"{st.failsafe_kind}: {st.failsafe_reason}"
                        if st.failsafe_kind
                        else "runner: handed back by the runner (watchdog or shutdown)"
                    )
            if st.phase is Phase.EXITED:
                done_s = done_s if done_s is not None else now
                if now - done_s >= 2.0:  # its EXITED state has been published by then
                    stop.set()
            await asyncio.sleep(POLL_WALL_S)
        self.active.pop(runner.cfg.vehicle, None)
        if isinstance(runner.zio, ZenohIO):
            counters = runner.zio.fault_counters()
            rec.zenoh_faults = None if counters is None else counters.to_document()
            rec.stale_states = runner.zio.stale_states
        rec.held_steps = getattr(runner.state, "held_steps", 0)
        rec.stream_requests = runner.stream_requests_sent
        if runner.latencies_s:
            rec.latency_ms = 1e3 * float(np.median(np.array(runner.latencies_s)))

    # ----------------------------------------------------------------------------- admission
    async def _admit(self, runners: list[Runner], members: list[VehiclePlan]) -> None:
        """Ask for the group's entry slot, have it brought to its approach fix at slot - ETA,
        and release it into the executors' ENTERING when it is there."""
        leader = runners[0]
        due_s = min(v.appear_s for v in members)
        while not self.stop.is_set():
            await self.until_sim(due_s)
            now_unix = self.clock.now_unix_s()
            links = [waiting_link(r, now_unix) for r in runners]
            if any(lk is None for lk in links):
                await asyncio.sleep(POLL_WALL_S)
                continue
            link = links[0]
            assert link is not None
            request, etas = group_request(link, members, runners, now_unix)
            decision = await self._ask(link.link_id, request)
            for r in runners:
                self.records[r.cfg.vehicle].requested_s.append(round(self.sim_s(), 3))
                self.records[r.cfg.vehicle].decisions.append(
                    {"t_s": round(self.sim_s(), 3), **(decision or {"granted": False})}
                )
            if not decision or not decision.get("granted"):
                why = (decision or {}).get("reason", "no answer from the ground")
                log.info("%s: admission not granted: %s", leader.cfg.vehicle, why)
                due_s = self.sim_s() + 2.0
                continue
            slot_s = float(decision["slot_unix_s"]) - self.plan.epoch_unix_s
            appear = {
                v.index: max(slot_s - eta, self.sim_s())
                for v, eta in zip(members, etas, strict=True)
            }
            for index, t_s in appear.items():
                self.schedule_appear(index, t_s)
            break
        # released when the autopilot shows it at its fix (armed, upstream of the entrance)
        pending = list(zip(runners, members, strict=True))
        while pending and not self.stop.is_set():
            for r, v in list(pending):
                link = r.state.cache.active(self.plan.link_id, self.clock.now_unix_s())
                if link is not None and at_fix(r, link):
                    r.state = replace(r.state, granted=r.state.granted | {link.link_id})
                    vr = self.records[r.cfg.vehicle]
                    vr.depart_s, vr.slot_s = round(self.sim_s(), 3), slot_s
                    pending.remove((r, v))
            await asyncio.sleep(POLL_WALL_S)

    async def _resume(self, runners: list[Runner], members: list[VehiclePlan]) -> None:
        """A restarted host's group that had been admitted: a member inside the link is
        handed its grant at once (a new executor on an aircraft in flight re-engages; the
        ground's journal holds the grant), one still upstream asks again (the ground answers
        with the grant it keeps) and is released at its fix as usual."""
        link_id = self.plan.link_id
        waiting = list(zip(runners, members, strict=True))
        upstream: list[tuple[Runner, VehiclePlan]] = []
        while waiting and not self.stop.is_set():
            now = self.clock.now_unix_s()
            for r, v in list(waiting):
                link = r.state.cache.active(link_id, now)
                st = r.state
                if link is None or st.telemetry is None or st.status is None:
                    continue
                q, _, _ = own_in_link(st.telemetry, link)
                if bool(inside_tube(q.reshape(1, 3), link)[0]):
                    r.state = replace(st, granted=st.granted | {link_id})
                    rec = self.records[r.cfg.vehicle]
                    rec.resumed_s = round(self.sim_s(), 3)
                    log.warning("%s: resumed inside %s", r.cfg.vehicle, link_id)
                    waiting.remove((r, v))
                elif at_fix(r, link):
                    upstream.append((r, v))
                    waiting.remove((r, v))
                elif not st.status.armed or float(q[0]) > 0.0:
                    waiting.remove((r, v))  # past the link (parked): nothing to resume
            await asyncio.sleep(POLL_WALL_S)
        if upstream:
            await self._admit([r for r, _ in upstream], [v for _, v in upstream])

    def schedule_appear(self, index: int, t_s: float) -> None:
        """Tell the SITL process (a file it polls) when to bring vehicle ``index`` in."""
        folder = self.run_dir / "appear"
        tmp = folder / f"{index}.tmp"
        tmp.write_text(repr(float(t_s)))
        tmp.replace(folder / str(index))

    async def _ask(self, link_id: str, request: dict[str, Any]) -> dict[str, Any] | None:
        from ground.zenoh_io import query_json

        key = topics.admission_key(self.plan.network, link_id)
        payload = json.dumps(request).encode()
        replies = await asyncio.to_thread(query_json, self.session, key, payload, 5.0)
        if replies:  # every acknowledgement received, kept at once (the chaos tests compare
            # them with the ground's journal after a kill -9)
            with (self.run_dir / f"acks.host{self.host}.jsonl").open("a") as f:
                f.write(json.dumps({"sim_s": round(self.sim_s(), 3), "reply": replies[0][1]}))
                f.write("\n")
        return replies[0][1] if replies else None

    def document(self) -> dict[str, Any]:
        return {"host": self.host, "vehicles": {k: vars(v) for k, v in self.records.items()}}
