"""``skylane log``: a flight's summary against closed forms, the plot, and every kind of bad
input as one line with exit status 2 (a log cut short by a crash reads, with a note)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from onboard.flightlog.reader import read_flight_log
from onboard.flightlog.summary import summarise
from onboard.flightlog.writer_io import FlightLogWriter
from skylane.cli import main

T0 = 1_766_332_800.0
COURSE_DEG = 5.0  # every sample flies 5 deg left of v_hat (east) in the link frame


def _sample(t: float, phase: str, speed: float, setpoint_speed: float) -> dict[str, Any]:
    """A sample at ``speed`` m/s, COURSE_DEG off the link's x axis; own ground course is
    90 - COURSE_DEG (the link runs east), the setpoint's 90."""
    c = math.radians(COURSE_DEG)
    p = [speed * math.cos(c), speed * math.sin(c), 0.0]
    vel_ned = [p[1], p[0], 0.0]  # link x = east, y = north
    return {"kind": "sample", "t": t, "phase": phase, "link": "L1", "lat_deg": 40.0,
            "lon_deg": -86.0, "alt_m": 200.0, "age_s": 0.0, "vel_ned_mps": vel_ned, "q_m": None,
            "p_mps": p, "u_ned_mps2": [0.0, 0.3, 0.4],
            "setpoint": {"speed_mps": setpoint_speed, "course_deg": 90.0, "climb_mps": 0.0,
                         "alt_m": 200.0}, "sent": True, "held": False}  # fmt: skip


def write_flight(path: Path) -> None:
    """12 s: WAITING 1 s, ENTERING 2 s, FOLLOWING 7 s (11 m/s for v_hat 10, setpoint 10.5),
    a stale-telemetry failsafe, FAILSAFE 2 s; one protocol refused, one command NACKed."""
    clock = iter([T0])
    w = FlightLogWriter(path, {"flight": path.stem, "vehicle": "uav1", "network": "n",
                               "started_unix_s": T0}, clock=lambda: next(clock))  # fmt: skip
    recs: list[dict[str, Any]] = [
        {"kind": "autopilot", "t": T0, "autopilot": "arduplane", "endpoint": "udpin://x:1",
         "envelope": None},
        {"kind": "protocol", "t": T0 + 0.5, "link": "L1", "version": 3, "was": None,
         "source": "skylane/n/link/L1/protocol", "key_id": "k1", "v_hat_mps": [10.0, 0.0, 0.0],
         "valid_until_unix_s": T0 + 3600},
        {"kind": "phase", "t": T0 + 1, "from": "WAITING", "to": "ENTERING", "link": "L1",
         "reason": "telemetry, armed, route L1, protocol for L1"},
        {"kind": "protocol_refused", "t": T0 + 2, "source": "skylane/n/link/L1/protocol",
         "key_id": "k9", "link": "L1", "version": 4, "reason": "unknown key k9"},
        {"kind": "phase", "t": T0 + 3, "from": "ENTERING", "to": "FOLLOWING", "link": "L1",
         "reason": "inside the tube of L1"},
    ]  # fmt: skip
    recs += [_sample(T0 + 3 + 0.1 * k, "FOLLOWING", 11.0, 10.5) for k in range(70)]
    recs += [
        {"kind": "ack", "t": T0 + 5, "name": "GUIDED_CHANGE_SPEED", "command": 43000,
         "result": "FAILED", "accepted": False},
        {"kind": "commands", "t": T0 + 6, "period_s": 1.0, "sent": {"GUIDED_CHANGE_SPEED": 10},
         "acks": {"GUIDED_CHANGE_SPEED": {"ACCEPTED": 9, "FAILED": 1}}},
        {"kind": "neighbours", "t": T0 + 6, "count": 2, "ids": ["zenoh:uav2", "adsb:abc"]},
        {"kind": "phase", "t": T0 + 10, "from": "FOLLOWING", "to": "FAILSAFE", "link": "L1",
         "reason": "stale_telemetry: position telemetry 0.6 s old"},
        {"kind": "failsafe", "t": T0 + 10, "failsafe": "stale_telemetry",
         "reason": "position telemetry 0.6 s old", "action": "loiter", "link": "L1",
         "by": "executor"},
        {"kind": "stop", "t": T0 + 12, "reason": "executor stopping", "phase": "FAILSAFE"},
    ]  # fmt: skip
    for r in recs:
        w.write(r)
    w.close()


@pytest.fixture
def flight(tmp_path: Path) -> Path:
    path = tmp_path / "uav1-20251221T160000Z.jsonl"
    write_flight(path)
    return path


