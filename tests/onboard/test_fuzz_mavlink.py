"""Fuzzing the executor's MAVLink input path: datagrams -> TelemetryStore -> step -> setpoints.

Bytes enter where the UDP socket hands them over (``_Datagram.datagram_received``, no socket
needed) into a :class:`MavlinkLink` whose transport records what it sends; a production
:class:`Runner` (``build_runner``, no Zenoh) flies the paper's link with it. Between valid
telemetry of a vehicle inside the tube the fuzz feeds (a) every message the executor reads
(and a few it does not), fields over their whole C range, from the autopilot and from wrong
sysids/compids, MAVLink 1 and 2; (b) random bytes and broken frames. Properties: nothing
raises; what the store holds is finite and physically possible (out-of-range values are
*rejected* and counted in ``bad_frames``, never clipped); every setpoint is finite and
within the link's speed window; a valid datagram after garbage is decoded.
``SKYLANE_FUZZ=long`` (``make fuzz``) feeds >= 5 x 10^4 frames here.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from mavlink_fuzz_kit import FRAMES, LONG, fuzz_settings, garbage, mav, message, pack

from onboard.autopilot.adapters import Adapter, AdapterMemo, envelope_from_params
from onboard.autopilot.mavlink_io import MavlinkLink, _Datagram
from onboard.autopilot.telemetry import TelemetryStore
from onboard.config import RunnerConfig
from onboard.protocol_cache import ProtocolCache
from onboard.runner import Runner
from onboard.startup import build_runner
from onboard.state import COMMANDING, Phase
from onboard.types import (
    AIRSPEED_RANGE_MPS,
    ALT_RANGE_M,
    AutopilotKind,
    Guidance,
    ImpossibleValue,
    NeighbourObservation,
    OwnTelemetry,
    SpeedEnvelope,
)
from protocols import parse_link
from protocols.document.frames import link_to_geodetic
from protocols.wire.endpoints import parse_endpoint

ROOT = Path(__file__).resolve().parents[2]
DOC = json.loads((ROOT / "examples" / "paper-link.json").read_text())
LINK = parse_link(DOC)
CACHE = ProtocolCache(MappingProxyType({LINK.link_id: LINK}))
T0 = 1_765_600_000.0
SHARE = 50_000  # the long run's share of the 10^5 frames (tests/sitl/test_fuzz_server.py: rest)
EXAMPLES = 500 if LONG else 25
EVENTS = 40  # per example: 20..40 (the long run: 10^4 steps and 5 x 10^4 frames in all)
pytestmark = pytest.mark.timeout(3600 if LONG else 120)

#: (MAV_TYPE, MAV_AUTOPILOT, custom_mode of the engage mode) of each autopilot
HEARTBEATS = {
    AutopilotKind.ARDUPLANE: (1, 3, 15),
    AutopilotKind.ARDUCOPTER: (2, 3, 4),
    AutopilotKind.PX4_MC: (2, 12, 6 << 16),
    AutopilotKind.PX4_FW: (1, 12, 6 << 16),
}
ENVELOPES = {
    AutopilotKind.ARDUPLANE: {"AIRSPEED_MIN": 9.0, "AIRSPEED_MAX": 22.0},
    AutopilotKind.PX4_FW: {"FW_AIRSPD_MIN": 10.0, "FW_AIRSPD_MAX": 20.0},
}
ARMED = mav.MAV_MODE_FLAG_SAFETY_ARMED | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
#: what the executor reads, then what an autopilot also streams (must change nothing)
CONSUMED = [
    mav.MAVLink_heartbeat_message,
    mav.MAVLink_global_position_int_message,
    mav.MAVLink_attitude_message,
    mav.MAVLink_vfr_hud_message,
    mav.MAVLink_command_ack_message,
    mav.MAVLink_adsb_vehicle_message,
    mav.MAVLink_obstacle_distance_3d_message,
    mav.MAVLink_param_value_message,
]
OTHERS = [
    mav.MAVLink_sys_status_message,
    mav.MAVLink_home_position_message,
    mav.MAVLink_statustext_message,
    mav.MAVLink_extended_sys_state_message,
    mav.MAVLink_gps_raw_int_message,
    mav.MAVLink_local_position_ned_message,
    mav.MAVLink_battery_status_message,
    mav.MAVLink_command_long_message,
    mav.MAVLink_set_position_target_global_int_message,
]


def _geodetic(q: tuple[float, float, float]) -> tuple[float, float, float]:
    lat, lon, alt = link_to_geodetic(np.array([q]), LINK)
    return float(lat[0]), float(lon[0]), float(alt[0])


def position_frame(q: tuple[float, float, float], sysid: int = 1) -> bytes:
    lat, lon, alt = _geodetic(q)
    msg = mav.MAVLink_global_position_int_message(
        0, round(lat * 1e7), round(lon * 1e7), round(alt * 1e3), 0, 0, 1000, 0, 9000
    )  # 10 m/s east along the link's axis
    return pack(msg, sysid, 1)


class Bench:
    """One executor beside one fuzzed autopilot, on a simulated clock."""

    def __init__(self, kind: AutopilotKind) -> None:
        self.kind = kind
        self.now_s = T0
        self.cfg = RunnerConfig(
            mavlink="udpout://127.0.0.1:9", vehicle="uav1", network="purdue-demo",
            route=("L1",), autopilot=kind, zenoh=False,
        )  # fmt: skip
        self.sent: list[bytes] = []
        # the frames are recorded (sink), nothing is sent
        self.link = MavlinkLink(parse_endpoint(self.cfg.mavlink), clock=self.clock,
                                kind_override=kind, sink=self.sendto)  # fmt: skip
        self.protocol = _Datagram(self.link)
        self.out_parser = mav.MAVLink(None)
        ap_type, autopilot, engage = HEARTBEATS[kind]
        self.heartbeat = pack(
            mav.MAVLink_heartbeat_message(ap_type, autopilot, ARMED, engage, 4, 3), 1, 1
        )
        self.feed(self.heartbeat)
        for name, value in ENVELOPES.get(kind, {}).items():
            self.feed(pack(mav.MAVLink_param_value_message(name.encode(), value, 9, 2, 0), 1, 1))
        self.feed(self.position())
        self.runner = self.new_runner()

    def clock(self) -> float:
        return self.now_s

    def sendto(self, data: bytes, addr: Any = None) -> None:
        self.sent.append(bytes(data))

    def new_runner(self) -> Runner:
        runner = build_runner(self.cfg, self.link, None, clock=self.clock)
        runner.state = replace(runner.state, cache=CACHE)  # as if offered (and parsed) once
        return runner

    def position(self) -> bytes:
        return position_frame((100.0 + 10.0 * (self.now_s - T0), 0.0, 0.0))

    def feed(self, data: bytes) -> None:
        self.protocol.datagram_received(data, ("127.0.0.1", 14550))

    def tick(self, dt_s: float) -> Any:
        self.now_s += dt_s
        if self.runner.state.phase in (Phase.FAILSAFE, Phase.EXITED):
            self.runner = self.new_runner()  # fly again, to keep the commanding path fuzzed
        out = self.runner.tick()
        sent, self.sent = self.sent, []
        for data in sent:
            msgs = self.out_parser.parse_buffer(data) or []
            assert [m.get_type() for m in msgs if m.get_type() == "BAD_DATA"] == []
            for m in msgs:
                check_setpoint(m, self.kind)
        return out


def speed_window_hi() -> float:
    return LINK.v_max_mps


def check_setpoint(m: Any, kind: AutopilotKind) -> None:
    """An outgoing message: finite, in range, within the link's speeds and the envelope."""
    for name, ctype in zip(m.fieldnames, m.fieldtypes, strict=True):
        if ctype in ("float", "double"):
            value = getattr(m, name)
            for v in value if isinstance(value, list) else [value]:  # q of SET_ATTITUDE_TARGET
                assert math.isfinite(v), (m, name)
    t = m.get_type()
    hi = speed_window_hi()
    env = ENVELOPES.get(kind)
    if t == "SET_POSITION_TARGET_LOCAL_NED":
        assert math.hypot(m.vx, m.vy, m.vz) <= hi * (1 + 1e-6), m
    elif t == "SET_POSITION_TARGET_GLOBAL_INT":
        assert abs(m.lat_int) <= 90e7 and abs(m.lon_int) <= 180e7, m
        assert math.hypot(m.vx, m.vy) <= hi * (1 + 1e-6), m
    elif t == "COMMAND_INT" and m.command == 43000:
        assert env is not None
        assert env["AIRSPEED_MIN"] - 1e-4 <= m.param2 <= env["AIRSPEED_MAX"] + 1e-4, m
    elif t == "COMMAND_INT" and m.command == 43002:
        assert 0.0 <= m.param2 < 360.0, m
    elif t == "SET_ATTITUDE_TARGET":  # PX4 fixed-wing, until OFFBOARD: a unit quaternion
        assert math.isclose(math.hypot(*m.q), 1.0, rel_tol=1e-6) and 0.0 <= m.thrust <= 1.0, m
    elif t == "PARAM_SET":
        assert env is not None
        assert env["FW_AIRSPD_MIN"] - 1e-4 <= m.param_value <= env["FW_AIRSPD_MAX"] + 1e-4, m


