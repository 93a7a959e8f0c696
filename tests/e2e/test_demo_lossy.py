"""End to end under a bad link (issue 6 item 4): the demo's transports with 20% loss, 50 ms of
jitter, duplicates and reordering on the MAVLink path and the Zenoh state path. Short (1.5
simulated minutes); `skylane demo --loss 0.2 --jitter-ms 50` runs the full 10 minutes."""

from __future__ import annotations

import math
from typing import Any

import pytest

from protocols.wire.faults import FaultConfig
from skylane.demo.orchestrator import run
from skylane.demo.types import DemoOptions

LOSS = 0.2


@pytest.fixture(scope="module")
def lossy_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("demo-lossy")
    faults = FaultConfig(loss=LOSS, jitter_ms=50.0, duplicate=0.05, reorder=0.05, seed=3)
    opts = DemoOptions(minutes=1.5, speedup=4.0, out=out, plots=False, seed=3, faults=faults)
    return run(opts)


@pytest.mark.timeout(300)
def test_lossy_links_keep_the_bounds_without_failsafes(lossy_run: dict[str, Any]) -> None:
    r = lossy_run
    assert r["entered"] >= 4, r["entered"]
    assert r["violations"] == []
    # no failsafe of the executor's own (stale telemetry, HEARTBEAT, protocol, boundary):
    # the link's faults are absorbed. (The runner's wall-clock watchdog may still hand back
    # when the host process is starved of CPU, as in the fault-free demo on a loaded machine.)
    own = {v: why for v, why in r["failsafes"].items() if not why.startswith("runner:")}
    assert own == {}
    assert r["min_separation_m"] >= r["d_min_m"]
    assert r["min_wall_distance_m"] >= r["d_b_min_m"]
    assert r["v_min_mps"] <= r["min_speed_mps"] <= r["max_speed_mps"] <= r["v_max_mps"]


@pytest.mark.timeout(300)
def test_the_faults_happened_at_their_rates(lossy_run: dict[str, Any]) -> None:
    f = lossy_run["faults"]
    for key in ("mavlink_from_vehicles", "mavlink_to_vehicles", "zenoh_states"):
        c = f[key]
        n = c["admitted"]
        assert n > 500, key
        assert abs(c["dropped"] - LOSS * n) <= 5 * math.sqrt(n * LOSS * (1 - LOSS)), key
        assert c["duplicated"] > 0 and c["reordered"] > 0, key
        assert c["delay_max_ms"] >= 40.0, key
    assert f["stale_states"] > 0  # duplicates and overtaken states dropped by the executors
