"""Executor latency: telemetry received -> setpoint sent, for 1 and 100 executors in one process.

Each executor is a full :class:`onboard.runner.Runner` on its own UDP socket (Zenoh off) and
flies the paper's link through the ArduCopter adapter; a minimal stand-in autopilot per
executor streams HEARTBEAT and GLOBAL_POSITION_INT at 20 Hz over 127.0.0.1. The latency is
measured from the moment GLOBAL_POSITION_INT is decoded to the moment the setpoint has been
handed to the socket (so it includes waiting for the event loop behind the other executors).
The pure ``step`` without I/O is timed in the same run as the baseline.

Printed beside it, because the figure above leaves two things out:
- *sent -> setpoint*: from the stand-in's ``sendto`` (its monotonic clock, the same as ours,
  carried in GLOBAL_POSITION_INT.relative_alt, a field the executor does not read) to the
  setpoint: it adds the time the datagram waited in its socket before the busy loop read it;
- the pure step *cold*: after 50 ms idle, as a 20 Hz executor alone runs it (its caches gone),
  where the baseline runs steps back to back;
- the CPU time the executors' process used per setpoint, and the share of a core it got
  (below 1 while it had work: other processes had the core).

Usage: ``.venv/bin/python benchmarks/executor.py [--seconds 5] [--counts 1,100] [--profile]
[--flight-logs DIR]`` (with ``--flight-logs`` every executor writes its flight log there, as
``skylane onboard`` does by default: run with and without it to see what the log costs)
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import math
import multiprocessing
import socket
import statistics
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from onboard.config import RunnerConfig
from onboard.executor import step
from onboard.flightlog.recorder import Recorder
from onboard.flightlog.writer_io import FlightLogWriter
from onboard.runner import Runner
from onboard.startup import start
from onboard.state import ExecutorConfig, initial_state
from onboard.types import AutopilotKind, AutopilotStatus, Inputs, OwnTelemetry, ProtocolOffer
from protocols import load_link
from protocols.document.frames import link_to_geodetic

ROOT = Path(__file__).resolve().parents[1]
LINK_FILE = ROOT / "examples" / "paper-link.json"


class StandIn:
    """Streams a copter's HEARTBEAT (GUIDED, armed) and position to one executor, which
    sends to its socket (bound to port 0: ``port``; the executor is ``udpout`` to it)."""

    def __init__(self, sysid: int, lat: float, lon: float, alt: float, epoch_s: float) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = int(self.sock.getsockname()[1])
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.lat, self.lon, self.alt = lat, lon, alt
        self.peer: tuple[str, int] | None = None
        self.epoch_s = epoch_s  # time.monotonic() of the run's start (shared by fork)

    def send(self, heartbeat: bool) -> None:
        with contextlib.suppress(BlockingIOError):
            while True:
                _, self.peer = self.sock.recvfrom(65536)  # drain; answer whoever sent
        if self.peer is None:
            return
        m = self.mav
        if heartbeat:
            base = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            msg = m.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, 3, base, 4, 4)
            self.sock.sendto(bytes(msg.pack(m)), self.peer)
        # the send time (us since epoch_s) in relative_alt, a field the executor does not read
        msg = m.global_position_int_encode(
            0, round(self.lat * 1e7), round(self.lon * 1e7), round(self.alt * 1e3),
            sent_us(self.epoch_s), 0, 1000, 0, 65535,
        )  # fmt: skip
        self.sock.sendto(bytes(msg.pack(m)), self.peer)


def sent_us(epoch_s: float) -> int:
    """Microseconds of time.monotonic() since ``epoch_s`` (an int32: 35 minutes)."""
    return round((time.monotonic() - epoch_s) * 1e6)


T0_S = 1.0e9  # the pure steps' clock


def _inside_the_link() -> tuple[ExecutorConfig, OwnTelemetry, Any]:
    """An ArduCopter executor 100 m into L1 after its first step, and its telemetry there."""
    link = load_link(LINK_FILE)
    cfg = ExecutorConfig("bench", link.network, AutopilotKind.ARDUCOPTER, route=("L1",))
    lat, lon, alt = link_to_geodetic(np.array([[100.0, 0.0, 0.0]]), link)
    offer = ProtocolOffer(0.0, str(LINK_FILE), link.document)
    tel = OwnTelemetry(T0_S, float(lat[0]), float(lon[0]), float(alt[0]), (0.0, 10.0, 0.0))
    status = AutopilotStatus(T0_S, "GUIDED", True)
    state, _ = step(initial_state(cfg), Inputs(tel, status, protocols=(offer,)), T0_S, cfg)
    return cfg, tel, state


def _inputs_at(tel: OwnTelemetry, i: int) -> tuple[float, Inputs]:
    """The i-th 20 Hz step's time and inputs: the same position, GUIDED."""
    now = T0_S + 0.05 * i
    tel_i = OwnTelemetry(now, tel.lat_deg, tel.lon_deg, tel.alt_m, tel.vel_ned_mps)
    return now, Inputs(tel_i, AutopilotStatus(now, "GUIDED", True))


