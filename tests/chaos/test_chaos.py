"""Chaos (issue 18 item 5): ``kill -9`` and restart, in turn, the ground, one executor host
and the Zenoh router during a demo through the real transports (UDP MAVLink, Zenoh through a
``skylane router`` process, the SITL in real time).

Each time: no separation or boundary violation (the SITL's truth), no aircraft fails safe
for a ground outage (the protocol is valid for years), the journal holds every grant the
executors heard of (their acknowledgements, written as they arrived, against the journal
read after the restart), the restarted ground resumed (same versions, grants kept), the
executors said the ground was gone and back, and the restarted host's aircraft in the link
were flown again. The report's chaos table says what happened when.

The run has a router (``skylane demo --router``): the ground, the hosts' admission clients
(Zenoh peers) and the executors (clients) all dial it. Killing the ground leaves the Zenoh
path between executors up; killing the router cuts every Zenoh path for a while (the
executors keep their neighbours from ADS-B, the ground hears no states, admission requests
go unanswered and are asked again): every session dials the router again by itself, the
executors see the ground's liveliness token come back and ask for protocols and routes
again, and nobody fails safe. ``make chaos`` runs this (2-3 wall minutes here).
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path
from typing import Any

import pytest

from ground.journal import events as ev
from ground.journal.recovery import recover
from ground.journal.sqlite_io import read_events
from skylane.demo.chaos import ChaosStep
from skylane.demo.orchestrator import run
from skylane.demo.types import DemoOptions

pytestmark = [pytest.mark.chaos, pytest.mark.timeout(1500)]

GROUND_AT_S, GROUND_DOWN_S = 50.0, 12.0
HOST_AT_S, HOST_DOWN_S = 110.0, 6.0
ROUTER_AT_S, ROUTER_DOWN_S = 150.0, 5.0


@pytest.fixture(scope="module")
def chaos_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    out = tmp_path_factory.mktemp("demo-chaos")
    steps = (
        ChaosStep("ground", GROUND_AT_S, GROUND_DOWN_S),
        ChaosStep("host1", HOST_AT_S, HOST_DOWN_S),
        ChaosStep("router", ROUTER_AT_S, ROUTER_DOWN_S),
    )
    opts = DemoOptions(
        minutes=3.0, speedup=3.0, out=out, plots=False, seed=5, chaos=steps, router=True
    )
    return run(opts), out / "run"


def test_no_violation_and_no_failsafe_through_the_kills(chaos_run) -> None:
    r, _ = chaos_run
    assert r["entered"] >= 6, r["entered"]
    assert r["violations"] == []
    assert r["failsafes"] == {}
    events = [(c["part"], c["event"]) for c in r["chaos"] if "sessions" not in c["event"]]
    assert events == [
        ("ground", "killed (SIGKILL)"), ("ground", "started again"), ("ground", "ready"),
        ("host1", "killed (SIGKILL)"), ("host1", "started again"), ("host1", "ready"),
        ("router", "killed (SIGKILL)"), ("router", "started again"), ("router", "ready"),
    ]  # fmt: skip
    assert all(c["exit_code"] == -9 for c in r["chaos"] if c["event"].startswith("killed"))
    # no false alert either: a restarted ground knows the grants (no rogue), the aircraft
    # flew the law throughout (no malfunction)
    assert [a for a in r["alerts"] if a.get("kind") in ("rogue", "malfunction")] == []
    print("\nchaos: what happened when")
    for c in r["chaos"]:
        print("  ", json.dumps(c))
    kinds = sorted({a.get("kind") for a in r["alerts"]})
    print(f"entered {r['entered']}, min separation {r['min_separation_m']:.2f} m, max H "
          f"{r['max_hamiltonian']:.3g} (c* {r['c_star']:.4g}), {len(r['violations'])} "
          f"violations, failsafes {r['failsafes']}, alerts {kinds}")  # fmt: skip


def test_the_journal_holds_every_grant_the_executors_heard_of(chaos_run) -> None:
    _, run_dir = chaos_run
    acks = []
    for path in sorted(run_dir.glob("acks.host*.jsonl")):
        acks += [json.loads(line)["reply"] for line in path.read_text().splitlines()]
    granted = [a for a in acks if a.get("granted")]
    assert len(granted) >= 3
    events = read_events(run_dir / "ground.journal")
    journaled = {
        (tuple(e.doc["vehicles"]), e.doc["slot_unix_s"])
        for e in events
        if e.kind == ev.ADMISSION_DECISION and e.doc.get("granted")
    }
    for a in granted:
        assert (tuple(a["vehicles"]), a["slot_unix_s"]) in journaled, a
    # and no slot was granted twice to different groups
    slots: dict[float, set[str]] = {}
    for vehicles, slot in journaled:
        slots.setdefault(slot, set()).update(vehicles)
    assert all(len(v) <= 2 for v in slots.values()), slots  # M = 2 per event


def test_the_restarted_ground_resumed_its_journal(chaos_run) -> None:
    _, run_dir = chaos_run
    events = read_events(run_dir / "ground.journal")
    starts = [e for e in events if e.kind == ev.GROUND_START]
    assert len(starts) == 2
    assert starts[1].doc["resumed"] and not starts[1].doc["previous_stop_clean"]
    assert starts[1].doc["versions"] == starts[0].doc["versions"]  # no new, no repeated one
    protocols = [e for e in events if e.kind == ev.PROTOCOL]
    assert len(protocols) == 1  # one version, published once, never again after the restart
    assert recover(events).clean_stop  # the second ground stopped cleanly at the end


def test_executors_flew_through_the_outage_and_said_so(chaos_run) -> None:
    _, run_dir = chaos_run
    logs = "".join(p.read_text(errors="replace") for p in run_dir.glob("host*.log"))
    assert "ground gone" in logs and "ground back" in logs
    assert "ground silent for" in logs


def _log_unix_s(line: str) -> float:
    """The wall time of a demo process's log line (logging's asctime, local time)."""
    stamp = line[:23]  # 2026-12-21 19:05:51,869
    return time.mktime(time.strptime(stamp[:19], "%Y-%m-%d %H:%M:%S")) + int(stamp[20:]) / 1e3


def test_every_session_dialled_the_restarted_router_and_the_executors_resynced(
    chaos_run,
) -> None:
    """The router blip: every session (the ground, the hosts' admission clients and the
    executors, all clients of the router) was back on the new router by itself, the ground
    heard states again, and the executors, having seen the ground's token go with the
    router, saw it come back and asked for the protocols and their routes again."""
    r, run_dir = chaos_run
    back = {c["event"]: c for c in r["chaos"] if c["part"] == "router" and "sessions" in c["event"]}
    assert set(back) == {"client sessions back"}, back  # none NOT back, no peer in this run
    for c in back.values():
        print(f"router: {c['sessions']} sessions back {c['after_restart_sim_s']} simulated s "
              f"after its restart (at {c['sim_s']} s, wall {c['wall_s']} s)")  # fmt: skip
    events = [json.loads(x) for x in (run_dir / "router-events.jsonl").read_text().splitlines()]
    assert len({e["pid"] for e in events}) == 2  # the first router and the one started again
    kill, restart = (next(c for c in r["chaos"] if c["part"] == "router" and c["event"] == what)
                     for what in ("killed (SIGKILL)", "started again"))  # fmt: skip
    killed_unix, restarted_unix = kill["wall_unix_s"], restart["wall_unix_s"]
    lines = [ln for p in sorted(run_dir.glob("host*.log"))
             for ln in p.read_text(errors="replace").splitlines()
             if re.match(r"\d{4}-\d\d-\d\d ", ln)]  # fmt: skip

    def vehicles(pattern: str, since: float, until: float) -> set[str]:
        found = (re.search(rf"(\w+): {pattern}", ln) for ln in lines
                 if since <= _log_unix_s(ln) < until)  # fmt: skip
        return {m.group(1) for m in found if m}

    gone = vehicles(r"ground gone \(token dropped\)", killed_unix, restarted_unix)
    resynced = vehicles("ground back: protocols and route asked again", restarted_unix, 1e12)
    assert gone, "no executor saw the ground's token go with the router"
    # every executor still flying when the sessions were back saw the ground come back
    back_s = back["client sessions back"]["sim_s"]
    flying = set()
    for path in run_dir.glob("host*.json"):
        for v, rec in json.loads(path.read_text())["vehicles"].items():
            exited = [t for t, phase in rec["phases"] if phase == "EXITED"]
            if not exited or exited[0] > back_s:
                flying.add(v)
    assert gone & flying <= resynced, sorted((gone & flying) - resynced)
    # the ground's monitor hears the vehicles again (its states log: arrival time, sim clock)
    heard = [json.loads(x)["rx_unix_s"] for x in
             (run_dir / "ground-states.jsonl").read_text().splitlines()]  # fmt: skip
    epoch = json.loads((run_dir / "plan.json").read_text())["epoch_unix_s"]
    restart_sim = restart["sim_s"]
    after = [t - epoch for t in heard if t - epoch > restart_sim]
    assert after, "the ground heard no state after the router came back"
    print(f"ground: first state after the router's restart at {min(after):.2f} simulated s "
          f"(restart at {restart_sim} s); {len(gone)} executors said the ground was gone, "
          f"{len(gone & flying)} of them still flying when the sessions were back, "
          f"{len(resynced)} asked again for protocols and routes")  # fmt: skip


def test_the_restarted_host_flies_its_aircraft_again(chaos_run) -> None:
    r, run_dir = chaos_run
    host = json.loads((run_dir / "host1.json").read_text())
    resumed = {v: rec for v, rec in host["vehicles"].items() if rec.get("resumed_s") is not None}
    assert resumed, "no aircraft was inside the link when host1 died"
    restart = next(c for c in r["chaos"] if c["part"] == "host1" and c["event"] == "started again")
    for v, rec in resumed.items():
        following = [
            t for t, phase in rec["phases"] if phase == "FOLLOWING" and t >= rec["resumed_s"]
        ]
        assert following, (v, rec["phases"])
        print(f"{v}: killed at {HOST_AT_S} s, host started again at {restart['sim_s']} s "
              f"(wall {restart['wall_s']} s), aircraft handed to its new executor at "
              f"{rec['resumed_s']} s, FOLLOWING again at {following[0]} s (simulated)")  # fmt: skip
