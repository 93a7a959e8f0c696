"""``skylane onboard``: help, config merging, one-line errors with exit status 2."""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import pytest

from skylane.cli import main


def _bad_config_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], toml: str, needle: str
) -> None:
    path = tmp_path / "onboard.toml"
    path.write_text(toml)
    assert main(["onboard", "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and "\n" not in err


def test_help_explains_each_option(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["onboard", "--help"]) == 0
    out = capsys.readouterr().out
    for flag in ("--mavlink", "--vehicle", "--network", "--route", "--zenoh-connect", "--config",
                 "--autopilot", "--failsafe-action", "serial:///dev/ttyAMA0:921600"):  # fmt: skip
        assert flag in out


@pytest.mark.parametrize(
    ("toml", "needle"),
    [
        ("mavlink = ", "not valid TOML"),
        ('colour = "red"', "unknown keys ['colour']"),
        ('mavlink = "udpin://0.0.0.0:1"\nvehicle = 3\nnetwork = "n"', "vehicle: must be"),
        ('failsafe-action = "land"', "failsafe-action: must be one of"),
        ("rate-hz = -1", "rate-hz: must be positive"),
    ],
)
def test_bad_config_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], toml: str, needle: str
) -> None:
    _bad_config_is_one_line_exit_2(tmp_path, capsys, toml, needle)


def test_missing_config_file_and_missing_flags(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["onboard", "--config", str(tmp_path / "nope.toml")]) == 2
    assert "cannot read config" in capsys.readouterr().err
    assert main(["onboard", "--vehicle", "v"]) == 2
    assert "missing --mavlink, --network" in capsys.readouterr().err


@pytest.mark.timeout(60)
def test_unreachable_endpoint_is_one_line_exit_2(tmp_path: Path) -> None:
    """Nothing answers on the port: no HEARTBEAT within the timeout; flags override TOML."""
    path = tmp_path / "onboard.toml"
    path.write_text('mavlink = "udpout://127.0.0.1:9"\nvehicle = "uav1"\nnetwork = "n"\n'
                    'connect-timeout-s = 30\n')  # fmt: skip
    proc = subprocess.run(
        [sys.executable, "-m", "skylane", "onboard", "--config", str(path), "--no-zenoh",
         "--connect-timeout-s", "0.5"],
        capture_output=True, text=True, timeout=50,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert lines == [
        "skylane: no autopilot HEARTBEAT on --mavlink udpout://127.0.0.1:9 within 0.5 s "
        "(is the autopilot running and sending to this endpoint?)"
    ]


@pytest.mark.timeout(60)
def test_unreachable_zenoh_endpoint_is_one_line_exit_2(
    free_port, fake_autopilot, capsys: pytest.CaptureFixture[str]
) -> None:  # type: ignore[no-untyped-def]
    """The autopilot answers, but nobody listens at --zenoh-connect: one line, exit 2."""
    mport, zport = free_port(), free_port()
    fake = fake_autopilot(mav_type=2, autopilot=3, custom_mode=5)  # an ArduCopter
    fake.connect_to(mport)
    stop = threading.Event()

    def pump() -> None:
        while not stop.wait(0.05):
            fake.pump()

    thread = threading.Thread(target=pump, daemon=True)
    thread.start()
    try:
        argv = ["onboard", "--mavlink", f"udpin://127.0.0.1:{mport}", "--vehicle", "uav1",
                "--network", "n", "--zenoh-connect", f"tcp/127.0.0.1:{zport}",
                "--connect-timeout-s", "1"]  # fmt: skip
        status = main(argv)
        stop.set()
        thread.join()
        fake.pump()
        # the MAVLink side was met (streams requested): it is Zenoh that failed
        assert fake.of_type("COMMAND_LONG")
    finally:
        stop.set()
        fake.close()
    assert status == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("skylane:")]
    assert err == [
        f"skylane: no Zenoh peer or router reachable at tcp/127.0.0.1:{zport} within 1 s "
        "(--zenoh-connect; is the ground or a router running there?)"
    ]


