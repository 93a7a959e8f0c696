"""``skylane demo``: the paper's experiment (Section 4) flown by the real parts.

Transports mode (the default) runs, as separate OS processes on this machine:

* ``ground``: :class:`ground.station.GroundStation` behind :class:`ground.zenoh_io.GroundNode`
  (broadcaster, admission, monitor) listening on ``tcp/127.0.0.1:<free port>``;
* ``world``: the SITL (:class:`sitl.core.Sitl`, ArduPlane emulation, kinematic fixed-wings,
  ADS-B) served over UDP on 127.0.0.1 with the scenario's appear/park events
  (:mod:`skylane.demo.world`), which also records the ground truth and owns the shared
  simulated clock (:mod:`skylane.demo.clock`);
* ``host0..hostH-1``: the executors, one :class:`onboard.runner.Runner` per vehicle, each with
  its own MAVLink socket, Zenoh session and state machine, several per process
  (:mod:`skylane.demo.hosts`);
* ``rogue`` (optional): a plain pymavlink script flying one vehicle across the link
  (:mod:`skylane.demo.rogue_io`);
* ``router`` (``--router``): ``skylane router``, the Zenoh hub that the ground, the
  executors and the rogue dial (without it the ground's session listens and is the hub),
  started first on a free port (``tcp/127.0.0.1:0``) and, after a chaos step, again on
  the port it had.

Each is ``python -m skylane.demo.processes ROLE RUN_DIR ...`` (:mod:`skylane.demo.processes`).
This process plans the run (:mod:`skylane.demo.plan`) from the options
(:class:`skylane.demo.types.DemoOptions`), starts them, shows progress, swaps
the protocol through the ground's operator channel if asked, and writes the report
(:mod:`skylane.demo.report`). ``--fast`` runs the same pieces in one process in lockstep
(:mod:`skylane.demo.fast`).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from ground.zenoh_io import open_session, send_swap
from sitl.udp_io import free_udp_port_base
from skylane.demo.chaos import Chaos, ChaosStep, sessions_back
from skylane.demo.clock import SharedClock, create
from skylane.demo.fast import run_fast
from skylane.demo.plan import Plan, make_plan, write_zenoh_configs
from skylane.demo.report import write_report
from skylane.demo.types import ROOT, DemoOptions, Progress, ProgressFn


def _free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` right now (for the ground's Zenoh listener)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def build_plan(opts: DemoOptions, mode: str) -> Plan:
    doc = json.loads(Path(opts.link_path).read_text())
    plan = make_plan(
        doc,
        mode=mode,
        duration_s=60.0 * opts.minutes,
        speedup=opts.speedup,
        per_period=opts.per_period,
        period_s=opts.period_s,
        seed=opts.seed,
        epoch_unix_s=float(round(time.time())),
        hosts=opts.hosts,
        rogue_at_s=opts.rogue_at_s,
        swap_at_s=opts.swap_at_s,
        swap_v_hat_mps=opts.swap_v_hat_mps,
        faults=opts.faults,
        router=opts.router,
    )
    plan = replace(plan, extra={**plan.extra, **opts.plan_extra()})  # --wind, --admission
    if mode == "fast":
        return plan
    # with a router its port comes from the router itself (run_transports: bound on port 0)
    return replace(
        plan,
        mavlink_base_port=free_udp_port_base(plan.n_sitl),
        zenoh_port=0 if plan.router else _free_tcp_port(),
    )


def run(opts: DemoOptions, progress: ProgressFn | None = None) -> dict[str, Any]:
    """Run the demo and write the report into ``opts.out``; returns report.json's content."""
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    wall0 = time.monotonic()
    if opts.fast:
        plan = build_plan(opts, "fast")
        results = run_fast(plan, out, progress, web=opts.web)
    else:
        plan = build_plan(opts, "transports")
        results = run_transports(plan, out / "run", progress, web=opts.web, chaos=opts.chaos)
    results["wall_s"] = time.monotonic() - wall0
    return write_report(plan, results, out, plots=opts.plots)


# ------------------------------------------------------------------------------ transports
class _Children:
    """The child processes; every one is ended (SIGTERM, then SIGKILL) on the way out."""

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = run_dir
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.args: dict[str, tuple[str, ...]] = {}
        self.killed: set[str] = set()  # down on purpose (a chaos step): not a failure
        self._logs: list[Any] = []

    def start(self, name: str, *args: str) -> None:
        self.args[name] = args  # a chaos step starts it again the same way
        log = (self.run_dir / f"{name}.log").open("ab")
        self._logs.append(log)
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.procs[name] = subprocess.Popen(
            [sys.executable, "-m", "skylane.demo.processes", *args],
            stdout=log,
            stderr=subprocess.STDOUT,
            cwd=ROOT,
            env=env,
        )

    def check(self) -> None:
        for name, p in self.procs.items():
            code = p.poll()
            if code not in (None, 0) and name not in self.killed:
                tail = (self.run_dir / f"{name}.log").read_text(errors="replace")[-2000:]
                raise RuntimeError(f"demo process {name} exited with {code}:\n{tail}")

    def stop(self, names: list[str] | None = None, timeout_s: float = 20.0) -> None:
        targets = [n for n in (names or list(self.procs)) if n in self.procs]
        for n in targets:
            if self.procs[n].poll() is None:
                self.procs[n].send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        for n in targets:
            p = self.procs[n]
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            if p.poll() is None:
                p.kill()
                p.wait()

    def close(self) -> None:
        self.stop()
        for log in self._logs:
            log.close()


