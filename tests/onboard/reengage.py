"""What the entering law allows a re-engaging executor to command (issue 18, item 4).

An executor started on an aircraft that is already flying (its predecessor killed) must not
jump its references: its first setpoints start from the measured state. For a multicopter
the setpoint velocity is ``p + u lead`` (``onboard.guidance.to_guidance``), and the entering
law's ``u = g (p_des - p)`` (``onboard.guidance.entering_acceleration``, g =
``enter_gain_per_s``, p_des = v_hat + a lateral correction into the set A of at most
``enter_lateral_gain_per_s`` x the distance short of A, capped at 0.8 |v_hat|). Inside the
tube the executor goes to FOLLOWING in its first step, where the protocol's u = walls' push -
K (p - v_hat) (``protocols.control.apf``, alone: no pair term) has the same form. So a
setpoint may differ from the measured velocity by at most::

    lead x (max(g, K) |v_hat - p| + max(g |correction|, |walls' push|))

and a fixed-wing's speed and course setpoints (speed v + a lead, course theta + omega lead,
``a`` and ``v omega`` the along- and cross-track parts of u) by as much in m/s, and by that
over the speed in rad. Used by tests/onboard/test_executor_restart.py (emulated autopilots)
and tests/real/test_arducopter_restart.py (the real ArduCopter).
"""

from __future__ import annotations

import math

import numpy as np

from onboard.guidance import GuidanceConfig
from protocols.control.potentials import wall_acceleration, wall_planes
from protocols.document.link import Link


def step_bound_mps(q_m: np.ndarray, p_mps: np.ndarray, link: Link, cfg: GuidanceConfig) -> float:
    """The most a setpoint velocity may differ from the measured ``p_mps`` at ``q_m``
    (link frame) under the entering law or the protocol alone, m/s (module docstring)."""
    q, p = np.asarray(q_m, dtype=float), np.asarray(p_mps, dtype=float)
    unit, offsets = wall_planes(link)
    short = np.maximum(link.d_hat_b_m - (offsets - unit @ q), 0.0)
    correction = min(cfg.enter_lateral_gain_per_s * float(np.linalg.norm(short @ unit)),
                     0.8 * link.speed_hat_mps)  # fmt: skip
    gain = max(cfg.enter_gain_per_s, link.K_per_s)
    push = float(np.linalg.norm(wall_acceleration(q.reshape(1, 3), link)))
    v_err = float(np.linalg.norm(np.asarray(link.v_hat_mps) - p))
    return cfg.lead_s * (gain * v_err + max(cfg.enter_gain_per_s * correction, push))


def course_of(vel_ned: tuple[float, float, float] | list[float]) -> float:
    """Course over ground, deg in [0, 360), of a NED velocity."""
    return math.degrees(math.atan2(vel_ned[1], vel_ned[0])) % 360.0


def angle_deg(a: float, b: float) -> float:
    """|a - b| of two courses, deg in [0, 180]."""
    return abs((a - b + 180.0) % 360.0 - 180.0)
