"""``skylane ground --links``: a ground shard at the command line (issue 16 item 3).

Bad links and a link another shard serves exit 2 with one line naming them; the real process
serves its links only, says which links no shard serves yet, keeps a journal of its own
name and puts its stats on ground/stats/<name>. Everything on 127.0.0.1.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from ground.network import load_network_file
from ground.shard import shard_of
from ground.station import GroundStation
from ground.zenoh_io import GroundNode, open_session, query_json
from protocols.wire import topics
from protocols.wire.zenoh_config import ZenohSettings, build_config
from skylane.cli import main
from tests.kit.processes import skylane_process, stop
from tests.kit.waiting import wait_for

pytestmark = pytest.mark.timeout(90)

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "examples" / "network-demo.json"


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def _router_with_shard(links: tuple[str, ...]) -> Iterator[tuple[str, Any]]:
    """A router on loopback (port retried) and an in-process shard of ``links`` on it."""
    for _ in range(5):
        ep = f"tcp/127.0.0.1:{_free_port()}"
        try:
            router = zenoh.open(
                build_config(ZenohSettings(listen=(ep,)), zenoh, default_mode="router")
            )
            break
        except zenoh.ZError:
            continue
    else:
        raise RuntimeError("no loopback port for the router")
    network = load_network_file(DEMO)
    station = GroundStation(network, clock=time.time, lambda_for=lambda lk: 2.0,
                            c_star_for=lambda lk: 8.0, shard=shard_of(network, links))  # fmt: skip
    with (
        router,
        open_session(ZenohSettings(connect=(ep,))) as session,
        GroundNode(station, session, claim_window_s=0.2) as node,
    ):
        stop_ = threading.Event()
        thread = threading.Thread(target=node.run, args=(stop_, 0.1), daemon=True)
        thread.start()
        try:
            yield ep, node
        finally:
            stop_.set()
            thread.join(5.0)


def test_an_unknown_link_exits_2_naming_it(capsys) -> None:
    rc = main(["ground", "--network", str(DEMO), "--links", "T1,X9", "--no-view", "--no-journal"])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "'X9' not in network 'purdue-demo'" in err and "T1, T2" in err


def test_a_shard_for_a_served_link_exits_2_naming_it(capsys) -> None:
    with _router_with_shard(("F1", "F2", "T1")) as (ep, _node):
        args = ["ground", "--network", str(DEMO), "--links", "T2", "--links", "T1,F2"]
        rc = main([*args, "--zenoh-connect", ep, "--no-view", "--no-journal"])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "F2, T1" in err and "already served" in err, err


def test_the_real_shard_serves_its_links_logs_the_unserved_and_puts_stats(tmp_path: Path) -> None:
    with _router_with_shard(("F1", "F2")) as (ep, _node):
        args = ["ground", "--network", str(DEMO), "--links", "T2,B1", "--name", "east"]
        args += ["--zenoh-connect", ep, "--no-view", "--lambda-trials", "1"]
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "SKYLANE_STATE_DIR": str(tmp_path)}
        pipes = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE, "text": True}
        stats: list[dict[str, Any]] = []
        with (
            skylane_process(*args, env=env, **pipes) as proc,
            open_session(ZenohSettings(connect=(ep,))) as client,
            client.declare_subscriber(
                topics.ground_stats_key("purdue-demo", "east"),
                lambda s: stats.append(json.loads(s.payload.to_bytes())),
            ),
        ):

            def started() -> bool:
                if proc.poll() is not None:
                    raise AssertionError(f"the shard exited with {proc.returncode}")
                return len(stats) >= 2

            wait_for(started, 60.0, "two stats objects of shard east")
            replies = query_json(client, topics.protocols_selector("purdue-demo"), timeout_s=1.0)
            links = sorted(d["link"] for _, d in replies)
            assert links == ["B1", "F1", "F2", "T2"]  # the in-process shard's and east's
            assert stop(proc, timeout_s=10) == 0
            err = proc.stderr.read()  # type: ignore[union-attr]
    assert stats[-1]["shard"] == "east" and stats[-1]["links"] == ["T2", "B1"]
    assert stats[-1]["t_unix_s"] > stats[0]["t_unix_s"]
    assert "not yet served by any shard: T1, R1, S1, S2" in err, err
    journals = sorted(p.name for p in tmp_path.glob("*.journal"))
    assert len(journals) == 1 and journals[0].startswith("purdue-demo-east-"), journals


@pytest.mark.parametrize(("rate_hz", "stale_s"), [(0.0, 0.5), (10.0, 0.5), (5.0, 0.5), (2.0, 1.25)])
def test_below_5_hz_a_vehicle_is_stale_after_two_and_a_half_state_periods(
    rate_hz: float, stale_s: float
) -> None:
    from skylane.commands.ground import monitor_config_for

    assert monitor_config_for(rate_hz).stale_after_s == pytest.approx(stale_s)
