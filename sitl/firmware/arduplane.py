"""ArduPlane's command and mode semantics (GCS_MAVLink_Plane.cpp, mode_guided.cpp) on top of
:class:`sitl.firmware.autopilot.Autopilot`; docs/sitl.md gives the file and function of every
rule."""

from __future__ import annotations

import math
from typing import ClassVar

from protocols.wire.mavlink_ids import Cmd, Frame, HeadingType, Result, SpeedType
from sitl import models
from sitl.firmware.common import (
    REPOSITION_CHANGE_MODE,
    FixedWingMixin,
)
from sitl.firmware.flavours import Mode, Nav
from sitl.firmware.requests import GLOBAL_FRAMES, CommandRequest, PositionTarget, as_int

# HEADING_TYPE_DEFAULT (GUIDED_CHANGE_HEADING param1): not in mavlink_ids.HeadingType yet
HEADING_TYPE_DEFAULT = 2


class ArduPlane(FixedWingMixin):
    """ArduPlane 4.8 (no quadplane)."""

    MODE_COMMANDS: ClassVar[dict[int, str]] = {
        Cmd.NAV_RETURN_TO_LAUNCH: "RTL",
        Cmd.NAV_LOITER_UNLIM: "LOITER",
    }

    def _init_family(self) -> None:
        self._fw_init()
        self.g_speed_mps: float | None = None
        self.g_heading: tuple[int, float, float] | None = None  # (type, rad ENU, accel)
        self.g_alt: tuple[float, float] | None = None  # (alt ENU m, rate m/s)

    def _roll_limit_deg(self) -> float:
        return float(self.params["ROLL_LIMIT_DEG"])

    def _cruise_mps(self) -> float:
        if self.mode.nav == Nav.GUIDED and self.g_speed_mps is not None:
            return self.g_speed_mps
        return float(self.params["AIRSPEED_CRUISE"])

    def _alt_rate(self) -> float | None:
        if self.mode.nav == Nav.GUIDED and self.g_alt is not None and math.isfinite(self.g_alt[1]):
            return self.g_alt[1]
        return None

    def _loiter_radius(self) -> tuple[float, bool]:
        r = float(self.params["WP_LOITER_RAD"])
        return max(abs(r), 5.0), r < 0

    def _on_param(self, name: str, value: float) -> None:
        if name == "ROLL_LIMIT_DEG":
            self.nav.bank_limit_rad = math.radians(max(value, 1.0))

    # ---------------------------------------------------------------- modes
    def _enter(self, mode: Mode, now_s: float) -> None:
        self.g_speed_mps, self.g_heading, self.g_alt = None, None, None  # Mode::enter resets
        airborne = not self.swarm.on_ground[self.i]
        nav = mode.nav
        radius, ccw = self._loiter_radius()
        if nav == Nav.TAKEOFF:
            if airborne:
                alt = max(self._here()[2], float(self.params["TKOFF_ALT"]))
                self._loiter_here(radius, ccw, alt)
            elif self.armed:
                self._launch(now_s)
        elif not airborne:
            return
        elif nav == Nav.GLIDE:
            self._wings_level(-float(self.params["TECS_SINK_MIN"]))
        elif nav == Nav.CRUISE:
            self._wings_level(None)
        elif nav == Nav.CIRCLE:
            v = max(float(self.swarm.airspeed_mps[self.i]), 1.0)
            bank = math.radians(self._roll_limit_deg() / 3.0)
            self.swarm.set_fixed_wing(
                self.i, turn_rate_rps=models.G_MPS2 * math.tan(bank) / v, alt_m=self._here()[2]
            )
        elif nav == Nav.AUTO:
            self._set_mode(self.flavour.mode("RTL"), now_s, "Mission: no commands, RTL")
        elif nav == Nav.RTL:
            rtl_alt = float(self.params["RTL_ALTITUDE"])
            alt = self._here()[2] if rtl_alt < 0 else rtl_alt
            rtl_r = float(self.params["RTL_RADIUS"])
            if rtl_r != 0:
                radius, ccw = abs(rtl_r), rtl_r < 0
            self._go_and_loiter(self.home_enu_m[:2], alt, radius, ccw)
        elif nav in (Nav.LOITER, Nav.GUIDED):
            self._loiter_here(radius, ccw)

    def _on_armed(self, now_s: float) -> None:
        if self.mode.nav == Nav.TAKEOFF and self.swarm.on_ground[self.i]:
            self._launch(now_s)

    def _launch(self, now_s: float) -> None:
        alt = float(self.params["TKOFF_ALT"])
        x, y, _ = self._here()
        theta = float(self.swarm.theta_enu_rad[self.i])
        dist = float(self.params["TKOFF_DIST"])
        center = (x + dist * math.cos(theta), y + dist * math.sin(theta))
        self.swarm.launch(self.i, alt)
        heading_deg = math.degrees(math.pi / 2 - theta) % 360
        self.say(f"Takeoff to {alt:.0f}m for {dist:.1f}m heading {heading_deg:.1f} deg")
        radius, ccw = self._loiter_radius()

        def guide(t: float) -> None:
            if int(self.swarm.phase[self.i]) == models.FLYING:
                self._loiter_here(radius, ccw, alt, center)

        self._guide = guide

    # ---------------------------------------------------------------- commands
    def _command(self, req: CommandRequest, now_s: float) -> Result:
        c = req.command
        guided = self.mode.nav == Nav.GUIDED
        if c == Cmd.GUIDED_CHANGE_SPEED:
            if not guided:
                return Result.FAILED
            if as_int(req.params[0]) != SpeedType.AIRSPEED:  # the only one it takes
                return Result.DENIED
            speed = req.params[1]
            if not self.params["AIRSPEED_MIN"] <= speed <= self.params["AIRSPEED_MAX"]:
                return Result.FAILED  # ModeGuided::handle_change_airspeed (NaN too)
            self.g_speed_mps = speed
            self._apply_guided()
            return Result.ACCEPTED
        if c == Cmd.GUIDED_CHANGE_ALTITUDE:
            if not guided:
                return Result.FAILED
            if req.z in (-1.0, 0.0) or not math.isfinite(req.z):
                return Result.DENIED
            alt = self._alt_enu(
                req.z, Frame.GLOBAL_RELATIVE_ALT if req.frame is None else req.frame
            )
            if alt is None:
                return Result.DENIED
            rate = req.params[2]
            self.g_alt = (
                alt,
                math.inf if rate == 0 or not math.isfinite(rate) else max(abs(rate), 0.01),
            )
            self._apply_guided()
            return Result.ACCEPTED
        if c == Cmd.GUIDED_CHANGE_HEADING:
            if not guided:
                return Result.FAILED
            heading_deg = req.params[1]
            if not 0.0 <= heading_deg < 360.0:
                return Result.DENIED
            kind = as_int(req.params[0])
            if kind == HEADING_TYPE_DEFAULT:  # back to the guided loiter
                self.g_heading = None
                self._enter_guided_loiter()
                return Result.ACCEPTED
            if kind not in (HeadingType.COURSE_OVER_GROUND, HeadingType.HEADING):
                return Result.DENIED
            theta = math.radians(90.0 - heading_deg)
            accel = req.params[2] if math.isfinite(req.params[2]) else 0.05
            self.g_heading = (kind, theta, max(accel, 0.05))
            self._apply_guided()
            return Result.ACCEPTED
        if c == Cmd.DO_CHANGE_SPEED:
            if self.mode.nav not in (Nav.GUIDED, Nav.AUTO):
                return Result.FAILED
            speed = req.params[1]
            if as_int(req.params[0]) == SpeedType.AIRSPEED and speed > 0:
                lo, hi = self.params["AIRSPEED_MIN"], self.params["AIRSPEED_MAX"]
                self.params.set("AIRSPEED_CRUISE", min(max(speed, lo), hi))
                self._apply_guided()
                return Result.ACCEPTED
            ground = as_int(req.params[0]) == SpeedType.GROUNDSPEED
            return Result.ACCEPTED if ground and speed > 0 else Result.FAILED
        if c == Cmd.DO_REPOSITION:
            if req.pos_enu_m is None:
                return Result.DENIED
            if not (as_int(req.params[1]) & REPOSITION_CHANGE_MODE or guided):
                return Result.FAILED
            alt = self._alt_enu(
                req.z, Frame.GLOBAL_RELATIVE_ALT if req.frame is None else req.frame
            )
            if alt is None:
                return Result.DENIED
            self._set_mode(self.flavour.mode("GUIDED"), now_s)
            radius, _ = self._loiter_radius()
            if math.isfinite(req.params[2]) and req.params[2] > 0:
                radius = req.params[2]
            self._go_and_loiter(
                req.pos_enu_m, alt, radius, not math.isnan(req.params[3]) and req.params[3] != 0
            )
            return Result.ACCEPTED
        if c == Cmd.DO_CHANGE_ALTITUDE:
            alt = self._alt_enu(req.params[0], as_int(req.params[1]))
            if alt is None:
                return Result.DENIED
            self.g_alt = (alt, math.inf)
            self._apply_guided()
            return Result.ACCEPTED
        if c == Cmd.NAV_TAKEOFF:  # quadplane only (Q_ENABLE 0 here)
            return (
                Result.DENIED if req.frame not in (None, Frame.LOCAL_OFFSET_NED) else Result.FAILED
            )
        if c == Cmd.MISSION_START:
            if req.params[0] != 0 or req.params[1] != 0:
                return Result.DENIED
            self._set_mode(self.flavour.mode("AUTO"), now_s)
            return Result.ACCEPTED
        return Result.UNSUPPORTED

    def _alt_enu(self, alt: float, frame: int) -> float | None:
        if frame not in GLOBAL_FRAMES or not math.isfinite(alt):
            return None
        if frame in (Frame.GLOBAL, Frame.GLOBAL_INT):
            return alt - self.config.origin_alt_amsl_m
        return alt  # above home (flat ground: above terrain too)

    def _enter_guided_loiter(self) -> None:
        radius, ccw = self._loiter_radius()
        alt = self.g_alt[0] if self.g_alt else None
        self._loiter_here(radius, ccw, alt)

    def _apply_guided(self) -> None:
        """Push the GUIDED_CHANGE_* targets to the model (heading replaces the loiter)."""
        if self.mode.nav != Nav.GUIDED or self.swarm.on_ground[self.i]:
            return
        if self.g_heading is None:
            if self.g_alt is not None or self.g_speed_mps is not None:
                self._enter_guided_loiter()
            return
        self._guide = None
        kind, theta, accel = self.g_heading
        cmd: dict[str, float] = {"max_lat_accel_mps2": accel, "airspeed_mps": self._cruise_mps()}
        cmd["course_enu_rad" if kind == HeadingType.COURSE_OVER_GROUND else "theta_enu_rad"] = theta
        if self.g_alt is not None:
            alt, rate = self.g_alt
            cmd["alt_m"] = alt
            if math.isfinite(rate):
                cmd["alt_rate_mps"] = rate
        self.swarm.set_fixed_wing(self.i, **cmd)

    def _position_target(self, req: PositionTarget, now_s: float) -> None:
        if self.mode.nav != Nav.GUIDED:
            return
        if req.global_frame:
            if req.pos_enu_m is not None and req.uses(0b100) and math.isfinite(req.pos_enu_m[2]):
                self.g_alt = (req.pos_enu_m[2], math.inf)  # altitude only (the firmware too)
                self._apply_guided()
        elif req.frame == Frame.LOCAL_OFFSET_NED and math.isfinite(req.position[2]):
            base = self.g_alt[0] if self.g_alt else self._here()[2]
            self.g_alt = (base - req.position[2], math.inf)
            self._apply_guided()

    def _update(self, now_s: float) -> None:
        delay = float(self.params["LAND_DISARMDELAY"])
        if (
            self.armed
            and self.landed_at_s is not None
            and delay > 0
            and now_s - self.landed_at_s >= delay
        ):
            self.disarm(now_s, reason="Auto disarmed")


# ====================================================================== ArduCopter
