"""The executor against the SITL's autopilot emulation, in lockstep, over real MAVLink bytes
(the harness is :mod:`lockstep_kit`)."""

from __future__ import annotations

import numpy as np
import pytest
from lockstep_kit import STEP_S, T0, Lockstep

from onboard.state import Phase
from protocols import parse_link
from protocols.control.energy import hamiltonian
from protocols.control.potentials import wall_distances_m
from protocols.document.frames import link_to_geodetic
from protocols.document.geometry import in_junction
from protocols.wire.mavlink_ids import Cmd

PAPER_START = [((50.0, 28.0, -12.0), 14.0)]


@pytest.mark.timeout(180)
def test_arduplane_paper_link_off_speed_off_centre(make_doc) -> None:  # type: ignore[no-untyped-def]
    doc = make_doc()
    world = Lockstep([doc], "arduplane", PAPER_START, ("L1",))
    rows = world.run(60.0)
    link = world.links["L1"]
    assert all(r["phase"] == [Phase.FOLLOWING] for r in rows[5:])
    q, p = world.in_link(rows, link)
    speed = np.linalg.norm(p[:, 0], axis=1)
    assert abs(speed[-1] - link.speed_hat_mps) < 0.5
    d_in = wall_distances_m(q[:, 0], link)
    assert d_in.min() >= link.d_b_min_m
    h = np.array([hamiltonian(q[t], p[t], link) for t in range(len(rows))])
    rise = float(np.max(h - np.minimum.accumulate(h)))
    print(f"arduplane: H {h[0]:.2f} -> {h[-1]:.4f}, largest rise {rise:.4f} ({rise / h[0]:.2%})")
    # the emulated ArduPlane ramps its speed demand at 0.6 m/s^2 (TECS, fitted to the real
    # SITL in sitl.core.ARDUPLANE_RESPONSE): the lag makes H rise by ~3.3 % once; 0.2 %
    # with an unlimited first-order speed loop
    assert rise <= 0.05 * h[0] and h[-1] < 0.05 * h[0]
    refusals = [a for r in world.runners for a in r.mav.store.acks if not a.accepted]
    assert refusals == []


@pytest.mark.timeout(180)
@pytest.mark.parametrize("flavour", ["arducopter", "px4-multicopter", "px4-fixedwing"])
def test_every_adapter_flies_the_same_scenario(make_doc, flavour: str) -> None:  # type: ignore[no-untyped-def]
    doc = make_doc()
    start_speed = 8.0 if "multicopter" in flavour or "copter" in flavour else 14.0
    world = Lockstep([doc], flavour, [((50.0, 28.0, -12.0), start_speed)], ("L1",))
    rows = world.run(60.0)
    link = world.links["L1"]
    assert rows[-1]["phase"] == [Phase.FOLLOWING], world.runners[0].state.failsafe_reason
    q, p = world.in_link(rows, link)
    speed = np.linalg.norm(p[:, 0], axis=1)
    d_in = wall_distances_m(q[:, 0], link)
    print(f"{flavour}: speed after 60 s {speed[-1]:.2f} m/s, min d_in {d_in.min():.2f} m")
    assert d_in.min() >= link.d_b_min_m
    assert abs(speed[-1] - link.speed_hat_mps) < 1.0


