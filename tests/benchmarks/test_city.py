"""benchmarks/city.py's plumbing, without its processes: the regions' split, the publishers'
fast payloads and cell keys (byte for byte the library's), their phases, the breach plan and
the goals' verdicts. (The run itself, routers and shards included, is ``make bench-city``.)"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

import city  # noqa: E402
import city_deploy  # noqa: E402
import city_fleet_io as fleet  # noqa: E402

from protocols.wire import cells, topics  # noqa: E402
from protocols.wire.state import VehicleState, decode  # noqa: E402
from skylane.capacity.fastnet import NetworkSim  # noqa: E402
from skylane.capacity.gridnet import grid_network  # noqa: E402


@pytest.fixture(scope="module")
def sim() -> NetworkSim:
    s = NetworkSim(grid_network(2, 4), dt_s=1.0, seed=3, entries=False)  # 10 links: fast
    s.populate(300)  # no step: the law's compiled kernel is not the point here
    return s


def test_the_halves_split_every_link_once_and_cut_the_corridors(sim: NetworkSim) -> None:
    parts = city_deploy.halves(sim.network)
    west, east = set(parts["west"]), set(parts["east"])
    assert not west & east and west | east == set(sim.network.links)
    assert west == {"R0C0", "R0C1", "R1C0", "R1C1", "X0C1"}  # columns 0-1 | 2-3
    crossing = {(a, n) for a in west for n in sim.network.links[a].next_links if n in east}
    assert crossing == {("R0C1", "R0C2"), ("R1C1", "R1C2"), ("R0C1", "X0C2"), ("X0C1", "R1C2")}


def test_fast_payloads_and_keys_are_the_librarys(sim: NetworkSim) -> None:
    mine = np.arange(sim.n)
    rows = fleet._rows(sim, mine, "v", 0.3)
    assert len(rows.vid) == sim.n
    for k in range(0, sim.n, 7):
        v = rows.values[k]
        want = VehicleState(
            vehicle=rows.vid[k], network="grid", link=rows.link[k], state="FOLLOWING",
            mode="GUIDED", t_unix_s=1.8e9 + k / 3, lat_deg=v[0], lon_deg=v[1], alt_m=v[2],
            vel_ned_mps=tuple(v[3:6]), q_link_m=tuple(v[6:9]), p_link_mps=tuple(v[9:12]),
            seq=k,
        )  # type: ignore[arg-type]  # fmt: skip
        fast = fleet.PAYLOAD % (rows.vid[k], "grid", rows.link[k], 1.8e9 + k / 3, *v, k)
        assert fast.encode() == want.encode() and decode(fast.encode()) == want
        cell = cells.cell_of(v[0], v[1])
        tile = cells.tile_of(cell)
        assert rows.tiles[k] == tile
        key = f"skylane/grid/state/{rows.chunks[k]}/{rows.vid[k]}"
        assert key == topics.cell_state_key(
            "grid", cells.tile_chunk(tile), cells.cell_chunk(cell), rows.vid[k]
        )
    fleet._check(rows, "grid", 1.8e9)  # the publisher's own start-up check passes


def test_a_vehicle_keeps_its_phase_and_the_slots_cover_the_share(sim: NetworkSim) -> None:
    mine = np.flatnonzero(sim.vid % 2 == 0)
    rows = fleet._rows(sim, mine, "v", 0.0)
    ordered, bounds = fleet._by_phase(rows, sim.vid[fleet._order(sim, mine)])
    assert bounds[0] == 0 and bounds[-1] == len(rows.vid) and bounds == sorted(bounds)
    assert sorted(ordered.vid) == sorted(rows.vid)
    for b in range(fleet.BATCHES):
        for vid in ordered.vid[bounds[b] : bounds[b + 1]]:
            assert int(vid[1:]) % fleet.BATCHES == b


def test_breaches_alternate_regions_after_the_ramp(sim: NetworkSim) -> None:
    parts = city_deploy.halves(sim.network)
    cfg = city.Config(seconds=40.0, ramp_s=10.0, settle_s=5.0, breach_every_s=1.0)
    plan = city._breach_plan(cfg, parts)
    assert [b["region"] for b in plan[:4]] == ["west", "east", "west", "east"]
    assert all(b["link"] in parts[b["region"]] for b in plan)
    assert all(15.0 <= b["dt"] < 37.0 for b in plan) and len(plan) == 22


def test_the_goals_fail_on_a_missed_breach_or_a_short_delivery() -> None:
    res = city.Result(city.Config(), links=64, sent=100, window_s=10.0)
    res.shards = {"west": {"delivered": 1.0, "load_max": 0.5},
                  "east": {"delivered": 0.9995, "load_max": 0.9}}  # fmt: skip
    res.breaches, res.latencies_s = 3, [0.1, 0.2, 0.3]
    assert res.ok() == {"delivered": True, "load": True, "latency": True, "offered": True}
    res.missed = 1
    assert res.p99() == float("inf") and not res.ok()["latency"]
    res.shards["east"]["delivered"] = 0.998
    assert not res.ok()["delivered"]
    res.late_p99_s = 1.2  # the publishers fell a period behind: the fleet was not offered
    assert not res.ok()["offered"]
    res.cpu = {"shard west": 0.2, "shard east": 0.3}
    res.rates = {"shard west": 1e3, "shard east": 1e3}  # 0.5 cores for 2 000 states/s
    (line,) = city.sweep_table([res])[1:]
    assert " 0.250 " in line and line.endswith("missed delivered,latency,offered")


def test_steal_and_busy_shares_from_proc_stat_deltas() -> None:
    before = [100, 0, 50, 800, 10, 0, 0, 40]
    after = [200, 0, 100, 900, 10, 0, 0, 90]  # +100 user +50 sys +100 idle +50 steal
    assert city_deploy.steal_share(before, after) == pytest.approx(50 / 300)
    assert city_deploy.busy_share(before, after) == pytest.approx(200 / 300)
    assert np.isnan(city_deploy.steal_share([], after))
