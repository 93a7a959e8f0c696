"""The executor's pure step, without sockets: phases, failsafes, protocol updates, junctions."""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose

from onboard.executor import step
from onboard.failsafe import FailsafeConfig
from onboard.guidance import GuidanceConfig
from onboard.state import ExecutorConfig, ExecutorState, Phase, initial_state
from onboard.types import (
    AutopilotKind,
    AutopilotStatus,
    CommandAck,
    Inputs,
    ModeRequest,
    NeighbourObservation,
    OwnTelemetry,
    ProtocolOffer,
    SpeedEnvelope,
)
from protocols import parse_link
from protocols.control.kinematics import FixedWingLimits
from protocols.document.frames import link_to_geodetic, link_to_link, link_to_ned_vectors
from protocols.document.link import Link

T0 = 1_765_600_000.0
KEY = "skylane/purdue-demo/link/L1/protocol"


def telemetry(
    link: Link, q: Any, p: Any, t_s: float, airspeed: float | None = None
) -> OwnTelemetry:
    lat, lon, alt = link_to_geodetic(np.array([q], dtype=float), link)
    v = link_to_ned_vectors(np.array([p], dtype=float), link)[0]
    return OwnTelemetry(
        t_s, float(lat[0]), float(lon[0]), float(alt[0]), (float(v[0]), float(v[1]), float(v[2])),
        airspeed_mps=airspeed,
    )  # fmt: skip


def config(kind: AutopilotKind = AutopilotKind.ARDUPLANE, **changes: Any) -> ExecutorConfig:
    limits = FixedWingLimits(
        v_min_mps=5.0, v_max_mps=30.0, bank_max_rad=np.radians(45), climb_max_mps=5.0,
        sink_max_mps=5.0, accel_max_mps2=3.0,
    )  # fmt: skip
    guidance = GuidanceConfig(
        fixed_wing=kind.is_fixed_wing, limits=limits if kind.is_fixed_wing else None
    )
    base: dict[str, Any] = {
        "vehicle": "uav1",
        "network": "purdue-demo",
        "autopilot": kind,
        "guidance": guidance,
        "route": ("L1",),
    }
    base.update(changes)
    return ExecutorConfig(**base)


class Flight:
    """Drives the pure step with a simulated clock (10 Hz) and telemetry from q, p."""

    def __init__(self, cfg: ExecutorConfig, docs: list[dict[str, Any]], mode: str = "FBWA") -> None:
        self.cfg = cfg
        self.links = {d["link"]: parse_link(d) for d in docs}
        self.state: ExecutorState = initial_state(cfg)
        self.now = T0
        self.mode = mode
        self.pending: list[ProtocolOffer] = [ProtocolOffer(T0, KEY, d) for d in docs]
        self.outs: list[Any] = []

    def run(
        self, q: Any, p: Any, *, telemetry_on: bool = True, acks: tuple[CommandAck, ...] = (),
        neighbours: tuple[NeighbourObservation, ...] = (), link_id: str = "L1",
    ) -> Any:  # fmt: skip
        link = self.links[link_id]
        tel = telemetry(link, q, p, self.now) if telemetry_on else None
        status = AutopilotStatus(self.now, self.mode, True, self.cfg.autopilot)
        inputs = Inputs(
            telemetry=tel,
            status=status if telemetry_on else None,
            protocols=tuple(self.pending),
            acks=acks,
            neighbours=neighbours,
        )
        self.pending = []
        self.state, out = step(self.state, inputs, self.now, self.cfg)
        if out.mode_request is ModeRequest.ENGAGE:
            self.mode = "OFFBOARD" if "px4" in self.cfg.autopilot else "GUIDED"
        self.outs.append(out)
        self.now += 0.1
        return out


