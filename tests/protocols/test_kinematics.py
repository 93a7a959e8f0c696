"""Feedback linearisation (design item 7): round trip both ways and fixed-wing clipping."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from protocols.control.kinematics import (
    G_MPS2,
    FixedWingLimits,
    from_fixed_wing,
    speed_and_course,
    to_fixed_wing,
)

LIMITS = FixedWingLimits(
    v_min_mps=5.0,
    v_max_mps=25.0,
    bank_max_rad=np.radians(45.0),
    climb_max_mps=5.0,
    sink_max_mps=4.0,
    accel_max_mps2=3.0,
    climb_accel_max_mps2=2.0,
)
RNG = np.random.default_rng(9)


def test_round_trip_without_limits() -> None:
    n = 200
    u = RNG.normal(scale=3.0, size=(n, 3))
    v = RNG.uniform(0.5, 40.0, n)
    theta = RNG.uniform(-np.pi, np.pi, n)
    cmd = to_fixed_wing(u, v, theta)
    assert_allclose(
        from_fixed_wing(cmd.accel_mps2, cmd.turn_rate_rps, cmd.climb_accel_mps2, v, theta),
        u,
        atol=1e-12,
    )
    assert not cmd.clipped.any()
    # and the other way: fixed-wing inputs -> u -> the same inputs
    a, w, d = RNG.normal(size=n), RNG.normal(scale=0.2, size=n), RNG.normal(size=n)
    back = to_fixed_wing(from_fixed_wing(a, w, d, v, theta), v, theta)
    assert_allclose(
        [back.accel_mps2, back.turn_rate_rps, back.climb_accel_mps2], [a, w, d], atol=1e-12
    )


def test_the_map_is_the_unicycle_derivative() -> None:
    """d/dt (v cos theta, v sin theta) = (a cos - v sin omega, a sin + v cos omega)."""
    v, theta, a, w, dt = 12.0, 0.7, 0.8, 0.05, 1e-6
    vel = lambda vv, tt: np.array([vv * np.cos(tt), vv * np.sin(tt)])  # noqa: E731
    fd = (vel(v + a * dt, theta + w * dt) - vel(v - a * dt, theta - w * dt)) / (2 * dt)
    assert_allclose(from_fixed_wing(a, w, 0.0, v, theta)[0, :2], fd, rtol=1e-8)


def test_round_trip_within_limits_clips_nothing() -> None:
    n = 100
    v = RNG.uniform(6.0, 24.0, n)
    theta = RNG.uniform(-np.pi, np.pi, n)
    a = RNG.uniform(-2.9, 2.9, n)
    w = RNG.uniform(-0.9, 0.9, n) * LIMITS.turn_rate_max_rps(v)
    d = RNG.uniform(-1.9, 1.9, n)
    cmd = to_fixed_wing(from_fixed_wing(a, w, d, v, theta), v, theta, LIMITS, climb_mps=np.zeros(n))
    assert not cmd.clipped.any()
    assert_allclose(
        [cmd.accel_mps2, cmd.turn_rate_rps, cmd.climb_accel_mps2], [a, w, d], atol=1e-12
    )


def test_each_limit_clips_only_its_vehicle() -> None:
    # vehicles flying along x (theta = 0): u_x is along-track, u_y lateral, u_z vertical
    u = np.array(
        [
            [5.0, 0.0, 0.0],  # 0: accel above 3
            [-1.0, 0.0, 0.0],  # 1: decelerating at v_min
            [1.0, 0.0, 0.0],  # 2: accelerating at v_max
            [0.0, 20.0, 0.0],  # 3: turn rate 20/10 = 2 rad/s above g tan 45 / 10
            [0.0, 0.0, 3.0],  # 4: climb accel above 2
            [0.0, 0.0, 1.0],  # 5: climbing at the climb-rate limit
            [0.0, 0.0, -1.0],  # 6: sinking at the sink-rate limit
            [1.0, 0.5, 0.5],  # 7: nothing to clip
        ]
    )
    v = np.array([10.0, 5.0, 25.0, 10.0, 10.0, 10.0, 10.0, 10.0])
    climb = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 5.0, -4.0, 0.0])
    cmd = to_fixed_wing(u, v, np.zeros(8), LIMITS, climb_mps=climb)
    assert_array_equal(np.flatnonzero(cmd.clipped_accel), [0])
    assert_array_equal(np.flatnonzero(cmd.clipped_speed), [1, 2])
    assert_array_equal(np.flatnonzero(cmd.clipped_turn), [3])
    assert_array_equal(np.flatnonzero(cmd.clipped_climb), [4, 5, 6])
    assert_array_equal(np.flatnonzero(~cmd.clipped), [7])
    assert cmd.accel_mps2[0] == 3.0 and cmd.accel_mps2[1] == 0.0 and cmd.accel_mps2[2] == 0.0
    assert cmd.turn_rate_rps[3] == pytest.approx(G_MPS2 * np.tan(np.radians(45.0)) / 10.0)
    assert cmd.climb_accel_mps2[4] == 2.0 and cmd.climb_accel_mps2[5] == 0.0
    assert cmd.climb_accel_mps2[6] == 0.0
    assert_allclose(
        [cmd.accel_mps2[7], cmd.turn_rate_rps[7], cmd.climb_accel_mps2[7]], [1.0, 0.05, 0.5]
    )


def test_below_v_min_the_turn_uses_v_min_and_says_so() -> None:
    cmd = to_fixed_wing(np.array([[0.0, 1.0, 0.0]]), np.array([2.0]), np.zeros(1), LIMITS)
    assert cmd.clipped_speed[0]
    assert cmd.turn_rate_rps[0] == pytest.approx(1.0 / 5.0)
    with pytest.raises(ValueError, match="v > 0"):
        to_fixed_wing(np.zeros((1, 3)), np.zeros(1), np.zeros(1))


def test_speed_and_course() -> None:
    v, theta = speed_and_course([[3.0, 4.0, 7.0], [0.0, -2.0, 0.0]])
    assert_allclose(v, [5.0, 2.0])
    assert_allclose(theta, [np.arctan2(4.0, 3.0), -np.pi / 2])
