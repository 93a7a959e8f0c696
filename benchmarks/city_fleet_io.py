"""A city-run publisher process: fast-path vehicles put on their cell keys at f Hz over Zenoh.

Run by benchmarks/city.py as ``python benchmarks/city_fleet_io.py SPEC.json`` (the spec's
fields are :class:`Spec`'s); it prints ``ready`` once its fleet is flown in and its sessions
open, and starts at the Unix time it then reads on stdin. Every publisher flies the SAME fleet: a
``skylane.capacity.fastnet.NetworkSim`` of the grid, seeded, populated with ``fleet``
vehicles and flown ``warmup_s`` before the run (the populated fleet's few close pairs spread
out), then one RK4 step of ``sim_dt_s`` (2 s: the fast path stays as well separated as at
1 s, with half the cost) per ``sim_dt_s`` of wall time, positions carried on at constant
velocity in between (city.py starts it with numba and numpy on one thread: the same
arithmetic in every copy). A publisher holds one Zenoh
client session per region, on that region's router (``endpoints``), and puts each vehicle's
state on the session of the region its current link is in (``regions``): a vehicle's own
link to its region. With several publishers, each puts the vehicles whose id is its
``index`` modulo ``of``.

The fleet joins over the first ``ramp_s``: vehicle v's first state is put at ``ramp_s *
frac(v * 0.618...)`` into the run (a city's traffic does not appear at once, and a shard that
meets ten thousand vehicles in one second spends the next ones catching up).

At each tick (``start_unix_s + n / hz``) the share's positions and velocities are converted to
the wire's geodetic state (as benchmarks/ground_monitor.py does, with the tick's time as
``t_unix_s``), and put in ``BATCHES`` batches spread over the period (a vehicle's batch is
its id modulo BATCHES) on
``skylane/<net>/state/<tile>/<cell>/<vehicle>`` (protocols/wire/cells.py, spec A) and, with
``legacy``, also on ``skylane/<net>/vehicle/<vehicle>/state``. The payload is built from a
format string, checked byte for byte against ``VehicleState.encode`` and the key against
``topics.cell_state_key`` on the first tick (the run stops if they differ).

For each state put it counts, per ground shard, whether the state's tile is one the shard
subscribes to (``shard_tiles``: ground.shard.shard_of's tiles): what that shard should receive.

Injected separation breaches (``breaches``): at its time, a pair of extra vehicles ``x<k>a``,
``x<k>b`` is put ``BREACH_GAP_M`` apart (d_min is 1.5 m) inside the breach's link, then again
each tick for ``BREACH_LIFE_S`` (on that link's region's session); the put time of the pair's
first second state is the breach's send time (city.py matches the owner shard's separation
alert to it).

Printed at the end (one JSON line): states put, expected per shard, breaches sent, CPU of the
simulation during the run, and how late the batches ran against their schedule.
"""

from __future__ import annotations

import json
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from protocols.document.frames import link_to_geodetic, link_to_ned_vectors  # noqa: E402
from protocols.wire import cells, topics  # noqa: E402
from protocols.wire.state import VehicleState  # noqa: E402
from protocols.wire.zenoh_config import ZenohSettings, build_config  # noqa: E402
from skylane.capacity.fastnet import NetworkSim  # noqa: E402
from skylane.capacity.gridnet import grid_network  # noqa: E402

BATCHES = 20  # puts of one tick are spread over this many slots of the period
GOLDEN = 0.6180339887498949  # spreads the vehicles' turns to join evenly over the ramp
SKIP_AFTER_S = 2.0  # a tick this late is skipped (counted): the fleet is then not offered
BREACH_GAP_M = 0.75  # the injected pairs' distance (d_min of the grid's links: 1.5 m)
BREACH_LIFE_S = 2.0  # how long a breach pair keeps publishing
BREACH_AT_M = (0.5, 30.0, 0.0)  # where in the link (fraction of its length, y, z)

PAYLOAD = (
    '{"schema":"skylane.state/1","vehicle":"%s","network":"%s","link":"%s",'
    '"state":"FOLLOWING","mode":"GUIDED","t_unix_s":%r,"lat_deg":%r,"lon_deg":%r,"alt_m":%r,'
    '"vel_ned_mps":[%r,%r,%r],"q_link_m":[%r,%r,%r],"p_link_mps":[%r,%r,%r],"seq":%d}'
)