def test_summary_against_closed_forms(flight: Path) -> None:
    s = summarise(read_flight_log([flight]))
    assert s.phase_s == pytest.approx({"WAITING": 1.0, "ENTERING": 2.0, "FOLLOWING": 7.0,
                                       "FAILSAFE": 2.0})  # fmt: skip
    assert s.speed_vs_protocol is not None and s.course_vs_protocol is not None
    assert s.speed_vs_protocol.mean == pytest.approx(1.0) and s.speed_vs_protocol.n == 70
    assert s.course_vs_protocol.mean == pytest.approx(COURSE_DEG)
    assert s.speed_vs_setpoint is not None and s.course_vs_setpoint is not None
    assert s.speed_vs_setpoint.rms == pytest.approx(0.5)
    assert s.course_vs_setpoint.max_abs == pytest.approx(COURSE_DEG)
    assert s.accel is not None and s.accel.mean == pytest.approx(0.5)
    assert s.nacks == {"GUIDED_CHANGE_SPEED FAILED": 1} and s.acked == 9
    assert s.sent == {"GUIDED_CHANGE_SPEED": 10} and s.neighbours_max == 2


def test_the_printed_summary_names_the_phases_refusals_and_failsafes(
    flight: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["log", str(flight)]) == 0
    out = capsys.readouterr().out
    for needle in (
        "vehicle uav1, network n, autopilot arduplane",
        "time in each phase: WAITING 1.0 s, ENTERING 2.0 s, FOLLOWING 7.0 s, FAILSAFE 2.0 s",
        "+   3.00 s  ENTERING -> FOLLOWING: inside the tube of L1",
        "protocol L1 v3 adopted at +0.50 s, key k1",
        "speed |p| - |v_hat|: mean +1.00 m/s",
        "course from v_hat: mean +5.00 deg",
        "refusals: 2",
        "protocol from skylane/n/link/L1/protocol key k9 refused: unknown key k9",
        "command GUIDED_CHANGE_SPEED FAILED x1",
        "failsafes: 1",
        "stale_telemetry (executor): position telemetry 0.6 s old; handed back with loiter",
        "stopped at +12.00 s: executor stopping",
    ):
        assert needle in out, needle


def test_plot_writes_a_png(
    flight: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "flight.png"
    assert main(["log", str(flight), "--plot", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"plot: {out}" in capsys.readouterr().out


def test_a_last_line_cut_by_a_crash_reads_with_a_note(
    flight: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = flight.read_bytes()
    flight.write_bytes(data[: data.rindex(b"\n", 0, len(data) - 1) + 25])  # mid stop record
    assert main(["log", str(flight)]) == 0
    out = capsys.readouterr().out
    assert "no stop record" in out and "FAILSAFE 0.0 s" not in out
    assert f"note: {flight}: last line " in out and "truncated" in out


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (b"", "not a skylane flight log (it is empty)"),
        (b"hello\n", "not a skylane flight log (its first line is not JSON)"),
        (b'{"schema": "skylane.link/1"}\n', "not a skylane flight log (schema 'skylane.link/1')"),
        (b'{"kind": "header", "t": 1}\n', "not a skylane flight log (its first record has no "
         "schema)"),
        (b"\xff\xfe\n", "not a skylane flight log (it is not UTF-8 text)"),
        (b'{"kind": "header", "t": 1, "schema": "skylane.flightlog/2", "flight": "f", "part": 0,'
         b' "vehicle": "v", "network": "n"}\n',
         "flight log schema skylane.flightlog/2; this skylane reads skylane.flightlog/1"),
    ],
    ids=["empty", "text", "other-schema", "no-schema", "binary", "version-2"],
)  # fmt: skip
def test_not_a_flight_log_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: bytes, needle: str
) -> None:
    path = tmp_path / "x.jsonl"
    path.write_bytes(content)
    assert main(["log", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"skylane: {path}: {needle}"


def test_a_log_killed_while_writing_its_header_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "x.jsonl"
    path.write_bytes(b'{"kind":"header","t":1766332800.0,"sch')
    assert main(["log", str(path)]) == 2
    assert capsys.readouterr().err.strip() == (
        f"skylane: {path}: only a truncated header: no record to read"
    )


def test_a_broken_record_inside_is_one_line_exit_2(
    flight: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lines = flight.read_text().splitlines(keepends=True)
    lines[3] = '{"kind": "phase", "t": 1}\n'
    flight.write_text("".join(lines))
    assert main(["log", str(flight)]) == 2
    assert capsys.readouterr().err.strip() == (
        f"skylane: {flight}:4: 'phase' record without from, to, link, reason"
    )
    lines[3] = "not json\n"
    flight.write_text("".join(lines))
    assert main(["log", str(flight)]) == 2
    assert capsys.readouterr().err.strip() == f"skylane: {flight}:4: not a JSON record"


def test_missing_file_and_directory_are_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["log", str(tmp_path / "nope.jsonl")]) == 2
    assert capsys.readouterr().err.strip() == f"skylane: {tmp_path / 'nope.jsonl'}: no such file"
    assert main(["log", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err


def test_help_says_what_it_reads(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["log", "--help"]) == 0
    out = capsys.readouterr().out
    assert "--plot" in out and "skylane onboard --flight-log" in out