def check_store(s: TelemetryStore) -> None:
    """What the decoder keeps is finite and physically possible."""
    t = s.telemetry
    if t is not None:
        assert abs(t.lat_deg) <= 90.0 and abs(t.lon_deg) <= 180.0, t
        assert all(math.isfinite(v) for v in (t.alt_m, *t.vel_ned_mps)), t
        assert t.airspeed_mps is None or 0.0 <= t.airspeed_mps < 1e3, t
    if s.attitude_rad is not None:
        assert all(math.isfinite(v) for v in s.attitude_rad), s.attitude_rad
    assert s.airspeed_mps is None or 0.0 <= s.airspeed_mps < 1e3, s.airspeed_mps
    for n in s.neighbours:
        for v in (n.lat_deg, n.lon_deg, n.alt_m, *(n.vel_ned_mps or ()), *(n.rel_ned_m or ())):
            assert v is None or math.isfinite(v), n
        assert n.lat_deg is None or abs(n.lat_deg) <= 90.0, n
        assert n.lon_deg is None or abs(n.lon_deg) <= 180.0, n


def check_guidance(out: Any, store: TelemetryStore) -> None:
    g = out.guidance
    if g is None:
        return
    values = (*g.accel_ned_mps2, *g.vel_ned_mps, g.speed_mps, g.course_deg, g.turn_rate_rps,
              g.climb_mps, g.alt_m, g.lat_deg, g.lon_deg)  # fmt: skip
    assert all(math.isfinite(v) for v in values), g
    assert g.speed_mps <= speed_window_hi() * (1 + 1e-9), g
    t = store.telemetry  # built from the (validated) telemetry the store holds
    assert t is not None and (g.lat_deg, g.lon_deg) == (t.lat_deg, t.lon_deg)


