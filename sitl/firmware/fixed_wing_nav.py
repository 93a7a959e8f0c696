"""Fixed-wing guidance helpers (ENU, m) of the emulated autopilots: loiter circles, go-to and
line following (split from :mod:`sitl.firmware.autopilot`, which re-exports them)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from sitl import models
from sitl.swarm import Swarm


@dataclass
class FixedWingNav:
    """Guidance helpers for a fixed-wing (ENU, m): loiter circles, go-to, line following."""

    swarm: Swarm
    i: int
    bank_limit_rad: float = math.radians(45.0)
    extra: dict[str, float] = field(default_factory=dict)

    def max_lat_accel(self) -> float:
        return models.G_MPS2 * math.tan(self.bank_limit_rad)

    def loiter(
        self,
        center: tuple[float, float],
        radius_m: float,
        alt_m: float,
        ccw: bool,
        airspeed_mps: float,
        alt_rate_mps: float | None = None,
    ) -> None:
        pos = self.swarm.pos_enu_m[self.i]
        self.swarm.set_fixed_wing(
            self.i,
            airspeed_mps=airspeed_mps,
            course_enu_rad=loiter_course((pos[0], pos[1]), center, radius_m, ccw),
            max_lat_accel_mps2=self.max_lat_accel(),
            alt_m=alt_m,
            alt_rate_mps=alt_rate_mps,
        )

    def goto(
        self,
        target: tuple[float, float],
        alt_m: float,
        airspeed_mps: float,
        alt_rate_mps: float | None = None,
    ) -> float:
        """Head for ``target``; returns the horizontal distance left (m)."""
        pos = self.swarm.pos_enu_m[self.i]
        dx, dy = target[0] - pos[0], target[1] - pos[1]
        self.swarm.set_fixed_wing(
            self.i,
            airspeed_mps=airspeed_mps,
            course_enu_rad=math.atan2(dy, dx),
            max_lat_accel_mps2=self.max_lat_accel(),
            alt_m=alt_m,
            alt_rate_mps=alt_rate_mps,
        )
        return math.hypot(dx, dy)

    def follow_line(
        self,
        point: tuple[float, float],
        direction_rad: float,
        alt_m: float,
        airspeed_mps: float,
        lookahead_m: float = 40.0,
    ) -> None:
        pos = self.swarm.pos_enu_m[self.i]
        c, s = math.cos(direction_rad), math.sin(direction_rad)
        left_m = c * (pos[1] - point[1]) - s * (pos[0] - point[0])
        course = direction_rad - math.atan(left_m / lookahead_m)
        self.swarm.set_fixed_wing(
            self.i,
            airspeed_mps=airspeed_mps,
            course_enu_rad=course,
            max_lat_accel_mps2=self.max_lat_accel(),
            alt_m=alt_m,
        )


def loiter_course(
    pos: tuple[float, float], center: tuple[float, float], radius_m: float, ccw: bool
) -> float:
    """Course (rad, ENU) onto and around a circle: a vector field of tangent and radial parts.

    Far outside the circle it heads almost straight for it, on the circle it flies the
    tangent (counter-clockwise if ``ccw``), inside it turns outward.
    """
    dx, dy = pos[0] - center[0], pos[1] - center[1]
    dist = math.hypot(dx, dy)
    if dist < 1e-6:
        return 0.0
    ux, uy = dx / dist, dy / dist
    tx, ty = (-uy, ux) if ccw else (uy, -ux)
    w = max(-1.0, min(1.0, (dist - radius_m) / (0.5 * max(radius_m, 1.0))))
    k = 1.0 - 0.9 * abs(w)
    return math.atan2(ty * k - uy * w, tx * k - ux * w)
