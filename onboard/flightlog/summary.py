"""A flight condensed: time in each phase, speed and course errors, refusals, failsafes.

Pure: :func:`summarise` takes a read :class:`~onboard.flightlog.reader.FlightLog` and
returns a :class:`Summary`; :func:`format_summary` makes the text ``skylane log`` prints.

The errors, from the ``sample`` records (10 Hz):

- against the protocol (phases FOLLOWING and TRANSITION, where the link's law is flown):
  speed error ``|p| - |v_hat|`` (the speed C1 bounds) and course error, the angle from
  ``v_hat`` to the horizontal link-frame velocity ``p``;
- against the guidance setpoint (every sample with one): ground speed minus the speed
  setpoint and ground course minus the course setpoint. The setpoint is where the vehicle
  should be ``lead_s`` (1 s) later, so these include the autopilot's lag. A course needs a
  speed: samples under 1 m/s ground speed (a hovering copter) have none.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from onboard.flightlog.reader import FlightLog
from onboard.flightlog.schema import PROTOCOL_PHASES

#: the series of :attr:`Summary.series`, one value per sample (None where not defined)
SERIES = ("t", "phase", "speed", "v_hat", "speed_set", "course_err", "course_err_set", "u")
#: below this ground speed a course is not defined (m/s)
MIN_COURSE_SPEED_MPS = 1.0


@dataclass(frozen=True)
class Stats:
    """Statistics of one error series (unit of the series)."""

    n: int
    mean: float
    rms: float
    p95_abs: float
    max_abs: float

    @staticmethod
    def of(values: Sequence[float]) -> Stats | None:
        if not values:
            return None
        a = np.asarray(values, dtype=float)
        return Stats(len(a), float(a.mean()), float(np.sqrt(np.mean(a * a))),
                     float(np.percentile(np.abs(a), 95)), float(np.abs(a).max()))  # fmt: skip


@dataclass
class Summary:
    """What ``skylane log`` reports of one flight. Times are executor-clock seconds."""

    header: dict[str, Any]
    files: int
    records: int
    t0_s: float
    t1_s: float
    phase_s: dict[str, float] = field(default_factory=dict)
    phases: list[tuple[float, str, str, str]] = field(default_factory=list)  # t, from, to, why
    protocols: list[dict[str, Any]] = field(default_factory=list)
    refused: list[dict[str, Any]] = field(default_factory=list)
    nacks: dict[str, int] = field(default_factory=dict)  # "NAME RESULT" -> count
    failsafes: list[dict[str, Any]] = field(default_factory=list)
    sent: dict[str, int] = field(default_factory=dict)
    acked: int = 0
    neighbours_max: int = 0
    neighbour_ids: set[str] = field(default_factory=set)
    speed_vs_protocol: Stats | None = None
    course_vs_protocol: Stats | None = None
    speed_vs_setpoint: Stats | None = None
    course_vs_setpoint: Stats | None = None
    accel: Stats | None = None  # |u|
    stop: dict[str, Any] | None = None
    autopilot: str = ""  # the autopilot met ("": never met)
    notes: list[str] = field(default_factory=list)
    # the series for a plot: t, phase, speed |p|, |v_hat|, speed setpoint, course errors, |u|
    series: dict[str, list[Any]] = field(default_factory=dict)


def wrap_deg(angle: float) -> float:
    """``angle`` into [-180, 180) degrees."""
    return (angle + 180.0) % 360.0 - 180.0


def _norm(v: Iterable[float]) -> float:
    return math.sqrt(sum(x * x for x in v))


def summarise(flight: FlightLog) -> Summary:
    """Condense one flight (see the module docstring)."""
    recs = flight.records
    t0 = float(recs[0]["t"])
    s = Summary(flight.header, len(flight.files), len(recs), t0, float(recs[-1]["t"]),
                notes=list(flight.notes))  # fmt: skip
    v_hat: dict[str, list[float]] = {
        k: v["v_hat_mps"] for k, v in flight.header.get("protocols", {}).items()
    }
    phase, since = _first_phase(recs), t0
    speed_p: list[float] = []
    course_p: list[float] = []
    speed_s: list[float] = []
    course_s: list[float] = []
    accel: list[float] = []
    series: dict[str, list[Any]] = {k: [] for k in SERIES}
    for r in recs:
        kind, t = r["kind"], float(r["t"])
        if kind == "phase":
            s.phase_s[phase] = s.phase_s.get(phase, 0.0) + max(0.0, t - since)
            phase, since = r["to"], t
            s.phases.append((t, r["from"], r["to"], r["reason"]))
        elif kind == "protocol":
            s.protocols.append(r)
            v_hat[r["link"]] = r["v_hat_mps"]
        elif kind == "protocol_refused":
            s.refused.append(r)
        elif kind == "ack" and not r["accepted"]:
            key = f"{r['name']} {r['result']}"
            s.nacks[key] = s.nacks.get(key, 0) + 1
        elif kind == "ack":
            s.acked += 1
        elif kind == "failsafe":
            s.failsafes.append(r)
        elif kind == "command":
            s.sent[r["name"]] = s.sent.get(r["name"], 0) + 1
        elif kind == "commands":
            for name, n in r["sent"].items():
                s.sent[name] = s.sent.get(name, 0) + int(n)
            for by_result in r["acks"].values():
                s.acked += int(by_result.get("ACCEPTED", 0))
        elif kind == "neighbours":
            s.neighbours_max = max(s.neighbours_max, int(r["count"]))
            s.neighbour_ids.update(r["ids"])
        elif kind == "stop":
            s.stop = r
        elif kind == "autopilot":
            s.autopilot = str(r["autopilot"])
        elif kind == "sample":
            _sample(r, t, v_hat, series, speed_p, course_p, speed_s, course_s, accel)
    s.phase_s[phase] = s.phase_s.get(phase, 0.0) + max(0.0, s.t1_s - since)
    s.speed_vs_protocol, s.course_vs_protocol = Stats.of(speed_p), Stats.of(course_p)
    s.speed_vs_setpoint, s.course_vs_setpoint = Stats.of(speed_s), Stats.of(course_s)
    s.accel = Stats.of(accel)
    s.series = series
    return s


def _first_phase(recs: list[dict[str, Any]]) -> str:
    """The phase at the log's start: the first phase change's ``from`` (or a sample's)."""
    for r in recs:
        if r["kind"] == "phase":
            return str(r["from"])
        if r["kind"] == "sample":
            return str(r["phase"])
    return "WAITING"


def _sample(
    r: dict[str, Any],
    t: float,
    v_hat: dict[str, list[float]],
    series: dict[str, list[Any]],
    speed_p: list[float],
    course_p: list[float],
    speed_s: list[float],
    course_s: list[float],
    accel: list[float],
) -> None:
    vn, ve, _ = r["vel_ned_mps"]
    ground = math.hypot(vn, ve)
    p, vh, sp, u = r["p_mps"], v_hat.get(r["link"]), r["setpoint"], r["u_ned_mps2"]
    row: dict[str, Any] = dict.fromkeys(series)
    row.update(t=t, phase=r["phase"], speed=ground)
    if p is not None and vh is not None and r["phase"] in PROTOCOL_PHASES:
        speed_p.append(_norm(p) - _norm(vh))
        row["speed"], row["v_hat"] = _norm(p), _norm(vh)
        if math.hypot(p[0], p[1]) >= MIN_COURSE_SPEED_MPS:
            err = wrap_deg(math.degrees(math.atan2(p[1], p[0]) - math.atan2(vh[1], vh[0])))
            course_p.append(err)
            row["course_err"] = err
    if sp is not None:
        speed_s.append(ground - sp["speed_mps"])
        row["speed_set"] = sp["speed_mps"]
        if ground >= MIN_COURSE_SPEED_MPS:
            err = wrap_deg(math.degrees(math.atan2(ve, vn)) - sp["course_deg"])
            course_s.append(err)
            row["course_err_set"] = err
    if u is not None:
        accel.append(_norm(u))
        row["u"] = _norm(u)
    for key, value in row.items():
        series[key].append(value)


def _stats_line(label: str, st: Stats | None, unit: str, digits: int = 2) -> str:
    if st is None:
        return f"  {label}: no samples"
    d = digits
    return (f"  {label}: mean {st.mean:+.{d}f} {unit}, rms {st.rms:.{d}f}, 95% |.| <= "
            f"{st.p95_abs:.{d}f}, max |.| {st.max_abs:.{d}f} ({st.n} samples)")  # fmt: skip


def format_summary(s: Summary) -> str:
    """The text ``skylane log`` prints (times relative to the log's first record)."""
    h = s.header
    out = [
        f"flight {h.get('flight')}: vehicle {h.get('vehicle')}, network {h.get('network')}, "
        f"autopilot {s.autopilot or h.get('autopilot') or 'not met'}",
        f"  {s.files} file(s), {s.records} records, {s.t1_s - s.t0_s:.1f} s of executor time "
        f"from {_utc(s.t0_s)}",
        "time in each phase: " + (", ".join(
            f"{k} {v:.1f} s" for k, v in s.phase_s.items() if v > 0 or k == "WAITING") or "-"),
    ]  # fmt: skip
    for t, frm, to, why in s.phases:
        out.append(f"  +{t - s.t0_s:7.2f} s  {frm} -> {to}: {why}")
    for p in s.protocols:
        key = f", key {p['key_id']}" if p.get("key_id") else ", unsigned"
        out.append(f"protocol {p['link']} v{p['version']} adopted at +{p['t'] - s.t0_s:.2f} s"
                   f"{key} (v_hat {p['v_hat_mps']} m/s)")  # fmt: skip
    out.append("errors against the protocol's v_hat (FOLLOWING, TRANSITION):")
    out.append(_stats_line("speed |p| - |v_hat|", s.speed_vs_protocol, "m/s"))
    out.append(_stats_line("course from v_hat", s.course_vs_protocol, "deg"))
    out.append("errors against the guidance setpoint (1 s ahead, so with the autopilot's lag):")
    out.append(_stats_line("ground speed - setpoint", s.speed_vs_setpoint, "m/s"))
    out.append(_stats_line("ground course - setpoint", s.course_vs_setpoint, "deg"))
    out.append(_stats_line("APF acceleration |u|", s.accel, "m/s^2", 3).replace("+", ""))
    sent = ", ".join(f"{k} {v}" for k, v in sorted(s.sent.items())) or "none"
    out.append(f"commands sent: {sent}; ACKs accepted {s.acked}")
    ids = ", ".join(sorted(s.neighbour_ids)[:12]) + (" ..." if len(s.neighbour_ids) > 12 else "")
    out.append(f"neighbours: up to {s.neighbours_max} at once ({ids or 'none'})")
    refusals = len(s.refused) + sum(s.nacks.values())
    out.append(f"refusals: {refusals}" + ("" if refusals else " (none)"))
    for r in s.refused:
        key = f" key {r['key_id']}" if r.get("key_id") else ""
        out.append(f"  +{r['t'] - s.t0_s:7.2f} s  protocol from {r['source']}{key} refused: "
                   f"{r['reason']}")  # fmt: skip
    for k, n in sorted(s.nacks.items()):
        out.append(f"  command {k} x{n}")
    out.append(f"failsafes: {len(s.failsafes)}" + ("" if s.failsafes else " (none)"))
    for f in s.failsafes:
        action = f"; handed back with {f['action']}" if f.get("action") else ""
        out.append(f"  +{f['t'] - s.t0_s:7.2f} s  {f['failsafe']} ({f['by']}): {f['reason']}"
                   f"{action}")  # fmt: skip
    if s.stop is not None:
        out.append(f"stopped at +{s.stop['t'] - s.t0_s:.2f} s: {s.stop['reason']} "
                   f"(in {s.stop['phase']})")  # fmt: skip
    else:
        out.append("no stop record: the run did not end cleanly (killed, crashed or still "
                   "running); the log ends at its last flushed record")  # fmt: skip
    out += [f"note: {n}" for n in s.notes]
    return "\n".join(out)


def _utc(t_s: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t_s))