# ------------------------------------------------------------------ strategies
SENDERS = st.sampled_from([(1, 1), (1, 1), (1, 1), (2, 1), (1, 0), (1, 190), (255, 190), (0, 0)])
NEAR_LAT = st.integers(round(40.42 * 1e7), round(40.43 * 1e7))
NEAR_LON = st.integers(round(-86.93 * 1e7), round(-86.91 * 1e7))
NEAR = {  # plausible positions with wild everything else, so the deeper paths are reached
    "GLOBAL_POSITION_INT": {"lat": NEAR_LAT, "lon": NEAR_LON},
    "ADSB_VEHICLE": {
        "lat": NEAR_LAT,
        "lon": NEAR_LON,
        "flags": st.integers(0, 0x1FF),
        "tslc": st.integers(0, 3),
    },
    "OBSTACLE_DISTANCE_3D": {"frame": st.sampled_from([1, 12, 12, 0, 8])},
    "HEARTBEAT": {"type": st.sampled_from([1, 2]), "autopilot": st.sampled_from([3, 12])},
}


def _structured() -> st.SearchStrategy[bytes]:
    choices = []
    for cls in CONSUMED + OTHERS:
        choices.append(message(cls))
        near = NEAR.get(cls.msgname)
        if near:
            choices.append(message(cls, **near))
    msgs = st.one_of(*choices)
    return st.builds(lambda m, who, v1: pack(m, *who, v1=v1), msgs, SENDERS, st.booleans())


STRUCTURED = _structured()
VALID = st.sampled_from(["position", "heartbeat", "attitude", "vfr_hud"])


def _valid(bench: Bench, which: str) -> bytes:
    if which == "position":
        return bench.position()
    if which == "heartbeat":
        return bench.heartbeat
    if which == "attitude":
        return pack(mav.MAVLink_attitude_message(0, 0.05, 0.02, 1.57, 0, 0, 0), 1, 1)
    return pack(mav.MAVLink_vfr_hud_message(12.0, 10.0, 90, 50, 200.0, 0.0), 1, 1)


