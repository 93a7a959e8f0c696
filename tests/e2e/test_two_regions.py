"""Two regions end to end (issue 16 item 7): two meshed ``skylane router`` processes, one
ground shard in each (``skylane ground --links``), two ArduPlanes of one ``skylane sitl``
and their ``skylane onboard`` executors, all real processes on 127.0.0.1.

The network (``two_regions_network.json``) is two links joined by a junction: W1, 200 m east
from the SITL's home (+-20 m wide), owned by shard ``west``; E1, from 150 m along W1 for
400 m and wider (+-70 m), owned by shard ``east``. W1's last 50 m is the junction. Each
shard signs its protocols with a key of its own: a protocol's signature names its publisher.

- uav1 (a client of the west router) flies the route W1, E1 from 30 m before W1's entrance:
  admitted into W1, it crosses the junction into E1;
- uav2 (a client of the east router) flies E1 alone, entering 45 m south of W1's axis, 25 m
  outside W1's tube: admitted into E1.

Checked, each by a signal that cannot pass by accident:
- protocols from both owners: every reply to a ``get`` of ``link/*/protocol`` and every
  protocol the executors adopted (their flight logs' ``protocol`` records) is signed by W1's
  owner for W1 and by E1's owner for E1 (one key per shard: a shard that published the
  other's link, or a key shared, fails it);
- admission from the right owner: the shards' journals (what each shard decided, recorded
  before it answered): west granted uav1 into W1, east granted uav2 into E1, and neither
  decided anything for the other's link;
- both monitors see the crossing: each shard's web picture (``--web``, ``/api/frame``) lists
  the links its monitor judges, with the vehicles its metrics hold inside each (``count``),
  and the link it assigns every vehicle it hears to. West judges W1 only and held uav1 in
  it; east judges E1 only and, later, held uav1 and uav2 in it (a count of 2, matching the
  two vehicles it assigns to E1: uav2 alone makes 1). A shard whose states did not arrive,
  or that judged the other's link, fails it. The stats topic ``ground/stats/<shard>`` only
  counts the vehicles a shard hears, which any state near it satisfies: it is checked for
  its links and for states received, not for the crossing;
- killing west's shard (SIGKILL) is noticed by uav1, whose route uses W1 (its executor
  logs the ground gone: the positive control), and by no aircraft of the other region: uav2
  keeps FOLLOWING E1, its log says nothing of the ground, and its flight log has samples in
  FOLLOWING from more than 2 s after the kill (the executor reports a ground silent after
  1 s), with no failsafe.

The planes are spawned flying east at AIRSPEED_CRUISE = |v_hat| (20 m/s) in GUIDED; the
SITL's GUIDED loiter about the spawn point with WP_LOITER_RAD 32767 m holds them within a
few degrees of east until their executors take over. The executors start first and listen
(``udpin``), so that their start-up is over before the planes fly: each meets its autopilot,
opens Zenoh and is admitted within about a second of the SITL's start. Everything runs in
real time (the ground's admission slots and the executors' clocks are Unix time): uav1
reaches the junction 180 m, 9 s of its own flight, after the SITL starts.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import threading
import time
import urllib.request
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

zenoh = pytest.importorskip("zenoh")

from ground.journal.events import EventFilter  # noqa: E402
from ground.journal.sqlite_io import read_events  # noqa: E402
from protocols.wire.keys import write_key_pair  # noqa: E402
from sitl.udp_io import free_udp_port_base  # noqa: E402
from tests.kit.children import Child, Children  # noqa: E402
from tests.kit.waiting import wait_for  # noqa: E402

pytestmark = pytest.mark.timeout(240)

NETWORK = Path(__file__).with_name("two_regions_network.json")
NET = "two-regions"
HOME = "40.4144,-86.929,180"  # W1's origin, 30 m below it
CRUISE_MPS = 20.0  # |v_hat| of both links
SPAWN = [  # ENU metres about HOME: W1's frame, 30 m up
    {"pos_enu_m": [-30, 0, 30], "heading_deg": 90,
     "params": {"AIRSPEED_CRUISE": CRUISE_MPS, "WP_LOITER_RAD": 32767}},
    {"pos_enu_m": [60, -45, 30], "heading_deg": 90,
     "params": {"AIRSPEED_CRUISE": CRUISE_MPS, "WP_LOITER_RAD": 32767}},
]  # fmt: skip
WAIT_S = 60.0  # a generous bound on any one step (a loaded 2-core host)


def flight_log(path: Path) -> list[dict[str, Any]]:
    """The records written so far (a last line cut in the middle is left out)."""
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        with contextlib.suppress(ValueError):
            out.append(json.loads(line))
    return out


def udp_bound(port: int) -> bool:
    """Whether a socket is bound to UDP ``port`` on 127.0.0.1 (an executor listens on it), as
    Linux lists them in /proc/net/udp (a probe ``bind`` would race the executor's own)."""
    wanted = f"0100007F:{port:04X}"
    with open("/proc/net/udp") as table:
        return any(line.split()[1] == wanted for line in list(table)[1:])


class Pictures:
    """Each shard's web picture (``/api/frame``), polled on a thread.

    A frame has the links the shard's monitor judges (``links``: id and ``count``, the
    vehicles its metrics hold inside) and every vehicle it hears (``aircraft``: the link it
    assigns each to, over the whole network, the same on every shard). Kept per shard: the
    judged link ids seen, and the frames in which a judged link's count equals the vehicles
    assigned to it, as (wall time, link -> vehicles inside).
    """

    def __init__(self, urls: dict[str, str]) -> None:
        self.urls = urls
        self.judged: dict[str, set[str]] = {name: set() for name in urls}
        self.frames: dict[str, list[tuple[float, dict[str, frozenset[str]]]]] = {
            name: [] for name in urls
        }
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)

    def _poll(self) -> None:
        while not self._stop.wait(0.2):
            for name, url in self.urls.items():
                try:
                    with urllib.request.urlopen(url + "api/frame", timeout=2.0) as r:
                        frame = json.loads(r.read())
                except OSError:  # a shard killed, or not serving yet
                    continue
                cols = frame["aircraft_columns"]
                vi, li, ii = cols.index("id"), cols.index("link"), cols.index("inside")
                inside: dict[str, set[str]] = {}
                for row in frame["aircraft"]:
                    if row[ii]:
                        inside.setdefault(row[li], set()).add(row[vi])
                judged = {m["id"]: m["count"] for m in frame["links"]}
                self.judged[name] |= set(judged)
                self.frames[name].append((time.time(), {
                    lid: frozenset(inside.get(lid, ())) for lid, n in judged.items()
                    if n == len(inside.get(lid, ()))
                }))  # fmt: skip

    def first(self, shard: str, vehicles: set[str], link: str) -> float | None:
        """When ``shard``'s monitor first held all of ``vehicles`` inside ``link``."""
        return next((t for t, inside in list(self.frames[shard])
                     if vehicles <= inside.get(link, frozenset())), None)  # fmt: skip

    def __enter__(self) -> Pictures:
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)