def pure_step_s(samples: int = 2000) -> list[float]:
    """Time of the pure step alone (FOLLOWING, no neighbours), seconds per call."""
    cfg, tel, state = _inside_the_link()
    out = []
    for i in range(samples):
        now, inputs = _inputs_at(tel, i)
        start_s = time.perf_counter()
        state, _ = step(state, inputs, now, cfg)
        out.append(time.perf_counter() - start_s)
    return out


def recorder_step_s(samples: int = 2000) -> list[float]:
    """Time of the flight-log recorder after each pure step (as :meth:`Runner.tick` calls it,
    a sample record every other step, written to a real file), seconds per call."""
    cfg, tel, state = _inside_the_link()
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        writer = FlightLogWriter(Path(tmp) / "bench.jsonl", {"flight": "bench"}, clock=lambda: T0_S)
        recorder = Recorder(writer.write, writer.context)
        for i in range(samples):
            now, inputs = _inputs_at(tel, i)
            before = state
            state, result = step(state, inputs, now, cfg)
            start_s = time.perf_counter()
            recorder.step(before, inputs, state, result, now, sent=result.guidance is not None)
            out.append(time.perf_counter() - start_s)
        writer.close()
    return out


def _stream_process(stand_ins: list[StandIn], stop: Any) -> None:
    """The stand-in autopilots, in their own process (as real autopilots are): 20 Hz each,
    spread evenly over the period, each to whoever sent to it (its executor)."""
    period = 0.05
    start_s = time.monotonic()
    tick = 0
    while not stop.is_set():
        for k, s in enumerate(stand_ins):
            due = start_s + tick * period + period * k / len(stand_ins)
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            s.send(heartbeat=tick % 20 == 0)
        tick += 1
    for s in stand_ins:
        s.sock.close()


def cold_step_s(samples: int = 100, idle_s: float = 0.05) -> list[float]:
    """Time of the pure step after ``idle_s`` of sleep each (one 20 Hz executor alone: its
    caches and the core's clock have gone elsewhere meanwhile), seconds per call."""
    cfg, tel, state = _inside_the_link()
    out = []
    for i in range(samples):
        now, inputs = _inputs_at(tel, i)
        time.sleep(idle_s)
        start_s = time.perf_counter()
        state, _ = step(state, inputs, now, cfg)
        out.append(time.perf_counter() - start_s)
    return out


@dataclass
class RunResult:
    """One run of ``count`` executors, over the measured window."""

    latencies_s: list[float]  # GLOBAL_POSITION_INT decoded -> setpoint handed to the socket
    sent_s: list[float]  # the stand-in's sendto -> the same setpoint
    cpu_s: float  # CPU time of this process (every executor, the event loop)
    wall_s: float


def _watch_sent(runner: Runner, epoch_s: float, out: list[float]) -> None:
    """For each setpoint the runner counts in ``latencies_s``, append sent -> setpoint to
    ``out``: its latency plus (decoded - sent), the send time read from relative_alt."""
    decoder = runner.mav.decoder  # type: ignore[attr-defined]
    handle, tick = decoder.handle, runner.tick
    sent: list[float] = [math.nan]

    def on_message(msg: Any) -> None:
        if msg.get_type() == "GLOBAL_POSITION_INT":
            sent[0] = epoch_s + msg.relative_alt * 1e-6
        handle(msg)

    def on_tick() -> Any:
        n = len(runner.latencies_s)
        result = tick()
        if len(runner.latencies_s) > n:
            out.append(runner.latencies_s[-1] + runner.mav.store.position_wall_s - sent[0])
        return result

    decoder.handle = on_message
    runner.tick = on_tick  # type: ignore[method-assign]