EVENT = st.one_of(
    st.tuples(st.just("valid"), VALID),
    st.tuples(st.just("structured"), STRUCTURED),
    st.tuples(st.just("bytes"), garbage(STRUCTURED)),
    st.tuples(st.just("tick"), st.sampled_from([0.02, 0.05, 0.1])),
)


def _impossible(m: Any) -> bool:
    """Whether a message from the autopilot carries a value no aircraft can have."""
    t = m.get_type()
    if t == "GLOBAL_POSITION_INT":
        lo, hi = ALT_RANGE_M
        return abs(m.lat) > 90e7 or abs(m.lon) > 180e7 or not lo <= m.alt * 1e-3 <= hi
    if t == "ATTITUDE":
        return not all(math.isfinite(v) for v in (m.roll, m.pitch, m.yaw))
    if t == "VFR_HUD":
        return not AIRSPEED_RANGE_MPS[0] <= m.airspeed <= AIRSPEED_RANGE_MPS[1]
    return False


def feed_and_judge(bench: Bench, frame: bytes) -> None:
    """Feed one well-formed frame; an impossible value from the autopilot must be *rejected*
    (the store keeps what it had, ``bad_frames`` counts it), never clipped or kept."""
    m = mav.MAVLink(None).parse_buffer(frame)[0]
    s = bench.link.store
    judged = s.target == (m.get_srcSystem(), m.get_srcComponent()) and _impossible(m)
    before, bad = (s.telemetry, s.attitude_rad), s.bad_frames
    bench.feed(frame)
    if judged:
        assert (s.telemetry, s.attitude_rad) == before and s.bad_frames > bad, m


def run_events(bench: Bench, events: list[tuple[str, Any]]) -> None:
    for kind, value in events:
        if kind == "valid":
            bench.feed(_valid(bench, value))
            FRAMES["executor"] += 1
        elif kind == "structured":
            feed_and_judge(bench, value)
            FRAMES["executor"] += 1
        elif kind == "bytes":
            bench.feed(value[0])
            FRAMES["executor"] += value[1]
        else:
            out = bench.tick(value)
            check_guidance(out, bench.link.store)
        check_store(bench.link.store)
    # the parser resynchronises: a valid datagram after whatever came last is decoded
    count = bench.link.store.position_count
    bench.feed(bench.position())
    FRAMES["executor"] += 1
    assert bench.link.store.position_count == count + 1