@pytest.mark.parametrize(
    ("toml", "needle"),
    [
        ('rate-hz = "fast"', "rate-hz: must be a number, got str"),
        ("connect-timeout-s = true", "connect-timeout-s: must be a number, got bool"),
        ("zenoh-connect = [1, 2]", "zenoh-connect: must be a string or a list of strings"),
        ('no-zenoh = "yes"', "no-zenoh: must be true or false"),
        ('autopilot = "glider"', "autopilot:"),
        ("[mavlink]\nurl = 1", "mavlink: must be a non-empty string"),
        ("speedup = 0.5", "speedup: must be a number >= 1, got 0.5"),
        ('speedup = "10"', "speedup: must be a number >= 1, got '10'"),
        ('clock = "sun"', "clock: must be 'wall' or 'autopilot'"),
    ],
)
def test_wrong_types_in_config_are_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], toml: str, needle: str
) -> None:
    _bad_config_is_one_line_exit_2(tmp_path, capsys, toml, needle)


def test_bad_endpoint_url(capsys: pytest.CaptureFixture[str]) -> None:
    argv = [
        "onboard",
        "--mavlink",
        "tcp://1.2.3.4:5",
        "--vehicle",
        "v",
        "--network",
        "n",
        "--no-zenoh",
    ]
    assert main(argv) == 2
    assert "is not udpin://HOST:PORT" in capsys.readouterr().err


def test_help_names_the_flight_log_options(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["onboard", "--help"]) == 0
    out = capsys.readouterr().out
    for flag in ("--flight-log FILE|DIR", "--no-flight-log", "--flight-log-max-mb",
                 "--flight-log-keep", "--tlog FILE|DIR", "SKYLANE_FLIGHT_LOG_DIR"):  # fmt: skip
        assert flag in out, flag


@pytest.mark.parametrize(
    ("toml", "needle"),
    [
        ("flight-log-keep = 0", "flight-log-keep: must be a whole number >= 1, got 0"),
        ('flight-log-keep = "3"', "flight-log-keep: must be a whole number >= 1, got '3'"),
        ("flight-log-max-mb = -1", "flight-log-max-mb: must be positive"),
        ('flight-log = ""', "flight-log: must be a non-empty string"),
        ('flight-log = "a.jsonl"\nno-flight-log = true', "flight-log and no-flight-log: give one"),
    ],
)
def test_bad_flight_log_keys_are_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], toml: str, needle: str
) -> None:
    base = 'mavlink = "udpout://127.0.0.1:9"\nvehicle = "v"\nnetwork = "n"\n'
    _bad_config_is_one_line_exit_2(tmp_path, capsys, base + toml, needle)


def test_the_default_flight_log_is_printed_and_opens_only_once_the_autopilot_answers(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Default: a file in $SKYLANE_FLIGHT_LOG_DIR (else ./flightlogs/), named on stdout; an
    autopilot that never answers leaves no empty log behind (a restarting service)."""
    monkeypatch.setenv("SKYLANE_FLIGHT_LOG_DIR", str(tmp_path / "logs"))
    argv = ["onboard", "--mavlink", "udpout://127.0.0.1:9", "--vehicle", "uav1", "--network",
            "n", "--no-zenoh", "--connect-timeout-s", "0.3"]  # fmt: skip
    assert main(argv) == 2
    out, err = capsys.readouterr()
    (line,) = out.splitlines()
    assert line.startswith(f"skylane onboard: flight log {tmp_path / 'logs'}/uav1-")
    assert line.endswith("Z.jsonl") and "no autopilot HEARTBEAT" in err
    assert list((tmp_path / "logs").iterdir()) == []
    assert main([*argv, "--no-flight-log"]) == 2
    assert capsys.readouterr().out == ""


def test_an_unwritable_flight_log_fails_before_waiting(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    argv = ["onboard", "--mavlink", "udpout://127.0.0.1:9", "--vehicle", "uav1", "--network",
            "n", "--no-zenoh", "--connect-timeout-s", "600", "--flight-log",
            str(blocker / "f.jsonl")]  # fmt: skip
    assert main(argv) == 2  # at once, not after the 600 s HEARTBEAT wait
    err = capsys.readouterr().err.strip()
    assert err == f"skylane: cannot create the flight log directory {blocker}: a file is in the way"


def test_a_flight_log_too_small_to_rotate_fails_before_waiting(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["onboard", "--mavlink", "udpout://127.0.0.1:9", "--vehicle", "uav1", "--network",
            "n", "--no-zenoh", "--connect-timeout-s", "600", "--flight-log",
            str(tmp_path / "f.jsonl"), "--flight-log-max-mb", "0.001"]  # fmt: skip
    assert main(argv) == 2
    assert capsys.readouterr().err.strip() == (
        "skylane: flight log rotation: max size 1048 bytes (>= 4096) and 8 files kept (>= 1)"
    )