def test_waiting_entering_following_and_engagement_order(make_doc) -> None:  # type: ignore[no-untyped-def]
    f = Flight(config(), [make_doc()])
    f.state = replace(f.state, route=())
    out = f.run((100, 5, 0), (10, 0, 0))
    assert f.state.phase is Phase.WAITING and out.guidance is None  # no route yet
    f.state = replace(f.state, route=("L1",))
    out = f.run((100, 5, 0), (10, 0, 0))
    # inside the tube at once: ENTERING -> FOLLOWING; ArduPlane refuses GUIDED_CHANGE_* outside
    # GUIDED, so GUIDED is requested first and nothing is commanded in the same step
    assert f.state.phase is Phase.FOLLOWING
    assert out.mode_request is ModeRequest.ENGAGE and out.guidance is None
    out = f.run((101, 5, 0), (10, 0, 0))
    assert f.state.engaged and out.guidance is not None and out.mode_request is None


def test_entering_steers_toward_the_tube(make_doc) -> None:  # type: ignore[no-untyped-def]
    f = Flight(config(), [make_doc()], mode="GUIDED")
    out = f.run((-200, 60, 0), (10, 0, 0))  # behind the entrance, 60 m to the left
    assert f.state.phase is Phase.ENTERING and out.guidance is not None
    # course turns right (toward -y): compass heading > 90 (east) for the ENU link
    assert 90.0 < out.guidance.course_deg < 180.0


def test_telemetry_loss_is_a_failsafe_within_one_second(make_doc) -> None:  # type: ignore[no-untyped-def]
    f = Flight(config(failsafe=FailsafeConfig(action=ModeRequest.RTL)), [make_doc()], "GUIDED")
    f.run((100, 0, 0), (10, 0, 0))
    lost_at = f.now
    while f.state.phase is not Phase.FAILSAFE:
        out = f.run((100, 0, 0), (10, 0, 0), telemetry_on=False)
        assert f.now - lost_at < 1.0
    assert out.guidance is None and out.mode_request is ModeRequest.RTL
    assert [a.kind for a in out.alerts] == ["stale_telemetry"]
    assert any("FAILSAFE stale_telemetry" in line.text for line in out.log)
    # and it stays there: nothing commanded afterwards
    assert f.run((100, 0, 0), (10, 0, 0)).guidance is None


def test_protocol_expiry_is_a_failsafe(make_doc) -> None:  # type: ignore[no-untyped-def]
    f = Flight(config(), [make_doc(valid_until_unix_s=T0 + 2.0)], "GUIDED")
    out = f.run((100, 0, 0), (10, 0, 0))
    assert out.guidance is not None
    while f.now < T0 + 2.15:
        out = f.run((100, 0, 0), (10, 0, 0))
    assert f.state.phase is Phase.FAILSAFE and f.state.failsafe_kind == "protocol"
    assert "expired" in f.state.failsafe_reason and out.mode_request is ModeRequest.LOITER


def test_pilot_mode_change_stops_commanding_in_one_step_and_reports(make_doc) -> None:  # type: ignore[no-untyped-def]
    f = Flight(config(), [make_doc()], "GUIDED")
    assert f.run((100, 0, 0), (10, 0, 0)).guidance is not None
    f.mode = "FBWA"  # the pilot flips the switch
    out = f.run((101, 0, 0), (10, 0, 0))
    assert out.guidance is None and out.mode_request is None  # the pilot wins, no hand-back
    assert f.state.phase is Phase.FAILSAFE
    assert [(a.kind, a.reason) for a in out.alerts] == [
        ("pilot", "mode changed to FBWA (not by skylane)")
    ]
    f.mode = "GUIDED"  # even if GUIDED comes back, the executor does not take over again
    assert f.run((102, 0, 0), (10, 0, 0)).guidance is None


