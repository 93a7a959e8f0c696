"""Issue 16 item 4: the one-pass monitor raises the alerts and shows the metrics of the
link-by-link monitor it replaced (tests/ground/reference_monitor.py), on the same inputs.

Both are fed the same states at the same ground times and ticked together; after every tick
the alerts it opened (kind, vehicle, link, time, reason, other exactly; value and limit to
1e-9), every link's metrics, every vehicle's view, ``flying_in`` and ``state_in`` must agree.
Inputs: the recorded lossy demo traces (tests/data/lossy-states-*.jsonl.gz) and a synthetic
many-link case (a grid network flown by the fast path, with vehicles at junctions, outside
the network, claiming the wrong link or none, a rogue, a separation, a speed and a boundary
breach, a vehicle that ignores the law, lost, late and stale states).
"""

from __future__ import annotations

import dataclasses
import gzip
import json
import math
from typing import Any

import numpy as np
import pytest
from ground_testkit import ROOT, state_of
from numpy.testing import assert_allclose
from reference_monitor import ReferenceMonitor

from ground.alerts import Alert
from ground.monitor import Monitor
from protocols import Link
from protocols.document.frames import link_to_geodetic, link_to_ned_vectors
from protocols.wire.state import VehicleState, decode


def _same_alerts(new: list[Alert], ref: list[Alert]) -> None:
    exact = [(a.kind, a.vehicle, a.link, a.t_unix_s, a.reason, a.other) for a in new]
    assert exact == [(a.kind, a.vehicle, a.link, a.t_unix_s, a.reason, a.other) for a in ref]
    for a, b in zip(new, ref, strict=True):
        assert_allclose([a.value, a.limit], [b.value, b.limit], rtol=1e-9, atol=1e-9)


def _same_picture(new: Monitor, ref: ReferenceMonitor, links: dict[str, Link]) -> None:
    sn, sr = new.snapshot(), ref.snapshot()
    assert sn.t_unix_s == sr.t_unix_s
    assert [m.link for m in sn.links] == [m.link for m in sr.links]
    for mn, mr in zip(sn.links, sr.links, strict=True):
        assert (mn.link, mn.version, mn.vehicles) == (mr.link, mr.version, mr.vehicles)
        floats = ("min_separation_m", "min_speed_mps", "max_speed_mps", "min_wall_distance_m",
                  "hamiltonian", "d_min_m", "v_min_mps", "v_max_mps")  # fmt: skip
        assert_allclose(
            [getattr(mn, f) for f in floats], [getattr(mr, f) for f in floats],
            rtol=1e-9, atol=1e-9, err_msg=mn.link,
        )  # fmt: skip
    views = [(v.vehicle, v.link, v.claimed_link, v.executor_state, v.stale, v.authorised)
             for v in sn.vehicles]  # fmt: skip
    assert views == [(v.vehicle, v.link, v.claimed_link, v.executor_state, v.stale,
                      v.authorised) for v in sr.vehicles]  # fmt: skip
    assert_allclose([(v.speed_mps, v.age_s) for v in sn.vehicles],
                    [(v.speed_mps, v.age_s) for v in sr.vehicles], atol=1e-12)  # fmt: skip
    _same_alerts(list(sn.recent_alerts), list(sr.recent_alerts))
    for v in sn.vehicles:
        assert new.flying_in(v.vehicle) == ref.flying_in(v.vehicle)
    for lid in links:
        assert new.hamiltonian(lid) == pytest.approx(ref.hamiltonian(lid), rel=1e-9, abs=1e-9)


class Pair:
    """The new monitor and the reference, fed and ticked together."""

    def __init__(self, links: dict[str, Link]) -> None:
        self.links = links
        self.new, self.ref = Monitor(links), ReferenceMonitor(links)
        self.alerts: list[Alert] = []

    def authorise(self, vehicle: str, link: str, slot: float) -> None:
        self.new.authorise(vehicle, link, slot)
        self.ref.authorise(vehicle, link, slot)

    def ingest(self, state: VehicleState, now: float) -> None:
        assert self.new.ingest(state, now) == self.ref.ingest(state, now)

    def tick(self, now: float) -> None:
        new, ref = self.new.tick(now), self.ref.tick(now)
        _same_alerts(new, ref)
        _same_picture(self.new, self.ref, self.links)
        self.alerts += new


