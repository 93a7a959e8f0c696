"""The flight-log record builder: each executor step, command and ACK -> ``skylane.flightlog/1``
records (docs/flight-logs.md).

No clock and no file: every method takes the executor's time ``now_s`` and hands its
records to ``emit(record, urgent)`` (``onboard.flightlog.writer_io.FlightLogWriter.write``;
``urgent`` records are flushed at once). What it writes, and how often:

- on change: the protocol adopted (link, version, signing key id) or refused (why), the
  route, every phase change (with its reason and the step's log lines), every failsafe,
  alerts, mode commands and every ACK that is not a setpoint's accepted one;
- at ``sample_period_s`` (10 Hz): own velocity, the link-frame state, the APF acceleration
  ``u`` and the setpoints (the guidance), whether setpoints were sent;
- at ``period_s`` (1 Hz): the neighbours (count and ids) and a tally of the setpoint commands
  sent and their ACKs (30 commands a second on ArduPlane: one record each would be most of
  the log).

A step in which nothing changed costs a few comparisons (the hot path: benchmarks/executor.py).
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from onboard.autopilot import commands as cmds
from onboard.state import ExecutorState, Phase
from onboard.types import (
    CommandAck,
    Guidance,
    Inputs,
    Outputs,
    OwnTelemetry,
    ProtocolOffer,
    Vec3,
)
from protocols.wire.mavlink_ids import Cmd, Result
from protocols.wire.signing import SIGNED_SCHEMA

Record = dict[str, Any]
#: ``emit(record, urgent)``: a record, or a sample already encoded as one JSON line
Emit = Callable[[Record | str, bool], None]

#: at most this many neighbour ids per record (the count is always exact)
MAX_IDS = 32

_MESSAGE_NAMES: dict[type, str] = {
    cmds.PositionTargetLocalNed: "SET_POSITION_TARGET_LOCAL_NED",
    cmds.PositionTargetGlobalInt: "SET_POSITION_TARGET_GLOBAL_INT",
    cmds.ParamSet: "PARAM_SET",
    cmds.AttitudeTarget: "SET_ATTITUDE_TARGET",
}
_MESSAGE_IDS: dict[type, int] = {
    cmds.PositionTargetLocalNed: 84,
    cmds.PositionTargetGlobalInt: 86,
    cmds.ParamSet: 23,
    cmds.AttitudeTarget: 82,
}


@functools.cache
def command_name(number: int) -> str:
    """MAV_CMD's name without its prefix (``GUIDED_CHANGE_SPEED``), or the number."""
    try:
        return Cmd(number).name
    except ValueError:
        return str(number)


def result_name(result: int) -> str:
    """MAV_RESULT's name (``ACCEPTED``, ``FAILED``), or the number."""
    try:
        return Result(result).name
    except ValueError:
        return str(result)


def describe_command(cmd: cmds.AutopilotCommand) -> tuple[str, int]:
    """(name, number) of a typed command: MAV_CMD for COMMAND_INT/_LONG, else the message."""
    if isinstance(cmd, cmds.CommandInt | cmds.CommandLong):
        return command_name(cmd.command), int(cmd.command)
    return _MESSAGE_NAMES.get(type(cmd), type(cmd).__name__), _MESSAGE_IDS.get(type(cmd), 0)


def _r(values: Iterable[float] | None, digits: int = 3) -> list[float] | None:
    return None if values is None else [round(float(v), digits) for v in values]


def _offer_identity(offer: ProtocolOffer) -> tuple[str | None, str | None, int | None]:
    """(key_id, link, version) an offer claims, read without validating it."""
    doc = offer.document
    if not isinstance(doc, Mapping):
        return None, None, None
    key_id = None
    if doc.get("schema") == SIGNED_SCHEMA:
        key_id = doc.get("key_id") if isinstance(doc.get("key_id"), str) else None
        doc = doc.get("payload")
        if not isinstance(doc, Mapping):
            return key_id, None, None
    link, version = doc.get("link"), doc.get("version")
    return (
        key_id,
        link if isinstance(link, str) else None,
        version if isinstance(version, int) and not isinstance(version, bool) else None,
    )


def _v3(v: Vec3 | None) -> str:
    return "null" if v is None else f"[{v[0]:.3f},{v[1]:.3f},{v[2]:.3f}]"


def _v4(v: Vec3 | None) -> str:
    return "null" if v is None else f"[{v[0]:.4f},{v[1]:.4f},{v[2]:.4f}]"


