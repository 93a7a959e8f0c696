"""The paper's fixed-wing kinematics, eq. (1), as a pure vectorised derivative and step.

State of vehicle i (one row of an (N, 6) array, columns ``X, Y, Z, V, THETA, W``)::

    x' = v cos(theta) + wind_x        (x, y, z: metres; ENU-like frame, z up)
    y' = v sin(theta) + wind_y        (v: horizontal speed through the air, m/s)
    z' = w + wind_z                   (theta: heading, rad, CCW from x)
    v' = a                            (w: vertical speed, m/s)
    theta' = turn_rate
    w' = delta

With ``wind_enu_mps = None`` (or zero) this is exactly eq. (1) of the paper, where v and theta
are the horizontal ground speed and course. A steady wind is the one extension: the state
then holds air-relative speed and heading and the ground velocity is air velocity + wind.

The same functions serve the built-in SITL (``sitl.models``), which computes (a, turn_rate,
delta) from an emulated inner loop, and any fast-path simulation that wants the paper's model.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from protocols.document.link import FloatArray

X, Y, Z, V, THETA, W = range(6)
STATE_DIM = 6

ArrayLike = npt.ArrayLike


def _wind(wind_enu_mps: ArrayLike | None) -> FloatArray:
    if wind_enu_mps is None:
        return np.zeros(3)
    wind: FloatArray = np.asarray(wind_enu_mps, dtype=np.float64)
    if wind.shape[-1] != 3:
        raise ValueError(f"wind must have 3 components, got shape {wind.shape}")
    return wind


def _state(state: ArrayLike) -> FloatArray:
    s: FloatArray = np.asarray(state, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] != STATE_DIM:
        raise ValueError(f"state must have shape (N, {STATE_DIM}), got {s.shape}")
    return s


def derivative(
    state: ArrayLike,
    accel_mps2: ArrayLike,
    turn_rate_rps: ArrayLike,
    climb_accel_mps2: ArrayLike,
    wind_enu_mps: ArrayLike | None = None,
) -> FloatArray:
    """Time derivative of eq. (1) for N vehicles.

    Parameters
    ----------
    state : (N, 6) array
        Rows ``[x_m, y_m, z_m, v_mps, theta_rad, w_mps]``.
    accel_mps2, turn_rate_rps, climb_accel_mps2 : (N,) arrays or scalars
        The paper's inputs a (m/s^2), turn rate phi (rad/s) and delta (m/s^2).
    wind_enu_mps : (3,) or (N, 3) array, optional
        Steady wind (m/s) added to the position rates; None is the paper's model.

    Returns
    -------
    (N, 6) array
        ``[x', y', z', v', theta', w']`` in SI units per second.
    """
    s = _state(state)
    wind = _wind(wind_enu_mps)
    out = np.empty_like(s)
    out[:, X] = s[:, V] * np.cos(s[:, THETA])
    out[:, Y] = s[:, V] * np.sin(s[:, THETA])
    out[:, Z] = s[:, W]
    out[:, :3] += wind
    out[:, V] = accel_mps2
    out[:, THETA] = turn_rate_rps
    out[:, W] = climb_accel_mps2
    return out


def step_hold(
    state: ArrayLike,
    accel_mps2: ArrayLike,
    turn_rate_rps: ArrayLike,
    climb_accel_mps2: ArrayLike,
    dt_s: float,
    wind_enu_mps: ArrayLike | None = None,
) -> FloatArray:
    """Advance eq. (1) by ``dt_s`` with the inputs held constant (zero-order hold).

    v, theta and w are integrated exactly (they are linear in t). The horizontal position
    uses the exact arc of a constant-speed turn, ``v_mean dt sinc(turn dt / 2)`` along the
    mid-step heading, so a coordinated turn keeps its radius v / turn_rate to rounding, plus
    the first-order effect of speeding up in a turn (``a turn_rate dt^3 / 12`` toward the
    inside); the remaining error is O(a turn_rate^3 dt^5). z is exact.

    Parameters
    ----------
    state : (N, 6) array
        Rows ``[x_m, y_m, z_m, v_mps, theta_rad, w_mps]``.
    accel_mps2, turn_rate_rps, climb_accel_mps2 : (N,) arrays or scalars
        Inputs held over the step (m/s^2, rad/s, m/s^2).
    dt_s : float
        Step length (s).
    wind_enu_mps : (3,) or (N, 3) array, optional
        Steady wind (m/s).

    Returns
    -------
    (N, 6) array
        The state after ``dt_s``; theta is not wrapped.
    """
    s = _state(state)
    wind = _wind(wind_enu_mps)
    a = np.asarray(accel_mps2, dtype=np.float64)
    om = np.asarray(turn_rate_rps, dtype=np.float64)
    dl = np.asarray(climb_accel_mps2, dtype=np.float64)
    v0 = s[:, V]
    w0 = s[:, W]
    half_turn = (0.5 * dt_s) * om
    # sin(x)/x: the chord of an arc of angle 2x over its length (1 for a straight line)
    sinc = np.divide(
        np.sin(half_turn), half_turn, out=np.ones_like(half_turn), where=half_turn != 0.0
    )
    chord = (v0 + (0.5 * dt_s) * a) * dt_s * sinc
    # speeding up while turning bends the chord further into the turn: a omega dt^3 / 12
    bend = (dt_s**3 / 12.0) * a * om
    theta_mid = s[:, THETA] + half_turn
    c, sn = np.cos(theta_mid), np.sin(theta_mid)
    out = np.empty_like(s)
    out[:, X] = s[:, X] + chord * c - bend * sn
    out[:, Y] = s[:, Y] + chord * sn + bend * c
    out[:, Z] = s[:, Z] + (w0 + (0.5 * dt_s) * dl) * dt_s
    out[:, :3] += wind * dt_s
    out[:, V] = v0 + a * dt_s
    out[:, THETA] = s[:, THETA] + om * dt_s
    out[:, W] = w0 + dl * dt_s
    return out


def rk4_step(
    state: ArrayLike,
    accel_mps2: ArrayLike,
    turn_rate_rps: ArrayLike,
    climb_accel_mps2: ArrayLike,
    dt_s: float,
    wind_enu_mps: ArrayLike | None = None,
) -> FloatArray:
    """Classical RK4 step of :func:`derivative` with constant inputs (reference integrator)."""
    s = _state(state)

    def f(x: FloatArray) -> FloatArray:
        return derivative(x, accel_mps2, turn_rate_rps, climb_accel_mps2, wind_enu_mps)

    k1 = f(s)
    k2 = f(s + 0.5 * dt_s * k1)
    k3 = f(s + 0.5 * dt_s * k2)
    k4 = f(s + dt_s * k3)
    out: FloatArray = s + (dt_s / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return out


def velocity_enu(state: ArrayLike, wind_enu_mps: ArrayLike | None = None) -> FloatArray:
    """Ground velocity (N, 3) in m/s: air velocity from (v, theta, w) plus the wind."""
    s = _state(state)
    out = np.empty((s.shape[0], 3))
    out[:, 0] = s[:, V] * np.cos(s[:, THETA])
    out[:, 1] = s[:, V] * np.sin(s[:, THETA])
    out[:, 2] = s[:, W]
    out += _wind(wind_enu_mps)
    return out


def state_from_velocity(
    pos_m: ArrayLike, vel_enu_mps: ArrayLike, wind_enu_mps: ArrayLike | None = None
) -> FloatArray:
    """Build (N, 6) states from positions (N, 3) and ground velocities (N, 3), m and m/s.

    The inverse of :func:`velocity_enu`: v and theta describe the horizontal air velocity
    ``vel - wind``; a zero horizontal air velocity gives theta = 0.
    """
    pos = np.atleast_2d(np.asarray(pos_m, dtype=np.float64))
    air = np.atleast_2d(np.asarray(vel_enu_mps, dtype=np.float64)) - _wind(wind_enu_mps)
    out = np.empty((pos.shape[0], STATE_DIM))
    out[:, :3] = pos
    out[:, V] = np.hypot(air[:, 0], air[:, 1])
    out[:, THETA] = np.arctan2(air[:, 1], air[:, 0])
    out[:, W] = air[:, 2]
    return out


def wrap_pi(angle_rad: ArrayLike) -> FloatArray:
    """Wrap angles (rad) to [-pi, pi)."""
    out: FloatArray = np.remainder(np.asarray(angle_rad, dtype=np.float64) + np.pi, 2 * np.pi)
    return out - np.pi
