"""Writing flight logs (``onboard.flightlog.writer_io``): what is on disk when the writer dies
by SIGKILL, rotation, a failing disk, the executor's own tlog, and where the files go."""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
import signal
import time
from pathlib import Path
from typing import Any

import pytest

from onboard.flightlog.reader import FlightLogError, read_flight_log
from onboard.flightlog.schema import SCHEMA
from onboard.flightlog.writer_io import (
    FLUSH_CHECK_S,
    FlightLogUnavailable,
    FlightLogWriter,
    TlogWriter,
    check_writable,
    part_paths,
    resolve_path,
)
from protocols.wire.tlog import tlog_record
from tests.kit.waiting import wait_for

ROOT = Path(__file__).resolve().parents[2]
HEADER = {"flight": "f", "vehicle": "v1", "network": "n", "started_unix_s": 0.0}


def _child(mode: str, path: Path, report: Any) -> None:
    """The writer in a forked child: records of kind "tick" (a kind the reader does not know:
    kept, not checked), each reported on ``report`` after it was written: (seq, monotonic s).
    """
    w = FlightLogWriter(path, dict(HEADER), clock=time.time)
    seq = 0

    def write(urgent: bool = False) -> None:
        nonlocal seq
        seq += 1
        w.write({"kind": "tick", "t": time.time(), "seq": seq, "mono": time.monotonic(),
                 "pad": "x" * 20}, urgent)  # fmt: skip
        report.send((seq, time.monotonic()))

    if mode == "steady":  # 100 records a second until killed
        while True:
            write()
            time.sleep(0.01)
    for _ in range(5):
        write()
    if mode == "urgent":  # then one urgent record, and nothing else: no timer, no writes
        write(urgent=True)
        report.send("done")
        time.sleep(600)
    report.send("done")  # mode "idle": quiet, only the runner's flush timer runs
    while True:
        time.sleep(FLUSH_CHECK_S)
        w.flush_due()


def _on_disk(path: Path) -> list[dict[str, Any]]:
    """The complete records in the file (a last line cut short is not one)."""
    lines = path.read_text().split("\n")[:-1]  # whatever follows the last newline is cut
    return [json.loads(line) for line in lines]


class _Writer:
    """:func:`_child` forked (no interpreter start-up), killed with SIGKILL by :meth:`kill`."""

    def __init__(self, mode: str, path: Path) -> None:
        ctx = multiprocessing.get_context("fork")
        self.pipe, child_end = ctx.Pipe(duplex=False)
        self.proc = ctx.Process(target=_child, args=(mode, path, child_end), daemon=True)
        self.proc.start()
        self.reports: list[Any] = []

    def until(self, want: Any, timeout_s: float = 30.0) -> None:
        while want not in self.reports and not (
            isinstance(want, int) and self.reports and self.reports[-1] != "done"
            and self.reports[-1][0] >= want
        ):  # fmt: skip
            if not self.pipe.poll(timeout_s):
                raise AssertionError(f"no {want!r} from the writer within {timeout_s} s")
            self.reports.append(self.pipe.recv())

    def kill(self) -> None:
        if self.proc.is_alive():
            os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.join(10)
        while self.pipe.poll(0):  # what it reported up to its death
            try:
                self.reports.append(self.pipe.recv())
            except (EOFError, OSError):
                break


@pytest.mark.timeout(60)
def test_sigkill_loses_at_most_the_last_second(tmp_path: Path) -> None:
    """A writer killed with SIGKILL while writing 100 records a second: everything written
    up to one second (of the writer's clock) before its last write is on disk. 2 s of
    records (~17 kB) fit in the 64 kB buffer, so without the flushes the file would hold
    only the header."""
    path = tmp_path / "f.jsonl"
    writer = _Writer("steady", path)
    try:
        writer.until(200)
    finally:
        writer.kill()
    last_seq, last_mono = writer.reports[-1]
    disk = _on_disk(path)
    assert disk[0]["kind"] == "header" and disk[0]["schema"] == SCHEMA
    ticks = [r for r in disk if r["kind"] == "tick"]
    assert ticks, "nothing but the header reached the disk"
    assert [r["seq"] for r in ticks] == list(range(1, len(ticks) + 1))  # none lost in between
    lost_s = last_mono - ticks[-1]["mono"]
    print(f"last written seq {last_seq}, last on disk {ticks[-1]['seq']}: {lost_s:.3f} s lost")
    assert lost_s <= 1.0


@pytest.mark.timeout(60)
def test_an_urgent_record_is_on_disk_at_once(tmp_path: Path) -> None:
    path = tmp_path / "f.jsonl"
    writer = _Writer("urgent", path)
    try:
        writer.until("done")
    finally:
        writer.kill()  # at once: no flush timer runs in this child
    assert [r.get("seq") for r in _on_disk(path)] == [None, 1, 2, 3, 4, 5, 6]


@pytest.mark.timeout(60)
def test_the_flush_timer_writes_a_quiet_log_out(tmp_path: Path) -> None:
    """Five records, then no writes: the timer (as the runner runs it) flushes them."""
    path = tmp_path / "f.jsonl"
    writer = _Writer("idle", path)
    try:
        writer.until("done")
        wait_for(lambda: len(_on_disk(path)) == 6, timeout_s=10, what="the records on disk")
    finally:
        writer.kill()
    assert [r.get("seq") for r in _on_disk(path)] == [None, 1, 2, 3, 4, 5]


