"""PX4 v1.16 response constants, fitted to the real SITL (SIH) step responses.

Records: tests/data/real/px4-mc-steps.json and px4-fw-steps.json (made by
tests/real/record_px4_steps.py); tests/sitl/test_px4_response_fit.py replays their setpoint
schedules through this emulation and checks every metric within 25 %; docs/real-autopilots.md
puts measured and fitted numbers side by side.

Multicopter offboard velocity (sihsim_quadx). The real quad reaches ~75 % of a horizontal
velocity step within 3 s and the rest over ~10 s: PX4's velocity loop is PID on the
acceleration and the airframe has drag, so the P part settles at kp / (kp + drag) of the
command and the integrator slowly removes the rest. An acceleration feed-forward (the
setpoint's acceleration field) is added to the loop's output, not integrated into the
velocity setpoint. Emulated as the velocity target handed to the kinematic model::

    target = (kp cmd + a_ff + I) / (kp + drag),   dI/dt = ki (cmd - target)

Fixed-wing (sihsim_airplane). FW_AIRSPD_TRIM moves the speed only within what the SIH
airframe reaches in level flight: trim 12 -> 12.5 m/s, 15 (default) -> 13.1, 18 -> 13.8 while
descending (thrust limited); trim 10 -> 9.9 (a probe, not in the record). Emulated by
linear interpolation of those points (``fw_trim_speed_mps``, end segments extended),
reached through TECS's speed filter (first order, ``fw_speed_tau_s``) ahead of the model's
own airspeed lag.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Px4Response:
    """Fitted constants (SI units); defaults fit PX4 v1.16 SIH (docs/real-autopilots.md)."""

    mc_kp_per_s: float = 2.7  # velocity error -> acceleration (fast part)
    mc_drag_per_s: float = 0.9  # kp / (kp + drag) = 0.75: the fast plateau
    mc_ki_per_s2: float = 0.4  # (kp + drag) / ki = 9 s: the slow creep
    mc_integrator_max_mps2: float = 5.0
    # (FW_AIRSPD_TRIM, level-flight airspeed) measured on the SIH airplane, m/s
    fw_trim_speed_mps: tuple[tuple[float, float], ...] = (
        (10.0, 9.90),
        (12.0, 12.48),
        (15.0, 13.08),
        (18.0, 13.76),
    )
    fw_speed_tau_s: float = 4.0


PX4_SIH = Px4Response()


def mc_velocity_target(
    cmd: tuple[float, float],
    accel_ff: tuple[float, float],
    integ: tuple[float, float],
    dt_s: float,
    r: Px4Response = PX4_SIH,
) -> tuple[tuple[float, float], tuple[float, float]]:
    """Horizontal velocity target for the kinematic model and the new integrator (m/s^2).

    ``cmd`` in m/s and ``accel_ff`` in m/s^2 (any horizontal frame, the same one). The
    integrator sees the error left by the P part at equilibrium, ``cmd - target`` (the model's
    own lag is left out: PX4's loop does not wind up during the rise, measured), so that
    ``I -> drag cmd - a_ff`` with the time constant ``(kp + drag) / ki``.
    """
    lim = r.mc_integrator_max_mps2
    den = r.mc_kp_per_s + r.mc_drag_per_s
    target = [
        (r.mc_kp_per_s * c + a + i) / den for c, a, i in zip(cmd, accel_ff, integ, strict=True)
    ]
    new_i = [
        min(max(i + r.mc_ki_per_s2 * (c - t) * dt_s, -lim), lim)
        for i, c, t in zip(integ, cmd, target, strict=True)
    ]
    return (target[0], target[1]), (new_i[0], new_i[1])


def fw_flown_airspeed(trim_mps: float, r: Px4Response = PX4_SIH) -> float:
    """The level-flight airspeed the SIH airframe settles at for FW_AIRSPD_TRIM (m/s)."""
    pts = r.fw_trim_speed_mps
    k = 1
    while k < len(pts) - 1 and trim_mps > pts[k][0]:
        k += 1
    (t0, v0), (t1, v1) = pts[k - 1], pts[k]
    return v0 + (v1 - v0) * (trim_mps - t0) / (t1 - t0)  # linear, end segments extended


def fw_speed_filter(state_mps: float, target_mps: float, dt_s: float, r: Px4Response) -> float:
    """One step of TECS's first-order speed filter."""
    return target_mps + (state_mps - target_mps) * math.exp(-dt_s / r.fw_speed_tau_s)