@contextlib.contextmanager
def observer(endpoint: str) -> Iterator[tuple[Any, dict[str, dict[str, Any]]]]:
    """The test's own Zenoh client of a router, with the shards' last stats documents."""
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    stats: dict[str, dict[str, Any]] = {}

    def on_stats(sample: Any) -> None:
        with contextlib.suppress(ValueError):
            doc = json.loads(sample.payload.to_bytes())
            stats[str(doc.get("shard"))] = doc

    with zenoh.open(c) as session:
        session.declare_subscriber(f"skylane/{NET}/ground/stats/*", on_stats)
        yield session, stats


def protocol_signers(session: Any) -> dict[str, set[str]]:
    """link -> the key ids of every protocol reply to a ``get`` on ``link/*/protocol``."""
    out: dict[str, set[str]] = {}
    for reply in session.get(f"skylane/{NET}/link/*/protocol", timeout=3.0):
        if reply.ok is None:
            continue
        key = str(reply.ok.key_expr)
        envelope = json.loads(reply.ok.payload.to_bytes())
        out.setdefault(key.split("/")[-2], set()).add(envelope.get("key_id", "unsigned"))
    return out


def decisions(journal: Path) -> list[tuple[str, tuple[str, ...], bool]]:
    """(link, vehicles, granted) of every admission decision a shard's journal holds."""
    events = read_events(journal, EventFilter(kinds=("admission_decision",)))
    return [(e.link, tuple(e.doc.get("vehicles", ())), bool(e.doc.get("granted")))
            for e in events]  # fmt: skip


@dataclass
class Regions:
    """What :func:`start_regions` started, and where to find what they say."""

    west: Child  # the ground shards
    east: Child
    uav1: Child  # the executors
    uav2: Child
    west_ep: str  # the routers' endpoints
    east_ep: str
    urls: dict[str, str]  # shard -> its web picture's address
    key_ids: dict[str, str]  # shard -> the key it signs with
    logs: dict[int, Path]  # the executors' flight logs
    mavlink_port: int  # uav1's (uav2's is the next)


