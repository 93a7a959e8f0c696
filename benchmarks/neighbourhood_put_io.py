"""Does the legacy-key put cost a publisher anything when no one subscribes it? (Zenoh, loopback)

For one release every publisher puts each state twice: on its cell key and on the legacy
``vehicle/<id>/state`` key (docs/wire.md). Zenoh routes a put only to sessions with a
matching subscription; whether the publisher's side still pays for the second put is what
this measures. A router (skylane.router_io.Router, tcp/127.0.0.1:0), a publisher client and
a subscriber client that subscribes the cell key only; per round, in interleaved order, the
publisher's wall time per state for:

- ``cell``: the cell put alone (what a publisher does after the legacy key is gone);
- ``cell + legacy``: the cell put and the legacy put, nobody subscribing the legacy key;
- ``cell + subscribed``: the cell put and a second put that has a subscriber (a put that is
  really sent, for comparison).

Also timed: declaring and undeclaring one cell subscriber (what an executor does as it moves),
with a plain Python callable (zenoh-python gives each its own thread) and as
onboard.zenoh_io declares them (``zenoh.handlers.Callback(..., indirect=False)``: the
callback runs on Zenoh's receiving thread, no thread per subscriber).

Printed: the median over rounds of each, the ratios to ``cell``, the subscriber's received
counts (no legacy put arrives anywhere) and the legacy publisher's matching status. Run
from benchmarks/neighbourhood.py, or alone:
``.venv/bin/python benchmarks/neighbourhood_put_io.py --puts 20000``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from protocols.wire import cells, topics  # noqa: E402
from protocols.wire.cells import state_key_at  # noqa: E402
from protocols.wire.state import VehicleState  # noqa: E402
from protocols.wire.zenoh_config import ZenohSettings, build_config  # noqa: E402
from skylane.router_io import Router  # noqa: E402

NET = "bench"


def _client(endpoint: str) -> Any:
    return zenoh.open(
        build_config(ZenohSettings(connect=(endpoint,)), zenoh, default_mode="client")
    )


def _wait(cond: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise SystemExit(f"timed out waiting for {what}")
        time.sleep(0.01)


def measure(puts: int, rounds: int = 5) -> None:
    """Print the publisher's cost per state of the three cases (see the module docstring)."""
    state = VehicleState(vehicle="uav1", network=NET, link="", state="FOLLOWING",
                         mode="GUIDED", t_unix_s=1.0, lat_deg=40.4237, lon_deg=-86.9, alt_m=200.0,
                         vel_ned_mps=(0.0, 10.0, 0.0), seq=1)  # fmt: skip
    payload = state.encode()
    cell_key = state_key_at(NET, "uav1", state.lat_deg, state.lon_deg)
    other_key = state_key_at(NET, "uav2", state.lat_deg, state.lon_deg)
    received = {"cell": 0, "other": 0, "legacy": 0}
    lock = threading.Lock()

    def count(what: str) -> Any:
        def on(_sample: Any) -> None:
            with lock:
                received[what] += 1

        return on

    with Router(ZenohSettings(listen=("tcp/127.0.0.1:0",))) as router:
        endpoint = router.info().listen[0]
        pub_s, sub_s = _client(endpoint), _client(endpoint)
        subs = [sub_s.declare_subscriber(cell_key, count("cell")),
                sub_s.declare_subscriber(other_key, count("other"))]  # fmt: skip
        legacy_watch = router.session.declare_subscriber(
            topics.state_key(NET, "uav9"), count("legacy")
        )  # a subscriber of ANOTHER legacy key at the router: the legacy key has none
        cell = pub_s.declare_publisher(cell_key)
        legacy = pub_s.declare_publisher(topics.state_key(NET, "uav1"))
        other = pub_s.declare_publisher(other_key)
        _wait(lambda: cell.matching_status.matching and other.matching_status.matching, 10.0,
              "the subscribers to reach the publisher")  # fmt: skip
        legacy_matching = legacy.matching_status.matching

        def run(case: str) -> float:
            t0 = time.perf_counter()
            for _ in range(puts):
                cell.put(payload)
                if case == "cell + legacy":
                    legacy.put(payload)
                elif case == "cell + subscribed":
                    other.put(payload)
            return (time.perf_counter() - t0) / puts

        cases = ("cell", "cell + legacy", "cell + subscribed")
        times: dict[str, list[float]] = {c: [] for c in cases}
        run("cell")  # warm-up
        for r in range(rounds):
            for case in cases[r % 3 :] + cases[: r % 3]:  # rotate the order every round
                times[case].append(run(case))
        sent_cell = puts * (1 + 3 * rounds)
        settled = [-1]

        def quiet() -> bool:  # no more arrivals in the last 0.5 s (puts may be dropped under
            # Zenoh's default congestion control, DROP, at these rates: counted, not awaited)
            now = received["cell"]
            done = now == settled[0]
            settled[0] = now
            time.sleep(0.5)
            return done or now >= sent_cell

        _wait(quiet, 60.0, "the cell puts to stop arriving")
        # what one declaration and undeclaration of a cell subscriber costs the executor
        # (onboard.zenoh_io.ZenohIO.follow declares ~0.6 a second at 10 m/s): as it declares
        # them, the callback run on Zenoh's thread, then with a plain Python callable
        stamps = [time.perf_counter()]
        for k, handler in enumerate((zenoh.handlers.Callback(count("other"), indirect=False),
                                     count("other"))):  # fmt: skip
            declared = [
                sub_s.declare_subscriber(
                    cells.cell_selector(NET, cells.Cell(82000 + k, j)), handler
                )
                for j in range(200)
            ]
            stamps.append(time.perf_counter())
            for d in declared:
                d.undeclare()
            stamps.append(time.perf_counter())
        t0, t1, t2, t3, t4 = stamps
        for s in [*subs, legacy_watch, cell, legacy, other]:
            s.undeclare()
        pub_s.close()
        sub_s.close()
    base = statistics.median(times["cell"])
    print(f"\nZenoh (router + 2 clients on 127.0.0.1), {puts} puts x {rounds} rounds per case;"
          " publisher's wall time per state (median of rounds):")  # fmt: skip
    for case in cases:
        med = statistics.median(times[case])
        print(f"  {case:<18} {1e6 * med:7.2f} us   ratio to cell {med / base:.3f}")
    print(
        f"  legacy publisher matching a subscriber: {legacy_matching}; received: cell "
        f"{received['cell']} of {sent_cell}, subscribed second key {received['other']}, "
        f"legacy {received['legacy']} (a different legacy key's subscriber at the router)"
    )
    print("  one cell subscriber, declare / undeclare (mean of 200, on the executor's thread):")
    print(f"    Callback(indirect=False) (onboard.zenoh_io): {1e6 * (t1 - t0) / 200:7.0f} us / "
          f"{1e6 * (t2 - t1) / 200:5.0f} us")  # fmt: skip
    print(f"    a Python callable (a thread each): {1e6 * (t3 - t2) / 200:7.0f} us / "
          f"{1e6 * (t4 - t3) / 200:5.0f} us")  # fmt: skip


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--puts", type=int, default=20_000)
    ap.add_argument("--rounds", type=int, default=5)
    a = ap.parse_args()
    measure(a.puts, a.rounds)