def test_rotation_keeps_the_newest_parts_each_with_a_header(tmp_path: Path) -> None:
    path = tmp_path / "f.jsonl"
    clock = iter(range(10_000))
    w = FlightLogWriter(path, dict(HEADER), clock=lambda: float(next(clock)), max_bytes=4096,
                        keep=3)  # fmt: skip
    w.context["autopilot"] = "arduplane"  # repeated in the header of every later part
    for k in range(400):
        w.write({"kind": "tick", "t": 1.0 + k, "seq": k, "pad": "y" * 40})
    w.close()
    parts = part_paths(path)
    assert [p.name for p in parts] == [f"f.{w.part - 2}.jsonl", f"f.{w.part - 1}.jsonl",
                                       f"f.{w.part}.jsonl"]  # fmt: skip
    assert w.part >= 5 and not path.exists()  # part 0 was rotated away
    for k, p in enumerate(parts):
        header = json.loads(p.read_text().split("\n", 1)[0])
        assert header["schema"] == SCHEMA and header["part"] == w.part - 2 + k
        assert header["autopilot"] == "arduplane" and header["flight"] == "f"
        assert p.stat().st_size <= 4096 + 200
    # the printed path (part 0, gone) still reads: the kept parts, in order, with a note
    flight = read_flight_log([path])
    seqs = [r["seq"] for r in flight.records if r["kind"] == "tick"]
    assert seqs == list(range(seqs[0], 400))
    assert flight.notes == [f"starts at part {w.part - 2}: the earlier parts were rotated away"]


def test_a_new_log_over_an_old_one_removes_its_parts(tmp_path: Path) -> None:
    path = tmp_path / "f.jsonl"
    w = FlightLogWriter(path, dict(HEADER, started_unix_s=1.0), max_bytes=4096)
    for k in range(200):
        w.write({"kind": "tick", "t": 1.0, "seq": k, "pad": "y" * 40})
    w.close()
    assert len(part_paths(path)) > 1
    FlightLogWriter(path, dict(HEADER, started_unix_s=2.0)).close()
    assert part_paths(path) == [path]
    assert read_flight_log([path]).header["started_unix_s"] == 2.0


def test_parts_of_two_flights_are_refused(tmp_path: Path) -> None:
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    FlightLogWriter(a, dict(HEADER, started_unix_s=1.0)).close()
    FlightLogWriter(b, dict(HEADER, started_unix_s=2.0)).close()
    with pytest.raises(FlightLogError, match="a part of another flight"):
        read_flight_log([a, b])


def test_a_failing_disk_turns_the_log_off_without_raising(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """/dev/full: every write to the OS fails with ENOSPC. The writer says so once and goes
    quiet; nothing raises into the executor."""
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full here")
    with caplog.at_level(logging.ERROR, "skylane.onboard.flightlog"):
        w = FlightLogWriter(Path("/dev/full"), dict(HEADER))  # the header's flush fails
        for k in range(100):
            w.write({"kind": "tick", "t": 1.0, "seq": k}, urgent=True)
        w.flush_due()
        w.close()
        t = TlogWriter(Path("/dev/full"), flush_after_s=0.0)
        t.tap(b"\xfd" * 20)
        t.tap(b"\xfd" * 20)
        t.close()
    assert "No space left" in w.failed and not w.open and not t.open
    errors = [r.getMessage() for r in caplog.records]
    assert len(errors) == 2 and all("the executor flies on" in e for e in errors), errors


def test_an_unwritable_place_is_one_line_before_the_run(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(FlightLogUnavailable, match=r"directory .* a file is in the way"):
        check_writable(blocker / "sub" / "f.jsonl", "flight log")
    with pytest.raises(FlightLogUnavailable, match="is a directory"):
        check_writable(tmp_path, "flight log")
    with pytest.raises(FlightLogUnavailable, match=r"max size 100 bytes \(>= 4096\)"):
        FlightLogWriter(tmp_path / "f.jsonl", dict(HEADER), max_bytes=100)


def test_paths_a_directory_gets_a_file_and_nothing_is_overwritten(tmp_path: Path) -> None:
    t = 1_766_332_800.0  # 2025-12-21T16:00:00Z
    assert resolve_path(f"{tmp_path}/logs/", "uav1", ".jsonl", t) == (
        tmp_path / "logs" / "uav1-20251221T160000Z.jsonl"
    )
    tlog = tmp_path / "uav1-20251221T160000Z.tlog"
    assert resolve_path(str(tmp_path), "uav1", ".tlog", t) == tlog
    file = tmp_path / "flight.jsonl"
    assert resolve_path(str(file), "uav1", ".jsonl", t) == file
    file.write_text("")
    assert resolve_path(str(file), "uav1", ".jsonl", t) == tmp_path / "flight-1.jsonl"
    (tmp_path / "flight-1.1.jsonl").write_text("")  # a rotated part of an earlier run
    assert resolve_path(str(file), "uav1", ".jsonl", t) == tmp_path / "flight-2.jsonl"


def test_tlog_records_read_back_with_pymavlink(tmp_path: Path) -> None:
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = [bytes(mav.heartbeat_encode(1, 3, 0, 0, 4).pack(mav)),
              bytes(mav.command_ack_encode(43000, 4).pack(mav))]  # fmt: skip
    times = iter([1_700_000_000.25, 1_700_000_001.5])
    w = TlogWriter(tmp_path / "a.tlog", clock=lambda: next(times))
    for f in frames:
        w.tap(f)
    w.close()
    data = (tmp_path / "a.tlog").read_bytes()
    t0, t1 = 1_700_000_000.25, 1_700_000_001.5
    assert data == tlog_record(t0, frames[0]) + tlog_record(t1, frames[1])
    log = mavutil.mavlink_connection(str(tmp_path / "a.tlog"))
    got = []
    while (msg := log.recv_match()) is not None:
        got.append((msg.get_type(), round(msg._timestamp, 2)))
    assert got == [("HEARTBEAT", 1_700_000_000.25), ("COMMAND_ACK", 1_700_000_001.5)]