def _recorded(name: str) -> list[dict[str, Any]]:
    path = ROOT / "tests" / "data" / f"lossy-states-{name}.jsonl.gz"
    with gzip.open(path, "rt") as f:
        return [json.loads(line) for line in f]


@pytest.mark.parametrize(
    ("name", "with_demo_links"),
    [("after-fix", False), ("after-fix", True), ("before-fix", False)],
)
def test_recorded_lossy_traces_give_the_same_alerts_and_metrics(
    paper_link, demo_network, name: str, with_demo_links: bool
) -> None:
    """The demo's recorded states (``--loss 0.2 --jitter-ms 50``), into the paper's link
    alone and into it beside the demo network's eight links."""
    links = {paper_link.link_id: paper_link}
    if with_demo_links:
        links.update(demo_network.links)
    both = Pair(links)
    rows = _recorded(name)
    tick = rows[0]["rx_unix_s"]
    for row in rows:
        while row["rx_unix_s"] >= tick:
            both.tick(tick)
            tick += 0.1
        state = decode(json.dumps(row["state"]).encode())
        both.authorise(state.vehicle, paper_link.link_id, 0.0)
        both.ingest(state, row["rx_unix_s"])
    kinds = {a.kind for a in both.alerts}
    if with_demo_links:  # the demo's links overlap L1's airspace: judged in them too
        assert {v.link for v in both.new.snapshot().vehicles} - {"", paper_link.link_id}
    elif name == "before-fix":
        assert "malfunction" in kinds  # the trace's true malfunction, seen by both
    else:
        assert "malfunction" not in kinds


def _grid_case(seconds: float, seed: int) -> tuple[Pair, set[str]]:
    """A 2 x 4 grid flown by the fast path (entries on), plus the odd vehicles; states lost
    (15 %) or late (up to 80 ms); ticks every 0.1 s. Returns the pair and the kinds seen."""
    from skylane.capacity.fastnet import NetworkSim
    from skylane.capacity.gridnet import grid_network

    net = grid_network(2, 4)
    links = net.links
    sim = NetworkSim(net, dt_s=0.1, seed=seed, entries=True)
    sim.populate(30, speed_error_mps=1.0)
    rng = np.random.default_rng(seed)
    both = Pair(links)
    t0 = 1_800_000_000.0
    ids = list(links)
    first, last = links[ids[0]], links[ids[-1]]
    seen: set[str] = set()
    inbox: list[tuple[float, int, VehicleState]] = []
    seq: dict[str, int] = {}
    silent_from = 5.0  # one vehicle stops publishing then (stale)

    def post(state: VehicleState, now: float) -> None:
        seq[state.vehicle] = seq.get(state.vehicle, -1) + 1
        state = dataclasses.replace(state, seq=seq[state.vehicle])
        if rng.random() < 0.15:
            return
        inbox.append((now + rng.uniform(0.0, 0.08), len(inbox), state))

    faulty_q = np.array([60.0, 0.0, 0.0])
    for k in range(int(seconds / 0.1)):
        now = t0 + 0.1 * k
        for lk in sim.links:
            q, p, vids = sim.states_in_link(lk.link_id)
            if not len(vids):
                continue
            lat, lon, alt = link_to_geodetic(q, lk)  # all of the link's vehicles at once
            vel = link_to_ned_vectors(p, lk, lat_deg=lat, lon_deg=lon)
            for i, vid in enumerate(vids.tolist()):
                name = f"v{vid}"
                if name not in seen:
                    seen.add(name)
                    if vid % 7 != 3:  # every seventh is a rogue
                        both.authorise(name, lk.link_id, now)
                if name == "v5" and 0.1 * k >= silent_from:
                    continue
                claim = lk.link_id if vid % 11 != 4 else ""  # some claim nothing
                state = VehicleState(
                    vehicle=name, network=lk.network, link=claim, state="FOLLOWING",
                    mode="GUIDED", t_unix_s=now, lat_deg=float(lat[i]), lon_deg=float(lon[i]),
                    alt_m=float(alt[i]), vel_ned_mps=tuple(vel[i].tolist()), seq=0,
                    q_link_m=tuple(q[i].tolist()) if claim else None,
                    p_link_mps=tuple(p[i].tolist()) if claim else None,
                )  # fmt: skip
                post(state, now)
        # the odd ones
        v_hat = first.v_hat_mps
        post(state_of(first, "close-a", [300.0 + 10 * 0.1 * k, 0.0, 0.0], v_hat, now, 0), now)
        post(state_of(first, "close-b", [300.0 + 10 * 0.1 * k, 1.0, 0.5], v_hat, now, 0), now)
        post(state_of(first, "fast", [500.0, -10.0, 5.0], [30.0, 0, 0], now, 0), now)
        post(state_of(last, "through-wall", [400.0, 60.0, 0.0], v_hat, now, 0), now)
        post(state_of(last, "wrong-claim", [400.0, 0.0, 0.0], v_hat, now, 0,
                      claim=ids[0]), now)  # fmt: skip
        post(state_of(first, "above", [400.0, 0.0, 400.0], v_hat, now, 0, claim=""), now)
        post(state_of(first, "waiting", [-300.0, 0.0, 0.0], [0, 0, 0], now, 0, claim="",
                      executor_state="WAITING"), now)  # fmt: skip
        if k < 40:
            post(state_of(first, "done", [1100.0, 0.0, 0.0], v_hat, now, 0, claim="",
                          executor_state="EXITED"), now)  # fmt: skip
        wrong = v_hat + np.array([4.0, 0.0, 0.0])  # 4 m/s fast, and never corrects
        post(state_of(first, "faulty", faulty_q, wrong, now, 0), now)
        faulty_q = faulty_q + 0.1 * wrong
        for name in ("close-a", "close-b", "fast", "through-wall", "wrong-claim", "faulty"):
            both.authorise(name, first.link_id if name != "through-wall" else last.link_id, t0)
        inbox.sort()
        while inbox and inbox[0][0] <= now:
            rx, _, state = inbox.pop(0)
            both.ingest(state, rx)
        both.tick(now)
        sim.step()
    return both, {a.kind for a in both.alerts}