@dataclass
class Spec:
    """What city.py asks of one publisher (the JSON file's fields)."""

    endpoints: dict[str, str]  # region -> its router
    net: str
    grid: list[int]
    fleet: int
    hz: float
    seed: int
    seconds: float
    regions: dict[str, list[str]]  # region -> its links
    index: int  # among the publishers
    of: int  # publishers
    shard_tiles: dict[str, list[list[int]]]
    breaches: list[dict[str, Any]] = field(default_factory=list)  # {"k", "dt", "link"}
    legacy: bool = True
    warmup_s: float = 16.0
    sim_dt_s: float = 2.0
    ramp_s: float = 0.0  # vehicle v starts publishing at start + ramp_s * frac(v * GOLDEN)
    start_unix_s: float = 0.0  # read from stdin once ready


@dataclass
class Tally:
    sent: int = 0
    sent_by_region: list[int] = field(default_factory=list)
    expected: dict[str, int] = field(default_factory=dict)
    #: per shard, the expected states by the region the vehicle was in (index)
    expected_from: dict[str, list[int]] = field(default_factory=dict)
    late_s: list[float] = field(default_factory=list)  # batch start - its due time
    tick_late_s: list[float] = field(default_factory=list)  # the worst batch of each tick
    breaches: list[dict[str, Any]] = field(default_factory=list)
    sim_cpu_s: float = 0.0
    skipped: int = 0  # ticks not put at all: the publisher fell that far behind


def _keys(lat: np.ndarray, lon: np.ndarray) -> tuple[list[str], list[tuple[int, int]]]:
    """Tile and cell chunks ``"<I>_<J>/<i>_<j>"`` and tiles of positions (vectorised
    protocols.wire.cells: CELL_DEG is a power of two, so ``lat / CELL_DEG`` is exact)."""
    i = np.floor(lat / cells.CELL_DEG).astype(np.int64)
    j = np.floor(lon / cells.CELL_DEG).astype(np.int64)
    ti, tj = i // cells.TILE_CELLS, j // cells.TILE_CELLS
    chunks = [
        f"{a}_{b}/{c}_{d}" for a, b, c, d in zip(ti.tolist(), tj.tolist(), i.tolist(), j.tolist(),
                                                  strict=True)
    ]  # fmt: skip
    return chunks, list(zip(ti.tolist(), tj.tolist(), strict=True))


@dataclass
class Rows:
    """The share's states of one tick, as the Python values the payload is made of."""

    vid: list[str]
    region: list[int]  # index into the regions (the session the state goes out on)
    link: list[str]
    chunks: list[str]
    tiles: list[tuple[int, int]]
    values: list[list[float]]  # [lat, lon, alt, vn, ve, vd, qx, qy, qz, px, py, pz]


def _rows(
    sim: NetworkSim, mine: np.ndarray, prefix: str, dt: float, region_of: np.ndarray | None = None
) -> Rows:
    """The states of vehicles ``mine``, carried ``dt`` s on at constant velocity;
    ``region_of``: each link's region index (default 0)."""
    out = Rows([], [], [], [], [], [])
    for k in np.unique(sim.link_of[mine]).tolist():
        lk = sim.links[k]
        idx = mine[sim.link_of[mine] == k]
        q = sim.to_link(k, sim.q[idx] + sim.p[idx] * dt)
        p = sim.p[idx] @ sim.rot[k].T
        lat, lon, alt = link_to_geodetic(q, lk)
        vel = link_to_ned_vectors(p, lk)
        chunks, tiles = _keys(np.asarray(lat), np.asarray(lon))
        out.vid += [f"{prefix}{v}" for v in sim.vid[idx].tolist()]
        out.region += [int(region_of[k]) if region_of is not None else 0] * len(idx)
        out.link += [lk.link_id] * len(idx)
        out.chunks += chunks
        out.tiles += tiles
        out.values += np.column_stack([lat, lon, alt, vel, q, p]).tolist()
    return out


def _order(sim: NetworkSim, mine: np.ndarray) -> np.ndarray:
    """``mine`` in the order :func:`_rows` lays them out (by link, then as given)."""
    return np.concatenate(
        [mine[sim.link_of[mine] == k] for k in np.unique(sim.link_of[mine]).tolist()]
        or [np.zeros(0, dtype=np.intp)]
    )


def _by_phase(rows: Rows, vids: np.ndarray) -> tuple[Rows, list[int]]:
    """The rows ordered by each vehicle's phase (its id modulo BATCHES: a vehicle is put at
    the same point of every period, as a vehicle's own clock would), and where each of the
    BATCHES slots starts."""
    phase = vids % BATCHES
    order = np.argsort(phase, kind="stable").tolist()
    bounds = np.searchsorted(phase[order], np.arange(BATCHES + 1)).tolist()
    pick = [rows.vid, rows.region, rows.link, rows.chunks, rows.tiles, rows.values]
    return Rows(*[[col[i] for i in order] for col in pick]), bounds


