"""The demo's child processes: ``python -m skylane.demo.processes ROLE RUN_DIR [INDEX]``.

Roles: ``world`` (the SITL with the scenario, served over UDP; it owns the shared clock),
``ground`` (broadcaster + admission + monitor on Zenoh), ``host`` (executors of one slice
of the groups), ``rogue`` (the plain script flying the rogue vehicle), ``router`` (with
``--router``: ``skylane router``'s own code, the Zenoh hub). Each reads
``RUN_DIR/plan.json`` (the router only its endpoint, ``router RUN_DIR ENDPOINT``), writes
``RUN_DIR/ready.<role><index>`` when it is up and its results as
``RUN_DIR/<role><index>.json`` when it stops (SIGTERM, SIGINT, or the end of the simulated
run for ``world``).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import signal
import sys
import threading
import time
from functools import partial
from pathlib import Path
from typing import Any

from protocols.wire import topics
from skylane.demo.clock import SharedClock
from skylane.demo.plan import Plan

log = logging.getLogger("skylane.demo.orchestrator")
router_log = logging.getLogger("skylane.router")
PACE_BUDGET_S = 0.15  # simulated s the SITL may run ahead of the slowest process
BEAT_WALL_S = 0.005


def _ready(run_dir: Path, name: str) -> None:
    (run_dir / f"ready.{name}").write_text(str(time.time()))


def wait_ready(run_dir: Path, names: list[str], timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not all((run_dir / f"ready.{n}").exists() for n in names):
        if time.monotonic() > deadline:
            missing = [n for n in names if not (run_dir / f"ready.{n}").exists()]
            raise TimeoutError(f"demo processes not ready after {timeout_s:g} s: {missing}")
        time.sleep(0.05)


def _write(path: Path, doc: Any) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc))
    tmp.replace(path)


# ------------------------------------------------------------------------------- world
def world_main(run_dir: Path, names: list[str]) -> None:
    from protocols.wire.endpoints import parse_endpoint
    from skylane.demo.world import World, WorldSitl, sitl_config

    plan = Plan.read(run_dir / "plan.json")
    clock = SharedClock(run_dir / "clock.bin", plan.epoch_unix_s, plan.speedup, writer=True)
    sitl = WorldSitl(sitl_config(plan))
    wall0 = [time.monotonic()]
    stop_box: list[asyncio.Event] = []

    def on_tick(world: World) -> None:
        t = world.sitl.time_s
        tr = world.truth
        inside = tr.bins[-1].inside if tr.bins else 0
        clock.publish(
            t,
            (float(len(tr.entered)), float(len(tr.exited)), float(inside),
             time.monotonic() - wall0[0], float(len(tr.violations))),
        )  # fmt: skip
        if t >= plan.duration_s and stop_box:
            stop_box[0].set()

    appear_dir = run_dir / "appear"
    appear_dir.mkdir(exist_ok=True)
    seen: set[str] = set()

    def appear_source() -> list[tuple[float, int]]:
        """Groups the executor hosts had admitted: (time, vehicle index) files."""
        out = []
        for path in appear_dir.iterdir():
            if path.suffix == "" and path.name not in seen:
                seen.add(path.name)
                out.append((float(path.read_text()), int(path.name)))
        return out

    world = World(plan, sitl, on_tick=on_tick, appear_source=appear_source)
    sitl.world = world
    beats = len(names)  # ground, hosts, rogue: see Plan.beat_slot
    paced = [0.0]
    # the SITL listens on every vehicle's port from the start (udpin); each executor sends
    # from an ephemeral port, so no port is bound late (and taken meanwhile)
    endpoint = parse_endpoint(
        f"udpin://127.0.0.1:{plan.mavlink_base_port}", vehicles=sitl.n, allow_serial=False
    )

    async def main() -> Any:
        stop = asyncio.Event()
        stop_box.append(stop)
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        _ready(run_dir, "world")
        await asyncio.to_thread(wait_ready, run_dir, names, 120.0)
        wall0[0] = time.monotonic()
        clock.publish(0.0)
        return await _serve_paced(sitl, endpoint, plan.speedup, stop, clock, beats, paced)

    stats = asyncio.run(main())
    truth = world.finish()
    doc = truth.to_document()
    doc["stats"] = {
        "sim_s": sitl.time_s,
        "wall_s": stats.wall_s,
        "realtime_factor": stats.realtime_factor,
        "frames_out": sitl.frames_out,
        "datagrams_in": sitl.datagrams_in,
        "paced_wall_s": paced[0],
        "faults": stats.faults,
    }
    _write(run_dir / "world.json", doc)


async def _serve_paced(
    sitl: Any,
    endpoint: Any,
    speedup: float,
    stop: asyncio.Event,
    clock: SharedClock,
    beats: int,
    paced: list[float],
) -> Any:
    """:func:`sitl.serve_io.serve`'s real-time loop, held back to the slowest process.

    Simulated time follows the wall clock x ``speedup`` but never runs more than
    PACE_BUDGET_S ahead of the slowest beat (the executors beat the time of the telemetry
    they have taken in); a few ticks at a time, so that the vehicles' commands are read
    between them.
    """
    from sitl.clock import RealtimeClock
    from sitl.serve_io import ServeStats, udp_attached

    stats = ServeStats()
    async with udp_attached(sitl, endpoint, speedup, stats):
        rt = RealtimeClock(speedup, start_s=sitl.time_s)
        wall0, tick = time.monotonic(), sitl.config.tick_s
        while not stop.is_set():
            target = rt.now_s()
            if target - sitl.time_s > 50 * tick:  # behind: let simulated time slip
                rt = RealtimeClock(speedup, start_s=sitl.time_s)
                target = sitl.time_s + tick
            allowed = clock.slowest(beats) + PACE_BUDGET_S
            n = min(sitl.stepper.due(min(target, allowed)), 5)
            for _ in range(n):
                sitl.tick()
                stats.ticks += 1
            if n == 0 and allowed < target:  # waiting for a starved process
                t0 = time.monotonic()
                await asyncio.sleep(0.001)
                paced[0] += time.monotonic() - t0
                continue
            delay = rt.wall_delay_s(sitl.time_s + tick)
            if delay > 0:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), timeout=delay)
            else:
                await asyncio.sleep(0)
    stats.sim_s = sitl.time_s
    stats.wall_s = time.monotonic() - wall0
    return stats


# ------------------------------------------------------------------------------- ground
def ground_main(run_dir: Path, web: str | None = None) -> None:
    import os

    from ground.journal.sqlite_io import JournalFile
    from ground.network import load_network_file
    from ground.station import GroundStation, estimate_lambda_s
    from ground.web.picture import StationPicture
    from ground.web.recording import Recorder
    from ground.zenoh_io import GroundNode, open_session
    from skylane.demo.web import web_for_demo

    plan = Plan.read(run_dir / "plan.json")
    clock = SharedClock(run_dir / "clock.bin", plan.epoch_unix_s, plan.speedup)
    network = load_network_file(run_dir / "link.json")
    vehicles = [v.vehicle for v in plan.vehicles]
    # the journal (issue 18): a ground killed and started again resumes from it
    journal = JournalFile(run_dir / "ground.journal", network.name)
    station = GroundStation(
        network,
        clock=clock.now_unix_s,
        routes={v: (plan.link_id,) for v in vehicles},
        lambda_for=partial(estimate_lambda_s, trials=8),
        journal=journal,
        start_doc={"pid": os.getpid(), "sim_s": round(clock.sim_s(), 3)},
        admission=str(plan.extra.get("admission", "fixed")),  # --admission (ground.adaptive)
    )
    lock = threading.Lock()
    alerts: list[dict[str, Any]] = []
    admissions: list[dict[str, Any]] = []
    metrics: list[list[Any]] = []
    on_admission = station.on_admission

    def admission(link_id: str, payload: bytes | None) -> bytes:
        reply = on_admission(link_id, payload)
        with lock:
            admissions.append({"t_s": round(clock.sim_s(), 3), **json.loads(reply)})
        return reply

    station.on_admission = admission  # type: ignore[method-assign]
    # every state the ground received, with its arrival time (ground clock): the monitor's
    # input, to replay it offline (tests/ground: a lossy trace for the malfunction test)
    states_log = (run_dir / "ground-states.jsonl").open("a", buffering=1 << 16)
    on_state = station.on_state

    def state_in(payload: bytes) -> None:
        rx = clock.now_unix_s()
        on_state(payload)
        with lock:
            states_log.write(f'{{"rx_unix_s":{rx!r},"state":{payload.decode(errors="replace")}}}\n')

    station.on_state = state_in  # type: ignore[method-assign]

    def on_alert(sample: Any) -> None:
        try:
            doc = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        with lock:
            alerts.append({"rx_s": round(clock.sim_s(), 3), **doc})

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    picture = StationPicture(station)
    with (
        # the hub without a router; with one, a client of it like the executors
        open_session(plan.zenoh_settings(run_dir, "ground")) as session,
        GroundNode(station, session) as node,
        # append: a ground restarted in the run (--chaos) goes on with the same recording
        Recorder(run_dir, picture, plan.epoch_unix_s, append=True) as recorder,
        web_for_demo(picture, web, run_dir),
    ):
        sub = session.declare_subscriber(topics.alerts_selector(plan.network), on_alert)
        _ready(run_dir, "ground")
        next_s = 0.0
        slot = plan.beat_slot("ground")
        while not stop.is_set():
            clock.beat(slot)
            now = clock.sim_s()
            if now < next_s:
                time.sleep(BEAT_WALL_S)
                continue
            next_s = now + 0.1
            node.step()
            recorder.maybe(clock.now_unix_s())
            m = station.snapshot().links[0]
            metrics.append(
                [round(now, 3), len(m.vehicles), m.min_separation_m, m.min_speed_mps,
                 m.max_speed_mps, m.min_wall_distance_m, m.hamiltonian, m.version]
            )  # fmt: skip
        sub.undeclare()
    station.close("end of the demo")
    journal.close()
    with lock:
        states_log.close()
    with lock:
        doc = {
            "metric_columns": [
                "t_s", "inside", "min_sep_m", "min_speed_mps", "max_speed_mps",
                "min_wall_m", "h", "version",
            ],
            "metrics": [[None if isinstance(x, float) and x != x else x for x in row]
                        for row in metrics],
            "alerts": alerts,
            "admissions": admissions,
            "dropped_states": station.dropped_states,
        }  # fmt: skip
    _write(run_dir / "ground.json", doc)


# ------------------------------------------------------------------------------- hosts
def host_main(run_dir: Path, index: int) -> None:
    from ground.zenoh_io import open_session
    from skylane.demo.hosts import Host

    plan = Plan.read(run_dir / "plan.json")
    clock = SharedClock(run_dir / "clock.bin", plan.epoch_unix_s, plan.speedup)
    with open_session(plan.zenoh_settings(run_dir, "service")) as session:
        host = Host(plan, index, clock, session, run_dir)

        async def beat() -> None:
            slot = plan.beat_slot(f"host{index}")
            while True:
                clock.beat(slot, host.caught_up_s())
                await asyncio.sleep(BEAT_WALL_S)

        async def main() -> None:
            loop = asyncio.get_running_loop()
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.add_signal_handler(sig, host.stop.set)
            _ready(run_dir, f"host{index}")
            beating = asyncio.create_task(beat())
            try:
                await host.run()
                await host.stop.wait()  # keep beating until the end, or the SITL would wait
            finally:
                beating.cancel()

        try:
            asyncio.run(main())
        finally:
            _write(run_dir / f"host{index}.json", host.document())


# ------------------------------------------------------------------------------ router
def router_main(run_dir: Path, endpoint: str, bind_timeout_s: float = 10.0) -> None:
    """``skylane router --listen ENDPOINT`` (its :func:`~skylane.commands.router.serve`):
    ``ready.router`` holds the endpoint it is bound to (a port 0 resolved), and every
    session it sees open or close is a line of ``router-events.jsonl`` (simulated time from
    the shared clock once the world has started it). Started again after a ``kill -9`` on
    the same port, it retries the bind for ``bind_timeout_s`` if the port is still held."""
    import os

    from protocols.wire.endpoints import EndpointError
    from protocols.wire.zenoh_config import ZenohSettings
    from skylane.commands.router import serve

    clock_path = run_dir / "clock.bin"
    events = (run_dir / "router-events.jsonl").open("a", buffering=1)
    lock = threading.Lock()
    pid = os.getpid()
    wall0 = time.monotonic()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    shared: list[SharedClock] = []

    def sim_s() -> float | None:
        if not shared and (run_dir / "plan.json").exists() and clock_path.exists():
            plan = Plan.read(run_dir / "plan.json")
            shared.append(SharedClock(clock_path, plan.epoch_unix_s, plan.speedup))
        return round(shared[0].sim_s(), 3) if shared else None

    def on_event(line: str) -> None:
        router_log.warning("%s", line)
        doc = {"sim_s": sim_s(), "wall_unix_s": round(time.time(), 3), "pid": pid,
               "event": line}  # fmt: skip
        with lock:
            events.write(json.dumps(doc) + "\n")

    def on_ready(info: Any) -> None:
        router_log.warning("zenoh id %s, listening on %s", info.zid, ", ".join(info.listen))
        (run_dir / "ready.router.tmp").write_text(info.listen[0])
        (run_dir / "ready.router.tmp").replace(run_dir / "ready.router")

    deadline = time.monotonic() + bind_timeout_s
    while True:
        try:
            serve(ZenohSettings(listen=(endpoint,)), stop, on_ready=on_ready, on_event=on_event)
            break
        except EndpointError as exc:
            if "in use" not in str(exc) or time.monotonic() > deadline or stop.is_set():
                raise
            router_log.warning("%s; trying again", exc)
            time.sleep(0.2)
    router_log.warning("stopped after %.1f wall s", time.monotonic() - wall0)
    with lock:
        events.close()


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    role, run_dir = args[0], Path(args[1])
    logging.basicConfig(
        level=logging.WARNING,
        format=f"%(asctime)s {role} %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    if role == "world":
        world_main(run_dir, args[2:])
    elif role == "ground":
        ground_main(run_dir, args[2] if len(args) > 2 else None)
    elif role == "host":
        host_main(run_dir, int(args[2]))
    elif role == "router":
        router_main(run_dir, args[2])
    elif role == "rogue":
        from skylane.demo.rogue_io import rogue_main

        rogue_main(run_dir)
    else:
        raise SystemExit(f"unknown role {role!r}")
    return 0


if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        sys.exit(main())
