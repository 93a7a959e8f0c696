"""Executors of the demo: one :class:`onboard.runner.Runner` per vehicle, several per process.

Each executor is exactly what ``skylane onboard`` runs (``onboard.runner.start``): its own
MAVLink connection (UDP to its SITL vehicle), its own Zenoh session (protocols, route,
neighbour states in; its state and alerts out) and its own state machine; only the event
loop (and the process) is shared. The clock is the SITL's simulated time
(:mod:`skylane.demo_clock`), so the executors run at the SITL's speed-up.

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
from typing import Any

import numpy as np

from onboard.executor import Phase
from onboard.guidance import GuidanceConfig, entering_acceleration, own_in_link
from onboard.runner import Runner, RunnerConfig, start
from protocols import Link
from skylane.demo_clock import SharedClock
from skylane.demo_plan import Plan, VehiclePlan

log = logging.getLogger("skylane.demo.exec")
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


@dataclass
class VehicleRecord:
    vehicle: str
    started_wall_s: float = 0.0
    protocol_after_wall_s: float | None = None  # late joiner: start -> protocol in cache
    requested_s: list[float] = field(default_factory=list)
    decisions: list[dict[str, Any]] = field(default_factory=list)
    granted_s: float | None = None
    depart_s: float | None = None
    slot_s: float | None = None
    predicted_entry_m: list[float] | None = None
    phases: list[tuple[float, str]] = field(default_factory=list)
    failsafe: str = ""
    latency_ms: float | None = None
    error: str = ""


class Host:
    """The executors of one host process (a slice of the plan's groups)."""

    def __init__(self, plan: Plan, host: int, clock: SharedClock, session: Any) -> None:
        self.plan = plan
        self.host = host
        self.clock = clock
        self.session = session  # the host's Zenoh session for admission requests
        self.records: dict[str, VehicleRecord] = {}
        self.stop = asyncio.Event()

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
        async with contextlib.AsyncExitStack() as stack:
            runners: list[Runner] = []
            for v in members:
                rec = self.records.setdefault(v.vehicle, VehicleRecord(v.vehicle))
                try:
                    runners.append(await self._start(v, stack, rec))
                except Exception as exc:  # one vehicle that cannot start is reported, not fatal
                    rec.error = f"{type(exc).__name__}: {exc}"
                    log.exception("%s did not start", v.vehicle)
            if not runners:
                return
            stops = [asyncio.Event() for _ in runners]
            async with asyncio.TaskGroup() as tg:
                for r, s in zip(runners, stops, strict=True):
                    tg.create_task(r.run(s))
                    tg.create_task(self._watch(r, s))
                tg.create_task(self._admit(runners))

    async def _start(
        self, v: VehiclePlan, stack: contextlib.AsyncExitStack, rec: VehicleRecord
    ) -> Runner:
        cfg = RunnerConfig(
            mavlink=f"udpin://127.0.0.1:{self.plan.mavlink_base_port + v.index}",
            vehicle=v.vehicle,
            network=self.plan.network,
            zenoh_connect=(self.plan.zenoh_endpoint,),
        )
        rec.started_wall_s = time.monotonic()
        runner = await start(cfg, stack, clock=self.clock.now_unix_s)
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
                rec.protocol_after_wall_s = time.monotonic() - rec.started_wall_s
            if st.phase != last:
                last = st.phase
                rec.phases.append((round(now, 3), str(st.phase)))
                if st.phase is Phase.FAILSAFE:
                    rec.failsafe = f"{st.failsafe_kind}: {st.failsafe_reason}"
            if st.phase is Phase.EXITED:
                done_s = done_s if done_s is not None else now
                if now - done_s >= 2.0:  # its EXITED state has been published by then
                    stop.set()
            await asyncio.sleep(POLL_WALL_S)
        if runner.latencies_s:
            rec.latency_ms = 1e3 * float(np.median(np.array(runner.latencies_s)))

    # ----------------------------------------------------------------------------- admission
    def _ready(self, r: Runner) -> Link | None:
        st = r.state
        now = self.clock.now_unix_s()
        if st.phase is not Phase.WAITING or st.telemetry is None or st.status is None:
            return None
        if not st.status.armed or not st.route or now - st.telemetry.t_s > 0.5:
            return None
        link = st.cache.active(st.route[0], now)
        if link is None:
            return None
        q, _, _ = own_in_link(st.telemetry, link)
        upstream = not np.all(link.entrance.A @ q <= link.entrance.b_m)
        return link if upstream and float(np.linalg.norm(q)) < 2000.0 else None

    async def _admit(self, runners: list[Runner]) -> None:
        leader = runners[0]
        rec = self.records[leader.cfg.vehicle]
        while not self.stop.is_set():
            links = [self._ready(r) for r in runners]
            if any(lk is None for lk in links):
                if all(r.state.phase is not Phase.WAITING for r in runners):
                    return
                await asyncio.sleep(POLL_WALL_S)
                continue
            link = links[0]
            assert link is not None
            preds = []
            for r in runners:
                assert r.state.telemetry is not None
                q, p, _ = own_in_link(r.state.telemetry, link)
                preds.append(predict_entry(q, p, link, r.config.guidance))
            eta = max(t for _, _, t in preds)
            now_unix = self.clock.now_unix_s()
            request = {
                "vehicle": leader.cfg.vehicle,
                "group": [r.cfg.vehicle for r in runners[1:]],
                "q_m": [np.round(q, 3).tolist() for q, _, _ in preds],
                "p_mps": [np.round(p, 3).tolist() for _, p, _ in preds],
                "earliest_unix_s": now_unix + eta,
            }
            for r in runners:
                self.records[r.cfg.vehicle].requested_s.append(round(self.sim_s(), 3))
            decision = await self._ask(link.link_id, request)
            for r in runners:
                self.records[r.cfg.vehicle].decisions.append(
                    {"t_s": round(self.sim_s(), 3), **(decision or {"granted": False})}
                )
            if not decision or not decision.get("granted"):
                why = (decision or {}).get("reason", "no answer from the ground")
                log.info("%s: admission not granted: %s", leader.cfg.vehicle, why)
                await self.until_sim(self.sim_s() + 2.0)
                continue
            slot_unix = float(decision["slot_unix_s"])
            granted_sim = self.sim_s()
            # wait upstream (the autopilot loiters) until slot - time to the entrance
            while not self.stop.is_set():
                etas = []
                for r in runners:
                    assert r.state.telemetry is not None
                    q, p, _ = own_in_link(r.state.telemetry, link)
                    etas.append(predict_entry(q, p, link, r.config.guidance)[2])
                if self.clock.now_unix_s() >= slot_unix - max(etas):
                    break
                await asyncio.sleep(4 * POLL_WALL_S)
            depart = self.sim_s()
            for r, (q, _, _) in zip(runners, preds, strict=True):
                r.state = replace(r.state, granted=r.state.granted | {link.link_id})
                vr = self.records[r.cfg.vehicle]
                vr.granted_s, vr.depart_s = granted_sim, depart
                vr.slot_s = slot_unix - self.plan.epoch_unix_s
                vr.predicted_entry_m = np.round(q, 2).tolist()
            return

    async def _ask(self, link_id: str, request: dict[str, Any]) -> dict[str, Any] | None:
        from ground.zenoh_io import query_json

        key = f"skylane/{self.plan.network}/admission/{link_id}"
        payload = json.dumps(request).encode()
        replies = await asyncio.to_thread(query_json, self.session, key, payload, 5.0)
        return replies[0][1] if replies else None

    def document(self) -> dict[str, Any]:
        return {"host": self.host, "vehicles": {k: vars(v) for k, v in self.records.items()}}