def _check(rows: Rows, net: str, t: float) -> None:
    """The first state's payload and key, built the fast way, against the library's."""
    v = rows.values[0]
    st = VehicleState(
        vehicle=rows.vid[0], network=net, link=rows.link[0], state="FOLLOWING", mode="GUIDED",
        t_unix_s=t, lat_deg=v[0], lon_deg=v[1], alt_m=v[2], vel_ned_mps=tuple(v[3:6]),
        q_link_m=tuple(v[6:9]), p_link_mps=tuple(v[9:12]), seq=0,
    )  # type: ignore[arg-type]  # fmt: skip
    fast = (PAYLOAD % (rows.vid[0], net, rows.link[0], t, *v, 0)).encode()
    if fast != st.encode():
        raise SystemExit(f"payload differs from VehicleState.encode:\n{fast!r}\n{st.encode()!r}")
    cell = cells.cell_of(v[0], v[1])
    want = topics.cell_state_key(
        net, cells.tile_chunk(cells.tile_of(cell)), cells.cell_chunk(cell), rows.vid[0]
    )
    got = f"skylane/{net}/state/{rows.chunks[0]}/{rows.vid[0]}"
    if got != want:
        raise SystemExit(f"key differs from topics.cell_state_key: {got} != {want}")


def _breach_rows(
    spec: Spec, sim: NetworkSim, t: float, region_of: np.ndarray
) -> list[tuple[str, Rows]]:
    """The pairs live at ``t``: (breach id, their two rows)."""
    out = []
    for b in spec.breaches:
        if not (b["t"] <= t < b["t"] + BREACH_LIFE_S):
            continue
        lk = sim.network.links[b["link"]]
        length = float(lk.exit.b_m[0])
        x = BREACH_AT_M[0] * length + (t - b["t"]) * lk.speed_hat_mps
        q = np.array([[x, BREACH_AT_M[1], BREACH_AT_M[2]],
                      [x, BREACH_AT_M[1] + BREACH_GAP_M, BREACH_AT_M[2]]])  # fmt: skip
        p = np.tile(lk.v_hat_mps, (2, 1))
        lat, lon, alt = link_to_geodetic(q, lk)
        vel = link_to_ned_vectors(p, lk)
        chunks, tiles = _keys(np.asarray(lat), np.asarray(lon))
        table = np.column_stack([lat, lon, alt, vel, q, p]).tolist()
        where = [int(region_of[sim.index[lk.link_id]])] * 2
        rows = Rows([f"x{b['k']}a", f"x{b['k']}b"], where, [lk.link_id] * 2, chunks, tiles,
                    table)  # fmt: skip
        out.append((str(b["k"]), rows))
    return out


