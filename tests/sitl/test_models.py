"""Fixed-wing physics against closed forms: eq. (1), straight flight, turns, climbs, wind, stall."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from protocols.control import vehicle_kinematics as vk
from sitl.models import G_MPS2, FixedWingParams, MulticopterParams
from sitl.swarm import Swarm

FW = FixedWingParams()


def flying_plane(
    speed_mps: float = 22.0, alt_m: float = 100.0, wind: tuple[float, float, float] = (0, 0, 0)
) -> Swarm:
    s = Swarm(["fixedwing"], wind_enu_mps=wind)
    s.set_state(0, (0.0, 0.0, alt_m), (speed_mps + wind[0], wind[1], 0.0))
    return s


def track(s: Swarm, seconds: float, dt_s: float = 0.1) -> np.ndarray:
    out = []
    for _ in range(round(seconds / dt_s)):
        s.step(dt_s)
        out.append(s.pos_enu_m[0].copy())
    return np.array(out)


def fit_circle(xy: np.ndarray) -> tuple[np.ndarray, float]:
    """Algebraic least-squares circle x^2 + y^2 + D x + E y + F = 0."""
    a = np.column_stack([xy[:, 0], xy[:, 1], np.ones(len(xy))])
    rhs = -(xy[:, 0] ** 2 + xy[:, 1] ** 2)
    d, e, f = np.linalg.lstsq(a, rhs, rcond=None)[0]
    centre = np.array([-d / 2, -e / 2])
    return centre, float(np.sqrt(centre @ centre - f))


# ----------------------------------------------------------------
# protocols.control.vehicle_kinematics
def test_derivative_is_the_papers_eq_1() -> None:
    state = np.array([[1.0, 2.0, 3.0, 20.0, 0.3, -1.0], [0.0, 0.0, 0.0, 10.0, -2.0, 2.0]])
    d = vk.derivative(state, [0.5, -1.0], [0.1, 0.2], [0.3, 0.0])
    assert_allclose(d[:, 0], state[:, 3] * np.cos(state[:, 4]))
    assert_allclose(d[:, 1], state[:, 3] * np.sin(state[:, 4]))
    assert_allclose(d[:, 2], state[:, 5])
    assert_allclose(d[:, 3:], [[0.5, 0.1, 0.3], [-1.0, 0.2, 0.0]])
    dw = vk.derivative(state, 0.0, 0.0, 0.0, wind_enu_mps=[1.0, -2.0, 0.5])
    assert_allclose(dw[:, :3] - d[:, :3], [[1.0, -2.0, 0.5]] * 2)


def test_step_hold_matches_rk4_and_keeps_the_turn_radius() -> None:
    state = np.array([[0.0, 0.0, 50.0, 22.0, 0.4, 1.0]] * 3)
    a, om, dl = np.array([0.0, 1.5, -0.5]), np.array([0.45, -0.3, 0.0]), np.array([0.2, 0.0, -0.1])
    exact = state.copy()
    ref = state.copy()
    for _ in range(500):
        exact = vk.step_hold(exact, a, om, dl, 0.02)
        ref = vk.rk4_step(ref, a, om, dl, 0.002)
        for _ in range(9):
            ref = vk.rk4_step(ref, a, om, dl, 0.002)
    assert_allclose(exact, ref, rtol=1e-9, atol=1e-8)
    # constant speed, constant turn rate: every point on the circle of radius v / omega
    s = np.array([[0.0, 0.0, 0.0, 22.0, 0.0, 0.0]])
    centre = np.array([0.0, 22.0 / 0.45])
    for _ in range(300):
        s = vk.step_hold(s, 0.0, 0.45, 0.0, 0.05)
        assert_allclose(np.linalg.norm(s[0, :2] - centre), 22.0 / 0.45, rtol=1e-12)


def test_state_from_velocity_inverts_velocity_enu() -> None:
    rng = np.random.default_rng(1)
    pos, vel, wind = rng.normal(size=(5, 3)), rng.normal(size=(5, 3)) * 10, [2.0, -1.0, 0.0]
    st = vk.state_from_velocity(pos, vel, wind)
    assert_allclose(vk.velocity_enu(st, wind), vel, atol=1e-12)
    assert_allclose(
        vk.wrap_pi([math.pi, -math.pi, 3 * math.pi / 2]), [-math.pi, -math.pi, -math.pi / 2]
    )


# ---------------------------------------------------------------- fixed-wing inner loop
def test_straight_flight_is_v_t() -> None:
    s = flying_plane(22.0)
    s.step(10.0)
    assert_allclose(s.pos_enu_m[0], [220.0, 0.0, 100.0], atol=1e-9)
    assert_allclose(s.vel_enu_mps[0], [22.0, 0.0, 0.0], atol=1e-12)
    assert not s.stalled[0]


def test_coordinated_turn_radius_at_max_bank() -> None:
    s = flying_plane(22.0)
    s.set_fixed_wing(0, turn_rate_rps=5.0)  # far above what 45 deg of bank gives
    s.step(5.0)  # bank settles (tau 0.5 s)
    assert_allclose(s.bank_rad[0], FW.bank_max_rad, rtol=1e-3)
    period = 2 * math.pi / FW.max_turn_rate_rps(22.0)
    xy = track(s, period)[:, :2]
    _, radius = fit_circle(xy)
    assert_allclose(radius, 22.0**2 / (G_MPS2 * math.tan(FW.bank_max_rad)), rtol=2e-3)
    roll, _, _ = s.attitude()
    assert_allclose(roll[0], -FW.bank_max_rad, rtol=1e-3)  # a left turn is left wing down


def test_heading_hold_limits_bank_by_max_lateral_accel() -> None:
    s = flying_plane(20.0)
    s.set_fixed_wing(0, theta_enu_rad=math.pi / 2, max_lat_accel_mps2=2.0)
    s.step(3.0)
    h0 = s.theta_enu_rad[0]
    s.step(1.0)
    rate = (s.theta_enu_rad[0] - h0) / 1.0
    assert_allclose(s.bank_rad[0], math.atan(2.0 / G_MPS2), rtol=1e-3)
    assert_allclose(rate, 2.0 / 20.0, rtol=1e-2)  # a_lat = v * turn rate
    s.step(60.0)
    assert_allclose(s.theta_enu_rad[0], math.pi / 2, atol=1e-3)
    assert_allclose(s.bank_rad[0], 0.0, atol=1e-3)


def test_climb_is_limited_to_climb_max_and_sink_to_sink_max() -> None:
    s = flying_plane()
    s.set_fixed_wing(0, climb_mps=20.0)
    s.step(8.0)
    z0 = s.pos_enu_m[0, 2]
    s.step(2.0)
    assert_allclose((s.pos_enu_m[0, 2] - z0) / 2.0, FW.climb_max_mps, rtol=1e-3)
    roll, pitch, _ = s.attitude()
    assert_allclose(pitch[0], math.atan2(FW.climb_max_mps, 22.0), rtol=1e-3)  # flight path
    assert_allclose(roll[0], 0.0, atol=1e-12)
    s.set_fixed_wing(0, climb_mps=-20.0)
    s.step(8.0)
    assert_allclose(s.climb_mps[0], -FW.sink_max_mps, rtol=1e-3)


def test_altitude_hold_converges_without_overshoot_and_respects_its_rate() -> None:
    s = flying_plane(alt_m=100.0)
    s.set_fixed_wing(0, alt_m=130.0, alt_rate_mps=1.5)
    z = track(s, 60.0)[:, 2]
    assert np.max(np.diff(z)) / 0.1 <= 1.5 + 1e-9
    assert z.max() <= 130.0 + 1e-6
    assert_allclose(z[-1], 130.0, atol=0.5)


def test_airspeed_step_is_first_order_and_acceleration_limited() -> None:
    p = FixedWingParams(accel_max_mps2=100.0)
    s = Swarm(["fixedwing"], fw=p)
    s.set_state(0, (0, 0, 100), (20, 0, 0))
    s.set_fixed_wing(0, airspeed_mps=24.0)
    s.step(p.tau_airspeed_s)
    assert_allclose(s.airspeed_mps[0] - 20.0, 4.0 * (1 - math.exp(-1)), rtol=1e-9)
    slow = flying_plane(12.0)
    slow.set_fixed_wing(0, airspeed_mps=30.0)
    slow.step(1.0)
    assert_allclose(slow.airspeed_mps[0], 12.0 + FW.accel_max_mps2 * 1.0, rtol=1e-9)
    slow.set_fixed_wing(0, airspeed_mps=99.0)
    slow.step(60.0)
    assert_allclose(slow.airspeed_mps[0], FW.airspeed_max_mps, rtol=1e-6)


def test_wind_triangle_ground_speed_and_crab() -> None:
    wind = (0.0, 5.0, 0.0)
    s = flying_plane(20.0, wind=wind)
    s.set_fixed_wing(0, theta_enu_rad=0.0)  # heading east: drifts north
    s.step(10.0)
    assert_allclose(s.vel_enu_mps[0, :2], [20.0, 5.0], atol=1e-9)
    assert_allclose(np.hypot(*s.vel_enu_mps[0, :2]), math.hypot(20.0, 5.0))
    assert_allclose(s.airspeed_mps[0], 20.0)
    s.set_fixed_wing(0, course_enu_rad=0.0)  # hold the ground course east: crab into wind
    s.step(60.0)
    assert_allclose(s.theta_enu_rad[0], -math.asin(5.0 / 20.0), atol=1e-4)
    assert_allclose(s.course_enu_rad[0], 0.0, atol=1e-4)
    assert_allclose(s.vel_enu_mps[0, 0], math.sqrt(20.0**2 - 5.0**2), rtol=1e-5)


def test_stall_below_min_airspeed_levels_the_wings_and_sinks() -> None:
    s = flying_plane(12.0, alt_m=300.0)
    s.set_fixed_wing(0, airspeed_mps=8.0, turn_rate_rps=0.3, climb_mps=2.0)
    s.step(0.5)
    assert not s.stalled[0]
    s.step(10.0)
    assert s.stalled[0] and s.airspeed_mps[0] < FW.airspeed_min_mps
    assert_allclose(s.climb_mps[0], -FW.sink_max_mps, rtol=1e-3)
    assert abs(s.bank_rad[0]) < 1e-3
    s.set_fixed_wing(0, airspeed_mps=20.0)
    s.step(5.0)
    assert not s.stalled[0]
    assert s.climb_mps[0] > 0.0  # the climb command applies again


def test_params_are_validated_and_turn_limit_is_g_tan_bank_over_v() -> None:
    with pytest.raises(ValueError):
        FixedWingParams(airspeed_min_mps=30.0, airspeed_max_mps=20.0)
    with pytest.raises(ValueError):
        FixedWingParams(bank_max_rad=math.radians(89.0))
    with pytest.raises(ValueError):
        MulticopterParams(tau_vel_s=0.0)
    assert_allclose(FW.max_turn_rate_rps(22.0), G_MPS2 * math.tan(math.radians(45)) / 22.0)
    assert FW.rotate_mps == pytest.approx(11.0)