def test_tampered_or_older_versions_are_ignored_and_previous_kept(make_doc) -> None:  # type: ignore[no-untyped-def]
    f = Flight(config(), [make_doc(version=5)], "GUIDED")
    first = f.run((100, 0, 0), (10, 0, 0))
    tampered = make_doc(version=6, v_hat_mps=[10, 3, 0])  # v_hat no longer parallel to walls
    older = make_doc(version=4, v_hat_mps=[20, 0, 0])
    f.pending = [ProtocolOffer(f.now, KEY, tampered), ProtocolOffer(f.now, KEY, older)]
    out = f.run((100, 0, 0), (10, 0, 0))
    assert f.state.cache.version("L1") == 5 and f.state.phase is Phase.FOLLOWING
    assert [a.kind for a in out.alerts] == ["protocol", "protocol"]
    assert out.guidance is not None and first.guidance is not None
    assert out.guidance.speed_mps == pytest.approx(first.guidance.speed_mps)
    # a newer valid version replaces it at the next step
    f.pending = [ProtocolOffer(f.now, KEY, make_doc(version=7, v_hat_mps=[20, 0, 0]))]
    out = f.run((100, 0, 0), (10, 0, 0))
    assert f.state.cache.version("L1") == 7
    assert out.guidance is not None and out.guidance.speed_mps > first.guidance.speed_mps


def _two_links(make_doc) -> tuple[dict[str, Any], dict[str, Any]]:  # type: ignore[no-untyped-def]
    l1 = make_doc(link="L1", next=["L2"])
    link1 = parse_link(l1)
    lat, lon, alt = link_to_geodetic(np.array([[900.0, 0.0, 0.0]]), link1)
    l2 = make_doc(
        link="L2",
        origin={"lat_deg": float(lat[0]), "lon_deg": float(lon[0]), "alt_m": float(alt[0])},
        v_hat_mps=[15, 0, 0],
    )
    return l1, l2


def test_junction_switch_inside_a1_and_a2(make_doc) -> None:  # type: ignore[no-untyped-def]
    l1, l2 = _two_links(make_doc)
    f = Flight(config(route=("L1", "L2")), [l1, l2], "GUIDED")
    f.run((895, 0, 0), (10, 0, 0))
    assert f.state.phase is Phase.FOLLOWING and f.state.link_id == "L1"
    out_before = f.run((899, 0, 0), (10, 0, 0))
    out = f.run((901, 0, 0), (10, 0, 0))  # A2 starts at x1 = 900
    assert f.state.phase is Phase.TRANSITION and f.state.link_id == "L2"
    assert any("TRANSITION L1 -> L2" in line.text for line in out.log)
    # the protocol flown is L2's: speed up toward 15 m/s instead of holding 10
    assert out_before.guidance is not None and out.guidance is not None
    # u = -K (p - v_hat): 0 before the switch, K (15 - 10) = 0.5 m/s^2 east after it
    assert_allclose(out_before.guidance.accel_ned_mps2, (0.0, 0.0, 0.0), atol=1e-3)
    assert_allclose(out.guidance.accel_ned_mps2, (0.0, 0.5, 0.0), atol=1e-3)
    assert out.guidance.speed_mps > out_before.guidance.speed_mps
    # the position published is in L2's frame
    q2 = link_to_link(np.array([[901.0, 0, 0]]), f.links["L1"], f.links["L2"])[0]
    assert_allclose(out.q_link_m, q2, atol=1e-3)
    f.run((1001, 0, 0), (15, 0, 0))  # out of L1, inside L2 only
    assert f.state.phase is Phase.FOLLOWING and f.state.link_id == "L2"


def test_leaving_the_tube_and_exiting(make_doc) -> None:  # type: ignore[no-untyped-def]
    f = Flight(config(), [make_doc()], "GUIDED")
    f.run((100, 0, 0), (10, 0, 0))
    out = f.run((100, 41, 0), (10, 0, 0))
    assert f.state.phase is Phase.FAILSAFE and [a.kind for a in out.alerts] == ["boundary"]
    g = Flight(config(exit_action=ModeRequest.RTL), [make_doc()], "GUIDED")
    g.run((999, 0, 0), (10, 0, 0))
    out = g.run((1000.5, 0, 0), (10, 0, 0))
    assert g.state.phase is Phase.EXITED and out.mode_request is ModeRequest.RTL
    assert out.guidance is None


