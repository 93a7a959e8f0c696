"""Flight logs of real executor runs: what the recorder writes, checked against the SITL's
truth and the executor's own tlog; a ``skylane onboard`` process killed with SIGKILL.

The lockstep flights (:mod:`lockstep_kit`) run the production Runner over real MAVLink bytes
on the SITL's simulated clock, so they are deterministic and take a few seconds.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from lockstep_kit import Lockstep

from onboard.config import RunnerConfig, flight_log_header
from onboard.flightlog.reader import read_flight_log
from onboard.flightlog.recorder import Recorder
from onboard.flightlog.schema import REQUIRED, SCHEMA
from onboard.flightlog.summary import summarise
from onboard.flightlog.writer_io import FlightLogWriter, TlogWriter
from onboard.state import ExecutorState, Phase
from onboard.types import CommandAck, Inputs, Outputs, ProtocolOffer
from protocols.wire.keys import private_key_from_seed
from protocols.wire.mavlink_ids import Cmd
from protocols.wire.signing import key_id_of, sign_document
from sitl.serve_io import BackgroundSitl
from sitl.udp_io import free_udp_port_base
from skylane.cli import main
from tests.kit.waiting import wait_for

ROOT = Path(__file__).resolve().parents[2]
PAPER_START = [((50.0, 28.0, -12.0), 14.0)]


def _records(path: Path, kind: str) -> list[dict[str, Any]]:
    """The complete records of ``kind`` on disk now (the writer may still be open)."""
    lines = path.read_text().split("\n")[:-1]
    return [r for r in map(json.loads, lines) if r["kind"] == kind]


def _logged_world(
    tmp_path: Path, doc: dict[str, Any]
) -> tuple[Lockstep, FlightLogWriter, TlogWriter]:
    """One ArduPlane in the paper's link, its executor recording a flight log and a tlog
    (wired as onboard.startup wires them)."""
    world = Lockstep([doc], "arduplane", PAPER_START, ("L1",))
    runner = world.runners[0]
    cfg = RunnerConfig(mavlink="memory", vehicle="v1", network=doc["network"], route=("L1",))
    writer = FlightLogWriter(tmp_path / "v1.jsonl", flight_log_header(cfg, "v1", 0.0),
                             clock=world.now)  # fmt: skip
    runner.recorder = Recorder(writer.write, writer.context)
    runner.log_files.append(writer)
    runner.recorder.autopilot(world.now(), "arduplane", "memory", None)
    tlog = TlogWriter(tmp_path / "v1.tlog", clock=world.now)
    runner.mav.tap = tlog.tap  # type: ignore[attr-defined]
    return world, writer, tlog


@pytest.mark.timeout(180)
def test_a_flight_with_refusals_and_a_failsafe_is_logged_as_it_happened(  # type: ignore[no-untyped-def]
    tmp_path: Path, make_doc
) -> None:
    doc = make_doc()
    world, writer, tlog = _logged_world(tmp_path, doc)
    runner = world.runners[0]
    rows = world.run(12.0)
    key = private_key_from_seed(b"\x07" * 32)
    now = world.now()
    runner.pending_offers = [
        ProtocolOffer(now, "skylane/other/link/L1/protocol", make_doc(network="other")),
        ProtocolOffer(now, "skylane/n/link/L1/protocol#replay", make_doc(d_hat_m=11.0)),
        ProtocolOffer(now, "skylane/n/link/L1/protocol", sign_document(make_doc(version=2), key)),
    ]
    rows += world.run(4.0)
    world.mute(0)  # own telemetry stops: the stale-telemetry failsafe
    rows += world.run(1.5)
    assert runner.state.phase is Phase.FAILSAFE
    path = tmp_path / "v1.jsonl"
    # the failsafe is on disk before anything closes the log (urgent records are flushed)
    assert [r["failsafe"] for r in _records(path, "failsafe")] == ["stale_telemetry"]
    runner.recorder.stop(runner.state, "test over", world.now())  # type: ignore[union-attr]
    writer.close()
    tlog.close()

    flight = read_flight_log([path])
    assert flight.header["schema"] == SCHEMA and flight.notes == []
    for r in flight.records:
        assert all(f in r for f in REQUIRED.get(r["kind"], ())), r
    got = {(r["version"], r["was"], r["key_id"]) for r in flight.records if r["kind"] == "protocol"}
    assert got == {(1, None, None), (2, 1, key_id_of(key.public_key()))}
    refused = [r for r in flight.records if r["kind"] == "protocol_refused"]
    assert [r["source"] for r in refused] == ["skylane/other/link/L1/protocol",
                                              "skylane/n/link/L1/protocol#replay"]  # fmt: skip
    assert "network 'other'" in refused[0]["reason"] and "version" in refused[1]["reason"]
    (fs,) = [r for r in flight.records if r["kind"] == "failsafe"]
    assert (fs["action"], fs["by"], fs["link"]) == ("loiter", "executor", "L1")
    phases = [(r["from"], r["to"]) for r in flight.records if r["kind"] == "phase"]
    assert phases[-1] == ("FOLLOWING", "FAILSAFE") and phases[0][0] == "WAITING"

    s = summarise(flight)
    following_s = sum(0.04 for r in rows if r["phase"] == [Phase.FOLLOWING])  # SITL steps
    assert s.phase_s["FOLLOWING"] == pytest.approx(following_s, abs=0.2)
    assert len(s.refused) == 2 and len(s.failsafes) == 1 and s.stop is not None
    # the logged speed error against v_hat is the SITL's truth, seen through telemetry
    _, p = world.in_link(rows, world.links["L1"])
    truth = np.linalg.norm(p[:, 0], axis=1) - world.links["L1"].speed_hat_mps
    flying = np.array([r["phase"] == [Phase.FOLLOWING] for r in rows])
    assert s.speed_vs_protocol is not None
    assert s.speed_vs_protocol.mean == pytest.approx(float(truth[flying].mean()), abs=0.15)
    assert s.speed_vs_protocol.max_abs == pytest.approx(float(np.abs(truth[flying]).max()), abs=0.3)

    # the executor's own tlog holds both directions; what the log counts was on the wire
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(tmp_path / "v1.tlog"))
    sent: dict[str, int] = {}
    heartbeats = 0
    while (msg := mlog.recv_match()) is not None:
        if msg.get_type() == "COMMAND_INT" and msg.get_srcComponent() == 191:
            name = Cmd(msg.command).name
            sent[name] = sent.get(name, 0) + 1
        heartbeats += msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1
    assert heartbeats >= 10
    assert {k: v for k, v in s.sent.items() if k.startswith("GUIDED_")} == sent
    assert sent["GUIDED_CHANGE_SPEED"] >= 100


def test_a_quiet_step_writes_nothing() -> None:
    """The hot path: a step that changed nothing, within the sample period, costs no record."""
    records: list[tuple[dict[str, Any], bool]] = []
    rec = Recorder(lambda r, u: records.append((r, u)))
    state = ExecutorState()
    rec.step(state, Inputs(), state, Outputs(), 100.0, sent=False)  # first: the tallies
    n = len(records)
    rec.step(state, Inputs(), state, Outputs(), 100.05, sent=False)
    assert len(records) == n


def test_acks_a_refusal_is_written_and_flushed_an_accepted_setpoint_only_counted() -> None:
    from onboard.autopilot.commands import CommandInt

    records: list[tuple[dict[str, Any], bool]] = []
    rec = Recorder(lambda r, u: records.append((r, u)))
    rec.setpoints([CommandInt(Cmd.GUIDED_CHANGE_SPEED, param2=12.0)] * 3)
    speed = Cmd.GUIDED_CHANGE_SPEED
    rec.acks([CommandAck(1.0, speed, 0), CommandAck(1.1, speed, 0), CommandAck(1.2, speed, 4),
              CommandAck(1.3, Cmd.DO_SET_MODE, 0)], 1.3)  # fmt: skip
    acks = [(r["name"], r["result"], urgent) for r, urgent in records if r["kind"] == "ack"]
    assert acks == [("GUIDED_CHANGE_SPEED", "FAILED", True), ("DO_SET_MODE", "ACCEPTED", False)]
    rec.stop(ExecutorState(), "end", 2.0)
    (tally,) = [r for r, _ in records if r["kind"] == "commands"]
    assert tally["sent"] == {"GUIDED_CHANGE_SPEED": 3}
    assert tally["acks"] == {"GUIDED_CHANGE_SPEED": {"ACCEPTED": 2, "FAILED": 1}}


@pytest.mark.timeout(120)
def test_skylane_onboard_killed_with_sigkill_leaves_a_readable_log(  # type: ignore[no-untyped-def]
    tmp_path: Path, make_doc, arduplane_sitl, capsys: pytest.CaptureFixture[str]
) -> None:
    """The real command beside an emulated ArduPlane over UDP: the log grows on disk while
    it flies (the 64 kB buffer alone would hold it all), and after SIGKILL it still reads,
    with no stop record; the tlog beside it reads with pymavlink."""
    doc = make_doc()
    protocol = tmp_path / "L1.json"
    protocol.write_text(json.dumps(doc))
    port = free_udp_port_base(1)
    logs = tmp_path / "logs"
    with BackgroundSitl(arduplane_sitl(doc), f"udpout://127.0.0.1:{port}", 1.0):
        proc = subprocess.Popen(
            [sys.executable, "-m", "skylane", "onboard", "--mavlink", f"udpin://127.0.0.1:{port}",
             "--vehicle", "uav1", "--network", doc["network"], "--route", "L1", "--no-zenoh",
             "--protocol", str(protocol), "--flight-log", f"{logs}/", "--tlog", f"{logs}/"],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=ROOT,
        )  # fmt: skip
        try:
            assert proc.stdout is not None
            printed = [proc.stdout.readline().strip(), proc.stdout.readline().strip()]
            path = Path(printed[0].removeprefix("skylane onboard: flight log "))
            assert path.parent == logs and path.name.startswith("uav1-")
            assert printed[1] == f"skylane onboard: tlog {path.with_suffix('.tlog')}"
            wait_for(lambda: path.exists() and _records(path, "phase"), 30, "a phase change")
            wait_for(lambda: len(_records(path, "sample")) >= 30, 30, "3 s of samples on disk")
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
    first = _records(path, "phase")[0]
    assert (first["from"], first["to"]) == ("WAITING", "FOLLOWING")
    capsys.readouterr()
    assert main(["log", str(path)]) == 0
    out = capsys.readouterr().out
    assert "autopilot arduplane" in out and "FOLLOWING" in out and "no stop record" in out
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(path.with_suffix(".tlog")))
    types = set()
    while (msg := mlog.recv_match()) is not None:
        types.add(msg.get_type())
    assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "COMMAND_INT", "COMMAND_ACK"} <= types


def test_samples_are_json_and_a_nan_becomes_null(tmp_path: Path) -> None:
    """Samples are formatted by hand (the recorder's hot path): each line must still be the
    JSON a reader parses, and a non-finite number must not make an invalid line."""
    from dataclasses import replace

    from onboard.types import Guidance, OwnTelemetry

    tel = OwnTelemetry(10.0, 40.0, -86.0, 200.0, (1.0, 2.0, -0.5))
    g = Guidance(t_s=10.0, link_id='L"1', accel_ned_mps2=(0.1, -0.2, 0.3), vel_ned_mps=(1, 2, 0),
                 speed_mps=2.5, course_deg=63.4, turn_rate_rps=0.0, climb_mps=0.5, alt_m=201.0,
                 lat_deg=40.0, lon_deg=-86.0, lead_s=1.0)  # fmt: skip
    state = ExecutorState(phase=Phase.FOLLOWING, link_id='L"1', telemetry=tel)
    out = Outputs(guidance=g, q_link_m=(1.0, 2.0, 3.0), p_link_mps=(2.0, -1.0, 0.5))
    writer = FlightLogWriter(tmp_path / "s.jsonl", {"flight": "s"}, clock=lambda: 0.0)
    rec = Recorder(writer.write)
    rec.step(state, Inputs(), state, out, 10.0, sent=True)
    bad = replace(out, guidance=replace(g, speed_mps=float("nan")))
    rec.step(state, Inputs(), state, bad, 10.2, sent=False)
    writer.close()
    first, second = _records(tmp_path / "s.jsonl", "sample")
    assert first["link"] == 'L"1' and first["phase"] == "FOLLOWING" and first["sent"] is True
    assert first["u_ned_mps2"] == [0.1, -0.2, 0.3] and first["p_mps"] == [2.0, -1.0, 0.5]
    assert first["setpoint"] == {"speed_mps": 2.5, "course_deg": 63.4, "climb_mps": 0.5,
                                 "alt_m": 201.0}  # fmt: skip
    assert first["vel_ned_mps"] == [1.0, 2.0, -0.5] and first["age_s"] == 0.0
    assert second["setpoint"]["speed_mps"] is None and second["setpoint"]["alt_m"] == 201.0


def test_samples_keep_10_hz_on_jittery_20_hz_steps() -> None:
    """Sample due times are a period apart, not a period after the last sample, so steps
    that arrive early or late (a loaded host) do not thin the samples out."""
    from onboard.types import OwnTelemetry

    records: list[Any] = []
    rec = Recorder(lambda r, u: records.append(r))
    state = ExecutorState(telemetry=OwnTelemetry(0.0, 40.0, -86.0, 200.0, (0.0, 0.0, 0.0)))
    rng = np.random.default_rng(3)
    for k in range(200):  # 10 s of steps at 20 Hz, each up to 15 ms early or late
        rec.step(state, Inputs(), state, Outputs(), 0.05 * k + rng.uniform(-0.015, 0.015),
                 sent=False)  # fmt: skip
    samples = [r for r in records if isinstance(r, str) and '"kind":"sample"' in r]
    assert 99 <= len(samples) <= 101


def test_the_reason_of_leaving_a_junction_names_the_link_left() -> None:
    """TRANSITION -> FOLLOWING: the state already flies the new link (``link_id``); the link
    left is the transition's ``from_link_id``."""
    from onboard.flightlog.recorder import _reason_of

    before = ExecutorState(phase=Phase.TRANSITION, link_id="E1", from_link_id="W1")
    after = ExecutorState(phase=Phase.FOLLOWING, link_id="E1")
    assert _reason_of(before, after) == "inside E1 only (left W1)"