def run(spec: Spec) -> Tally:
    net = grid_network(*spec.grid)
    sim = NetworkSim(net, dt_s=spec.sim_dt_s, seed=spec.seed, entries=True)
    sim.populate(spec.fleet)
    for _ in range(round(spec.warmup_s / spec.sim_dt_s)):
        sim.step()
    tally = Tally()
    names = list(spec.regions)
    region_of = np.full(len(sim.links), -1, dtype=np.intp)
    for r, name in enumerate(names):
        for lid in spec.regions[name]:
            region_of[sim.index[lid]] = r
    owners: dict[tuple[int, int], tuple[str, ...]] = {}
    for shard, tiles in spec.shard_tiles.items():
        for t in tiles:
            owners[(t[0], t[1])] = (*owners.get((t[0], t[1]), ()), shard)
        tally.expected[shard] = 0
    period = 1.0 / spec.hz
    sessions = [
        zenoh.open(build_config(ZenohSettings(connect=(spec.endpoints[name],)), zenoh,
                                default_mode="client"))
        for name in names
    ]  # fmt: skip
    put = [s.put for s in sessions]
    tally.sent_by_region = [0] * len(names)
    tally.expected_from = {shard: [0] * len(names) for shard in spec.shard_tiles}
    print("ready", flush=True)  # city.py answers with the start time, the same for all
    spec.start_unix_s = float(sys.stdin.readline())
    for b in spec.breaches:
        b["t"] = spec.start_unix_s + b["dt"]
    net_name = spec.net
    legacy = f"skylane/{net_name}/vehicle/%s/state"
    sim_t = spec.start_unix_s
    n = 0
    first_sent: set[str] = set()
    while True:
        t_tick = spec.start_unix_s + n * period
        if t_tick >= spec.start_unix_s + spec.seconds - 1e-9:
            break
        if time.time() - t_tick > max(SKIP_AFTER_S, 2.0 * period):  # it cannot keep up
            tally.skipped += 1
            n += 1
            continue
        while t_tick - sim_t >= spec.sim_dt_s - 1e-9:  # the fleet flies on in wall time
            c0 = time.process_time()
            sim.step()
            tally.sim_cpu_s += time.process_time() - c0
            sim_t += spec.sim_dt_s
        mine = (region_of[sim.link_of] >= 0) & (sim.vid % spec.of == spec.index)
        if t_tick - spec.start_unix_s < spec.ramp_s:  # vehicles join in their turn
            mine &= (sim.vid * GOLDEN) % 1.0 * spec.ramp_s <= t_tick - spec.start_unix_s
        mine = np.flatnonzero(mine)
        # dead reckoning from the last step (hz above 1 / sim_dt_s)
        rows = _rows(sim, mine, "v", t_tick - sim_t, region_of)
        if n == 0 and rows.values:
            _check(rows, net_name, t_tick)
        delay = t_tick - time.time()
        if delay > 0:
            time.sleep(delay)
        for k, pair in _breach_rows(spec, sim, t_tick, region_of):  # the pairs first, at the tick
            _put_rows(put, pair, 0, 1, net_name, t_tick, n, legacy, spec.legacy, owners, tally)
            t_sent = time.time()  # the breach exists once the second state is out
            _put_rows(put, pair, 1, 2, net_name, t_tick, n, legacy, spec.legacy, owners, tally)
            if k not in first_sent:
                first_sent.add(k)
                tally.breaches.append({"k": k, "t_sent": t_sent, "link": pair.link[0]})
        rows, bounds = _by_phase(rows, sim.vid[_order(sim, mine)])
        for b in range(BATCHES):
            a, z = bounds[b], bounds[b + 1]
            if a >= z:
                continue
            due = t_tick + period * b / BATCHES
            delay = due - time.time()
            if delay > 0:
                time.sleep(delay)
            tally.late_s.append(max(0.0, -delay))
            _put_rows(put, rows, a, z, net_name, t_tick, n, legacy, spec.legacy, owners, tally)
        tally.tick_late_s.append(max(tally.late_s[-BATCHES:], default=0.0))
        n += 1
    time.sleep(2.0)  # let the last puts leave before the sessions close
    for s in sessions:
        s.close()
    return tally


def _put_rows(
    put: list[Any], rows: Rows, a: int, z: int, net: str, t: float, seq: int, legacy: str,
    with_legacy: bool, owners: dict[tuple[int, int], tuple[str, ...]], tally: Tally,
) -> None:  # fmt: skip
    prefix = f"skylane/{net}/state/"
    vids, links, chunks, values, where = rows.vid, rows.link, rows.chunks, rows.values, rows.region
    for k in range(a, z):
        vid = vids[k]
        payload = (PAYLOAD % (vid, net, links[k], t, *values[k], seq)).encode()
        out = put[where[k]]
        out(prefix + chunks[k] + "/" + vid, payload)
        if with_legacy:
            out(legacy % vid, payload)
    for (tile, r), count in Counter(zip(rows.tiles[a:z], where[a:z], strict=True)).items():
        for shard in owners.get(tile, ()):
            tally.expected[shard] += count
            tally.expected_from[shard][r] += count
    for r, count in Counter(where[a:z]).items():
        tally.sent_by_region[r] += count
    tally.sent += z - a


def main() -> None:
    spec = Spec(**json.loads(Path(sys.argv[1]).read_text()))
    tally = run(spec)
    late = np.asarray(tally.late_s or [0.0])
    print(json.dumps({
        "index": spec.index, "sent": tally.sent,
        "sent_by_region": dict(zip(spec.regions, tally.sent_by_region, strict=True)),
        "expected_from": {shard: dict(zip(spec.regions, c, strict=True))
                          for shard, c in tally.expected_from.items()},
        "expected": tally.expected, "breaches": tally.breaches,
        "sim_cpu_s": tally.sim_cpu_s, "ticks_skipped": tally.skipped,
        "late_s_p50": float(np.percentile(late, 50)),
        "late_s_p99": float(np.percentile(late, 99)), "late_s_max": float(late.max()),
        "late_s_by_tick": [round(x, 3) for x in tally.tick_late_s],
    }), flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
