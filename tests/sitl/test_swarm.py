"""Swarm: multicopter response, ground handling, lockstep determinism, mixed kinds, API checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from sitl.models import FLYING, LANDING, PARKED, TAKEOFF, FixedWingParams, MulticopterParams
from sitl.swarm import Swarm

FW = FixedWingParams()
MC = MulticopterParams()


def hovering_copter(alt_m: float = 20.0) -> Swarm:
    s = Swarm(["multicopter"])
    s.set_state(0, (0.0, 0.0, alt_m))
    return s


# ---------------------------------------------------------------- multicopter
def test_multicopter_velocity_step_is_first_order_with_time_constant_tau() -> None:
    s = hovering_copter()
    s.set_multicopter(0, vel_enu_mps=(1.0, 0.0, 0.0))  # 1/tau = 2 m/s^2 < accel_max
    times, vx = [], []
    for k in range(1, 101):
        s.step(0.02)
        times.append(0.02 * k)
        vx.append(s.vel_enu_mps[0, 0])
    t, v = np.array(times), np.array(vx)
    assert_allclose(v, 1.0 - np.exp(-t / MC.tau_vel_s), atol=1e-9)
    assert_allclose(np.interp(MC.tau_vel_s, t, v), 1.0 - math.exp(-1.0), rtol=1e-3)
    assert_allclose(s.pos_enu_m[0, 2], 20.0, atol=1e-12)  # no vertical coupling


def test_multicopter_limits_speed_accel_and_climb() -> None:
    s = hovering_copter()
    s.set_multicopter(0, vel_enu_mps=(30.0, 40.0, 10.0))
    s.step(0.2)
    a = s.accel_enu_mps2[0]
    assert_allclose(np.hypot(a[0], a[1]), MC.accel_max_mps2, rtol=1e-9)
    assert_allclose(a[2], MC.accel_z_max_mps2, rtol=1e-9)
    s.step(30.0)
    v = s.vel_enu_mps[0]
    assert_allclose(np.hypot(v[0], v[1]), MC.speed_max_mps, rtol=1e-6)
    assert_allclose(v[:2] / np.hypot(v[0], v[1]), [0.6, 0.8], rtol=1e-6)
    assert_allclose(v[2], MC.climb_max_mps, rtol=1e-6)
    s.set_multicopter(0, vel_enu_mps=(0.0, 0.0, -10.0))
    s.step(30.0)
    assert_allclose(s.vel_enu_mps[0], [0.0, 0.0, -MC.sink_max_mps], atol=1e-6)


def test_multicopter_acceleration_feed_forward_tracks_a_ramp_without_lag() -> None:
    s = hovering_copter()
    s.set_multicopter(0, vel_enu_mps=(0.0, 0.0, 0.0), accel_enu_mps2=(0.0, 1.0, 0.0))
    s.step(4.0)
    assert_allclose(s.vel_enu_mps[0], [0.0, 4.0, 0.0], atol=1e-9)
    assert_allclose(s.pos_enu_m[0, 1], 0.5 * 1.0 * 4.0**2, rtol=1e-9)
    s.step(20.0)  # the integrated target stops at speed_max
    assert_allclose(s.vel_enu_mps[0, 1], MC.speed_max_mps, rtol=1e-6)


def test_multicopter_position_hold_and_yaw_follows_velocity() -> None:
    s = hovering_copter()
    s.set_multicopter(0, pos_enu_m=(30.0, -40.0, 25.0))
    s.step(60.0)
    assert_allclose(s.pos_enu_m[0], [30.0, -40.0, 25.0], atol=1e-3)
    assert_allclose(s.vel_enu_mps[0], 0.0, atol=1e-3)
    yaw0 = s.theta_enu_rad[0]
    s.set_multicopter(0, vel_enu_mps=(0.0, 5.0, 0.0))
    s.step(0.5)
    assert abs(s.theta_enu_rad[0] - yaw0) <= MC.yaw_rate_max_rps * 0.5 + 1e-9
    s.step(10.0)
    assert_allclose(s.theta_enu_rad[0], math.pi / 2, atol=1e-6)
    s.set_multicopter(0, yaw_enu_rad=0.0)
    s.step(10.0)
    assert_allclose(s.theta_enu_rad[0], 0.0, atol=1e-9)
    roll, pitch, yaw = s.attitude()
    assert_allclose([roll[0], pitch[0], yaw[0]], 0.0, atol=1e-6)


def test_multicopter_position_hold_brakes_within_its_acceleration_limit() -> None:
    s = hovering_copter()
    s.set_multicopter(0, pos_enu_m=(200.0, 0.0, 20.0))
    x, ax = [], []
    for _ in range(1200):
        s.step(0.05)
        x.append(s.pos_enu_m[0, 0])
        ax.append(s.accel_enu_mps2[0, 0])
    assert max(x) - 200.0 < 0.01 * 200.0  # the sqrt controller brakes in time
    assert np.max(np.abs(ax)) <= MC.accel_max_mps2 + 1e-9
    assert_allclose(x[-1], 200.0, atol=1e-3)


# ---------------------------------------------------------------- ground handling
def test_fixed_wing_takeoff_roll_liftoff_climb_and_landing() -> None:
    s = Swarm(["fixedwing"])
    s.set_state(0, (0.0, 0.0, 0.0), on_ground=True, theta_enu_rad=math.pi / 2)
    s.step(5.0)
    assert_allclose(s.pos_enu_m[0], 0.0)  # parked: does not move
    assert s.launch(0, alt_m=60.0) and s.phase[0] == TAKEOFF
    liftoff = None
    for k in range(1, 3001):
        s.step(0.02)
        assert s.pos_enu_m[0, 2] >= 0.0
        if liftoff is None and not s.on_ground[0]:
            liftoff = s.pos_enu_m[0].copy()
            assert_allclose(k * 0.02, FW.rotate_mps / FW.accel_max_mps2, atol=0.021)
    assert liftoff is not None
    # ground roll v^2 / (2 a) due north
    assert_allclose(liftoff[1], FW.rotate_mps**2 / (2 * FW.accel_max_mps2), atol=0.3)
    assert_allclose(liftoff[0], 0.0, atol=1e-9)
    assert s.phase[0] == FLYING and not s.stalled[0]
    assert_allclose(s.pos_enu_m[0, 2], 60.0, atol=0.5)
    assert_allclose(s.airspeed_mps[0], FW.cruise_mps, rtol=1e-3)
    assert not s.launch(0)  # already flying
    assert s.land(0) and s.phase[0] == LANDING
    for _ in range(200):
        s.step(1.0)
        if s.on_ground[0]:
            break
    assert s.on_ground[0] and s.phase[0] == PARKED
    assert_allclose(s.vel_enu_mps[0], 0.0)
    parked_at = s.pos_enu_m[0].copy()
    assert parked_at[2] == 0.0
    s.step(3.0)
    assert_allclose(s.pos_enu_m[0], parked_at)
    assert not s.land(0)


def test_multicopter_takes_off_vertically_and_lands() -> None:
    s = Swarm(["multicopter"])
    s.set_state(0, (5.0, 7.0, 0.0), on_ground=True)
    assert s.launch(0, alt_m=12.0)
    z = []
    for _ in range(400):
        s.step(0.05)
        z.append(s.pos_enu_m[0, 2])
        assert_allclose(s.pos_enu_m[0, :2], [5.0, 7.0], atol=1e-9)
    assert np.max(np.diff(z)) / 0.05 <= MC.climb_max_mps + 1e-9
    assert s.phase[0] == FLYING
    assert_allclose(s.pos_enu_m[0, 2], 12.0, atol=1e-2)
    s.land(0)
    s.step(60.0)
    assert s.on_ground[0] and s.phase[0] == PARKED
    assert_allclose(s.pos_enu_m[0], [5.0, 7.0, 0.0], atol=1e-9)


def test_a_command_aborts_a_landing_and_flying_into_the_ground_parks() -> None:
    s = Swarm(["fixedwing"])
    s.set_state(0, (0, 0, 40.0), (20.0, 0, 0))
    s.land(0)
    s.step(2.0)
    s.set_fixed_wing(0, alt_m=40.0)
    assert s.phase[0] == FLYING
    s.set_fixed_wing(0, climb_mps=-5.0)
    s.step(20.0)
    assert s.on_ground[0] and s.phase[0] == PARKED and s.pos_enu_m[0, 2] == 0.0


# ---------------------------------------------------------------- determinism and mixing
def scripted_run(seed: int, n_steps: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    kinds = ["fixedwing", "multicopter"] * 6
    s = Swarm(kinds, wind_enu_mps=(2.0, -1.0, 0.0))
    for i in range(len(kinds)):
        s.set_state(i, rng.uniform(-500, 500, 3) + np.array([0, 0, 600]), (15.0, 0.0, 0.0))
    for k in range(n_steps):
        i = int(rng.integers(len(kinds)))
        if kinds[i] == "fixedwing":
            s.set_fixed_wing(i, airspeed_mps=rng.uniform(8, 30), course_enu_rad=rng.uniform(-3, 3),
                             climb_mps=rng.uniform(-6, 6))  # fmt: skip
        else:
            s.set_multicopter(
                i, vel_enu_mps=rng.normal(size=3) * 5, accel_enu_mps2=rng.normal(size=3)
            )
        if k == n_steps // 2:
            s.land(0)
        s.step(0.05)
    return s.snapshot().as_vector()


def test_lockstep_repeats_bit_for_bit() -> None:
    a = scripted_run(7, 300)
    b = scripted_run(7, 300)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, scripted_run(8, 300))


def test_mixed_swarm_equals_separate_swarms() -> None:
    def setup(s: Swarm, i: int, kind: str) -> None:
        if kind == "fixedwing":
            s.set_state(i, (10.0, 20.0, 100.0), (18.0, 3.0, 0.0))
            s.set_fixed_wing(i, turn_rate_rps=0.2, climb_mps=2.0, airspeed_mps=25.0)
        else:
            s.set_state(i, (-10.0, 5.0, 30.0))
            s.set_multicopter(i, vel_enu_mps=(3.0, -2.0, 1.0))

    mixed = Swarm(["multicopter", "fixedwing"], wind_enu_mps=(1.0, 2.0, 0.0))
    fw = Swarm(["fixedwing"], wind_enu_mps=(1.0, 2.0, 0.0))
    mc = Swarm(["multicopter"], wind_enu_mps=(1.0, 2.0, 0.0))
    setup(mixed, 0, "multicopter")
    setup(mixed, 1, "fixedwing")
    setup(fw, 0, "fixedwing")
    setup(mc, 0, "multicopter")
    for s in (mixed, fw, mc):
        s.step(7.3)
    # same arithmetic per vehicle; allclose only guards against SIMD lane effects elsewhere
    assert_allclose(mixed.pos_enu_m[1], fw.pos_enu_m[0], rtol=1e-12)
    assert_allclose(mixed.pos_enu_m[0], mc.pos_enu_m[0], rtol=1e-12)
    assert_allclose(mixed.vel_enu_mps, np.vstack([mc.vel_enu_mps, fw.vel_enu_mps]), rtol=1e-12)
    assert_allclose(mixed.theta_enu_rad, [mc.theta_enu_rad[0], fw.theta_enu_rad[0]], rtol=1e-12)


def test_step_uses_equal_substeps_no_longer_than_substep() -> None:
    one = Swarm(["fixedwing"], substep_s=0.02)
    two = Swarm(["fixedwing"], substep_s=0.02)
    for s in (one, two):
        s.set_state(0, (0, 0, 100), (20, 0, 0))
        s.set_fixed_wing(0, turn_rate_rps=0.3)
    one.step(0.1)  # five sub-steps of 0.02
    for _ in range(5):
        two.step(0.02)
    assert_allclose(one.pos_enu_m, two.pos_enu_m, rtol=1e-13)
    assert one.steps == 1 and two.steps == 5
    assert_allclose([one.time_s, two.time_s], 0.1)


def test_api_rejects_bad_input() -> None:
    s = Swarm(["fixedwing", "multicopter"])
    with pytest.raises(ValueError):
        Swarm(["blimp"])
    with pytest.raises(ValueError):
        s.set_fixed_wing(1, airspeed_mps=20.0)  # a multicopter
    with pytest.raises(ValueError):
        s.set_multicopter(0, vel_enu_mps=(1, 0, 0))  # a fixed-wing
    with pytest.raises(ValueError):
        s.set_fixed_wing(0, airspeed_mps=float("nan"))
    with pytest.raises(ValueError):
        s.set_fixed_wing(0, theta_enu_rad=0.0, turn_rate_rps=0.1)
    with pytest.raises(ValueError):
        s.set_multicopter(1, vel_enu_mps=(1.0, float("inf"), 0.0))
    with pytest.raises(IndexError):
        s.set_state(2, (0, 0, 0))
    with pytest.raises(ValueError):
        s.step(0.0)
    with pytest.raises(ValueError):
        s.pos_enu_m[0, 0] = 1.0  # state views are read-only