@pytest.mark.parametrize("kind", list(AutopilotKind))
def test_fuzzed_mavlink_never_breaks_the_executor_or_reaches_a_setpoint(
    kind: AutopilotKind, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.CRITICAL, logger="skylane")  # failsafes log errors by design

    @fuzz_settings(EXAMPLES)
    @given(st.lists(EVENT, min_size=EVENTS // 2, max_size=EVENTS))
    def prop(events: list[tuple[str, Any]]) -> None:
        bench = Bench(kind)
        out = bench.tick(0.05)
        assert out.guidance is not None and bench.runner.state.phase in COMMANDING
        run_events(bench, events)

    prop()


@fuzz_settings(200 if LONG else 20)
@given(garbage(STRUCTURED))
def test_a_serial_stream_resynchronises_after_garbage(junk: tuple[bytes, int]) -> None:
    """On a byte stream (serial) a broken frame swallows at most its declared length
    (<= 280 B): of 12 valid 41-byte frames after it, the last 3 always decode."""
    bench = Bench(AutopilotKind.ARDUCOPTER)
    frame = position_frame((150.0, 0.0, 0.0))
    assert frame.count(0xFD) == 1 and 0xFE not in frame  # no false start inside the frame
    bench.link.feed(junk[0])
    counts = []
    for _ in range(12):
        bench.link.feed(frame)
        counts.append(bench.link.store.position_count)
    FRAMES["executor"] += junk[1] + 12
    assert counts[-1] - counts[-4] == 3, counts


def _snapshot(s: TelemetryStore) -> tuple[Any, ...]:
    return (s.telemetry, s.status, s.kind, s.target, dict(s.params), list(s.neighbours),
            list(s.acks), s.attitude_rad, s.airspeed_mps, s.position_count)  # fmt: skip


OTHER_SYSTEMS = st.integers(0, 255).filter(lambda sysid: sysid != 1)


@fuzz_settings(300 if LONG else 30)
@given(
    st.lists(
        st.tuples(st.one_of(*(message(c) for c in CONSUMED + OTHERS)), OTHER_SYSTEMS,
                  st.integers(0, 255), st.booleans()),
        min_size=1, max_size=20,
    )
)  # fmt: skip
def test_another_system_changes_nothing(msgs: list[tuple[Any, int, int, bool]]) -> None:
    """Once the autopilot is known, frames from any other sysid are ignored whatever they say
    (a component of the autopilot's own system is trusted: see the NEAR/SENDERS fuzz)."""
    bench = Bench(AutopilotKind.PX4_FW)
    before = _snapshot(bench.link.store)
    for m, sysid, compid, v1 in msgs:
        bench.feed(pack(m, sysid, compid, v1=v1))
    FRAMES["executor"] += len(msgs)
    assert _snapshot(bench.link.store) == before


# ------------------------------------------------------------------ regressions (fuzz findings)
def _fed(kind: AutopilotKind, *frames: bytes) -> tuple[Bench, list[Any]]:
    """A flying bench fed ``frames`` and fresh telemetry, then one step; the messages sent."""
    bench = Bench(kind)
    bench.tick(0.05)
    for f in frames:
        bench.feed(f)
    bench.feed(bench.position())
    bench.feed(bench.heartbeat)
    bench.now_s += 0.2
    bench.runner.tick()
    sent = [m for d in bench.sent for m in bench.out_parser.parse_buffer(d) or []]
    bench.sent.clear()
    return bench, sent


@pytest.mark.parametrize("kind", list(AutopilotKind))
def test_nan_attitude_cannot_turn_an_obstacle_into_a_nan_setpoint(kind: AutopilotKind) -> None:
    """The fuzz found ATTITUDE(roll=NaN) kept in the store. Followed by an OBSTACLE_DISTANCE_3D
    in MAV_FRAME_BODY_FRD it made the obstacle NaN: the copters were sent vx = NaN and the
    PX4 fixed-wing runner tick raised 'cannot convert float NaN to integer'. Now the ATTITUDE
    is dropped and counted."""
    attitude = pack(mav.MAVLink_attitude_message(0, math.nan, 0.0, 0.0, 0, 0, 0), 1, 1)
    obstacle = pack(
        mav.MAVLink_obstacle_distance_3d_message(0, 0, 12, 7, 15.0, 0.0, 0.0, 0.1, 100.0), 1, 1
    )
    bench, sent = _fed(kind, attitude, obstacle)
    store = bench.link.store
    assert store.attitude_rad is None and store.neighbours == []
    assert store.bad_frames == 1
    setpoints = [m for m in sent if m.get_type() != "COMMAND_LONG"]
    assert setpoints  # still flying the link, with finite numbers
    for m in setpoints:
        check_setpoint(m, kind)


@pytest.mark.parametrize(
    ("lat", "lon", "alt_mm"),
    [
        (0, 1_800_000_001, 0),  # the fuzz's find: lon 180.0000001 deg
        (900_000_001, 0, 0),
        (-(2**31), 2**31 - 1, 200_000),
        (404_237_000, -869_212_000, 2**31 - 1),  # 2147 km up
        (404_237_000, -869_212_000, -(2**31)),
    ],
)
def test_an_impossible_position_is_dropped_and_counted(lat: int, lon: int, alt_mm: int) -> None:
    bench = Bench(AutopilotKind.ARDUCOPTER)
    before = bench.link.store.telemetry
    msg = mav.MAVLink_global_position_int_message(0, lat, lon, alt_mm, 0, 0, 0, 0, 65535)
    bench.feed(pack(msg, 1, 1))
    assert bench.link.store.telemetry is before
    assert bench.link.store.bad_frames == 1


@pytest.mark.parametrize("airspeed", [-1.0, 1000.0, math.nan, math.inf, 3.4e38])
def test_an_impossible_airspeed_is_unknown_and_counted(airspeed: float) -> None:
    """Found by the fuzz: VFR_HUD airspeed -1 and 1000 m/s were kept (the fixed-wing airspeed
    target adds airspeed - ground speed; only an envelope bounded it). Now the airspeed
    becomes unknown (ground speed is used) and the frame is counted."""
    bench = Bench(AutopilotKind.ARDUPLANE)
    bench.feed(pack(mav.MAVLink_vfr_hud_message(12.0, 10.0, 90, 50, 200.0, 0.0), 1, 1))
    assert bench.link.store.airspeed_mps == 12.0
    bench.feed(pack(mav.MAVLink_vfr_hud_message(airspeed, 10.0, 90, 50, 200.0, 0.0), 1, 1))
    assert bench.link.store.airspeed_mps is None and bench.link.store.bad_frames == 1
    bench.feed(bench.position())
    assert bench.link.store.telemetry is not None
    assert bench.link.store.telemetry.airspeed_mps is None


def test_an_adsb_report_from_nowhere_is_dropped_and_counted() -> None:
    flags = mav.ADSB_FLAGS_VALID_COORDS | mav.ADSB_FLAGS_VALID_ALTITUDE
    bench = Bench(AutopilotKind.ARDUCOPTER)
    for lat, alt_mm in ((-(2**31), 200_000), (404_237_000, 2**31 - 1)):
        msg = mav.MAVLink_adsb_vehicle_message(
            0xABCDEF, lat, -869_212_000, 1, alt_mm, 0, 0, 0, b"X", 14, 1, flags, 0
        )
        bench.feed(pack(msg, 1, 1))
    assert bench.link.store.neighbours == [] and bench.link.store.bad_frames == 2


@pytest.mark.parametrize(
    "changes",
    [{"lat_deg": math.nan}, {"lon_deg": 180.5}, {"alt_m": 2e6}, {"vel_ned_mps": (0, math.inf, 0)},
     {"airspeed_mps": -1.0}, {"heading_deg": math.nan}, {"t_s": math.nan}],
)  # fmt: skip
def test_own_telemetry_refuses_impossible_values(changes: dict[str, Any]) -> None:
    fields: dict[str, Any] = {"t_s": 0.0, "lat_deg": 40.0, "lon_deg": -86.0, "alt_m": 200.0,
                              "vel_ned_mps": (0.0, 10.0, 0.0)}  # fmt: skip
    OwnTelemetry(**fields)
    with pytest.raises(ImpossibleValue):
        OwnTelemetry(**{**fields, **changes})


@pytest.mark.parametrize(
    "changes",
    [{"lat_deg": 91.0}, {"alt_m": math.inf}, {"vel_ned_mps": (math.nan, 0, 0)},
     {"lat_deg": None}, {"rel_ned_m": (0, 0, math.nan)}],
)  # fmt: skip
def test_a_neighbour_refuses_impossible_values(changes: dict[str, Any]) -> None:
    fields: dict[str, Any] = {"source": "adsb", "neighbour_id": "A", "t_s": 0.0,
                              "lat_deg": 40.0, "lon_deg": -86.0, "alt_m": 200.0}  # fmt: skip
    NeighbourObservation(**fields)
    with pytest.raises(ImpossibleValue):
        NeighbourObservation(**{**fields, **changes})


@pytest.mark.parametrize("kind", list(AutopilotKind))
def test_nan_guidance_sends_nothing(kind: AutopilotKind) -> None:
    """The last line before the wire: PX4 fixed-wing raised on a NaN course (round(NaN)),
    the others packed NaN setpoints."""
    g = Guidance(0.0, "L1", (0.0, 0.0, 0.0), (math.nan, 10.0, 0.0), 10.0, math.nan, 0.0, 0.0,
                 200.0, 40.0, -86.0, 1.0)  # fmt: skip
    assert Adapter(kind, SpeedEnvelope(9.0, 22.0)).setpoints(g, None, AdapterMemo())[0] == ()


def test_an_infinite_airspeed_limit_is_no_envelope() -> None:
    params = {"AIRSPEED_MIN": 9.0, "AIRSPEED_MAX": math.inf}
    assert envelope_from_params(AutopilotKind.ARDUPLANE, params) is None
    assert envelope_from_params(AutopilotKind.ARDUPLANE, {**params, "AIRSPEED_MAX": 22.0}) == (
        SpeedEnvelope(9.0, 22.0)
    )


def test_zz_long_run_fed_its_share_of_frames(capsys: pytest.CaptureFixture[str]) -> None:
    """The long run (make fuzz) reports and checks how many frames it fed."""
    if not LONG:
        pytest.skip("SKYLANE_FUZZ=long only")
    with capsys.disabled():
        print(f"\nexecutor MAVLink fuzz: {FRAMES['executor']} frames fed")
    assert FRAMES["executor"] >= SHARE
