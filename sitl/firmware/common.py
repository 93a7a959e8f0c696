"""What the emulated firmware families share: MAVLink frame groups and the fixed-wing
guidance (loiter, go-to, wings level) of ArduPlane and PX4 (split from
:mod:`sitl.firmware.families`)."""

from __future__ import annotations

import math

from protocols.wire.mavlink_ids import Frame
from sitl.firmware.autopilot import Autopilot
from sitl.firmware.fixed_wing_nav import FixedWingNav

LOCAL_FRAMES = (Frame.LOCAL_NED, Frame.LOCAL_OFFSET_NED, Frame.BODY_NED, Frame.BODY_OFFSET_NED)
REPOSITION_CHANGE_MODE = 1  # MAV_DO_REPOSITION_FLAGS_CHANGE_MODE


class FixedWingMixin(Autopilot):
    """Fixed-wing guidance shared by ArduPlane and PX4 fixed-wing."""

    nav: FixedWingNav

    def _fw_init(self) -> None:
        self.nav = FixedWingNav(self.swarm, self.i, math.radians(self._roll_limit_deg()))

    def _roll_limit_deg(self) -> float:
        return 45.0

    def _cruise_mps(self) -> float:
        return self.swarm.fw.cruise_mps

    def _alt_rate(self) -> float | None:
        """A limit on climb and sink toward loiter altitudes (None: the airframe's)."""
        return None

    def _here(self) -> tuple[float, float, float]:
        p = self.swarm.pos_enu_m[self.i]
        return float(p[0]), float(p[1]), float(p[2])

    def _loiter_here(
        self,
        radius_m: float,
        ccw: bool,
        alt_m: float | None = None,
        center: tuple[float, float] | None = None,
    ) -> None:
        x, y, z = self._here()
        c = center if center is not None else (x, y)
        alt = z if alt_m is None else alt_m

        def guide(now_s: float) -> None:
            self.nav.loiter(c, radius_m, alt, ccw, self._cruise_mps(), self._alt_rate())

        self._guide = guide
        guide(0.0)

    def _go_and_loiter(
        self, target: tuple[float, float], alt_m: float, radius_m: float, ccw: bool
    ) -> None:
        state = {"arrived": False}

        def guide(now_s: float) -> None:
            if not state["arrived"]:
                left = self.nav.goto(target, alt_m, self._cruise_mps(), self._alt_rate())
                state["arrived"] = left <= radius_m
            if state["arrived"]:
                self.nav.loiter(target, radius_m, alt_m, ccw, self._cruise_mps(), self._alt_rate())

        self._guide = guide
        guide(0.0)

    def _wings_level(self, climb_mps: float | None) -> None:
        if self.swarm.on_ground[self.i]:
            return
        course = math.atan2(self.swarm.vel_enu_mps[self.i][1], self.swarm.vel_enu_mps[self.i][0])
        if climb_mps is None:
            self.swarm.set_fixed_wing(
                self.i,
                course_enu_rad=course,
                alt_m=self._here()[2],
                airspeed_mps=self._cruise_mps(),
            )
        else:
            self.swarm.set_fixed_wing(self.i, turn_rate_rps=0.0, climb_mps=climb_mps)


# ====================================================================== ArduPlane
