"""``skylane sitl``: endpoint lines, a clean exit on SIGTERM, one-line errors with status 2."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from sitl.udp_io import free_udp_port_base
from skylane.cli import main
from tests.kit.processes import skylane_process, stop

pytestmark = pytest.mark.timeout(60)
SKYLANE = [sys.executable, "-m", "skylane"]


def test_sitl_prints_endpoints_serves_and_exits_cleanly_on_sigterm(tmp_path: Path) -> None:
    port = free_udp_port_base(2)
    listeners = [
        mavutil.mavlink_connection(f"udpin:127.0.0.1:{port + k}", source_system=255)
        for k in range(2)
    ]
    spawn = tmp_path / "spawn.json"
    spawn.write_text(
        json.dumps(
            [{"pos_enu_m": [0, 0, 0]}, {"pos_enu_m": [100, 50, 80], "heading_deg": 90, "sysid": 7}]
        )
    )
    args = ["sitl", "--autopilot", "px4", "--frame", "fixedwing", "--speedup", "5"]
    args += ["--mavlink", f"udpout://127.0.0.1:{port}", "--spawn", str(spawn)]
    args += ["--tlog", str(tmp_path / "logs")]
    pipes = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE}
    try:
        with skylane_process(*args, text=True, **pipes) as proc:
            assert proc.stdout is not None
            lines = [proc.stdout.readline().strip() for _ in range(2)]
            assert lines[0].startswith("vehicle 1 (px4-fixedwing): udpout to 127.0.0.1:")
            assert lines[1].startswith(f"vehicle 7 (px4-fixedwing): udpout to 127.0.0.1:{port + 1}")
            hb = [c.wait_heartbeat(timeout=10) for c in listeners]
            assert [h.get_srcSystem() for h in hb] == [1, 7] and all(h.autopilot == 12 for h in hb)
            assert stop(proc) == 0
    finally:
        for c in listeners:
            c.close()
    for sysid in (1, 7):
        log = mavutil.mavlink_connection(str(tmp_path / "logs" / f"vehicle-{sysid}.tlog"))
        first = log.recv_match(type="HEARTBEAT")
        assert first is not None and first.get_srcSystem() == sysid


def _spawn(tmp_path: Path, doc: object) -> str:
    path = tmp_path / "spawn.json"
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return str(path)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--home", "100,0,0"], "--home"),
        (["--home", "north"], "LAT,LON,ALT_M"),
        (["--mavlink", "tcp://127.0.0.1:5760"], "is not udpin://HOST:PORT or udpout://HOST:PORT"),
        (
            ["--mavlink", "udpout://127.0.0.1:65535", "--vehicles", "3"],
            "65535..65537 not in 1..65535",
        ),
        (["--mavlink", "udpout://no-such-host.invalid:14540"], "cannot be resolved"),
        (["--speedup", "0"], "--speedup"),
        (["--autopilot", "arducopter", "--frame", "fixedwing"], "does not fit"),
        (["--vehicles", "0"], "1..255 vehicles"),
        (["--spawn", "MISSING"], "No such file"),
        (["--spawn", "{not json"], "not JSON"),
        (["--spawn", [{"pos_enu_m": [0, 0]}]], "3 finite numbers"),
        (["--spawn", [{"wings": 2}]], "unknown keys ['wings']"),
        (["--spawn", [{"params": {"AIRSPEED_MIN": 1000}}]], "params.AIRSPEED_MIN"),
        (["--spawn", [{"sysid": 3}, {"sysid": 3}]], "unique"),
        (["--spawn", [{}, {}], "--vehicles", "3"], "2 vehicles, but --vehicles 3"),
    ],
)
def test_bad_options_are_one_line_and_exit_2(
    args: list, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = []
    for a in args:
        if isinstance(a, list) or (isinstance(a, str) and a.startswith("{")):
            argv.append(_spawn(tmp_path, a))
        elif a == "MISSING":
            argv.append(str(tmp_path / "missing.json"))
        else:
            argv.append(a)
    if "--mavlink" not in argv:
        argv += ["--mavlink", f"udpout://127.0.0.1:{free_udp_port_base(3)}"]
    assert main(["sitl", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("skylane: ") and message in err[0], err


def test_udpin_on_a_busy_port_is_one_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        assert main(["sitl", "--mavlink", f"udpin://127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot open" in err[0], err