def test_envelope_refusal_names_the_ranges(make_doc) -> None:  # type: ignore[no-untyped-def]
    cfg = config()
    cfg = replace(cfg, guidance=replace(cfg.guidance, envelope=SpeedEnvelope(12.0, 30.0)))
    f = Flight(cfg, [make_doc()], "FBWA")
    out = f.run((100, 0, 0), (14, 0, 0))
    assert f.state.phase is Phase.FAILSAFE and f.state.failsafe_kind == "envelope"
    assert "|v_hat| = 10 m/s" in f.state.failsafe_reason and "[12, 30]" in f.state.failsafe_reason
    assert out.guidance is None and out.mode_request is None  # never engaged: nothing to hand back


def test_speed_targets_are_clamped_to_link_and_envelope(make_doc) -> None:  # type: ignore[no-untyped-def]
    cfg = config()
    cfg = replace(cfg, guidance=replace(cfg.guidance, envelope=SpeedEnvelope(10.0, 12.0)))
    f = Flight(cfg, [make_doc()], "GUIDED")
    out = f.run((100, 0, 0), (9.5, 0, 0))  # 9.5 + K 0.5 lead is below the airframe's 10
    assert out.guidance is not None and out.guidance.speed_mps == 10.0
    g = Flight(cfg, [make_doc()], "GUIDED")
    out = g.run((100, 0, 0), (14.0, 0, 0))  # 14 - K 4 lead is above its 12
    assert out.guidance is not None and out.guidance.speed_mps == 12.0
    free = Flight(config(), [make_doc()], "GUIDED")
    out = free.run((100, 0, 0), (14.0, 0, 0))
    assert out.guidance is not None
    assert out.guidance.speed_mps == pytest.approx(14.0 - 0.1 * 4.0, rel=1e-4)
    # later steps integrate the law at the reference: ref += (a - K (ref - v)) dt
    # (a = -K (v - |v_hat|) = -0.4, ref - v = -0.4)
    out2 = free.run((101, 0, 0), (14.0, 0, 0))
    assert out2.guidance is not None
    assert out2.guidance.speed_mps == pytest.approx(13.6 + (-0.4 + 0.1 * 0.4) * 0.1, rel=1e-6)


def test_px4_streams_setpoints_before_asking_for_offboard(make_doc) -> None:  # type: ignore[no-untyped-def]
    f = Flight(config(AutopilotKind.PX4_MC), [make_doc()], "POSCTL")
    outs = [f.run((100, 0, 0), (10, 0, 0)) for _ in range(12)]
    first_request = next(i for i, o in enumerate(outs) if o.mode_request is ModeRequest.ENGAGE)
    assert all(o.guidance is not None for o in outs[: first_request + 1])
    assert first_request >= 10  # 1 s of setpoints at 10 Hz first


def test_refused_commands_are_reported_then_failsafe(make_doc) -> None:  # type: ignore[no-untyped-def]
    f = Flight(config(), [make_doc()], "GUIDED")
    f.run((100, 0, 0), (10, 0, 0))
    for i in range(3):
        out = f.run((100, 0, 0), (10, 0, 0), acks=(CommandAck(f.now, 43000, 4),))
        assert any(a.kind == "command" and "43000" in a.reason for a in out.alerts)
        assert (f.state.phase is Phase.FAILSAFE) == (i == 2)
    ok = Flight(config(), [make_doc()], "GUIDED")
    ok.run((100, 0, 0), (10, 0, 0), acks=(CommandAck(T0, 43000, 4),))
    ok.run((100, 0, 0), (10, 0, 0), acks=(CommandAck(T0, 43000, 0),))  # an accept resets
    ok.run((100, 0, 0), (10, 0, 0), acks=(CommandAck(T0, 43000, 4),) * 2)
    assert ok.state.phase is Phase.FOLLOWING


