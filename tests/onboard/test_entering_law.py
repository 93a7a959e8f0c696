"""The entering law of a fixed-wing: hold the speed, turn toward the link's direction.

The vector law ``g (p_des - p)`` slows an airplane engaged off the link's direction (its
along-track part is ``g (|p_des| cos e - |p|)``); the real PX4 airplane, engaged 60 deg off
and so told to slow toward half of |v_hat|, went from 11.7 to 9.2 m/s, below its minimum
airspeed (docs/real-autopilots.md). These check the fixed-wing form against closed forms and in a
closed loop of the kinematics the executor linearises (v' = a, theta' = omega).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from onboard.guidance import GuidanceConfig, entering_acceleration
from protocols import load_link
from protocols.control.kinematics import to_fixed_wing

ROOT = Path(__file__).resolve().parents[2]
LINK = load_link(ROOT / "examples" / "paper-link.json")  # v_hat (10, 0, 0), walls |y|, |z| <= 40
FW, MC = GuidanceConfig(fixed_wing=True), GuidanceConfig(fixed_wing=False)
G = FW.enter_gain_per_s


def _p(speed_mps: float, course_deg: float, climb_mps: float = 0.0) -> np.ndarray:
    c = math.radians(course_deg)
    return np.array([speed_mps * math.cos(c), speed_mps * math.sin(c), climb_mps])


def _along_across(u: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    t = p[:2] / np.linalg.norm(p[:2])
    return float(u[:2] @ t), float(u[0] * -t[1] + u[1] * t[0])


def test_off_the_link_direction_it_holds_speed_and_turns_toward_it() -> None:
    q = np.zeros(3)  # on the axis, inside A: p_des = v_hat
    v_hat = LINK.speed_hat_mps
    for course_deg in (-60.0, 30.0, 89.0):
        p = _p(v_hat, course_deg)
        along, across = _along_across(entering_acceleration(q, p, LINK, FW), p)
        assert along == pytest.approx(0.0, abs=1e-12)  # at |p_des| already
        # the vector law's cross-track part: g |p_des| sin(e), toward the link direction
        assert across == pytest.approx(-G * v_hat * math.sin(math.radians(course_deg)))
        vec_along, _ = _along_across(entering_acceleration(q, p, LINK, MC), p)
        assert vec_along == pytest.approx(G * v_hat * (math.cos(math.radians(course_deg)) - 1))
    # slower than |v_hat| on the link's direction: speeds up, no turn
    p = _p(8.0, 0.0, climb_mps=-1.0)
    u = entering_acceleration(q, p, LINK, FW)
    assert_allclose(u, [G * (v_hat - 8.0), 0.0, G * 1.0], atol=1e-12)


def test_flying_away_it_turns_at_full_size_the_short_way() -> None:
    q, v_hat = np.zeros(3), LINK.speed_hat_mps
    for course_deg, sign in ((150.0, -1.0), (-150.0, 1.0), (100.0, -1.0)):
        p = _p(v_hat, course_deg)
        along, across = _along_across(entering_acceleration(q, p, LINK, FW), p)
        assert along == pytest.approx(0.0, abs=1e-12)
        assert across == pytest.approx(sign * G * v_hat)


def test_aligned_it_agrees_with_the_vector_law_to_first_order() -> None:
    q = np.array([-200.0, 30.0, -25.0])  # outside A: a lateral and a vertical correction
    for e_deg in (0.5, -1.0, 2.0):
        p = _p(LINK.speed_hat_mps, e_deg)
        fw, mc = entering_acceleration(q, p, LINK, FW), entering_acceleration(q, p, LINK, MC)
        assert fw[2] == mc[2]  # vertical: the vector law's
        assert np.linalg.norm(fw - mc) <= 0.02 * np.linalg.norm(mc) + G * abs(e_deg) * 0.01
    assert_allclose(entering_acceleration(q, _p(0.2, 0.0), LINK, FW),
                    entering_acceleration(q, _p(0.2, 0.0), LINK, MC))  # fmt: skip


def test_engaged_off_direction_the_airplane_turns_in_at_speed() -> None:
    """Closed loop of v' = a, theta' = omega under to_fixed_wing, engaged 60 deg off v_hat
    at |v_hat| (the real airplane's hand-over): the speed stays at |v_hat| while it turns
    onto the link's course, where the vector law slows it to 0.87 |v_hat|."""

    def fly(cfg: GuidanceConfig) -> tuple[float, float]:
        q, v, th = np.array([-300.0, 0.0, 0.0]), LINK.speed_hat_mps, math.radians(-60.0)
        slowest, dt = v, 0.02
        for _ in range(int(30.0 / dt)):
            p = np.array([v * math.cos(th), v * math.sin(th), 0.0])
            u = entering_acceleration(q, p, LINK, cfg)
            cmd = to_fixed_wing(u.reshape(1, 3), np.array([v]), np.array([th]))
            v += float(cmd.accel_mps2[0]) * dt
            th += float(cmd.turn_rate_rps[0]) * dt
            q = q + p * dt
            slowest = min(slowest, v)
        return slowest, math.degrees(abs(th))

    slowest, course_err = fly(FW)
    assert slowest >= 0.999 * LINK.speed_hat_mps
    assert course_err < 5.0  # what is left is the steer back into A (it swung out to y < -20)
    slowest_vec, _ = fly(MC)
    assert slowest_vec < 0.9 * LINK.speed_hat_mps
