"""The executor step's float geometry (onboard.link_floats, guidance.to_guidance on floats)
against the numpy references it replaced: function by function on random states, and whole
flights (entering, following, a junction, the exit, a neighbour) stepped both ways.

The floats equal the references to rounding, not bit for bit: numpy hands 3x3 products and
norms to BLAS, whose kernels (chosen per CPU) fuse multiply-adds, so the reference itself
differs in the last bits from one CPU to another. Constants derived once per link come from
the numpy functions themselves and are checked bit for bit.
"""

from __future__ import annotations

import gc
import json
import math
import weakref
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose

from onboard import executor, link_floats
from onboard.executor import step
from onboard.guidance import (
    MAX_COURSE_AHEAD_RAD,
    GuidanceConfig,
    own_in_link,
    speed_window,
    to_guidance,
)
from onboard.state import ExecutorConfig, Phase, initial_state
from onboard.types import (
    AutopilotKind,
    AutopilotStatus,
    Guidance,
    Inputs,
    ModeRequest,
    NeighbourObservation,
    OwnTelemetry,
    ProtocolOffer,
)
from protocols import parse_network
from protocols.control import apf
from protocols.control.kinematics import FixedWingLimits, to_fixed_wing
from protocols.control.potentials import wall_distances_m
from protocols.document import geometry
from protocols.document.frames import LinkFrame, link_to_geodetic
from protocols.document.link import Link

ROOT = Path(__file__).resolve().parents[2]
NETWORK = parse_network(json.loads((ROOT / "examples" / "network-demo.json").read_text()))
LINKS = list(NETWORK.links.values())
RTOL = 1e-12
T0 = 1_765_600_000.0
LIMITS = FixedWingLimits(
    v_min_mps=5.0, v_max_mps=30.0, bank_max_rad=math.radians(45), climb_max_mps=5.0,
    sink_max_mps=5.0, accel_max_mps2=3.0,
)  # fmt: skip


def _points(link: Link, n: int, rng: np.random.Generator) -> np.ndarray:
    """Positions in and around the link's tube (link frame, m)."""
    length = float(link.exit.b_m.max())
    return np.column_stack(
        [rng.uniform(-50.0, length + 50.0, n), rng.uniform(-60, 60, n), rng.uniform(-40, 40, n)]
    )


def _telemetry(
    link: Link, q: np.ndarray, v_ned: tuple[float, float, float], t_s: float
) -> OwnTelemetry:
    lat, lon, alt = link_to_geodetic(np.asarray(q, dtype=float).reshape(1, 3), link)
    return OwnTelemetry(t_s, float(lat[0]), float(lon[0]), float(alt[0]), v_ned)


@pytest.mark.parametrize("link", LINKS, ids=[lk.link_id for lk in LINKS])
def test_constants_are_the_references_bit_for_bit(link: Link) -> None:
    lf = link_floats.of(link)
    assert link_floats.of(link) is lf  # memoised per Link object
    frame = LinkFrame.of(link)
    assert lf.link_from_ecef == tuple(map(tuple, frame.link_from_ecef.tolist()))
    assert lf.origin_ecef_m == tuple(frame.origin_ecef_m.tolist())
    assert lf.speed_hat_mps == link.speed_hat_mps
    assert lf.v_hat_mps == tuple(link.v_hat_mps.tolist())


def test_the_memo_does_not_keep_a_link_alive() -> None:
    link = parse_network(NETWORK.document).links["F1"]  # a Link object of this test's own
    assert link_floats.of(link).link is link
    gone = weakref.ref(link)
    del link
    gc.collect()
    assert gone() is None