def start_regions(kids: Children, tmp_path: Path) -> Regions:
    """Routers, shards and executors, up and waiting for the SITL."""
    keys = {name: write_key_pair(tmp_path / f"{name}-key") for name in ("west", "east")}
    trust = tmp_path / "trust"
    trust.mkdir()
    for pair in keys.values():
        shutil.copy(pair.public_path, trust)
    client = tmp_path / "client.json5"  # the shards are clients of their region's router
    client.write_text(json.dumps({
        "mode": "client",
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }))  # fmt: skip
    logs = {v: tmp_path / f"uav{v}.jsonl" for v in (1, 2)}

    def shard(name: str, link: str, endpoint: str) -> Child:
        return kids.start(
            f"ground {name}", "ground", "--network", str(NETWORK), "--links", link,
            "--name", name, "--zenoh-config", str(client), "--zenoh-connect", endpoint,
            "--no-view", "--lambda-trials", "1", "--journal", str(tmp_path / f"{name}.journal"),
            "--key", str(keys[name].private_path), "--web", "127.0.0.1:0",
        )  # fmt: skip

    port = free_udp_port_base(2)  # uav1's; uav2's is the next

    def executor(v: int, route: str, endpoint: str) -> Child:
        return kids.start(
            f"onboard uav{v}", "onboard", "--mavlink", f"udpin://127.0.0.1:{port + v - 1}",
            "--vehicle", f"uav{v}", "--network", NET, "--route", route,
            "--zenoh-connect", endpoint, "--require-admission", "--trust", str(trust),
            "--flight-log", str(logs[v]), "--connect-timeout-s", str(WAIT_S),
        )  # fmt: skip

    # a router per region, meshed (east dials west); each region's shard and executor start
    # as soon as its router listens. The executors listen for their autopilots (udpin)
    # before the SITL starts.
    west_router = kids.start("router west", "router", "--listen", "tcp/127.0.0.1:0")
    west_ep = west_router.wait_line(r"listening on (\S+)", WAIT_S).group(1)
    west, uav1 = shard("west", "W1", west_ep), executor(1, "W1,E1", west_ep)
    east_router = kids.start("router east", "router", "--listen", "tcp/127.0.0.1:0",
                             "--connect", west_ep)  # fmt: skip
    east_ep = east_router.wait_line(r"listening on (\S+)", WAIT_S).group(1)
    east, uav2 = shard("east", "E1", east_ep), executor(2, "E1", east_ep)
    east_router.wait_line(r"session opened: router", WAIT_S)
    urls = {}
    for name, child in (("west", west), ("east", east)):
        child.wait_line(r"serving", WAIT_S)
        urls[name] = child.wait_line(r"web map on (http://\S+/)", WAIT_S).group(1)

    def listening(p: int) -> None:
        wait_for(lambda: udp_bound(p), WAIT_S, lambda: f"an executor on udp {p}\n{kids.report()}")

    listening(port)
    listening(port + 1)
    return Regions(west, east, uav1, uav2, west_ep, east_ep, urls,
                   {name: pair.key_id for name, pair in keys.items()}, logs, port)  # fmt: skip


