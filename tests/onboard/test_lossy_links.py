"""The executor under a lossy link: own-state prediction, holding setpoints while telemetry
is late, the HEARTBEAT timeout, neighbour prediction, and the Zenoh state path's order
filter and fault shim (onboard.zenoh_io without a session)."""

from __future__ import annotations

import itertools
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose

from onboard import failsafe as fs
from onboard.executor import step
from onboard.guidance import predict_own, protocol_acceleration
from onboard.neighbours import NeighbourTable, StateOrder, positions_in_link, update
from onboard.state import Phase
from onboard.types import AutopilotStatus, Inputs, NeighbourObservation, OwnTelemetry
from onboard.zenoh_io import ZenohIO
from protocols import parse_link
from protocols.document.frames import link_to_geodetic, link_to_ned_vectors
from protocols.wire.faults import FaultConfig
from protocols.wire.state import VehicleState
from tests.onboard.test_executor import Flight, config, telemetry


def test_predict_own_is_constant_velocity_and_bounded() -> None:
    q, p = np.array([100.0, 2.0, -1.0]), np.array([10.0, -1.0, 0.5])
    assert_allclose(predict_own(q, p, 0.3, 0.5), q + 0.3 * p)
    assert_allclose(predict_own(q, p, 2.0, 0.5), q + 0.5 * p)  # no further than the horizon
    assert_allclose(predict_own(q, p, -0.1, 0.5), q)  # a sample from the future: as is


def test_law_sees_own_position_at_the_step_time(make_doc) -> None:  # type: ignore[no-untyped-def]
    # a neighbour 9 m ahead and telemetry 0.3 s old: the law must use q + 0.3 p, where the
    # neighbour (predicted to now) really is relative to us; hold is off to see the law
    f = Flight(config(hold_after_s=10.0), [make_doc()], "GUIDED")
    link = f.links["L1"]
    f.run((100, 0, 0), (10, 0, 0))
    q_nb = np.array([[110.0, 0.0, 0.0]])
    lat, lon, alt = link_to_geodetic(q_nb, link)
    v_nb = link_to_ned_vectors(np.array([[10.0, 0.0, 0.0]]), link)[0]
    obs = NeighbourObservation("zenoh", "uav2", f.now, lat_deg=float(lat[0]),
                               lon_deg=float(lon[0]), alt_m=float(alt[0]),
                               vel_ned_mps=tuple(float(x) for x in v_nb))  # fmt: skip
    tel = telemetry(link, (101, 0, 0), (10, 0, 0), f.now - 0.3)
    inputs = Inputs(telemetry=tel, status=AutopilotStatus(f.now, "GUIDED", True),
                    neighbours=(obs,))  # fmt: skip
    _, out = step(f.state, inputs, f.now, f.cfg)
    assert out.guidance is not None
    q_now = np.array([104.0, 0.0, 0.0])  # 101 + 0.3 s x 10 m/s
    u = protocol_acceleration(q_now, np.array([10.0, 0.0, 0.0]), q_nb, link)
    u_stale = protocol_acceleration(np.array([101.0, 0, 0]), np.array([10.0, 0, 0]), q_nb, link)
    assert not np.allclose(u, u_stale)  # the two positions give different laws
    rot_t = link_to_ned_vectors(np.eye(3), link)  # link -> NED
    assert_allclose(out.guidance.accel_ned_mps2, u @ rot_t, atol=1e-4)  # NED turns a bit
    assert np.linalg.norm(u - u_stale) > 0.05


def test_late_telemetry_holds_the_last_setpoints_then_the_law_resumes(make_doc) -> None:  # type: ignore[no-untyped-def]
    f = Flight(config(), [make_doc()], "GUIDED")
    first = f.run((100, 0, 0), (10, 0, 0))
    assert first.guidance is not None and f.state.held_steps == 0
    link = f.links["L1"]
    tel = telemetry(link, (100, 0, 0), (10, 0, 0), f.now)
    held = []
    for _ in range(3):  # 0.1 s late: the law; then later than 0.15 s: held
        f.now += 0.1
        inputs = Inputs(telemetry=tel, status=AutopilotStatus(f.now, "GUIDED", True))
        f.state, out = step(f.state, inputs, f.now, f.cfg)
        assert f.state.phase is Phase.FOLLOWING and out.guidance is not None
        held.append(out.guidance)
    assert f.state.held_steps == 2
    for g in held[1:]:
        assert g.accel_ned_mps2 == (0.0, 0.0, 0.0)
        assert (g.speed_mps, g.course_deg, g.climb_mps, g.alt_m) == (
            held[0].speed_mps,
            held[0].course_deg,
            held[0].climb_mps,
            held[0].alt_m,
        )
    # fresh telemetry: the law again (off-axis, so it steers: non-zero acceleration)
    f.now += 0.1
    out = f.run((104, 8, 0), (10, 0, 0))
    assert out.guidance is not None and f.state.held_steps == 2
    assert np.linalg.norm(out.guidance.accel_ned_mps2) > 0.0
    # still a failsafe once the telemetry is past its limit
    f.now += 0.6
    inputs = Inputs(telemetry=tel, status=AutopilotStatus(f.now, "GUIDED", True))
    f.state, out = step(f.state, inputs, f.now, f.cfg)
    assert f.state.phase is Phase.FAILSAFE and out.guidance is None


