"""Feedback linearisation between the double integrator and the fixed-wing model (eq. 1).

design.md section 2 item 7. With horizontal ground speed v, course theta (CCW from the
link x-axis) and vertical acceleration:

    a     =  cos(theta) u_x + sin(theta) u_y          (along-track acceleration, m/s^2)
    omega = (-sin(theta) u_x + cos(theta) u_y) / v    (turn rate, rad/s)
    delta =  u_z                                      (climb acceleration, m/s^2)

and back: u_x = cos(theta) a - v sin(theta) omega, u_y = sin(theta) a + v cos(theta) omega.
The map needs v > 0; the fixed-wing limits keep it flyable and report, per vehicle, where
they changed the command: |a| <= accel_max, no deceleration at or below v_min (nor
acceleration at or above v_max), |omega| <= g tan(bank_max) / v, |delta| <= climb_accel_max,
and no further climb (sink) at the climb (sink) rate limit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from protocols.document.link import FloatArray

G_MPS2 = 9.80665
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class FixedWingLimits:
    """What a fixed-wing airframe can fly (SI units)."""

    v_min_mps: float
    v_max_mps: float
    bank_max_rad: float
    climb_max_mps: float
    sink_max_mps: float
    accel_max_mps2: float
    climb_accel_max_mps2: float = 0.5 * G_MPS2
    g_mps2: float = G_MPS2

    def turn_rate_max_rps(self, v_mps: npt.ArrayLike) -> FloatArray:
        """Coordinated-turn limit ``g tan(bank_max) / v`` (v floored at v_min), rad/s."""
        v = np.maximum(np.asarray(v_mps, dtype=np.float64), max(self.v_min_mps, 1e-9))
        out: FloatArray = self.g_mps2 * np.tan(self.bank_max_rad) / v
        return out


@dataclass(frozen=True)
class FixedWingCommand:
    """Fixed-wing inputs (N,) and, per vehicle, which limit changed them."""

    accel_mps2: FloatArray
    turn_rate_rps: FloatArray
    climb_accel_mps2: FloatArray
    clipped_accel: BoolArray  # |a| was above accel_max
    clipped_speed: BoolArray  # v below v_min, or a pushed v further out of [v_min, v_max]
    clipped_turn: BoolArray  # |omega| was above g tan(bank_max) / v
    clipped_climb: BoolArray  # |delta| above its limit, or climbing (sinking) at the rate limit

    @property
    def clipped(self) -> BoolArray:
        """Any limit acted on the vehicle."""
        out: BoolArray = (
            self.clipped_accel | self.clipped_speed | self.clipped_turn | self.clipped_climb
        )
        return out


def speed_and_course(p_mps: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Horizontal ground speed (m/s) and course theta (rad, CCW from x) of velocities (N, 3)."""
    p = np.asarray(p_mps, dtype=np.float64).reshape(-1, 3)
    v: FloatArray = np.hypot(p[:, 0], p[:, 1])
    theta: FloatArray = np.arctan2(p[:, 1], p[:, 0])
    return v, theta


def to_fixed_wing(
    u_mps2: npt.ArrayLike,
    v_mps: npt.ArrayLike,
    theta_rad: npt.ArrayLike,
    limits: FixedWingLimits | None = None,
    *,
    climb_mps: npt.ArrayLike | None = None,
) -> FixedWingCommand:
    """Double-integrator accelerations (N, 3) to fixed-wing inputs, with limits.

    Parameters
    ----------
    u_mps2 : array_like, shape (N, 3)
        Accelerations in the link frame, m/s^2.
    v_mps : array_like, shape (N,)
        Horizontal ground speeds, m/s (> 0; below v_min the limits use v_min and flag it).
    theta_rad : array_like, shape (N,)
        Courses, rad CCW from the link x-axis.
    limits : FixedWingLimits, optional
        Without limits the exact inverse of :func:`from_fixed_wing` (v must be > 0).
    climb_mps : array_like, shape (N,), optional
        Current vertical speeds, m/s, for the climb/sink rate limits.

    Returns
    -------
    FixedWingCommand
    """
    u = np.asarray(u_mps2, dtype=np.float64).reshape(-1, 3)
    n = u.shape[0]
    v = np.broadcast_to(np.asarray(v_mps, dtype=np.float64), (n,))
    th = np.broadcast_to(np.asarray(theta_rad, dtype=np.float64), (n,))
    c, s = np.cos(th), np.sin(th)
    a = c * u[:, 0] + s * u[:, 1]
    lateral = -s * u[:, 0] + c * u[:, 1]
    delta = u[:, 2].copy()
    none = np.zeros(n, dtype=bool)
    if limits is None:
        if np.any(v <= 0.0):
            raise ValueError("the feedback linearisation needs a horizontal speed v > 0")
        return FixedWingCommand(a, lateral / v, delta, none, none.copy(), none.copy(), none.copy())
    lim = limits
    v_eff = np.maximum(v, max(lim.v_min_mps, 1e-9))
    omega = lateral / v_eff
    clipped_accel = np.abs(a) > lim.accel_max_mps2
    a = np.clip(a, -lim.accel_max_mps2, lim.accel_max_mps2)
    slow = (v <= lim.v_min_mps) & (a < 0.0)
    fast = (v >= lim.v_max_mps) & (a > 0.0)
    clipped_speed = slow | fast | (v < lim.v_min_mps)
    a = np.where(slow | fast, 0.0, a)
    w_max = lim.turn_rate_max_rps(v)
    clipped_turn = np.abs(omega) > w_max
    omega = np.clip(omega, -w_max, w_max)
    clipped_climb = np.abs(delta) > lim.climb_accel_max_mps2
    delta = np.clip(delta, -lim.climb_accel_max_mps2, lim.climb_accel_max_mps2)
    if climb_mps is not None:
        w = np.broadcast_to(np.asarray(climb_mps, dtype=np.float64), (n,))
        stop = ((w >= lim.climb_max_mps) & (delta > 0.0)) | (
            (w <= -lim.sink_max_mps) & (delta < 0.0)
        )
        clipped_climb = clipped_climb | stop
        delta = np.where(stop, 0.0, delta)
    return FixedWingCommand(
        a, omega, delta, clipped_accel, clipped_speed, clipped_turn, clipped_climb
    )


def from_fixed_wing(
    accel_mps2: npt.ArrayLike,
    turn_rate_rps: npt.ArrayLike,
    climb_accel_mps2: npt.ArrayLike,
    v_mps: npt.ArrayLike,
    theta_rad: npt.ArrayLike,
) -> FloatArray:
    """Fixed-wing inputs (N,) back to double-integrator accelerations (N, 3), m/s^2."""
    a = np.asarray(accel_mps2, dtype=np.float64).reshape(-1)
    omega = np.asarray(turn_rate_rps, dtype=np.float64).reshape(-1)
    delta = np.asarray(climb_accel_mps2, dtype=np.float64).reshape(-1)
    v = np.asarray(v_mps, dtype=np.float64).reshape(-1)
    th = np.asarray(theta_rad, dtype=np.float64).reshape(-1)
    c, s = np.cos(th), np.sin(th)
    n = max(a.size, omega.size, delta.size, v.size, th.size)
    u = np.empty((n, 3))
    u[:, 0] = c * a - v * s * omega
    u[:, 1] = s * a + v * c * omega
    u[:, 2] = delta
    return u