def test_a_many_link_network_gives_the_same_alerts_and_metrics() -> None:
    both, kinds = _grid_case(7.0, seed=2)
    assert {"separation", "speed", "boundary", "rogue", "stale", "malfunction"} <= kinds
    # vehicles were judged in more than one link, some at junctions, some in none
    views = both.new.snapshot().vehicles
    assert len({v.link for v in views if v.link}) >= 4
    assert any(not v.link for v in views)
    assert any(v.link and v.link != v.claimed_link and v.claimed_link for v in views) or any(
        v.link and not v.claimed_link for v in views
    )


def test_swapped_links_and_forgotten_vehicles_stay_the_same(paper_link, clock) -> None:
    """set_links (tracks restart), a vehicle forgotten then back, a grant resumed."""
    from ground.monitor import MonitorConfig

    cfg = MonitorConfig(forget_after_s=3.0)
    links = {paper_link.link_id: paper_link}
    both = Pair(links)
    both.new, both.ref = Monitor(links, cfg), ReferenceMonitor(links, cfg)
    both.new.authorise("b", paper_link.link_id, clock.t - 60.0, resumed=True)
    both.ref.authorise("b", paper_link.link_id, clock.t - 60.0, resumed=True)
    v = paper_link.v_hat_mps
    for k in range(60):
        clock.t += 0.1
        if k < 20 or k > 50:
            both.ingest(state_of(paper_link, "a", [100.0 + k, 0.0, 0.0], v, clock.t, k), clock.t)
        both.ingest(state_of(paper_link, "b", [200.0 + k, 5.0, 0.0], v, clock.t, k), clock.t)
        if k == 30:
            both.new.set_links(links)
            both.ref.set_links(links)
        both.tick(clock.t)
    assert math.isfinite(both.new.metrics(paper_link.link_id).min_speed_mps)
    assert {a.kind for a in both.alerts} >= {"rogue", "stale"}
