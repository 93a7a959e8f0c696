"""City scale on one machine: fast-path vehicles over Zenoh routers into two ground shards.

The deployment of docs/scaling.md section 2, every part a real process on 127.0.0.1
(benchmarks/city_deploy.py): two regions ("west" and "east": the two halves of a
``skylane.capacity.gridnet`` grid by longitude), each a ``skylane router`` (B's meshed with A's
by ``--connect``) and a ground shard ``skylane ground --links <its half> --name <region>``
(a Zenoh client of its region's router); ``--publishers`` publisher processes
(benchmarks/city_fleet_io.py), each flying the same seeded ``NetworkSim`` fleet of ``--fleet``
vehicles and putting its share's states at ``--hz``, each through the router of the region
the vehicle is in (one client session per region), on their cell keys
(``skylane/<net>/state/<tile>/<cell>/<vehicle>``, and with ``--legacy`` the legacy key
too), a client of its region's router; an observer (benchmarks/city_watch_io.py)
on router A recording the shards' ``ground/stats/<shard>`` and every alert.

The fleet joins over the first ``--ramp-s`` (20 s: each vehicle's first state at its turn,
as a city's traffic builds up, not ten thousand new vehicles in one second). Measured, over
the ``--seconds`` (60) of publication:

* delivered: per shard, the states it took in (``states_received`` + ``states_downsampled``
  of its stats, from before the first put to when they stop growing after the last) against
  the states put whose tile is one the shard subscribes to (ground.shard.shard_of's tiles,
  counted by the publishers); goal >= 99.9 %;
* monitor load: per shard, the stats' ``monitor_load`` (its tick time / tick period, the max
  of each second) from ``--settle-s`` (5) after the ramp to the end (the max before is shown
  apart); goal < 1;
* breach latency: from ``--settle-s`` after the ramp, a pair of extra vehicles 0.75 m apart
  (d_min: 1.5 m) is injected every ``--breach-every-s`` in a link of each region in turn;
  from the put of the pair's second state to the arrival of the owner shard's first
  ``separation`` alert on either vehicle at the observer; goal p99 < 1 s (a breach with no
  alert counts as a miss);
* offered: the publishers kept their schedule (no tick skipped, batches' p99 lateness under
  one period): otherwise the harness, not the deployment, fell short and the run proves
  nothing;
* CPU of every process over the window (/proc/<pid>/stat), as cores and per 1 000 states/s,
  the machine's busy share, CPU steal (/proc/stat) and load average.

``--sweep`` runs the fleets of ``--sweep-fleets`` at each of ``--sweep-hz`` (smallest first,
stopping a rate at its first failure) and prints the largest fleet x Hz that met the three
goals with its fleet fully offered. Run: ``.venv/bin/python benchmarks/city.py`` (10 000
vehicles at 1 Hz on the 64-link grid for 60 s, about 1.5 min in all), ``--grid 8x18`` for 256
links, ``.venv/bin/python benchmarks/city.py --sweep``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from city_deploy import (  # noqa: E402
    Child,
    busy_share,
    cpu_s,
    deployment,
    machine_times,
    parse_grid,
    spawn,
    steal_share,
    stop_all,
    write_network,
)
from city_watch_io import Observer, Watch  # noqa: E402

from ground.shard import shard_of  # noqa: E402

GOAL_DELIVERED = 0.999
GOAL_LOAD = 1.0
GOAL_LATENCY_S = 1.0
FLEET_IO = str(ROOT / "benchmarks" / "city_fleet_io.py")


@dataclass
class Config:
    grid: tuple[int, int] = (4, 10)
    fleet: int = 10_000
    hz: float = 1.0
    seconds: float = 60.0
    publishers: int = 1  # each with a session on every region's router
    legacy: bool = False
    ramp_s: float = 20.0
    settle_s: float = 5.0
    breach_every_s: float = 1.0
    seed: int = 0
    shard_args: tuple[str, ...] = ()
    admitted: bool = True
    keep: Path | None = None


@dataclass
class Result:
    cfg: Config
    links: int
    sent: int
    window_s: float
    shards: dict[str, dict[str, Any]] = field(default_factory=dict)
    latencies_s: list[float] = field(default_factory=list)
    breaches: int = 0
    missed: int = 0
    cpu: dict[str, float] = field(default_factory=dict)  # cores over the window
    #: the states/s each process handles: a router its region's puts, a shard its tiles'
    rates: dict[str, float] = field(default_factory=dict)
    sim_cpu: float = 0.0  # publishers' simulation, cores
    late_max_s: float = 0.0
    late_p99_s: float = 0.0
    skipped: int = 0  # publisher ticks skipped
    machine_busy: float = float("nan")
    steal: float = float("nan")
    loadavg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    alerts: dict[str, int] = field(default_factory=dict)

    def p99(self) -> float:
        lat = self.latencies_s + [float("inf")] * self.missed
        return float(np.percentile(lat, 99, method="higher")) if lat else float("inf")

    def ok(self) -> dict[str, bool]:
        d = min((s["delivered"] for s in self.shards.values()), default=0.0)
        load = max((s["load_max"] for s in self.shards.values()), default=float("inf"))
        offered = self.skipped == 0 and self.late_p99_s < 1.0 / self.cfg.hz
        return {"delivered": d >= GOAL_DELIVERED, "load": load < GOAL_LOAD,
                "latency": self.p99() < GOAL_LATENCY_S and self.breaches > 0,
                "offered": offered}  # fmt: skip


def _wait(cond: Any, timeout_s: float, what: str) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        value = cond()
        if value:
            return value
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.1)


def _delivered(doc: dict[str, Any]) -> int:
    return int(doc.get("states_received", 0)) + int(doc.get("states_downsampled", 0))


def _breach_plan(cfg: Config, regions: dict[str, tuple[str, ...]]) -> list[dict[str, Any]]:
    """A breach every ``breach_every_s`` once the fleet has joined (``ramp_s``) and settled
    (``settle_s``), in each region in turn, each in another of its links (the middle of the
    link's list first)."""
    plan, names = [], list(regions)
    t, k = cfg.ramp_s + cfg.settle_s, 0
    while t < cfg.seconds - 3.0:
        reg = names[k % len(names)]
        links = regions[reg]
        lid = links[(len(links) // 2 + 7 * (k // len(names))) % len(links)]
        plan.append({"k": k, "dt": t, "link": lid, "region": reg})
        t += cfg.breach_every_s
        k += 1
    return plan


def run_once(cfg: Config, log: Any = print) -> Result:
    with tempfile.TemporaryDirectory(prefix="city-") as tmp:
        where = cfg.keep or Path(tmp)
        where.mkdir(parents=True, exist_ok=True)
        return _run_in(cfg, where, log)


def _run_in(cfg: Config, where: Path, log: Any) -> Result:
    net_file, network = write_network(*cfg.grid, where)
    pubs: list[Child] = []
    extra = ("--no-legacy-states", "--monitor-rate-hz", f"{cfg.hz:g}", *cfg.shard_args)
    with deployment(network_file=net_file, network=network, where=where, shard_extra=extra,
                    admitted=cfg.admitted) as regions:  # fmt: skip
        shards = {r.name: shard_of(network, r.links, r.name) for r in regions}
        tiles = {n: sorted([list(t) for t in s.tiles]) for n, s in shards.items()}
        plan = _breach_plan(cfg, {r.name: r.links for r in regions})
        with Observer(regions[0].endpoint, network.name) as watch:
            t0 = time.monotonic()

            def up() -> bool:
                for r in regions:
                    assert r.shard is not None
                    if r.shard.proc.poll() is not None:
                        raise RuntimeError(f"shard {r.name} exited ({r.shard.proc.returncode}) "
                                           f"at start: {r.shard.log_tail()}")  # fmt: skip
                return watch.shards_seen() >= set(shards)

            _wait(up, 240.0, "both shards' stats")
            log(f"  shards up in {time.monotonic() - t0:.1f} s; starting publishers")
            for k in range(cfg.publishers):
                spec = {
                    "endpoints": {r.name: r.endpoint for r in regions}, "net": network.name,
                    "grid": list(cfg.grid), "fleet": cfg.fleet, "hz": cfg.hz, "seed": cfg.seed,
                    "seconds": cfg.seconds, "regions": {r.name: list(r.links) for r in regions},
                    "index": k, "of": cfg.publishers, "shard_tiles": tiles,
                    "legacy": cfg.legacy, "breaches": plan[k :: cfg.publishers],
                    "ramp_s": cfg.ramp_s,
                }  # fmt: skip
                path = where / f"pub-{k}.json"
                path.write_text(json.dumps(spec))
                ch = spawn(f"pub-{k}", [sys.executable, FLEET_IO, str(path)],
                           log=where / f"pub-{k}.log", stdin=True)  # fmt: skip
                pubs.append(ch)
            try:
                return _measure(cfg, network, regions, pubs, watch, len(plan), log)
            finally:
                stop_all(pubs)


def _measure(
    cfg: Config, network: Any, regions: Any, pubs: list[Child], watch: Watch, n_breach: int,
    log: Any,
) -> Result:  # fmt: skip
    for p in pubs:
        p.wait_line(r"^ready$", 600.0)
    base = {r.name: _delivered(watch.last_stats(r.name) or {}) for r in regions}
    start = time.time() + 1.0
    for p in pubs:
        assert p.proc.stdin is not None
        p.proc.stdin.write(f"{start!r}\n")
        p.proc.stdin.flush()
    procs: dict[str, int] = {}
    for r in regions:
        procs[f"router {r.name}"] = r.router.pid
        procs[f"shard {r.name}"] = r.shard.pid
    for p in pubs:
        procs[p.name.replace("pub-", "publisher ")] = p.pid
    procs["observer"] = os.getpid()
    time.sleep(max(0.0, start - time.time()))
    c0 = {n: cpu_s(pid) for n, pid in procs.items()}
    m0 = machine_times()
    end = start + cfg.seconds
    time.sleep(max(0.0, end - time.time()))
    c1 = {n: cpu_s(pid) for n, pid in procs.items()}
    m1 = machine_times()
    loadavg = os.getloadavg()
    window = time.time() - start
    for r in regions:
        assert r.shard is not None
        if r.shard.proc.poll() is not None:
            tail = r.shard.log_tail()
            raise RuntimeError(f"shard {r.name} exited ({r.shard.proc.returncode}) during the "
                               f"run: {tail}")  # fmt: skip
    outs = []
    for p in pubs:
        p.proc.wait(timeout=120.0)
        line = next((ln for ln in reversed(p.out) if ln.startswith("{")), None)
        if line is None:
            raise RuntimeError(f"{p.name} printed no result (see its log)")
        outs.append(json.loads(line))
        if cfg.keep is not None:
            (cfg.keep / f"{p.name}.result.json").write_text(line)
    unsettled = [r.name for r in regions if not _settled(watch, r.name, end)]
    if unsettled:  # the shards take in what is still queued
        log(f"  note: shard(s) {', '.join(unsettled)} still taking states in 30 s after the end")
    if cfg.keep is not None:
        with (cfg.keep / "stats.jsonl").open("w") as f:
            f.writelines(json.dumps(d) + "\n" for _, d in list(watch.stats))
    res = Result(cfg, len(network.links), sum(o["sent"] for o in outs), window)
    for r in regions:
        docs = watch.stats_of(r.name)
        last = docs[-1]
        expected = sum(o["expected"].get(r.name, 0) for o in outs)
        foreign = sum(n for o in outs for reg, n in o["expected_from"][r.name].items()
                      if reg != r.name)  # fmt: skip
        got = _delivered(last) - base[r.name]
        judged = start + cfg.ramp_s + cfg.settle_s
        steady = [d["monitor_load"] for d in docs if judged <= d["t_unix_s"] <= end]
        first = [d["monitor_load"] for d in docs if start <= d["t_unix_s"] < judged]
        res.shards[r.name] = {
            "links": len(r.links), "expected": expected, "got": got,
            "foreign": foreign / expected if expected else 0.0,
            "delivered": got / expected if expected else 0.0,
            "ingested": int(last.get("states_received", 0)) - base[r.name],
            "load_max": max(steady, default=float("inf")),
            "load_p50": float(np.median(steady)) if steady else float("inf"),
            "load_first": max(first, default=float("nan")),
            "vehicles": max((int(d.get("vehicles", 0)) for d in docs), default=0),
            "tick_p50_ms": float(np.median([d["tick_s_p50"] for d in docs
                                            if judged <= d["t_unix_s"] <= end]
                                           or [float("nan")])) * 1e3,
        }  # fmt: skip
    sent_at = {str(b["k"]): b["t_sent"] for o in outs for b in o["breaches"]}
    first_alert: dict[str, float] = {}
    kinds: dict[str, int] = {}
    for at, kind, vehicle in list(watch.alerts):
        if start <= at <= end:  # (after the end every vehicle goes stale)
            kinds[kind] = kinds.get(kind, 0) + 1
        if kind == "separation" and vehicle.startswith("x") and vehicle[-1] in "ab":
            k = vehicle[1:-1]
            first_alert[k] = min(first_alert.get(k, at), at)
    res.breaches = len(sent_at)
    res.latencies_s = [first_alert[k] - t for k, t in sent_at.items() if k in first_alert]
    res.missed = res.breaches - len(res.latencies_s) + max(0, n_breach - res.breaches)
    res.alerts = kinds
    res.cpu = {n: (c1[n] - c0[n]) / window for n in procs}
    res.rates = {f"router {r.name}": sum(o["sent_by_region"][r.name] for o in outs) / window
                 for r in regions}  # fmt: skip
    res.rates |= {f"shard {r.name}": res.shards[r.name]["expected"] / window for r in regions}
    res.rates |= {n: res.sent / window for n in procs if n not in res.rates}
    res.sim_cpu = sum(o["sim_cpu_s"] for o in outs) / window
    res.late_max_s = max(o["late_s_max"] for o in outs)
    res.late_p99_s = max(o["late_s_p99"] for o in outs)
    res.skipped = sum(o["ticks_skipped"] for o in outs)
    res.machine_busy, res.steal = busy_share(m0, m1), steal_share(m0, m1)
    res.loadavg = loadavg
    return res


def _settled(watch: Watch, shard: str, end: float, timeout_s: float = 30.0) -> bool:
    """Wait until the shard's stats, stamped after ``end``, stop growing (False: they did not
    within ``timeout_s``; the figures are then those of its last stats)."""

    def stable() -> bool:
        docs = [d for d in watch.stats_of(shard) if d["t_unix_s"] > end + 1.0]
        return len(docs) >= 2 and _delivered(docs[-1]) == _delivered(docs[-2])

    try:
        _wait(stable, timeout_s, f"shard {shard}'s intake to settle")
    except RuntimeError:
        return False
    return True


# -- printing ---------------------------------------------------------------------------


def describe(res: Result) -> list[str]:
    cfg = res.cfg
    rate = res.sent / res.window_s
    lat = np.asarray(res.latencies_s) if res.latencies_s else np.asarray([np.nan])
    out = [
        f"grid {cfg.grid[0]}x{cfg.grid[1]} ({res.links} links), {cfg.fleet} vehicles at "
        f"{cfg.hz:g} Hz, {cfg.publishers} publisher process(es), legacy copy "
        f"{'on' if cfg.legacy else 'off'}, {res.window_s:.1f} s: {res.sent} states put "
        f"({rate:.0f}/s; scheduled {cfg.fleet * cfg.hz:.0f}/s; batches p99 "
        f"{res.late_p99_s * 1e3:.0f} ms, at most {res.late_max_s * 1e3:.0f} ms late; "
        f"{res.skipped} tick(s) skipped)",
        f"{'shard':>6} {'links':>5} {'expected':>9} {'delivered':>9} {'ratio':>8} "
        f"{'ingested':>8} {'load max':>8} {'p50':>5} {'first s':>7} {'tick p50 ms':>11} "
        f"{'in view':>7} {'other region':>12}",
    ]
    for name, s in res.shards.items():
        ingested = s["ingested"] / s["expected"] if s["expected"] else 0.0
        out.append(
            f"{name:>6} {s['links']:>5} {s['expected']:>9} {s['got']:>9} "
            f"{s['delivered']:>8.5f} {ingested:>8.4f} {s['load_max']:>7.2f}x "
            f"{s['load_p50']:>5.2f} {s['load_first']:>7.2f} {s['tick_p50_ms']:>11.1f} "
            f"{s['vehicles']:>7} {s['foreign']:>12.3f}"
        )
    out.append(
        "ratio: delivered / expected (goal >= 0.999); ingested: into the monitor after its "
        "--monitor-rate-hz gate; load: tick / period, max and p50 of the stats from "
        f"{cfg.ramp_s + cfg.settle_s:g} s on (goal < 1), 'first s': the max before; other "
        "region: the share of its expected states that came from vehicles in the other "
        "region (through the other router and the mesh)"
    )
    out.append(
        f"breaches: {res.breaches} injected, {len(res.latencies_s)} alerted, "
        f"{res.missed} missed; send-to-alert p50 {np.nanpercentile(lat, 50):.3f} s, "
        f"p99 {res.p99():.3f} s, max {np.nanmax(lat):.3f} s (goal p99 < {GOAL_LATENCY_S:g} s)"
    )
    kinds = ", ".join(f"{k} {v}" for k, v in sorted(res.alerts.items()))
    out.append(f"alerts during the window: {kinds or 'none'}")
    out.append("CPU over the window, cores; per 1 000 states/s it handles (a router: its "
               "region's puts; a shard: the states of its tiles; the others: all):")  # fmt: skip
    for n, c in res.cpu.items():
        r = res.rates.get(n, rate)
        out.append(f"  {n:<22} {c:6.3f}  {c * 1000.0 / max(r, 1e-9):.3f} at {r:.0f}/s")
    out.append(f"  publishers' simulation {res.sim_cpu:6.3f}  (inside the publishers' figures)")
    out.append(
        f"machine: busy {res.machine_busy:.2f} of 2 cores' time, steal {res.steal:.3f}, "
        f"load average {res.loadavg[0]:.2f} {res.loadavg[1]:.2f} {res.loadavg[2]:.2f}"
    )
    ok = res.ok()
    out.append("goals: " + ", ".join(f"{k} {'met' if v else 'MISSED'}" for k, v in ok.items()))
    return out


def sweep_table(rows: list[Result]) -> list[str]:
    """One line per run; CPU in cores (the shards' also per 1 000 states/s they took in, and
    that against the first run's: 1.00 = the cost per state did not grow with the fleet)."""
    out = [
        f"{'links':>5} {'vehicles':>8} {'Hz':>4} {'states/s':>8} {'delivered min':>13} "
        f"{'load max':>8} {'alert p99 s':>11} {'routers':>7} {'shards':>6} {'per 1k/s':>8} "
        f"{'vs first':>8} {'pubs':>5} {'busy':>5} {'steal':>5}  goals"
    ]
    first = None
    for r in rows:
        d = min(s["delivered"] for s in r.shards.values())
        load = max(s["load_max"] for s in r.shards.values())
        routers = sum(c for n, c in r.cpu.items() if n.startswith("router"))
        shards = sum(c for n, c in r.cpu.items() if n.startswith("shard"))
        taken = sum(v for n, v in r.rates.items() if n.startswith("shard"))
        per_k = shards * 1000.0 / max(taken, 1e-9)
        first = first or per_k
        pubs = sum(c for n, c in r.cpu.items() if n.startswith("publisher"))
        ok = all(r.ok().values())
        out.append(
            f"{r.links:>5} {r.cfg.fleet:>8} {r.cfg.hz:>4g} {r.sent / r.window_s:>8.0f} "
            f"{d:>13.5f} {load:>7.2f}x {r.p99():>11.3f} {routers:>7.2f} {shards:>6.2f} "
            f"{per_k:>8.3f} {per_k / first:>8.2f} {pubs:>5.2f} {r.machine_busy:>5.2f} "
            f"{r.steal:>5.3f}  "
            f"{'all met' if ok else 'missed ' + ','.join(k for k, v in r.ok().items() if not v)}"
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="\n".join(__doc__.splitlines()[2:]))  # fmt: skip
    ap.add_argument("--grid", default="4x10", help="ROWSxCOLS of gridnet (4x10: 64 links, "
                    "8x18: 256)")  # fmt: skip
    ap.add_argument("--fleet", type=int, default=10_000, help="vehicles in the network")
    ap.add_argument("--hz", type=float, default=1.0, help="states per vehicle per second")
    ap.add_argument("--seconds", type=float, default=60.0,
                    help="publication window, the ramp included")  # fmt: skip
    ap.add_argument("--ramp-s", type=float, default=20.0,
                    help="the fleet joins over this long (each vehicle's first state at its "
                    "turn)")  # fmt: skip
    ap.add_argument("--publishers", type=int, default=1,
                    help="publisher processes (each flies the whole fleet and puts its share, "
                    "vehicle id modulo this, each state through its region's router)")  # fmt: skip
    ap.add_argument("--legacy", action="store_true",
                    help="also put every state on the legacy vehicle/<v>/state key, as this "
                    "release's executors do (nobody subscribes it here; default: cell key "
                    "only)")  # fmt: skip
    ap.add_argument("--settle-s", type=float, default=5.0,
                    help="load and breaches are judged from this long after the ramp")  # fmt: skip
    ap.add_argument("--breach-every-s", type=float, default=1.0)
    ap.add_argument("--shard-arg", action="append", default=[],
                    help="extra argument of each `skylane ground` shard (repeatable), e.g. "
                    "--shard-arg=--monitor-rate-hz=2")  # fmt: skip
    ap.add_argument("--unadmitted", action="store_true",
                    help="plain `skylane ground` shards: the fleet never asked for admission, "
                    "every vehicle is a rogue alert (default: benchmarks/city_shard.py holds "
                    "the fleet as admitted, the steady state)")  # fmt: skip
    ap.add_argument("--keep", type=Path, help="keep the run's files (logs, specs) here")
    ap.add_argument("--sweep", action="store_true", help="find the largest fleet x Hz")
    ap.add_argument("--sweep-fleets", type=int, nargs="*",
                    default=[2500, 5000, 10000, 15000, 20000, 30000])  # fmt: skip
    ap.add_argument("--sweep-hz", type=float, nargs="*", default=[1.0])
    args = ap.parse_args()
    if args.fleet < 1 or args.hz <= 0 or args.publishers < 1:
        ap.error("need --fleet >= 1, --hz > 0 and --publishers >= 1")
    judged = args.ramp_s + args.settle_s
    if args.ramp_s < 0 or args.settle_s < 0 or args.seconds < judged + 10.0:
        ap.error(f"--seconds must be at least --ramp-s + --settle-s + 10 ({judged + 10.0:g}): "
                 "load and breaches are judged after the ramp and the settling time")  # fmt: skip
    try:
        grid = parse_grid(args.grid)
    except ValueError as exc:
        ap.error(str(exc))
    base = Config(grid=grid, fleet=args.fleet, hz=args.hz,
                  seconds=args.seconds, publishers=args.publishers, legacy=args.legacy,
                  ramp_s=args.ramp_s, settle_s=args.settle_s, breach_every_s=args.breach_every_s,
                  shard_args=tuple(args.shard_arg), admitted=not args.unadmitted,
                  keep=args.keep)  # fmt: skip
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}, "
          f"{os.cpu_count()} cores", flush=True)  # fmt: skip
    if not args.sweep:
        res = run_once(base)
        print("\n".join(describe(res)), flush=True)
        return
    rows: list[Result] = []
    best: Result | None = None
    for hz in args.sweep_hz:
        for fleet in sorted(args.sweep_fleets):
            cfg = Config(**{**base.__dict__, "fleet": fleet, "hz": hz})
            print(f"run: {fleet} vehicles at {hz:g} Hz", flush=True)
            res = run_once(cfg)
            rows.append(res)
            print("\n".join("  " + ln for ln in describe(res)), flush=True)
            if not all(res.ok().values()):
                break
            if best is None or fleet * hz > best.cfg.fleet * best.cfg.hz:
                best = res
    print("\n".join(sweep_table(rows)))
    if best is None:
        print("no run met the three goals with its fleet fully offered")
    else:
        print(f"largest that met the three goals, fully offered: {best.cfg.fleet} vehicles x "
              f"{best.cfg.hz:g} Hz = {best.cfg.fleet * best.cfg.hz:.0f} states/s to the ground "
              f"on {best.links} links (goal 10 000 x 1 Hz)")  # fmt: skip


if __name__ == "__main__":
    try:
        main()
    except RuntimeError as exc:  # a process of the deployment failed: say which, in one line
        sys.exit(f"city.py: {exc}")
