"""Flights of ``skylane onboard`` and ``skylane ground`` with real ArduPlane / ArduCopter SITLs.

Each flight starts three real ArduPilot instances (``-I0..2``, ``--speedup 10``, scratch
directories), arms them as soon as the firmware allows, takes them off (ArduPlane TAKEOFF
mode, ArduCopter GUIDED + NAV_TAKEOFF) and hands each to its own ``skylane onboard``
subprocess (``--mavlink udpin`` on the instance's ``--serial0``, ``--clock autopilot``,
``--zenoh-connect`` only: a Zenoh client), with one ``skylane ground`` subprocess
broadcasting the link over Zenoh on tcp/127.0.0.1 (scouting off) and routing the vehicles'
states between its clients. The planes enter 20 simulated seconds apart, the copters
together. This test watches every vehicle on its own MAVLink link (``--serial1``) and the
Zenoh states and alerts, and reads from each executor's log what it heard of the others
(neighbour_log). One flight per airframe is shared by the checks (module fixtures); every
process is killed in the fixtures' ``finally``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
from ardupilot_kit import (
    ArduPilot,
    Sample,
    free_tcp_port,
)
from neighbour_log import check_heard
from sim_pacer import Pacer

from protocols import load_link
from protocols.document.frames import geodetic_to_link
from protocols.document.geometry import inside_tube
from protocols.document.link import Link
from protocols.wire import cells, topics
from tests.kit.waiting import wait_for

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data" / "real"
SPEEDUP = 10.0  # boot, sensor settling and arming checks
# from the first take-off on (all instances alike), and the executors' nominal --speedup:
# the executors run on the autopilot's clock (--clock autopilot), so a SITL that realises
# less than N x on a loaded host slows its executor with it; SKYLANE_REAL_SPEEDUP overrides
FLIGHT_SPEEDUP = float(os.environ.get("SKYLANE_REAL_SPEEDUP", "10"))
SKYLANE = [sys.executable, "-m", "skylane"]
SETTLE_S = 25.0  # simulated seconds after entry before the speed is judged
CHECK_S = 15.0  # simulated seconds of judged flight


@dataclass
class Flight:
    """What one shared flight recorded."""

    link: Link
    aps: list[ArduPilot]
    states: list[dict[str, Any]] = field(default_factory=list)
    alerts: list[dict[str, Any]] = field(default_factory=list)
    logs: dict[str, Path] = field(default_factory=dict)
    following_wall_s: dict[str, float] = field(default_factory=dict)
    end_wall_s: float = 0.0
    wall_s: float = 0.0
    end_logs: dict[str, str] = field(default_factory=dict)  # onboard logs at end_wall_s
    provoked: bool = False
    metrics: dict[str, dict[str, float]] = field(default_factory=dict)  # per vehicle

    def log(self, name: str) -> str:
        return self.logs[name].read_text(errors="replace")

    def names(self) -> list[str]:
        return [f"v{ap.sysid}" for ap in self.aps]


def _popen(cmd: list[str], log: Path) -> subprocess.Popen[bytes]:
    with log.open("wb") as f:
        return subprocess.Popen(
            cmd,
            stdout=f,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
            cwd=ROOT,
        )


def _kill(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


def _onboard(
    name: str, ap: ArduPilot, zport: int, log: Path, *extra: str, speedup: float = FLIGHT_SPEEDUP
) -> subprocess.Popen[bytes]:
    cmd = [*SKYLANE, "-v", "onboard", "--mavlink", f"udpin://127.0.0.1:{ap.serial0_port}",
           "--vehicle", name, "--network", "skylane-real", "--speedup", f"{speedup:g}",
           "--clock", "autopilot", "--rate-hz", "50", *extra]  # fmt: skip
    if zport:
        # connect only: the executor is then a Zenoh client of the ground, which routes the
        # other vehicles' states to it (protocols.wire.zenoh_config.executor_mode;
        # check_neighbours_heard)
        cmd += ["--zenoh-connect", f"tcp/127.0.0.1:{zport}"]
    return _popen(cmd, log)


def _observe(zport: int, flight: Flight) -> Any:
    from ground.zenoh_io import open_session
    from protocols.wire.zenoh_config import ZenohSettings

    session = open_session(ZenohSettings(connect=[f"tcp/127.0.0.1:{zport}"]))

    def on_state(sample: Any) -> None:
        doc = json.loads(sample.payload.to_bytes())
        doc["wall_s"] = time.monotonic()
        flight.states.append(doc)
        if doc.get("state") == "FOLLOWING":
            flight.following_wall_s.setdefault(doc["vehicle"], doc["wall_s"])

    def on_alert(sample: Any) -> None:
        flight.alerts.append(json.loads(sample.payload.to_bytes()))

    subs = [
        session.declare_subscriber("skylane/skylane-real/vehicle/*/state", on_state),
        session.declare_subscriber("skylane/skylane-real/alert/**", on_alert),
    ]
    return session, subs


def _boot_at(samples: list[Sample], wall_s: float) -> float:
    """The autopilot's boot time at a wall time (of the last sample received by then)."""
    before = [s for s in samples if s.wall_s <= wall_s]
    return (before[-1] if before else samples[0]).boot_s