async def run_executors(count: int, seconds: float, logs: Path | None = None) -> RunResult:
    link = load_link(LINK_FILE)
    lat, lon, alt = link_to_geodetic(
        np.column_stack([np.linspace(50, 950, count), np.zeros(count), np.zeros(count)]), link
    )
    positions = [(float(lat[i]), float(lon[i]), float(alt[i])) for i in range(count)]
    # bound here (port 0: no port is chosen and then taken by another process, the
    # "Address already in use" race), inherited by the forked child that streams from them
    epoch_s = time.monotonic()
    stand_ins = [StandIn(i + 1, *pos, epoch_s) for i, pos in enumerate(positions)]
    ports = [s.port for s in stand_ins]
    ctx = multiprocessing.get_context("fork")  # the child only sends UDP; no threads here
    proc_stop = ctx.Event()
    proc = ctx.Process(target=_stream_process, args=(stand_ins, proc_stop), daemon=True)
    proc.start()
    for s in stand_ins:
        s.sock.close()  # the child's copies stream; the parent's are not used
    stop = asyncio.Event()
    latencies: list[float] = []
    sent: list[float] = []
    runners: list[Runner] = []
    try:
        async with contextlib.AsyncExitStack() as stack, asyncio.TaskGroup() as tg:
            for i, port in enumerate(ports):
                cfg = RunnerConfig(
                    mavlink=f"udpout://127.0.0.1:{port}",
                    vehicle=f"v{i}",
                    network=link.network,
                    route=("L1",),
                    zenoh=False,
                    protocol_files=(str(LINK_FILE),),
                    autopilot=AutopilotKind.ARDUCOPTER,
                    connect_timeout_s=30.0,
                    flight_log=None if logs is None else str(logs / f"v{i}.jsonl"),
                )
                runner = await start(cfg, stack)
                _watch_sent(runner, epoch_s, sent)
                runners.append(runner)
                tg.create_task(runner.run(stop))
            await asyncio.sleep(1.0)  # warm-up: engagement, first steps
            for r in runners:
                r.latencies_s.clear()
            sent.clear()
            wall0, cpu0 = time.monotonic(), time.process_time()
            await asyncio.sleep(seconds)
            cpu_s, wall_s = time.process_time() - cpu0, time.monotonic() - wall0
            stop.set()
    finally:
        proc_stop.set()
        proc.join(5)
    for r in runners:
        latencies += list(r.latencies_s)
    return RunResult(latencies, sent[: len(latencies)], cpu_s, wall_s)


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.array(values), q))


def _figures(values: list[float], b50: float, b99: float) -> str:
    p50, p99, top = _pct(values, 50), _pct(values, 99), max(values)
    return (
        f"p50 {p50 * 1e3:.3f} ms ({p50 / b50:.1f}x baseline)  p99 {p99 * 1e3:.3f} ms "
        f"({p99 / b99:.1f}x)  max {top * 1e3:.3f} ms"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--counts", default="1,100")
    parser.add_argument("--flight-logs", type=Path, help="each executor writes a flight log here")
    parser.add_argument(
        "--profile",
        action="store_true",
        help="run each count under cProfile too and print where its process spent the time "
        "(cProfile slows every call: its latencies are not the figures above)",
    )
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    base = pure_step_s()
    b50, b99 = _pct(base, 50), _pct(base, 99)
    print(f"pure step (no I/O): p50 {b50 * 1e3:.3f} ms  p99 {b99 * 1e3:.3f} ms  (baseline)")
    cold = cold_step_s()
    print(f"pure step after 50 ms idle (cold): p50 {_pct(cold, 50) * 1e3:.3f} ms  "
          f"p99 {_pct(cold, 99) * 1e3:.3f} ms ({_pct(cold, 50) / b50:.1f}x baseline)")  # fmt: skip
    rec = recorder_step_s()
    r_mean, b_mean = statistics.fmean(rec), statistics.fmean(base)
    print(f"flight-log recorder after each step: p50 {_pct(rec, 50) * 1e3:.3f} ms  mean "
          f"{r_mean * 1e3:.3f} ms ({r_mean / b_mean:.1%} of the pure step's mean)")  # fmt: skip
    for count in (int(c) for c in args.counts.split(",")):
        run = asyncio.run(run_executors(count, args.seconds, args.flight_logs))
        lat = run.latencies_s
        if not lat:
            print(f"{count:4d} executors: no setpoints sent")
            continue
        p99 = _pct(lat, 99)
        print(
            f"{count:4d} executors: {len(lat)} setpoints ({len(lat) / run.wall_s:.0f}/s), "
            f"telemetry decoded->setpoint {_figures(lat, b50, b99)}  "
            f"goal p99 <= 2 ms: {'met' if p99 <= 2e-3 else 'NOT met'}"
        )
        print(
            f"{'':4s}            sent->setpoint {_figures(run.sent_s, b50, b99)}; CPU "
            f"{run.cpu_s / len(lat) * 1e3:.3f} ms per setpoint, the process had "
            f"{run.cpu_s / run.wall_s:.2f} of a core"
        )
        if args.profile:
            _profile(count, args.seconds, args.flight_logs)


def _profile(count: int, seconds: float, logs: Path | None) -> None:
    """The run again under cProfile: the functions with the most time of their own."""
    import cProfile
    import pstats

    profiler = cProfile.Profile()
    profiler.enable()
    asyncio.run(run_executors(count, seconds, logs))
    profiler.disable()
    print(f"--- cProfile, {count} executors (start-up included), by own time:")
    pstats.Stats(profiler).sort_stats("tottime").print_stats(25)


if __name__ == "__main__":
    main()
