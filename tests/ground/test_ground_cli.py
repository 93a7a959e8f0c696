"""`skylane ground` at the command line: bad inputs exit 2 with one line each; swap and
route reach a running ground; the real process serves late joiners and stops on SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import subprocess
from pathlib import Path

import pytest
from ground_testkit import EXAMPLES, free_port, paper_doc

from skylane.cli import main
from tests.kit.processes import skylane_process, stop
from tests.kit.waiting import wait_for

pytestmark = pytest.mark.timeout(60)


def test_bad_network_file_prints_field_reasons_and_exits_2(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.json"
    doc = paper_doc()
    doc["walls"]["b_m"] = [40, -40, 40, -40]  # the paper's printed, empty tube
    del doc["K_per_s"]
    bad.write_text(json.dumps(doc))
    assert main(["ground", "--network", str(bad), "--no-view"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines and all(line.startswith(f"{bad}: ") for line in lines)
    assert any("K_per_s" in line for line in lines)
    assert "Traceback" not in "\n".join(lines)


def test_missing_network_file_exits_2(tmp_path: Path, capsys) -> None:
    assert main(["ground", "--network", str(tmp_path / "nope.json"), "--no-view"]) == 2
    assert capsys.readouterr().err.strip() == f"{tmp_path / 'nope.json'}: no such file"


@pytest.mark.parametrize("endpoint", ["nonsense", "tcp/999.1.1.1:5"])
def test_bad_endpoint_is_one_line_and_exit_2(endpoint: str, capsys) -> None:
    rc = main(
        [
            "ground",
            "--network",
            str(EXAMPLES / "paper-link.json"),
            "--no-view",
            "--zenoh-listen",
            endpoint,
        ]
    )
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and endpoint in err[0]


def test_swap_of_an_invalid_file_exits_2_with_reasons(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "swap.json"
    doc = paper_doc()
    doc["v_min_mps"] = 30
    bad.write_text(json.dumps(doc))
    assert main(["ground", "swap", "L1", str(bad)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines and all(line.startswith(f"{bad}: ") for line in lines)


def test_swap_and_route_commands_reach_a_running_ground(
    running_ground, tmp_path: Path, capsys
) -> None:
    doc = dict(running_ground.station.broadcaster.links["T2"].document)
    doc["v_hat_mps"] = [15, 0, 0]
    path = tmp_path / "t2.json"
    path.write_text(json.dumps(doc))
    ep = running_ground.endpoint
    assert main(["ground", "swap", "T2", str(path), "--zenoh-connect", ep]) == 0
    assert "version 2" in capsys.readouterr().out
    assert running_ground.station.broadcaster.links["T2"].version == 2
    net = running_ground.station.name
    assert main(["ground", "route", "u1", "F1,T1", "--net", net, "--zenoh-connect", ep]) == 0
    assert running_ground.station.broadcaster.routes["u1"] == ("F1", "T1")
    assert main(["ground", "route", "u1", "F1,F2", "--net", net, "--zenoh-connect", ep]) == 2


def test_swap_without_a_ground_exits_2(capsys) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    rc = main(
        [
            "ground",
            "swap",
            "L1",
            str(EXAMPLES / "paper-link.json"),
            "--zenoh-connect",
            ep,
            "--timeout-s",
            "0.5",
        ]
    )
    assert rc == 2
    assert "no ground station" in capsys.readouterr().err


def test_help_explains_every_option() -> None:
    from click.testing import CliRunner

    from skylane.cli import cli

    out = CliRunner().invoke(cli, ["ground", "--help"]).output
    for option in ("--network", "--zenoh-listen", "--zenoh-connect", "--routes", "--no-view"):
        assert option in out


def test_the_real_process_serves_reloads_and_stops_on_sigterm(tmp_path: Path) -> None:
    from ground.zenoh_io import open_session, query_json
    from protocols.wire import topics
    from protocols.wire.zenoh_config import ZenohSettings

    network = tmp_path / "link.json"
    doc = paper_doc()
    network.write_text(json.dumps(doc))
    routes = tmp_path / "routes.json"
    routes.write_text(json.dumps({"uav1": ["L1"]}))
    ep = f"tcp/127.0.0.1:{free_port()}"
    args = ["ground", "--network", str(network), "--zenoh-listen", ep, "--no-view"]
    args += ["--routes", str(routes), "--lambda-trials", "1", "--admission", "adaptive"]
    selector = topics.protocols_selector(doc["network"])
    pipes = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE}
    with (
        skylane_process(*args, env={**os.environ, "PYTHONUNBUFFERED": "1"}, **pipes) as proc,
        open_session(ZenohSettings(connect=[ep])) as session,
    ):

        def versions() -> list[tuple[str, int]]:
            if proc.poll() is not None:
                raise AssertionError(f"skylane ground exited with {proc.returncode}")
            replies = query_json(session, selector, timeout_s=0.5)
            return [(d["link"], d["version"]) for _, d in replies]

        got = wait_for(versions, 40.0, "the ground's protocols from a late joiner's get")
        assert got == [("L1", 1)]
        ((_, route),) = query_json(session, topics.route_key(doc["network"], "uav1"), timeout_s=1.0)
        assert route["links"] == ["L1"]
        # the operator edits the file: a new version goes out (mtime poll, or SIGHUP)
        doc["v_hat_mps"] = [15, 0, 0]
        network.write_text(json.dumps(doc))
        proc.send_signal(signal.SIGHUP)
        wait_for(lambda: versions() == [("L1", 2)], 10.0, "version 2 of L1 after SIGHUP")
        ((_, latest),) = query_json(session, selector, timeout_s=1.0)
        assert latest["version"] == 2 and latest["v_hat_mps"] == [15, 0, 0]
        assert stop(proc, timeout_s=10) == 0
        assert "adaptive admission" in proc.stderr.read().decode()


def test_an_unknown_admission_mode_exits_2_naming_the_choices(capsys) -> None:
    paper = str(EXAMPLES / "paper-link.json")
    assert main(["ground", "--network", paper, "--no-view", "--admission", "bogus"]) == 2
    err = capsys.readouterr().err
    assert "'bogus' is not one of 'fixed', 'adaptive'" in err and "Traceback" not in err


def test_bad_routes_file_exits_2_with_one_line_per_problem(tmp_path: Path, capsys) -> None:
    routes = tmp_path / "routes.json"
    routes.write_text(json.dumps({"u1": ["L9"], "u2": []}))
    rc = main(
        [
            "ground",
            "--network",
            str(EXAMPLES / "paper-link.json"),
            "--no-view",
            "--routes",
            str(routes),
        ]
    )
    assert rc == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2 and all(line.startswith(f"{routes}: routes.u") for line in lines)


def test_unusable_signing_key_is_one_line_exit_2(tmp_path: Path, capsys) -> None:
    net = tmp_path / "net.json"
    net.write_text(json.dumps(paper_doc()))
    bad = tmp_path / "bad.key"
    bad.write_text("not a key")
    assert main(["ground", "--network", str(net), "--key", str(bad), "--no-view"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(str(bad)) and "\n" not in err