def _v2(v: Vec3 | None) -> str:
    return "null" if v is None else f"[{v[0]:.2f},{v[1]:.2f},{v[2]:.2f}]"


def _finite_sum(now_s: float, tel: OwnTelemetry, out: Outputs, g: Guidance | None) -> bool:
    """Whether every number of a sample is finite (their sum is, unless one is not)."""
    total = now_s + tel.lat_deg + tel.lon_deg + tel.alt_m + tel.t_s + sum(tel.vel_ned_mps)
    if out.q_link_m is not None:
        total += sum(out.q_link_m)
    if out.p_link_mps is not None:
        total += sum(out.p_link_mps)
    if g is not None:
        total += g.speed_mps + g.course_deg + g.climb_mps + g.alt_m + sum(g.accel_ned_mps2)
    return math.isfinite(total)


def _sample_record(
    before: ExecutorState, after: ExecutorState, out: Outputs, now_s: float, sent: bool
) -> Record:
    """The ``sample`` record as a dict (its writer turns a NaN into null)."""
    tel = after.telemetry
    assert tel is not None
    g = out.guidance
    setpoint = None
    if g is not None:
        setpoint = {"speed_mps": g.speed_mps, "course_deg": g.course_deg,
                    "climb_mps": g.climb_mps, "alt_m": g.alt_m}  # fmt: skip
    return {
        "kind": "sample", "t": now_s, "phase": str(after.phase), "link": after.link_id,
        "lat_deg": tel.lat_deg, "lon_deg": tel.lon_deg, "alt_m": tel.alt_m,
        "age_s": now_s - tel.t_s, "vel_ned_mps": _r(tel.vel_ned_mps), "q_m": _r(out.q_link_m),
        "p_mps": _r(out.p_link_mps), "u_ned_mps2": _r(None if g is None else g.accel_ned_mps2),
        "setpoint": setpoint, "sent": sent, "held": after.held_steps != before.held_steps,
    }  # fmt: skip


def _reason_of(before: ExecutorState, after: ExecutorState) -> str:
    """Why the phase changed, from the two states (the executor's own words are in ``log``)."""
    to = after.phase
    if to is Phase.FAILSAFE:
        return f"{after.failsafe_kind}: {after.failsafe_reason}"
    if to is Phase.ENTERING:
        return f"telemetry, armed, route {','.join(after.route)}, protocol for {after.link_id}"
    if to is Phase.FOLLOWING and before.phase is Phase.TRANSITION:
        return f"inside {after.link_id} only (left {before.from_link_id})"
    if to is Phase.FOLLOWING:
        return f"inside the tube of {after.link_id}"
    if to is Phase.TRANSITION:
        return f"inside the junction of {after.from_link_id} and {after.link_id}"
    if to is Phase.EXITED:
        return f"past the exit of {after.link_id}"
    return str(to)