def test_heartbeat_timeout_tolerates_a_few_lost_heartbeats_not_a_dead_link() -> None:
    cfg = fs.FailsafeConfig()
    tel = OwnTelemetry(100.0, 40.0, -86.0, 200.0, (0.0, 10.0, 0.0))
    status = AutopilotStatus(94.0, "GUIDED", True)  # 6 heartbeats lost in a row, positions fresh
    assert fs.stale_telemetry(tel, status, 100.0, cfg) is None
    old = AutopilotStatus(100.0 - cfg.heartbeat_timeout_s - 0.01, "GUIDED", True)
    trig = fs.stale_telemetry(tel, old, 100.0, cfg)
    assert trig is not None and "HEARTBEAT" in trig.reason
    # with positions stale, the 0.5 s limit still applies whatever the heartbeat
    trig = fs.stale_telemetry(replace(tel, t_s=99.4), AutopilotStatus(100.0, "GUIDED", True),
                              100.0, cfg)  # fmt: skip
    assert trig is not None and "position telemetry" in trig.reason


def test_stale_neighbour_predicted_by_its_velocity_then_dropped(make_link) -> None:  # type: ignore[no-untyped-def]
    link = make_link()
    lat, lon, alt = link_to_geodetic(np.array([[300.0, 5.0, 0.0]]), link)
    v = link_to_ned_vectors(np.array([[10.0, 0.0, 0.0]]), link)[0]
    obs = NeighbourObservation("zenoh", "uav3", 10.0, lat_deg=float(lat[0]),
                               lon_deg=float(lon[0]), alt_m=float(alt[0]),
                               vel_ned_mps=tuple(float(x) for x in v))  # fmt: skip
    table = update(NeighbourTable(), [obs], 10.0, max_age_s=2.0)
    for age in (0.5, 1.5, 2.0):
        table = update(table, [], 10.0 + age, max_age_s=2.0)
        q = positions_in_link(table, np.zeros(3), link, 10.0 + age)
        assert_allclose(q, [[300.0 + 10.0 * age, 5.0, 0.0]], atol=0.02)
    assert len(update(table, [], 12.01, max_age_s=2.0)) == 0


def test_state_order_drops_duplicates_and_overtaken_states() -> None:
    order = StateOrder()
    assert order.accept("uav2", 100.0, 0, 100.05) == pytest.approx(100.05)
    assert order.accept("uav2", 100.0, 0, 100.07) is None  # duplicate
    assert order.accept("uav2", 100.2, 2, 100.25) is not None
    assert order.accept("uav2", 100.1, 1, 100.26) is None  # overtaken by seq 2
    assert order.stale == 2
    assert order.accept("uav3", 100.1, 1, 100.3) is not None  # senders are independent
    # a restart with a clock stepped back by more than 10 s starts afresh
    assert order.accept("uav2", 80.0, 0, 100.4) == pytest.approx(100.4)


def test_state_order_dates_states_by_the_fastest_delay_whatever_the_skew() -> None:
    # the sender's clock is 7 s behind ours; transit 20 ms, then 20 + 60 ms (delayed)
    order = StateOrder()
    skew = -7.0
    for k in range(5):
        t = 200.0 + 0.1 * k
        assert order.accept("uav2", t + skew, k, t + 0.02) == pytest.approx(t + 0.02)
    t = 200.5
    dated = order.accept("uav2", t + skew, 5, t + 0.08)
    assert dated == pytest.approx(t + 0.02)  # 60 ms older than its arrival
    # never more than max_extra_s before its arrival
    assert order.accept("uav2", 190.0 + skew + 11.0, 6, 210.0) <= 210.0


class _Sample:
    def __init__(self, payload: bytes) -> None:
        self.payload = self
        self._data = payload
        self.key_expr = "skylane/net/vehicle/uav2/state"

    def to_bytes(self) -> bytes:
        return self._data


def _state(seq: int, t_s: float) -> bytes:
    return VehicleState(vehicle="uav2", network="net", link="", state="FOLLOWING", mode="GUIDED",
                        t_unix_s=t_s, lat_deg=40.0, lon_deg=-86.0, alt_m=200.0,
                        vel_ned_mps=(0.0, 10.0, 0.0), seq=seq).encode()  # fmt: skip