@pytest.mark.parametrize("link", LINKS, ids=[lk.link_id for lk in LINKS])
def test_own_state_walls_faces_and_heading_equal_the_numpy_references(link: Link) -> None:
    rng = np.random.default_rng(16)
    lf = link_floats.of(link)
    qs = _points(link, 100, rng)
    vels = rng.normal(0.0, 10.0, (100, 3))
    boundary = 0
    for q_true, v in zip(qs, vels, strict=True):
        tel = _telemetry(link, q_true, tuple(v.tolist()), T0)  # type: ignore[arg-type]
        q_ref, p_ref, rot_ref = own_in_link(tel, link)
        q, p, rot = link_floats.own_state(lf, tel.lat_deg, tel.lon_deg, tel.alt_m, tel.vel_ned_mps)
        assert_allclose(q, q_ref, rtol=RTOL, atol=1e-9)  # m: 1e-12 of a km
        assert_allclose(p, p_ref, rtol=RTOL, atol=1e-12)
        assert_allclose(rot, rot_ref, rtol=RTOL, atol=1e-15)
        assert_allclose(
            link_floats.vec_mat(rot, tuple(v.tolist())), v @ rot_ref, rtol=RTOL, atol=1e-12
        )  # type: ignore[arg-type]
        assert_allclose(
            link_floats.mat_vec(rot, tuple(v.tolist())), v @ rot_ref.T, rtol=RTOL, atol=1e-12
        )  # type: ignore[arg-type]
        d_ref = wall_distances_m(q_ref.reshape(1, 3), link).reshape(-1)
        d = link_floats.wall_distances(lf, q)
        assert_allclose(d, d_ref, rtol=RTOL, atol=1e-9)
        # the face tests agree except within rounding of a face (none of these random points)
        all_faces = np.concatenate([d_ref, link.entrance.b_m - link.entrance.A @ q_ref,
                                    link.exit.b_m - link.exit.A @ q_ref])  # fmt: skip
        if np.min(np.abs(all_faces)) < 1e-6:
            boundary += 1
            continue
        assert link_floats.inside_tube(lf, q) == bool(geometry.inside_tube(q_ref, link)[0])
        assert link_floats.past_exit(lf, q) == bool(np.any(link.exit.A @ q_ref - link.exit.b_m > 0))
    assert boundary == 0
    thetas = rng.uniform(-4.0, 4.0, 200)
    for theta in thetas.tolist():
        assert link_floats.heading_deg(lf, theta) == LinkFrame.of(link).heading_deg(theta)


def test_junction_membership_equals_in_junction() -> None:
    rng = np.random.default_rng(17)
    inside = 0
    for up, down in NETWORK.junctions:
        l1, l2 = NETWORK.links[up], NETWORK.links[down]
        length = float(l1.exit.b_m.max())
        qs = np.column_stack([rng.uniform(length - 150, length + 50, 400),
                              rng.uniform(-50, 50, 400), rng.uniform(-30, 30, 400)])  # fmt: skip
        for q in qs:
            ref = bool(geometry.in_junction(q.reshape(1, 3), l1, l2)[0])
            got = link_floats.in_junction(link_floats.of(l1), link_floats.of(l2), tuple(q.tolist()))  # type: ignore[arg-type]
            assert got == ref, (up, down, q)
            inside += ref
    assert inside > 50  # the points do reach into the junctions