def run_transports(
    plan: Plan,
    run_dir: Path,
    progress: ProgressFn | None,
    web: str | None = None,
    chaos: Sequence[ChaosStep] = (),
) -> dict[str, Any]:
    run_dir.mkdir(parents=True, exist_ok=True)
    for stale in [*run_dir.glob("*"), *run_dir.glob("appear/*")]:
        if stale.is_file():
            stale.unlink()
    (run_dir / "appear").mkdir(exist_ok=True)
    write_zenoh_configs(run_dir)
    create(run_dir / "clock.bin")
    kids = _Children(run_dir)
    wall0, unix0 = time.monotonic(), time.time()
    swapped: dict[str, Any] | None = None
    clock: SharedClock | None = None
    try:
        if plan.router:
            plan = replace(plan, zenoh_port=_start_router(kids, run_dir))
        plan.write(run_dir / "plan.json")
        (run_dir / "link.json").write_text(json.dumps(plan.link_doc))
        clock = SharedClock(run_dir / "clock.bin", plan.epoch_unix_s, plan.speedup)
        names = plan.process_names()
        kids.start("ground", "ground", str(run_dir), *([web] if web else []))
        for h in range(plan.hosts):
            kids.start(f"host{h}", "host", str(run_dir), str(h))
        if plan.rogue is not None:
            kids.start("rogue", "rogue", str(run_dir))
        kids.start("world", "world", str(run_dir), *names)
        deadline = time.monotonic() + 120.0
        while not (run_dir / "ready.world").exists() or not all(
            (run_dir / f"ready.{n}").exists() for n in names
        ):
            kids.check()
            if time.monotonic() > deadline:
                missing = [n for n in ["world", *names] if not (run_dir / f"ready.{n}").exists()]
                raise RuntimeError(f"demo processes {missing} not ready within 120 s")
            time.sleep(0.05)
        t_ready = time.monotonic()

        def release(name: str) -> None:  # a dead part must not hold the SITL back
            kids.killed.add(name)
            if name in names:  # the router beats no slot: the SITL never waits for it
                assert clock is not None
                clock.beat(plan.beat_slot(name), math.inf)

        def restart(name: str) -> None:
            kids.killed.discard(name)
            kids.start(name, *kids.args[name])

        monkey = Chaos(chaos, kids.procs, restart, release, run_dir)
        if web and (run_dir / "web-url").exists():
            print(f"skylane demo: web map on {(run_dir / 'web-url').read_text()}", file=sys.stderr)
        while kids.procs["world"].poll() is None:
            kids.check()
            sim = clock.sim_s()
            monkey.poll(sim, time.monotonic() - wall0)
            if plan.swap is not None and swapped is None and sim >= plan.swap.at_s:
                swapped = _swap(plan, run_dir)
            if progress is not None:
                st = clock.status()
                progress(
                    Progress(
                        sim_s=sim,
                        duration_s=plan.duration_s,
                        wall_s=time.monotonic() - wall0,
                        entered=int(st[0]),
                        exited=int(st[1]),
                        inside=int(st[2]),
                        violations=int(st[4]),
                    )
                )
            time.sleep(0.25)
        kids.check()
        startup_s = t_ready - wall0
        kids.stop([n for n in kids.procs if n not in ("world", "router")])
        kids.stop(["router"])  # last: the others' sessions close through it
        kids.check()
    finally:
        kids.close()
        if clock is not None:
            clock.close()
    results: dict[str, Any] = {"startup_wall_s": startup_s, "swap_reply": swapped}
    if chaos:
        results["chaos"] = monkey.document()
        if plan.router:
            results["chaos"]["timeline"] = _with_sessions_back(
                results["chaos"]["timeline"], run_dir, unix0
            )
    for name in ["world", "ground"] + [f"host{h}" for h in range(plan.hosts)]:
        path = run_dir / f"{name}.json"
        results[name] = json.loads(path.read_text()) if path.exists() else None
    return results


def _start_router(kids: _Children, run_dir: Path, timeout_s: float = 60.0) -> int:
    """Start the router on a free port (port 0, bound by Zenoh itself) and return the port
    it got; a chaos step starts it again on that port."""
    kids.start("router", "router", str(run_dir), "tcp/127.0.0.1:0")
    ready = run_dir / "ready.router"
    deadline = time.monotonic() + timeout_s
    while not ready.exists():
        kids.check()
        if time.monotonic() > deadline:
            raise RuntimeError(f"the demo's Zenoh router not ready within {timeout_s:g} s")
        time.sleep(0.05)
    endpoint = ready.read_text().strip()
    kids.args["router"] = ("router", str(run_dir), endpoint)
    return int(endpoint.rsplit(":", 1)[1])


def _with_sessions_back(
    timeline: list[dict[str, Any]], run_dir: Path, unix0: float
) -> list[dict[str, Any]]:
    """The chaos timeline with, after each router restart, when its sessions were back
    (:func:`skylane.demo.chaos.sessions_back`), in simulated-time order."""
    path = run_dir / "router-events.jsonl"
    if not path.exists():
        return timeline
    events = []
    for line in path.read_text().splitlines():
        with contextlib.suppress(ValueError, KeyError, TypeError):
            e = json.loads(line)
            wall_s = round(float(e["wall_unix_s"]) - unix0, 3)
            events.append({**e, "sim_s": e["sim_s"] or 0.0, "wall_s": wall_s})
    return sorted([*timeline, *sessions_back(events, timeline)], key=lambda c: c["sim_s"])


def _swap(plan: Plan, run_dir: Path) -> dict[str, Any]:
    """The operator's swap (what ``skylane ground swap`` sends) to v_hat of the plan."""
    doc = plan.swapped_doc()
    assert doc is not None
    with open_session(plan.zenoh_settings(run_dir, "service")) as session:
        reply = send_swap(session, plan.network, plan.link_id, json.dumps(doc).encode(), 10.0)
    return reply or {"ok": False, "problems": ["no answer from the ground"]}
