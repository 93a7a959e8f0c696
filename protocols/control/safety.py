"""Energy levels below which Theorem 1's constraints C1-C3 hold, and the spacing r*.

    c1* = psi(||d_min||_s)                                   separation (C2)
    c2* = 1/2 min(v_max - |v_hat|, |v_hat| - v_min)^2        speed |p_i| in [v_min, v_max] (C1)
    c3* = psi_b(d_b_min)                                     boundary (C3)
    c*  = min(c1*, c2*, c3*)
    r*  = sqrt(((1 + eps d_hat)^2 - 1) / eps)                 |q_ij| at which ||q_ij||_s = d_hat

Alongside, the values the paper prints (design.md section 2 errata 4-6): c3* as
phi_b(d_b_min), and c* = 8.3069 for Table 1. Every difference comes with a one-line reason.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from protocols.control.potentials import log_cosh, phi, psi, sigma_norm_of_distance
from protocols.document.link import Link

PAPER_C_STAR = 8.3069
"""c* the paper reports for its Table 1 (= log cosh 9 = psi at a sigma-norm of 1.0)."""


@dataclass(frozen=True)
class SafetyConstants:
    """c1*, c2*, c3*, c* (m^2/s^2) and r* (m) of a link, with the paper's printed values.

    ``printed`` maps ``c1_star, c2_star, c3_star, c_star`` to what the paper's formulas (or,
    for ``c_star``, its reported number) give; ``explanations`` maps the same keys to one
    line saying why computed and printed differ (or that they agree).
    """

    c1_star: float
    c2_star: float
    c3_star: float
    c_star: float
    r_star_m: float
    printed: Mapping[str, float] = field(default_factory=dict)
    explanations: Mapping[str, str] = field(default_factory=dict)

    @property
    def binding(self) -> str:
        """Which constant sets c*: ``"c1_star"``, ``"c2_star"`` or ``"c3_star"``."""
        vals = {"c1_star": self.c1_star, "c2_star": self.c2_star, "c3_star": self.c3_star}
        return min(vals, key=lambda k: vals[k])


def c1_star(link: Link) -> float:
    """psi(||d_min||_s): H below it keeps every pair at least d_min apart."""
    return float(psi(sigma_norm_of_distance(link.d_min_m, link.eps), link.d_hat_m))


def c2_star(link: Link) -> float:
    """1/2 v_tilde^2, v_tilde = min(v_max - |v_hat|, |v_hat| - v_min)."""
    speed = link.speed_hat_mps
    v_tilde = min(link.v_max_mps - speed, speed - link.v_min_mps)
    return 0.5 * v_tilde * v_tilde


def c3_star(link: Link) -> float:
    """psi_b(d_b_min): H below it keeps every vehicle at least d_b_min inside every wall."""
    return float(psi(link.d_b_min_m, link.d_hat_b_m))


def safety_constants(link: Link) -> SafetyConstants:
    """All constants of ``link``, with the paper's printed values and why they differ."""
    c1, c2, c3 = c1_star(link), c2_star(link), c3_star(link)
    c = min(c1, c2, c3)
    sig_min = float(sigma_norm_of_distance(link.d_min_m, link.eps))
    c3_printed = float(phi(link.d_b_min_m, link.d_hat_b_m))
    plain = float(psi(link.d_min_m, link.d_hat_m))
    # the sigma-norm whose psi is the paper's 8.3069: log cosh(x - d_hat) = 8.3069
    x_paper = link.d_hat_m - _inverse_log_cosh(PAPER_C_STAR)
    printed = {"c1_star": c1, "c2_star": c2, "c3_star": c3_printed, "c_star": PAPER_C_STAR}
    explanations = {
        "c1_star": (
            f"same formula; psi(||d_min||_s) with ||{link.d_min_m:g}||_s = {sig_min:.4f}"
            f" (psi of the plain d_min would be {plain:.4f})"
        ),
        "c2_star": (
            "same value; the paper's C1 bounds |p - v_hat|, but this bound proves the speed"
            " |p| in [v_min, v_max]"
        ),
        "c3_star": (
            f"the paper prints phi_b(d_b_min) = {c3_printed:.4f}, an energy level no H >= 0"
            " stays under; the proof of (iii) gives psi_b(d_b_min)"
        ),
        "c_star": (
            f"the paper reports {PAPER_C_STAR} for Table 1 = psi at a sigma-norm of"
            f" {x_paper:.2f}, no literal reading of the table; computed min(c1*, c2*, c3*)"
        ),
    }
    return SafetyConstants(
        c1_star=c1,
        c2_star=c2,
        c3_star=c3,
        c_star=c,
        r_star_m=link.r_star_m,
        printed=MappingProxyType(printed),
        explanations=MappingProxyType(explanations),
    )


def _inverse_log_cosh(value: float) -> float:
    """t >= 0 with log cosh t = value (value >= 0), by Newton's method from an exact start."""
    t = value + float(np.log(2.0))  # log cosh t ~ t - log 2 for large t
    for _ in range(60):
        f = float(log_cosh(t)) - value
        t -= f / max(float(np.tanh(t)), 1e-300)
        if abs(f) < 1e-15:
            break
    return t