def _gcs_set_mode(world: Lockstep, k: int, custom_mode: int) -> None:
    """A ground control station on the same link switches the mode (the pilot)."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    msg = gcs.command_long_encode(k + 1, 1, Cmd.DO_SET_MODE, 0, 1, custom_mode, 0, 0, 0, 0, 0)
    world.sitl.receive(k, bytes(msg.pack(gcs)))


@pytest.mark.timeout(120)
def test_pilot_mode_change_over_mavlink_stops_commanding_at_once(make_doc) -> None:  # type: ignore[no-untyped-def]
    world = Lockstep([make_doc()], "arduplane", PAPER_START, ("L1",))
    world.run(3.0, record=False)
    runner = world.runners[0]
    assert runner.state.phase is Phase.FOLLOWING and runner.last_out.guidance is not None
    _gcs_set_mode(world, 0, 5)  # FBWA
    for _ in range(round(3.0 / STEP_S)):
        world.sitl.advance(STEP_S)
        world.harness.exchange()
        mode_seen = runner.mav.store.status.mode  # type: ignore[union-attr]
        runner.tick()
        sent = world.harness.outbox(0)
        world.harness.exchange()
        if mode_seen != "GUIDED":
            break
    assert mode_seen == "FBWA"
    # the first step that sees the pilot's mode sends nothing and reports
    assert runner.last_out.guidance is None and runner.last_out.mode_request is None
    assert [a.kind for a in runner.last_out.alerts] == ["pilot"]
    assert runner.state.phase is Phase.FAILSAFE
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    parser = mavlink.MAVLink(None)
    names = [m.get_type() for d in sent for m in parser.parse_buffer(d) or []]
    assert "COMMAND_INT" not in names and "COMMAND_LONG" not in names, names
    world.run(2.0, record=False)
    assert world.sitl.autopilots[0].mode.name == "FBWA"  # nobody fought the pilot


@pytest.mark.timeout(120)
def test_telemetry_loss_over_mavlink_hands_back_to_loiter_within_1_s(make_doc) -> None:  # type: ignore[no-untyped-def]
    world = Lockstep([make_doc()], "arduplane", PAPER_START, ("L1",))
    world.run(3.0, record=False)
    runner = world.runners[0]
    assert runner.state.phase is Phase.FOLLOWING
    world.mute(0)  # the autopilot's link goes silent (one way)
    lost_at = world.sitl.time_s
    while runner.state.phase is not Phase.FAILSAFE:
        world.run(STEP_S, record=False)
        assert world.sitl.time_s - lost_at < 1.0
    assert runner.state.failsafe_kind == "stale_telemetry"
    world.run(0.5, record=False)
    assert world.sitl.autopilots[0].mode.name == "LOITER"  # the hand-back reached it


@pytest.mark.timeout(180)
def test_two_link_route_switches_inside_the_junction_and_converges(make_doc) -> None:  # type: ignore[no-untyped-def]
    l1 = make_doc(link="L1", next=["L2"])
    link1 = parse_link(l1)
    lat, lon, alt = link_to_geodetic(np.array([[900.0, 0.0, 0.0]]), link1)
    l2 = make_doc(
        link="L2",
        v_hat_mps=[15, 0, 0],
        origin={"lat_deg": float(lat[0]), "lon_deg": float(lon[0]), "alt_m": float(alt[0])},
    )
    world = Lockstep([l1, l2], "arduplane", [((700.0, 5.0, 0.0), 10.0)], ("L1", "L2"))
    rows = world.run(75.0)
    links = [r["link"][0] for r in rows]
    switch = links.index("L2")
    q1, _ = world.in_link(rows[switch - 1 : switch + 1], world.links["L1"])
    # the step that switched saw the vehicle inside A1 ∩ A2 (between the two snapshots)
    assert bool(in_junction(q1[1, 0][None, :], world.links["L1"], world.links["L2"])[0])
    assert not bool(
        in_junction(q1[0, 0][None, :] - (25.0, 0, 0), world.links["L1"], world.links["L2"])[0]
    )
    assert rows[-1]["phase"] == [Phase.FOLLOWING] and links[-1] == "L2"
    _, p2 = world.in_link(rows[-1:], world.links["L2"])
    assert abs(float(np.linalg.norm(p2[0, 0])) - 15.0) < 0.5


@pytest.mark.timeout(240)
@pytest.mark.parametrize(("count", "sensing"), [(2, "adsb"), (2, "obstacles"), (10, "adsb")])
def test_vehicles_entering_together_keep_separation(make_doc, count: int, sensing: str) -> None:  # type: ignore[no-untyped-def]
    doc = make_doc()
    # entering together as the entry condition allows (H(0) <= c*): two abreast 6 m apart,
    # or ten in a 2 x 5 block at 10 m
    gap = 6.0 if count == 2 else 10.0
    starts = [((30.0 + gap * (k // 2), gap * ((k % 2) - 0.5), 0.0), 10.0) for k in range(count)]
    world = Lockstep([doc], "arducopter", starts, ("L1",), sensing=sensing)
    from protocols.control.safety import safety_constants

    q0 = np.array([q for q, _ in starts])
    p0 = np.tile(world.links["L1"].v_hat_mps, (count, 1))
    c_star = safety_constants(world.links["L1"]).c_star
    assert hamiltonian(q0, p0, world.links["L1"]) <= c_star
    rows = world.run(60.0)
    link = world.links["L1"]
    pos = np.array([r["pos_enu"] for r in rows])  # (T, N, 3), ENU = link axes here
    d = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=-1)
    d[:, np.arange(count), np.arange(count)] = np.inf
    min_sep = d.min(axis=(1, 2))
    vel = np.array([r["vel_enu"] for r in rows])
    speeds = np.linalg.norm(vel, axis=-1)
    print(
        f"{count} copters ({sensing}): min separation {min_sep.min():.2f} m, "
        f"final {min_sep[-1]:.2f} m "
        f"(r* = {link.r_star_m:.2f}), speeds {speeds.min():.2f}..{speeds.max():.2f} m/s"
    )
    assert min_sep.min() >= link.d_min_m
    assert min_sep[-1] >= link.r_star_m - 0.5  # converged (nearly) past r*
    assert speeds[20:].max() <= link.v_max_mps and speeds[20:].min() >= link.v_min_mps
    assert all(r["phase"] == [Phase.FOLLOWING] * count for r in rows[-10:])


@pytest.mark.timeout(120)
def test_protocol_expiry_over_mavlink_hands_back(make_doc) -> None:  # type: ignore[no-untyped-def]
    world = Lockstep([make_doc(valid_until_unix_s=T0 + 6.0)], "arduplane", PAPER_START, ("L1",))
    world.run(3.0, record=False)
    runner = world.runners[0]
    assert runner.state.phase is Phase.FOLLOWING
    while runner.state.phase is Phase.FOLLOWING:
        world.run(STEP_S, record=False)
    assert runner.state.failsafe_kind == "protocol" and "expired" in runner.state.failsafe_reason
    assert world.now() - (T0 + 6.0) <= STEP_S + 1e-9  # at the first step past the expiry
    world.run(0.5, record=False)
    assert world.sitl.autopilots[0].mode.name == "LOITER"