def test_a_route_across_two_shards_of_two_regions(tmp_path: Path) -> None:
    t0 = time.monotonic()
    spawn = tmp_path / "spawn.json"
    spawn.write_text(json.dumps(SPAWN))
    with Children({**os.environ, "PYTHONUNBUFFERED": "1"}) as kids:
        r = start_regions(kids, tmp_path)
        t_ready = time.monotonic()

        def phases(v: int) -> list[tuple[str, str]]:
            return [(x["to"], x["link"]) for x in flight_log(r.logs[v]) if x["kind"] == "phase"]

        def waiting_for(what: str) -> Callable[[], str]:
            return lambda: (f"{what} (phases: uav1 {phases(1)}, uav2 {phases(2)}; east's last "
                            f"frames {pictures.frames['east'][-2:]})\n{kids.report()}")  # fmt: skip

        with Pictures(r.urls) as pictures, observer(r.east_ep) as (session, stats):
            kids.start("sitl", "sitl", "--autopilot", "arduplane", "--home", HOME,
                       "--mavlink", f"udpout://127.0.0.1:{r.mavlink_port}", "--spawn", str(spawn),
                       "--prearm-delay", "0")  # fmt: skip
            # uav2 follows E1; uav1 crosses the junction from W1 into E1, and east holds both
            wait_for(lambda: ("FOLLOWING", "E1") in phases(2), WAIT_S, waiting_for("uav2 in E1"))
            wait_for(lambda: ("TRANSITION", "E1") in phases(1), WAIT_S, waiting_for("uav1 -> E1"))
            both = {"uav1", "uav2"}  # a count of 2 in E1: no longer uav2's alone
            wait_for(lambda: pictures.first("east", both, "E1"), 15.0,
                     waiting_for("east's monitor holding uav1 and uav2 in E1"))  # fmt: skip
            t_crossed = time.monotonic()

            # protocols from both owners: each link's is signed by its shard's key alone
            signer = {"W1": r.key_ids["west"], "E1": r.key_ids["east"]}
            expected = {k: {s} for k, s in signer.items()}
            got: list[dict[str, set[str]]] = [{}]

            def signed_by_owners() -> bool:  # a reply late on a loaded host: ask again
                got[0] = protocol_signers(session)
                return got[0] == expected

            wait_for(signed_by_owners, 15.0, lambda: f"protocols signed {expected}, got {got[0]}")
            for v, links in ((1, ("W1", "E1")), (2, ("E1",))):
                adopted = {(x["link"], x["key_id"]) for x in flight_log(r.logs[v])
                           if x["kind"] == "protocol"}  # fmt: skip
                assert adopted == {(k, signer[k]) for k in links}, (v, adopted)
            assert ("FOLLOWING", "W1") in phases(1), phases(1)
            # admission from the right owner (each shard's journal: its own decisions)
            w, e = decisions(tmp_path / "west.journal"), decisions(tmp_path / "east.journal")
            assert ("W1", ("uav1",), True) in w and {d[0] for d in w} == {"W1"}, w
            assert ("E1", ("uav2",), True) in e and {d[0] for d in e} == {"E1"}, e
            # both monitors saw the crossing, each judging its own link only
            in_w1 = pictures.first("west", {"uav1"}, "W1")
            in_e1 = pictures.first("east", both, "E1")
            assert in_w1 is not None and in_e1 is not None and in_w1 < in_e1, pictures.frames
            assert pictures.judged == {"west": {"W1"}, "east": {"E1"}}, pictures.judged
            wait_for(lambda: {"west", "east"} <= set(stats), 10.0, lambda: f"stats {stats}")
            for name, link in (("west", "W1"), ("east", "E1")):
                assert stats[name]["links"] == [link] and stats[name]["states_received"] > 0

            # SIGKILL west's shard: uav1 (route W1, E1) notices, uav2 (E1 only) does not
            r.west.proc.kill()
            t_kill = time.time()
            r.uav1.wait_line(r"uav1: ground gone.*W1", 15.0, kids.report)

            def uav2_after(dt_s: float) -> list[dict[str, Any]]:
                return [x for x in flight_log(r.logs[2])
                        if x["kind"] == "sample" and x["t"] >= t_kill + dt_s]  # fmt: skip

            # the executor reports a ground silent after 1 s: 2 s of uav2 after the kill
            wait_for(lambda: uav2_after(2.0), 15.0, waiting_for("uav2's log 2 s after the kill"))
            after = uav2_after(0.0)
            assert {(x["phase"], x["link"]) for x in after} == {("FOLLOWING", "E1")}, after[-3:]
            failsafes = [x for x in flight_log(r.logs[2]) if x["kind"] == "failsafe"]
            assert failsafes == [], failsafes
            assert r.uav2.find(r"ground (gone|silent)") is None, r.uav2.tail()
            t_judged = time.monotonic()

        # everything else stops cleanly on SIGTERM
        rest = [c for c in reversed(kids.started) if c is not r.west]
        for child in rest:
            child.proc.terminate()
        for child in rest:
            assert child.proc.wait(timeout=20) == 0, child.tail()
            assert child.find("Traceback") is None, child.tail()
    print(f"\ntwo regions: up in {t_ready - t0:.1f} s; the crossing seen {t_crossed - t_ready:.1f}"
          f" s after the SITL's start; the kill judged in {t_judged - t_crossed:.1f} s; stopped in"
          f" {time.monotonic() - t_judged:.1f} s; frames polled "
          f"{ {k: len(v) for k, v in pictures.frames.items()} }")  # fmt: skip