def test_zenoh_state_shim_delays_drops_and_the_order_filter_cleans_up() -> None:
    now = [1000.0]
    faults = FaultConfig(loss=0.2, jitter_ms=150.0, duplicate=0.2, reorder=0.1, seed=3)
    zio = ZenohIO("net", "uav1", clock=lambda: now[0], faults=faults)
    received: list[NeighbourObservation] = []
    for k in range(400):  # 10 Hz states, drained at 50 Hz
        zio._on_state(_Sample(_state(k, now[0])))
        for _ in range(5):
            now[0] += 0.02
            received += zio.drain()[1]
    for _ in range(50):
        now[0] += 0.02
        received += zio.drain()[1]
    c = zio.fault_counters()
    assert c is not None and c.admitted == 400 and c.dropped > 0 and c.duplicated > 0
    # what reached the executor is in order and never in the future
    times = [o.t_s for o in received]
    assert all(b > a for a, b in itertools.pairwise(times))
    assert zio.stale_states > 0  # duplicates and overtaken states were dropped
    assert len(received) + zio.stale_states == c.delivered
    # without fault injection a state is a sighting at once
    clean = ZenohIO("net", "uav1", clock=lambda: now[0])
    clean._on_state(_Sample(_state(0, now[0])))
    assert len(clean.drain()[1]) == 1 and clean.fault_counters() is None


def test_executor_flies_through_a_lossy_telemetry_stream_without_failsafe(make_doc) -> None:  # type: ignore[no-untyped-def]
    # 20 Hz telemetry with 25% loss and 0-50 ms delay, steps at arrivals and every 0.1 s
    from protocols.wire.faults import FaultModel

    f = Flight(config(), [make_doc()], "GUIDED")
    link = parse_link(make_doc())
    model: FaultModel[OwnTelemetry] = FaultModel(FaultConfig(loss=0.25, jitter_ms=50, seed=7))
    q, p = np.array([50.0, 3.0, 0.0]), np.array([10.0, 0.0, 0.0])
    assert f.run(q, p).guidance is not None  # protocol in, FOLLOWING
    t = f.now
    inbox: list[tuple[float, OwnTelemetry]] = []
    latest: OwnTelemetry | None = None
    last_step = 0
    for tick in range(1, 6001):  # 60 s in 10 ms ticks, a position every 5th
        t += 0.01
        q = q + p * 0.01
        if tick % 5 == 0:
            inbox += model.admit(t, telemetry(link, q, p, t))
        arrived = [m for at, m in inbox if at <= t]
        inbox = [(at, m) for at, m in inbox if at > t]
        if arrived:
            latest = replace(arrived[-1], t_s=t)  # stamped on arrival, as mavlink_io does
        if arrived or tick - last_step >= 10:  # the runner: on arrival, else every 0.1 s
            inputs = Inputs(telemetry=latest, status=AutopilotStatus(t, "GUIDED", True))
            f.state, out = step(f.state, inputs, t, f.cfg)
            last_step = tick
            assert f.state.phase is not Phase.FAILSAFE, f.state.failsafe_reason
            assert out.guidance is not None
    assert model.counters.dropped > 0
    assert f.state.held_steps > 0  # three or more lost in a row happened, and were held


def test_waiting_does_not_start_on_a_slow_position_stream(make_doc) -> None:  # type: ignore[no-untyped-def]
    # positions 1 s apart (the stream request was lost): granted, it still waits; at 20 Hz
    # (two positions 0.05 s apart) it enters
    f = Flight(config(), [make_doc()], "GUIDED")
    link = f.links["L1"]

    def feed(x: float, dt_s: float) -> Any:
        tel = telemetry(link, (x, 0, 0), (10, 0, 0), f.now)
        inputs = Inputs(telemetry=tel, status=AutopilotStatus(f.now, "GUIDED", True),
                        protocols=tuple(f.pending))  # fmt: skip
        f.pending = []
        f.state, out = step(f.state, inputs, f.now, f.cfg)
        f.now += dt_s
        return out

    f.state = replace(f.state, route=())  # no route yet: WAITING
    feed(-60.0, 1.0)
    feed(-50.0, 1.0)
    assert f.state.telemetry_gap_s == pytest.approx(1.0)
    f.state = replace(f.state, route=("L1",))
    out = feed(-40.0, 0.05)
    assert f.state.phase is Phase.WAITING and out.guidance is None
    out = feed(-39.5, 0.05)
    assert f.state.telemetry_gap_s == pytest.approx(0.05)
    assert f.state.phase is Phase.ENTERING