class Recorder:
    """Turns one executor run into flight-log records (see the module docstring).

    Parameters
    ----------
    emit : callable
        ``emit(record, urgent)``; urgent records must reach the disk at once.
    context : dict
        Shared with the writer, which repeats it in the header of every rotated file: the
        autopilot met and the protocols flown, so a later file reads on its own.
    sample_period_s, period_s : float
        Executor-clock periods of the samples and of the neighbour and command tallies, s.
    """

    def __init__(
        self,
        emit: Emit,
        context: dict[str, Any] | None = None,
        *,
        sample_period_s: float = 0.1,
        period_s: float = 1.0,
    ) -> None:
        self.emit = emit
        self.context: dict[str, Any] = {} if context is None else context
        self.context.setdefault("protocols", {})
        self.sample_period_s = sample_period_s
        self.period_s = period_s
        self._next_sample_s = -math.inf  # due times a period apart: the rate holds on average
        self._last_period_s = -math.inf
        self._sent: dict[str, int] = {}
        self._acks: dict[str, dict[str, int]] = {}
        self._setpoint_commands: set[int] = set()
        self._json_ids: dict[str, str] = {}  # link id -> its JSON string

    # ------------------------------------------------------------------------- events
    def autopilot(
        self, now_s: float, kind: str, endpoint: str, envelope: Mapping[str, float] | None
    ) -> None:
        """The autopilot met (after its HEARTBEAT and parameters)."""
        info = {"autopilot": kind, "endpoint": endpoint, "envelope": envelope}
        self.context.update(info)
        self.emit({"kind": "autopilot", "t": now_s, **info}, True)

    def step(
        self,
        before: ExecutorState,
        inputs: Inputs,
        after: ExecutorState,
        out: Outputs,
        now_s: float,
        *,
        sent: bool,
    ) -> None:
        """The records of one step: ``before`` and ``after`` are the states around
        :func:`onboard.executor.step`, ``sent`` whether its setpoints went out."""
        emit = self.emit
        covered: set[tuple[str, str]] = set()
        if inputs.protocols:
            covered |= self._protocols(before, inputs, after, out, now_s)
        if after.route != before.route:
            emit({"kind": "route", "t": now_s, "route": list(after.route)}, True)
        if after.phase is not before.phase:
            self._phase(before, after, out, now_s, by="executor")
            if after.phase is Phase.FAILSAFE:
                covered.add((after.failsafe_kind, after.failsafe_reason))
        for alert in out.alerts:
            if alert.kind == "command" or (alert.kind, alert.reason) in covered:
                continue  # a refused ACK (an "ack" record) or a failsafe already written
            emit({"kind": "alert", "t": now_s, "alert": alert.kind, "reason": alert.reason,
                  "link": alert.link}, False)  # fmt: skip
        if now_s >= self._next_sample_s:
            self._sample(before, after, out, now_s, sent)
        if now_s - self._last_period_s >= self.period_s:
            self._periodic(after, now_s)

    def command(self, cmd: cmds.AutopilotCommand, now_s: float, request: str = "") -> None:
        """A command that is not a setpoint (a mode change, a stream request)."""
        name, number = describe_command(cmd)
        record: Record = {"kind": "command", "t": now_s, "name": name, "command": number}
        if request:
            record["request"] = request
        if isinstance(cmd, cmds.CommandLong):
            record["params"] = _r(cmd.params, 4)
        self.emit(record, False)

    def setpoints(self, commands: Iterable[cmds.AutopilotCommand]) -> None:
        """Setpoint commands sent: counted, written in the next tally."""
        for cmd in commands:
            if isinstance(cmd, cmds.CommandInt | cmds.CommandLong):
                name = command_name(cmd.command)
                self._setpoint_commands.add(int(cmd.command))
            else:
                name = _MESSAGE_NAMES.get(type(cmd), type(cmd).__name__)
            self._sent[name] = self._sent.get(name, 0) + 1

    def acks(self, acks: Iterable[CommandAck], now_s: float) -> None:
        """ACKs received: a setpoint's accepted one is counted, every other one written."""
        for ack in acks:
            name = command_name(ack.command)
            if ack.accepted and ack.command in self._setpoint_commands:
                by_result = self._acks.setdefault(name, {})
                by_result["ACCEPTED"] = by_result.get("ACCEPTED", 0) + 1
                continue
            if ack.command in self._setpoint_commands:
                by_result = self._acks.setdefault(name, {})
                key = result_name(ack.result)
                by_result[key] = by_result.get(key, 0) + 1
            self.emit({"kind": "ack", "t": ack.t_s, "name": name, "command": ack.command,
                       "result": result_name(ack.result), "accepted": ack.accepted},
                      not ack.accepted)  # fmt: skip

    def handed_back(
        self,
        before: ExecutorState,
        after: ExecutorState,
        kind: str,
        why: str,
        action: str,
        now_s: float,
    ) -> None:
        """The runner handed back (``kind`` watchdog or shutdown): a failsafe outside the step."""
        self._phase(before, after, None, now_s, by="runner", kind=kind, reason=why, action=action)

    def stop(self, state: ExecutorState, why: str, now_s: float) -> None:
        """The run ends: the last tallies, then a ``stop`` record."""
        self._periodic(state, now_s)
        self.emit({"kind": "stop", "t": now_s, "reason": why, "phase": str(state.phase),
                   "held_steps": state.held_steps}, True)  # fmt: skip

    # ------------------------------------------------------------------------- pieces
    def _protocols(
        self, before: ExecutorState, inputs: Inputs, after: ExecutorState, out: Outputs,
        now_s: float,
    ) -> set[tuple[str, str]]:  # fmt: skip
        covered: set[tuple[str, str]] = set()
        old, new = before.cache.links, after.cache.links
        for link_id, link in new.items():
            if old.get(link_id) is link:
                continue
            source, key_id = "", None
            for o in inputs.protocols:
                k, claimed_link, claimed_version = _offer_identity(o)
                if claimed_link == link_id and claimed_version == link.version:
                    source, key_id = o.key, k
            was = old.get(link_id)
            record = {
                "kind": "protocol", "t": now_s, "link": link_id, "version": link.version,
                "was": None if was is None else was.version, "source": source, "key_id": key_id,
                "v_hat_mps": _r(link.v_hat_mps), "valid_until_unix_s": link.valid_until_unix_s,
            }  # fmt: skip
            self.context["protocols"][link_id] = {"version": link.version,
                                                  "v_hat_mps": record["v_hat_mps"]}  # fmt: skip
            self.emit(record, True)
        for alert in out.alerts:
            if alert.kind != "protocol":
                continue
            for o in inputs.protocols:
                if o.key and o.key in alert.reason:
                    key_id, claimed, version = _offer_identity(o)
                    reason = alert.reason.split("previous kept: ", 1)[-1]
                    self.emit({"kind": "protocol_refused", "t": now_s, "source": o.key,
                               "key_id": key_id, "link": claimed, "version": version,
                               "reason": reason}, True)  # fmt: skip
                    covered.add((alert.kind, alert.reason))
                    break
        return covered

    def _phase(
        self,
        before: ExecutorState,
        after: ExecutorState,
        out: Outputs | None,
        now_s: float,
        *,
        by: str,
        kind: str = "",
        reason: str = "",
        action: str = "",
    ) -> None:
        link = after.link_id or before.link_id
        record: Record = {"kind": "phase", "t": now_s, "from": str(before.phase),
                          "to": str(after.phase), "link": link,
                          "reason": reason or _reason_of(before, after)}  # fmt: skip
        if out is not None and out.log:
            record["log"] = [line.text for line in out.log]
        self.emit(record, True)
        if after.phase is Phase.FAILSAFE:
            if out is not None:
                action = "" if out.mode_request is None else str(out.mode_request)
            self.emit({"kind": "failsafe", "t": now_s,
                       "failsafe": kind or after.failsafe_kind,
                       "reason": reason or after.failsafe_reason, "action": action or None,
                       "link": before.link_id, "by": by}, True)  # fmt: skip

    def _sample(
        self, before: ExecutorState, after: ExecutorState, out: Outputs, now_s: float, sent: bool
    ) -> None:
        """A ``sample`` record, formatted here rather than by ``json.dumps`` (the one record
        of every other step: this is most of the recorder's cost)."""
        tel = after.telemetry
        if tel is None:
            return
        due = self._next_sample_s + self.sample_period_s
        self._next_sample_s = due if due > now_s else now_s + self.sample_period_s
        g: Guidance | None = out.guidance
        sp = "null"
        if g is not None:
            sp = (f'{{"speed_mps":{g.speed_mps:.3f},"course_deg":{g.course_deg:.2f},'
                  f'"climb_mps":{g.climb_mps:.3f},"alt_m":{g.alt_m:.2f}}}')  # fmt: skip
        numbers = (
            f'"lat_deg":{tel.lat_deg:.7f},"lon_deg":{tel.lon_deg:.7f},"alt_m":{tel.alt_m:.2f},'
            f'"age_s":{now_s - tel.t_s:.3f},"vel_ned_mps":{_v3(tel.vel_ned_mps)},'
            f'"q_m":{_v2(out.q_link_m)},"p_mps":{_v3(out.p_link_mps)},'
            f'"u_ned_mps2":{_v4(None if g is None else g.accel_ned_mps2)},"setpoint":{sp}'
        )
        if not _finite_sum(now_s, tel, out, g):  # a NaN or an infinity: the careful way
            self.emit(_sample_record(before, after, out, now_s, sent), False)
            return
        link = self._json_ids.get(after.link_id)
        if link is None:
            link = self._json_ids[after.link_id] = json.dumps(after.link_id)
        held = after.held_steps != before.held_steps
        flags = f'"sent":{"true" if sent else "false"},"held":{"true" if held else "false"}'
        self.emit(f'{{"kind":"sample","t":{now_s!r},"phase":"{after.phase.value}","link":{link},'
                  f"{numbers},{flags}}}", False)  # fmt: skip

    def _periodic(self, state: ExecutorState, now_s: float) -> None:
        period = now_s - self._last_period_s
        self._last_period_s = now_s
        keys = sorted(state.neighbours.entries)
        self.emit({"kind": "neighbours", "t": now_s, "count": len(keys),
                   "ids": keys[:MAX_IDS]}, False)  # fmt: skip
        if self._sent or self._acks:
            self.emit({"kind": "commands", "t": now_s,
                       "period_s": round(period, 3) if math.isfinite(period) else None,
                       "sent": self._sent, "acks": self._acks}, False)  # fmt: skip
            self._sent, self._acks = {}, {}
