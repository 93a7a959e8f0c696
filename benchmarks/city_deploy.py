"""The city run's deployment on one machine: two regions, each a ``skylane router`` and a ground
shard, and what each process costs (benchmarks/city.py drives it).

* The network (a ``skylane.capacity.gridnet`` grid) is written to a file and cut in two halves
  by longitude (:func:`halves`: "west" and "east", each a region).
* Region A's router listens on a free port; region B's listens on another and ``--connect``s
  to A's (the mesh of docs/scaling.md section 2). Each prints ``listening on ENDPOINT``.
* Each region's ground shard is ``skylane ground --links <its half> --name <region>``, a Zenoh
  client of its region's router (``mode: "client"`` in a ``--zenoh-config`` file), no view,
  no journal, ``--lambda-trials 1`` (admission is not exercised here; lambda only sets its
  period); by default run through benchmarks/city_shard.py, which holds the fleet's vehicles
  as admitted. Its log goes to a file in the run's directory.
* Every process is a session of its own (its own scheduler autogroup), as separate
  services are.
* CPU per process from ``/proc/<pid>/stat`` (utime + stime, every thread: Zenoh's included);
  the machine's load average and CPU steal from ``os.getloadavg`` and ``/proc/stat``.

No Zenoh here (the sessions are in benchmarks/city_watch_io.py and city_fleet_io.py).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from protocols.document.link import Network  # noqa: E402
from skylane.capacity.gridnet import grid_document, grid_network  # noqa: E402

SKYLANE = (sys.executable, "-m", "skylane")
CITY_SHARD = ROOT / "benchmarks" / "city_shard.py"
CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
REGIONS = ("west", "east")


def parse_grid(spec: str) -> tuple[int, int]:
    """``"4x10"`` -> (4, 10): rows x cols of skylane.capacity.gridnet (4 x 10: 64 links)."""
    m = re.fullmatch(r"(\d+)x(\d+)", spec.strip())
    if not m:
        raise ValueError(f"--grid {spec!r}: expected ROWSxCOLS, e.g. 4x10")
    rows, cols = int(m.group(1)), int(m.group(2))
    if rows < 2 or cols < 3:
        raise ValueError(f"--grid {spec!r}: a grid needs at least 2 rows and 3 columns")
    return rows, cols


def write_network(rows: int, cols: int, where: Path) -> tuple[Path, Network]:
    """The grid's network document in ``where``, and the parsed network."""
    path = where / f"grid-{rows}x{cols}.json"
    path.write_text(json.dumps(grid_document(rows, cols)))
    return path, grid_network(rows, cols)


def halves(network: Network) -> dict[str, tuple[str, ...]]:
    """The links of each region: west are those whose origin is west of the middle of the
    origins' longitudes, east the others (on a grid: whole columns of segments and switches)."""
    lons = {lid: lk.origin.lon_deg for lid, lk in network.links.items()}
    mid = (min(lons.values()) + max(lons.values())) / 2.0
    west = tuple(lid for lid in network.links if lons[lid] < mid)
    east = tuple(lid for lid in network.links if lons[lid] >= mid)
    return {"west": west, "east": east}


# -- CPU, load, steal --------------------------------------------------------------------


def cpu_s(pid: int) -> float:
    """CPU seconds (user + system, all threads) of a running process; nan once gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime, stime (fields 14, 15)


def machine_times() -> list[int]:
    """The aggregate ``cpu`` line of /proc/stat (jiffies: user nice system idle iowait irq
    softirq steal ...)."""
    try:
        first = Path("/proc/stat").read_text().splitlines()[0].split()
    except OSError:
        return []
    return [int(x) for x in first[1:]]


def steal_share(before: Sequence[int], after: Sequence[int]) -> float:
    """The share of the machine's CPU time that was stolen (by the hypervisor) in between."""
    if len(before) < 8 or len(after) < 8:
        return float("nan")
    delta = [b - a for a, b in zip(before, after, strict=False)]
    total = sum(delta[:8])
    return delta[7] / total if total > 0 else float("nan")


def busy_share(before: Sequence[int], after: Sequence[int]) -> float:
    """The share of the machine's CPU time that was busy (not idle or iowait) in between."""
    if len(before) < 8 or len(after) < 8:
        return float("nan")
    delta = [b - a for a, b in zip(before, after, strict=False)]
    total = sum(delta[:8])
    return (total - delta[3] - delta[4]) / total if total > 0 else float("nan")


# -- child processes ---------------------------------------------------------------------


@dataclass
class Child:
    """A child process whose stdout (and stderr, unless sent to a file) is read on threads."""

    name: str
    proc: subprocess.Popen[str]
    out: list[str] = field(default_factory=list)
    err: list[str] = field(default_factory=list)
    log: Path | None = None  # where its stderr goes, if not read

    def log_tail(self, lines: int = 5) -> str:
        """The last lines of its stderr (its log file, or what was read)."""
        if self.log is not None:
            try:
                return " | ".join(self.log.read_text().splitlines()[-lines:])
            except OSError:
                return ""
        return " | ".join(self.err[-lines:])

    def start_readers(self) -> None:
        for stream, into in ((self.proc.stdout, self.out), (self.proc.stderr, self.err)):
            if stream is not None:
                threading.Thread(target=_read, args=(stream, into), daemon=True).start()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def wait_line(self, pattern: str, timeout_s: float, where: str = "out") -> re.Match[str]:
        """The first line of stdout (or stderr) matching ``pattern``, waiting for it."""
        lines = self.out if where == "out" else self.err
        deadline = time.monotonic() + timeout_s
        while True:
            for ln in list(lines):
                if m := re.search(pattern, ln):
                    return m
            if self.proc.poll() is not None:
                raise RuntimeError(f"{self.name} exited ({self.proc.returncode}): "
                                   f"{self.log_tail()}")  # fmt: skip
            if time.monotonic() > deadline:
                raise RuntimeError(f"{self.name}: no line {pattern!r} in {timeout_s:g} s")
            time.sleep(0.05)