def _fly(
    tmp: Path, firmware: Path, vehicle: str, link_file: Path, homes: list[tuple[float, float]],
    stagger_s: float, alt_m: float, *, provoke: bool = False, together: bool = False,
    flight_speedup: float = FLIGHT_SPEEDUP, pace: bool = False,
) -> Any:  # fmt: skip
    """Generator body of the flight fixtures: yields the Flight, cleans up after.

    The SITLs fly at ``flight_speedup`` (the executors' ``--speedup``) from the first
    take-off on (planes) or from the hand-over on (copters). Planes are handed over one by
    one, ``stagger_s`` apart, each to an executor started then with its route from the
    ground. ``together`` (copters): every executor is started first, without a route, and
    once each has published its state the ground is asked for all their routes at once
    (:func:`assign_routes`), so that they set off together: executors started one after
    another came up 0.5-1.5 s of wall time apart on this host, and at 10x a copter whose
    executor came up last still hovered, unseen (its state is published by its executor),
    for up to 15 simulated seconds while the one behind flew into it (0.12 m, measured).
    ``pace``: from then on a :class:`sim_pacer.Pacer` keeps the SITLs on one simulated time."""
    t_start = time.monotonic()
    link = load_link(link_file)
    home_alt = link.origin.alt_m - alt_m
    heading = 90.0  # the link's x axis is east
    aps: list[ArduPilot] = []
    procs: list[subprocess.Popen[bytes]] = []
    session = None
    pacer: Pacer | None = None
    flight = Flight(link, aps)
    try:
        for k, (e, n) in enumerate(homes):
            lat, lon, _ = pymap3d.enu2geodetic(e, n, 0.0, link.origin.lat_deg,
                                               link.origin.lon_deg, home_alt)  # fmt: skip
            ap = ArduPilot(firmware, vehicle, tmp / f"ap{k}", k, (float(lat), float(lon),
                           home_alt, heading), speedup=SPEEDUP, sysid=k + 1)  # fmt: skip
            aps.append(ap.start())
        for ap in aps:
            ap.connect()
            if vehicle == "plane":
                ap.g.set_param("TKOFF_DIST", 3000.0)  # climb out straight along the link
                ap.g.set_mode(0)  # MANUAL, parked: wait until the firmware lets it arm
                ap.arm(120)
                ap.disarm()
            else:
                ap.takeoff(alt_m, 120)
        set_speedups(aps, flight_speedup)
        zport = free_tcp_port()
        ground_cmd = [*SKYLANE, "ground", "--network", str(link_file),
                      "--zenoh-listen", f"tcp/127.0.0.1:{zport}", "--no-view",
                      "--lambda-trials", "1",
                      # a journal of this flight's own: a ground that resumed another run's
                      # routes engaged v1-v3 as each executor came up, 1.3 s apart, and v3
                      # flew through v2 (0.04 m, CI of stop 23)
                      "--journal", str(tmp / "ground.journal")]  # fmt: skip
        if not together:  # the ground routes each vehicle from the start
            routes = tmp / "routes.json"
            routes.write_text(json.dumps({f"v{ap.sysid}": [link.link_id] for ap in aps}))
            ground_cmd += ["--routes", str(routes)]
        procs.append(_popen(ground_cmd, tmp / "ground.log"))
        wait_for(lambda: "serving" in (tmp / "ground.log").read_text(), 60, "ground serving")
        session, _subs = _observe(zport, flight)
        started = 0.0  # boot time of the previous vehicle's takeoff
        for ap in aps if together else []:
            name = f"v{ap.sysid}"
            flight.logs[name] = tmp / f"onboard-{name}.log"
            procs.append(_onboard(name, ap, zport, flight.logs[name], speedup=flight_speedup))
        if together:
            names = flight.names()
            wait_for(lambda: {d["vehicle"] for d in list(flight.states)} >= set(names), 60,
                     "every executor publishing its state")  # fmt: skip
            assign_routes(session, link.network, names, [link.link_id])
        if pace:
            pacer = Pacer(aps, flight_speedup).start()
        for k, ap in enumerate([] if together else aps):
            if k and stagger_s:  # takeoffs (and so entries) stagger_s apart
                prev, t_prev = aps[k - 1], started
                wait_for(lambda p=prev, t=t_prev: p.g.latest().boot_s >= t + stagger_s,
                         120, "stagger")  # fmt: skip
            started = wait_for(ap.g.latest, 10, "telemetry").boot_s
            if vehicle == "plane":
                ap.takeoff(alt_m, 120)
            name = f"v{ap.sysid}"
            flight.logs[name] = tmp / f"onboard-{name}.log"
            procs.append(_onboard(name, ap, zport, flight.logs[name], speedup=flight_speedup))
        names = flight.names()
        wait_for(lambda: set(flight.following_wall_s) == set(names), 120, "all FOLLOWING")
        last = aps[-1]
        t_last = _boot_at(last.g.series(), flight.following_wall_s[names[-1]])
        wait_for(lambda: last.g.latest().boot_s >= t_last + SETTLE_S + CHECK_S, 120, "flight")
        flight.end_wall_s = time.monotonic()
        if pacer is not None:
            pacer.stop()
            flight.metrics["pacer"] = {"max_lead_s": round(pacer.max_lead_s, 2),
                                       "param_sets": pacer.sets}  # fmt: skip
        flight.end_logs = {name: flight.log(name) for name in names}
        for ap in aps:  # kept beside the logs for a post-mortem
            ss = ap.g.series()
            np.savez(tmp / f"track-v{ap.sysid}.npz", wall=[s.wall_s for s in ss],
                     boot=[s.boot_s for s in ss], q=_enu(ss, link),
                     vel_ned=[s.vel_ned_mps for s in ss], airspeed=[s.airspeed_mps for s in ss],
                     mode=[s.mode for s in ss])  # fmt: skip
        if provoke:  # the real ArduPlane refuses speeds above AIRSPEED_MAX (FAILED)
            aps[0].g.set_param("AIRSPEED_MAX", 15.0)

            def reported() -> bool:  # every refusal alerted, then the failsafe hand-back
                log = flight.log(names[0])
                n = len(refusal_lines(log))
                return (
                    n >= 3
                    and len(command_alerts(flight, names[0])) >= n
                    and ("FAILSAFE command" in log)
                )

            wait_for(reported, 60, "refusals reported and failsafe")
            flight.provoked = True
        flight.wall_s = time.monotonic() - t_start
        yield flight
    finally:
        if pacer is not None:
            pacer.stop()
        for p in procs:
            _kill(p)
        if session is not None:
            session.close()
        for ap in aps:
            ap.stop()