def test_lost_required_source_is_a_failsafe(make_doc) -> None:  # type: ignore[no-untyped-def]
    cfg = config(failsafe=FailsafeConfig(required_sources=("adsb",), source_timeout_s=1.0))
    f = Flight(cfg, [make_doc()], "GUIDED")
    seen = NeighbourObservation("adsb", "A", T0, rel_ned_m=(0.0, 0.0, -100.0))
    f.run((100, 0, 0), (10, 0, 0), neighbours=(seen,))
    while f.state.phase is not Phase.FAILSAFE:
        f.run((100, 0, 0), (10, 0, 0))
    assert f.state.failsafe_kind == "neighbours" and f.now - T0 <= 1.25


def test_a_close_neighbour_ahead_slows_the_vehicle(make_doc) -> None:  # type: ignore[no-untyped-def]
    alone = Flight(config(), [make_doc()], "GUIDED")
    g_alone = alone.run((100, 0, 0), (10, 0, 0)).guidance
    crowded = Flight(config(), [make_doc()], "GUIDED")
    link = crowded.links["L1"]
    ahead = telemetry(link, (104, 0, 0), (10, 0, 0), T0)
    obs = NeighbourObservation(
        "zenoh", "uav2", T0, lat_deg=ahead.lat_deg, lon_deg=ahead.lon_deg, alt_m=ahead.alt_m,
        vel_ned_mps=ahead.vel_ned_mps,
    )  # fmt: skip
    g = crowded.run((100, 0, 0), (10, 0, 0), neighbours=(obs,)).guidance
    assert g is not None and g_alone is not None and g.speed_mps < g_alone.speed_mps - 0.1


def test_step_is_pure(make_doc) -> None:  # type: ignore[no-untyped-def]
    cfg = config()
    doc = make_doc()
    state = initial_state(cfg)
    inputs = Inputs(
        telemetry=telemetry(parse_link(doc), (100, 3, 1), (11, 0.5, 0), T0),
        status=AutopilotStatus(T0, "GUIDED", True),
        protocols=(ProtocolOffer(T0, KEY, copy.deepcopy(doc)),),
    )
    a = step(state, inputs, T0, cfg)
    b = step(state, inputs, T0, cfg)
    assert a[1] == b[1] and a[1].guidance is not None
    assert (a[0].phase, a[0].engaged, a[0].cache.version("L1")) == (
        b[0].phase,
        b[0].engaged,
        b[0].cache.version("L1"),
    )


Make = Callable[..., dict[str, Any]]


def test_admission_is_requested_and_waited_for(make_doc) -> None:  # type: ignore[no-untyped-def]
    f = Flight(config(require_grant=True), [make_doc()], "GUIDED")
    out = f.run((-50, 2, 0), (10, 0, 0))
    assert f.state.phase is Phase.WAITING and out.guidance is None
    req = out.admission_request
    assert req is not None and req.link_id == "L1"
    assert_allclose(req.q_m, (-50, 2, 0), atol=1e-3)
    assert_allclose(req.p_mps, (10, 0, 0), atol=1e-3)
    assert f.run((-49, 2, 0), (10, 0, 0)).admission_request is None  # not again at once
    for _ in range(50):
        out = f.run((-48, 2, 0), (10, 0, 0))
    assert f.state.phase is Phase.WAITING  # still no grant; asked again meanwhile
    assert sum(o.admission_request is not None for o in f.outs) >= 2
    link = f.links["L1"]
    tel = telemetry(link, (-47, 2, 0), (10, 0, 0), f.now)
    inputs = Inputs(
        telemetry=tel,
        status=AutopilotStatus(f.now, "GUIDED", True),
        granted_links=frozenset({"L1"}),
    )
    f.state, out = step(f.state, inputs, f.now, f.cfg)
    assert f.state.phase is Phase.ENTERING and out.guidance is not None