def _read(stream: Any, into: list[str]) -> None:
    for line in stream:
        into.append(line.rstrip("\n"))


ONE_THREAD = {v: "1" for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                                "NUMBA_NUM_THREADS")}  # fmt: skip


def spawn(name: str, argv: Sequence[str], log: Path | None = None, stdin: bool = False) -> Child:
    """Start ``argv`` (numpy and numba on one thread) in a session of its own, so that the
    scheduler's autogroups treat it as the separate service it is (one group for the whole
    deployment would share one group's CPU against every other session on the machine);
    stdout read on a thread; stderr to ``log`` if given, else read; ``stdin``: a pipe to
    write to (``child.proc.stdin``). :func:`stop_all` stops it."""
    err: Any = subprocess.PIPE if log is None else log.open("w")
    proc = subprocess.Popen(list(argv), stdout=subprocess.PIPE, stderr=err, text=True,
                            stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
                            env={**os.environ, **ONE_THREAD},
                            start_new_session=True)  # fmt: skip
    child = Child(name, proc, log=log)
    child.start_readers()
    return child


def stop_all(children: Sequence[Child], timeout_s: float = 20.0) -> dict[str, int | None]:
    """SIGTERM to each child still running, then wait (SIGKILL after ``timeout_s``); the
    exit status of each."""
    for ch in children:
        if ch.proc.poll() is None:
            ch.proc.send_signal(signal.SIGTERM)
    status: dict[str, int | None] = {}
    for ch in children:
        try:
            status[ch.name] = ch.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            ch.proc.kill()
            ch.proc.wait()
            status[ch.name] = None
    return status


@dataclass
class Region:
    """One region: its router, its ground shard and the links the shard serves."""

    name: str
    links: tuple[str, ...]
    router: Child
    endpoint: str
    shard: Child | None = None


def client_config(where: Path) -> Path:
    """A Zenoh config file that makes ``skylane ground`` a client (docs/scaling.md)."""
    path = where / "client.json5"
    path.write_text('{mode: "client"}\n')
    return path


def start_routers(regions: Sequence[str]) -> list[Child]:
    """One ``skylane router`` per region; each after the first connects to the first."""
    routers: list[Child] = []
    first = ""
    for name in regions:
        argv = [*SKYLANE, "router", "--listen", "tcp/127.0.0.1:0"]
        if first:
            argv += ["--connect", first]
        ch = spawn(f"router-{name}", argv)
        routers.append(ch)
        ep = ch.wait_line(r"listening on (\S+)", 60.0).group(1)
        first = first or ep
    return routers


def shard_argv(
    network_file: Path, links: Sequence[str], name: str, endpoint: str, config: Path,
    extra: Sequence[str] = (), admitted: bool = True,
) -> list[str]:  # fmt: skip
    """``skylane ground`` serving ``links`` as shard ``name``, a client of ``endpoint``;
    ``admitted``: through benchmarks/city_shard.py (the fleet's vehicles admitted)."""
    command = [sys.executable, str(CITY_SHARD)] if admitted else [*SKYLANE, "ground"]
    return [
        *command, "--network", str(network_file), "--links", ",".join(links),
        "--name", name, "--zenoh-config", str(config), "--zenoh-connect", endpoint,
        "--no-view", "--no-journal", "--lambda-trials", "1", *extra,
    ]  # fmt: skip


@contextlib.contextmanager
def deployment(
    network_file: Path,
    network: Network,
    where: Path,
    *,
    shard_extra: Sequence[str] = (),
    admitted: bool = True,
    on_started: Callable[[str], None] | None = None,
) -> Iterator[list[Region]]:
    """Two meshed routers and a ground shard on each (see the module docstring); stopped
    (SIGTERM, then SIGKILL) on the way out."""
    parts = halves(network)
    children: list[Child] = []
    try:
        routers = start_routers(REGIONS)
        children += routers
        regions = [
            Region(name, parts[name], r, r.wait_line(r"listening on (\S+)", 5.0).group(1))
            for name, r in zip(REGIONS, routers, strict=True)
        ]
        config = client_config(where)
        for reg in regions:
            argv = shard_argv(network_file, reg.links, reg.name, reg.endpoint, config,
                              shard_extra, admitted)  # fmt: skip
            reg.shard = spawn(f"shard-{reg.name}", argv, log=where / f"shard-{reg.name}.log")
            children.append(reg.shard)
            if on_started is not None:
                on_started(reg.name)
        yield regions
    finally:
        stop_all(children[::-1])