def assign_routes(
    session: Any, network: str, vehicles: list[str], links: list[str], timeout_s: float = 5.0
) -> None:
    """Ask the ground for every vehicle's route at once (its route command, one query each,
    all sent before any reply is read), so that the routes go out within milliseconds."""
    payload = json.dumps({"links": links}).encode()
    pending = [(v, session.get(topics.route_command_key(network, v), payload=payload,
                               timeout=timeout_s)) for v in vehicles]  # fmt: skip
    for vehicle, replies in pending:
        docs = [json.loads(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]
        assert docs and docs[0].get("ok"), f"the ground did not route {vehicle}: {docs}"


def set_speedups(aps: list[ArduPilot], speedup: float, timeout_s: float = 10.0) -> None:
    """SIM_SPEEDUP of every instance at once (one after the other would let the first ones
    run ahead in simulated time while the rest wait for their PARAM_VALUE)."""
    for ap in aps:
        ap.g.params.pop("SIM_SPEEDUP", None)

    def done() -> bool:
        pending = [ap for ap in aps if abs(ap.g.params.get("SIM_SPEEDUP", -1.0) - speedup) > 1e-4]
        for ap in pending:
            ap.g.send(ap.g.mav.param_set_encode(ap.sysid, 1, b"SIM_SPEEDUP", speedup, 9))
        return not pending

    wait_for(done, timeout_s, f"SIM_SPEEDUP {speedup:g} on every instance", poll_s=0.2)
    for ap in aps:
        ap.speedup = speedup


def _enu(samples: list[Sample], link: Link) -> np.ndarray:
    lat = np.array([s.lat_deg for s in samples])
    lon = np.array([s.lon_deg for s in samples])
    alt = np.array([s.alt_m for s in samples])
    return np.asarray(geodetic_to_link(lat, lon, alt, link)).reshape(-1, 3)


def _flown(flight: Flight, ap: ArduPilot) -> list[Sample]:
    """Samples from the vehicle's entry (FOLLOWING) to the end of the recorded flight."""
    t0 = flight.following_wall_s[f"v{ap.sysid}"]
    return [s for s in ap.g.series() if t0 <= s.wall_s <= flight.end_wall_s]


def flight_metrics(flight: Flight, ap: ArduPilot) -> dict[str, float]:
    """One vehicle's numbers after entry: speed error (judged SETTLE_S after entry), least
    distance to the walls, realised speed-up (autopilot s per wall s)."""
    flown = _flown(flight, ap)
    assert flown, f"v{ap.sysid}: no samples after entry"
    q = _enu(flown, flight.link).reshape(-1, 3)
    d_in = flight.link.walls.b_m - q @ flight.link.walls.A.T
    t_judge = flown[0].boot_s + SETTLE_S
    speeds = np.array([math.hypot(*s.vel_ned_mps[:2]) for s in flown if s.boot_s >= t_judge])
    err = np.abs(speeds - flight.link.speed_hat_mps)
    wall = flown[-1].wall_s - flown[0].wall_s
    m = {
        "judged": float(speeds.size),
        "speed_mean_mps": round(float(speeds.mean()), 2) if speeds.size else math.nan,
        "speed_err_max_mps": round(float(err.max()), 2) if speeds.size else math.nan,
        "min_wall_distance_m": round(float(d_in.min()), 1),
        "realised_speedup": round((flown[-1].boot_s - flown[0].boot_s) / max(wall, 1e-9), 1),
    }
    flight.metrics[f"v{ap.sysid}"] = m
    return m


def check_speed_and_tube(flight: Flight) -> None:
    for ap in flight.aps:
        flight_metrics(flight, ap)
    print(f"[{flight.aps[0].vehicle} x{len(flight.aps)}] wall_s={flight.wall_s:.1f} "
          f"{flight.metrics}")  # fmt: skip
    for ap in flight.aps:
        flown = _flown(flight, ap)
        q = _enu(flown, flight.link).reshape(-1, 3)
        inside = np.asarray(inside_tube(q, flight.link))
        assert inside.all(), f"v{ap.sysid} left the tube at q = {q[~inside][0]}"
        m = flight.metrics[f"v{ap.sysid}"]
        assert m["judged"] > 50, f"v{ap.sysid}: too few judged samples"
        worst = m["speed_err_max_mps"]
        assert worst <= 1.0, f"v{ap.sysid}: ground speed off |v_hat| by {worst:.2f} m/s"


def check_separation(flight: Flight) -> float:
    """Least pairwise distance while both vehicles of a pair fly the link (from the later one's
    FOLLOWING to the end; before it, the later one may still be parked at the same home), m;
    asserts >= d_min."""
    series = {ap.sysid: ap.g.series() for ap in flight.aps}
    least = math.inf
    ids = sorted(series)
    for i, a in enumerate(ids):
        for b in ids[i + 1 :]:
            t_lo = max(flight.following_wall_s[f"v{a}"], flight.following_wall_s[f"v{b}"])
            grid = np.arange(t_lo, flight.end_wall_s, 0.01)
            pos = []
            for sysid in (a, b):
                t = np.array([s.wall_s for s in series[sysid]])
                q = _enu(series[sysid], flight.link)
                pos.append(np.stack([np.interp(grid, t, q[:, k]) for k in range(3)], axis=1))
            least = min(least, float(np.min(np.linalg.norm(pos[0] - pos[1], axis=1))))
    # how far apart the simulations' times drifted over the same span (they share no clock)
    t_lo = max(flight.following_wall_s.values())
    grid = np.arange(t_lo, flight.end_wall_s, 0.05)
    boots = []
    for ss in series.values():
        boot = np.interp(grid, [s.wall_s for s in ss], [s.boot_s for s in ss])
        boots.append(boot - boot[0])
    spread = np.ptp(np.array(boots), axis=0) if grid.size else np.zeros(1)
    flight.metrics["separation"] = {"min_m": round(least, 1),
                                    "sim_skew_max_s": round(float(spread.max()), 2)}  # fmt: skip
    assert least >= flight.link.d_min_m, f"separation {least:.2f} m < d_min"
    return least


def refusal_lines(log: str) -> list[str]:
    """The executor's log lines of refused commands (not its alert echo lines)."""
    return [x for x in log.splitlines() if "refused with MAV_RESULT" in x and "alert" not in x]


def command_alerts(flight: Flight, name: str) -> list[dict[str, Any]]:
    return [a for a in list(flight.alerts) if a.get("vehicle") == name and a["kind"] == "command"]


def check_no_failsafe_and_refusals_reported(flight: Flight) -> None:
    for name in flight.names():
        log = flight.end_logs[name]
        assert "FAILSAFE" not in log, log[-2000:]
        refused = refusal_lines(log)
        assert not refused, refused  # the adapters clamp into what the firmware accepts


def _pair_distances_m(flight: Flight) -> dict[tuple[str, str], tuple[float, float]]:
    """(least, largest) distance of every pair while both fly the link (as check_separation)."""
    series = {f"v{ap.sysid}": ap.g.series() for ap in flight.aps}
    out = {}
    names = sorted(series)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            t_lo = max(flight.following_wall_s[a], flight.following_wall_s[b])
            grid = np.arange(t_lo, flight.end_wall_s, 0.05)
            pos = []
            for name in (a, b):
                t = np.array([s.wall_s for s in series[name]])
                q = _enu(series[name], flight.link)
                pos.append(np.stack([np.interp(grid, t, q[:, k]) for k in range(3)], axis=1))
            d = np.linalg.norm(pos[0] - pos[1], axis=1) if grid.size else np.array([math.inf])
            out[(a, b)] = out[(b, a)] = (float(d.min()), float(d.max()))
    return out


def check_neighbours_heard(flight: Flight) -> dict[str, dict[str, float]]:
    """Every executor heard over Zenoh, while FOLLOWING, every other one that came within its
    neighbourhood radius R (the cells it subscribes to, issue 16; 10 m inside R, for the
    telemetry's and the interpolation's slack), and one that stayed within R never so rarely
    that it dropped out of its neighbour table (neighbour_log.check_heard); numbers in
    metrics. A pair that never came within R + the hysteresis is not heard, by design."""
    radius_m = cells.neighbourhood_radius_m([flight.link.r_star_m]) - 10.0
    dist = _pair_distances_m(flight)
    names = flight.names()
    in_range = {
        a: {b: dist[(a, b)][1] <= radius_m for b in names if b != a and dist[(a, b)][0] <= radius_m}
        for a in names
    }
    flight.metrics["pairs_m"] = {f"{a}_{b}": list(v) for (a, b), v in dist.items() if a < b}
    print(f"pairs (least, largest m) {flight.metrics['pairs_m']}; R {radius_m + 10.0:.0f} m")
    heard = check_heard({name: flight.end_logs[name] for name in names}, in_range=in_range)
    flight.metrics["heard"] = {f"{n}_{k}": v for n, m in heard.items() for k, v in m.items()}
    return heard