def test_acceleration_for_takes_floats_as_it_takes_arrays() -> None:
    rng = np.random.default_rng(18)
    link = NETWORK.links["T1"]
    for k in (0, 1, 4, apf.FEW_NEIGHBOURS):
        q = rng.uniform(-20, 20, 3) + np.array([500.0, 0.0, 0.0])
        p = rng.normal(10.0, 2.0, 3)
        nb = q + rng.uniform(-12, 12, (k, 3))
        from_arrays = apf.acceleration_for(q, p, nb, link)
        from_floats = apf.acceleration_for(
            tuple(q.tolist()), tuple(p.tolist()), tuple(map(tuple, nb.tolist())), link
        )
        assert from_floats.tolist() == from_arrays.tolist()  # the same float path, bit for bit
        everyone = apf.acceleration_all_pairs(np.vstack([q, nb]), np.vstack([p, nb * 0]), link)
        assert_allclose(from_floats, everyone[0], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("fixed_wing", [False, True])
def test_to_guidance_equals_its_numpy_reference(fixed_wing: bool) -> None:
    rng = np.random.default_rng(19)
    link = NETWORK.links["F1"]
    cfg = GuidanceConfig(fixed_wing=fixed_wing, limits=LIMITS if fixed_wing else None)
    window = speed_window(link, None)
    assert not isinstance(window, str)
    for i in range(100):
        q = _points(link, 1, rng)[0]
        tel = _telemetry(link, q, tuple(rng.normal(0, 8, 3).tolist()), T0)  # type: ignore[arg-type]
        _, p, rot = own_in_link(tel, link)
        u = rng.normal(0.0, 1.0, 3)
        refs: dict[str, Any] = {}
        if i % 2:
            refs = {"speed_ref_mps": 11.0, "climb_ref_mps": 0.3, "alt_ref_m": tel.alt_m + 1.0,
                    "dt_s": 0.05, "speed_gain_per_s": 0.3}  # fmt: skip
        want = reference_to_guidance(u, tel, p, link, window, cfg, T0, rot, **refs)
        got = to_guidance(u, tel, p, link, window, cfg, T0, rot, **refs)
        got_tuples = to_guidance(tuple(u.tolist()), tel, tuple(p.tolist()), link, window, cfg,  # type: ignore[arg-type]
                                 T0, tuple(map(tuple, rot.tolist())), **refs)  # type: ignore[arg-type]  # fmt: skip
        no_rot = to_guidance(u, tel, p, link, window, cfg, T0, **refs)
        for g in (got, got_tuples, no_rot):
            _assert_guidance_close(g, want)


def _assert_guidance_close(got: Guidance, want: Guidance) -> None:
    assert (got.t_s, got.link_id, got.lead_s) == (want.t_s, want.link_id, want.lead_s)
    assert (got.lat_deg, got.lon_deg) == (want.lat_deg, want.lon_deg)
    assert_allclose(got.accel_ned_mps2, want.accel_ned_mps2, rtol=RTOL, atol=1e-12)
    assert_allclose(got.vel_ned_mps, want.vel_ned_mps, rtol=RTOL, atol=1e-12)
    for name in ("speed_mps", "turn_rate_rps", "climb_mps", "alt_m"):
        assert_allclose(getattr(got, name), getattr(want, name), rtol=RTOL, atol=1e-12)
    # a course: compare on the circle (359.9999... and 0.0 are the same heading)
    gap = (got.course_deg - want.course_deg + 180.0) % 360.0 - 180.0
    assert abs(gap) < 1e-9


# ---------------------------------------------------------------- whole flights, both ways


def _reference_geometry(monkeypatch: pytest.MonkeyPatch) -> None:
    """Point the step at the numpy functions link_floats and the float to_guidance replaced."""

    def own(telemetry: OwnTelemetry, lf: link_floats.LinkFloats) -> Any:
        return own_in_link(telemetry, lf.link)

    monkeypatch.setattr(executor, "_own", own)
    monkeypatch.setattr(executor, "to_guidance", reference_to_guidance)
    monkeypatch.setattr(link_floats, "inside_tube", lambda lf, q: bool(
        geometry.inside_tube(np.reshape(q, (1, 3)), lf.link)[0]))  # fmt: skip
    monkeypatch.setattr(link_floats, "in_junction", lambda lf1, lf2, q: bool(
        geometry.in_junction(np.reshape(q, (1, 3)), lf1.link, lf2.link)[0]))  # fmt: skip
    monkeypatch.setattr(link_floats, "wall_distances", lambda lf, q: tuple(
        wall_distances_m(np.reshape(q, (1, 3)), lf.link).reshape(-1).tolist()))  # fmt: skip
    monkeypatch.setattr(link_floats, "past_exit", lambda lf, q: bool(
        np.any(lf.link.exit.A @ np.asarray(q) - lf.link.exit.b_m > 0.0)))  # fmt: skip


def _moved(tel: OwnTelemetry, ned_m: tuple[float, float, float]) -> tuple[float, float, float]:
    """A small NED displacement on a sphere (the toy flight's kinematics need no more)."""
    n, e, d = ned_m
    lat = tel.lat_deg + math.degrees(n / 6_378_137.0)
    lon = tel.lon_deg + math.degrees(e / (6_378_137.0 * math.cos(math.radians(tel.lat_deg))))
    return lat, lon, tel.alt_m - d


def _fly(kind: AutopilotKind, route: tuple[str, ...], steps: int) -> list[tuple[Inputs, float]]:
    """A flight of the float step with the vehicle holding each commanded velocity at once,
    and for its first 30 s a neighbour 8 m to its right-front: every step's inputs, to
    replay."""
    fixed_wing = kind.is_fixed_wing
    guidance = GuidanceConfig(fixed_wing=fixed_wing, limits=LIMITS if fixed_wing else None)
    cfg = ExecutorConfig("uav1", NETWORK.name, kind, guidance=guidance, route=route)
    first = NETWORK.links[route[0]]
    tel = _telemetry(first, np.array([-15.0, 3.0, 2.0]), (0.0, 11.0, 0.0), T0)
    offers = tuple(ProtocolOffer(T0, f"link/{lid}", NETWORK.links[lid].document) for lid in route)
    state, mode = initial_state(cfg), "LOITER"
    dt, now = 0.4, T0  # s (the step takes any period; fewer steps, the same phases)
    recorded: list[tuple[Inputs, float]] = []
    for k in range(steps):
        lat, lon, alt = _moved(tel, (6.0, 5.0, 0.0))
        other = NeighbourObservation("zenoh", "uav2", now, float(lat), float(lon), float(alt),
                                     vel_ned_mps=tel.vel_ned_mps)  # fmt: skip
        inputs = Inputs(tel, AutopilotStatus(now, mode, True, kind),
                        neighbours=(other,) if k < 75 else (),  # then it falls behind
                        protocols=offers if k == 0 else ())  # fmt: skip
        recorded.append((inputs, now))
        state, out = step(state, inputs, now, cfg)
        if out.mode_request is ModeRequest.ENGAGE:
            mode = "GUIDED"
        if state.phase in (Phase.EXITED, Phase.FAILSAFE):
            break
        v = tel.vel_ned_mps if state.last_guidance is None else state.last_guidance.vel_ned_mps
        now += dt
        lat, lon, alt = _moved(tel, (v[0] * dt, v[1] * dt, v[2] * dt))
        tel = OwnTelemetry(now, float(lat), float(lon), float(alt), v)
    return recorded


def _replay(
    kind: AutopilotKind, route: tuple[str, ...], recorded: list[tuple[Inputs, float]]
) -> list[Any]:
    fixed_wing = kind.is_fixed_wing
    guidance = GuidanceConfig(fixed_wing=fixed_wing, limits=LIMITS if fixed_wing else None)
    cfg = ExecutorConfig("uav1", NETWORK.name, kind, guidance=guidance, route=route)
    state = initial_state(cfg)
    trace = []
    for inputs, now in recorded:
        state, out = step(state, inputs, now, cfg)
        trace.append((state.phase, state.link_id, out))
    return trace


@pytest.mark.parametrize("kind", [AutopilotKind.ARDUCOPTER, AutopilotKind.ARDUPLANE])
def test_a_whole_flight_steps_as_with_the_numpy_references(
    kind: AutopilotKind, monkeypatch: pytest.MonkeyPatch
) -> None:
    route = ("F2", "T1", "B1")
    recorded = _fly(kind, route, 3000)
    fast = _replay(kind, route, recorded)
    with monkeypatch.context() as m:
        _reference_geometry(m)
        ref = _replay(kind, route, recorded)
    phases = [(ph, lid) for ph, lid, _ in ref]
    assert [(ph, lid) for ph, lid, _ in fast] == phases
    # the flight went through every phase and over both junctions, with the neighbour near
    assert {ph for ph, _ in phases} >= {Phase.ENTERING, Phase.FOLLOWING, Phase.TRANSITION}
    assert {lid for _, lid in phases} == set(route)
    for (_, _, a), (_, _, b) in zip(fast, ref, strict=True):
        assert (a.mode_request, a.alerts, a.log, a.admission_request) == (
            b.mode_request, b.alerts, b.log, b.admission_request)  # fmt: skip
        assert (a.guidance is None) == (b.guidance is None)
        if a.guidance is not None:
            _assert_guidance_close(a.guidance, b.guidance)
        for x, y in ((a.q_link_m, b.q_link_m), (a.p_link_mps, b.p_link_mps)):
            assert (x is None) == (y is None)
            if x is not None:
                assert_allclose(x, y, rtol=RTOL, atol=1e-9)


def reference_to_guidance(
    u_link: Any,
    telemetry: OwnTelemetry,
    p_mps: Any,
    link: Link,
    window: tuple[float, float],
    cfg: GuidanceConfig,
    now_s: float,
    rot: Any = None,
    *,
    speed_ref_mps: float | None = None,
    climb_ref_mps: float | None = None,
    alt_ref_m: float | None = None,
    dt_s: float = 0.0,
    speed_gain_per_s: float = 0.0,
) -> Guidance:
    """onboard.guidance.to_guidance as it was on numpy arrays (the reference)."""
    u_link, p_mps = np.asarray(u_link, dtype=np.float64), np.asarray(p_mps, dtype=np.float64)
    rot = None if rot is None else np.asarray(rot, dtype=np.float64)
    if rot is None:
        rot = LinkFrame.of(link).ned_rotation(telemetry.lat_deg, telemetry.lon_deg)
    lead = cfg.lead_s
    lo, hi = window
    u_ned = u_link @ rot.T
    p_cmd = p_mps + u_link * lead
    speed3 = float(np.linalg.norm(p_cmd))
    if speed3 > hi:
        p_cmd = p_cmd * (hi / speed3)
    v = math.hypot(float(p_mps[0]), float(p_mps[1]))
    theta = math.atan2(float(p_mps[1]), float(p_mps[0]))
    if cfg.fixed_wing and cfg.limits is not None:
        fw = to_fixed_wing(
            u_link.reshape(1, 3),
            np.array([max(v, 0.5)]),
            np.array([theta]),
            cfg.limits,
            climb_mps=np.array([float(p_mps[2])]),
        )
        accel = float(np.asarray(fw.accel_mps2).reshape(-1)[0])
        turn_rate = float(np.asarray(fw.turn_rate_rps).reshape(-1)[0])
        climb_accel = float(np.asarray(fw.climb_accel_mps2).reshape(-1)[0])
        if speed_ref_mps is None:
            ref = v + accel * lead
        else:
            ref = speed_ref_mps + (accel - speed_gain_per_s * (speed_ref_mps - v)) * dt_s
            ref = min(max(ref, v - cfg.speed_band_mps), v + cfg.speed_band_mps)
        speed = min(max(ref, lo), hi)
        course_lead = lead if cfg.course_lead_s is None else cfg.course_lead_s
        ahead = min(max(turn_rate * course_lead, -MAX_COURSE_AHEAD_RAD), MAX_COURSE_AHEAD_RAD)
        theta_cmd = theta + ahead
    else:
        speed = math.hypot(float(p_cmd[0]), float(p_cmd[1]))
        theta_cmd = math.atan2(float(p_cmd[1]), float(p_cmd[0]))
        turn_rate = 0.0
        climb_accel = float(u_link[2])
    w = float(p_mps[2])
    alt = telemetry.alt_m
    if cfg.fixed_wing and climb_ref_mps is not None and alt_ref_m is not None:
        w_ref = climb_ref_mps + climb_accel * dt_s
        w_ref = min(max(w_ref, w - cfg.climb_band_mps), w + cfg.climb_band_mps)
        climb = min(max(w_ref, -cfg.sink_max_mps), cfg.climb_max_mps)
        alt = min(max(alt_ref_m + climb * dt_s, alt - cfg.alt_band_m), alt + cfg.alt_band_m)
    else:
        climb = min(max(w + climb_accel * lead, -cfg.sink_max_mps), cfg.climb_max_mps)
    if cfg.fixed_wing:
        # the fixed-wing command is speed + course + climb: make the velocity form agree
        p_cmd = np.array([speed * math.cos(theta_cmd), speed * math.sin(theta_cmd), climb])
    vel_ned = p_cmd @ rot.T
    course = float(LinkFrame.of(link).heading_deg(theta_cmd)) % 360.0
    return Guidance(
        t_s=now_s,
        link_id=link.link_id,
        accel_ned_mps2=(float(u_ned[0]), float(u_ned[1]), float(u_ned[2])),
        vel_ned_mps=(float(vel_ned[0]), float(vel_ned[1]), float(vel_ned[2])),
        speed_mps=speed,
        course_deg=course,
        turn_rate_rps=turn_rate,
        climb_mps=climb,
        alt_m=alt + climb * lead,
        lat_deg=telemetry.lat_deg,
        lon_deg=telemetry.lon_deg,
        lead_s=lead,
    )
