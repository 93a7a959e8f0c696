"""Each firmware family's command and mode semantics on top of :class:`sitl.autopilot.Autopilot`.

ArduPlane (GCS_MAVLink_Plane.cpp, mode_guided.cpp), ArduCopter (GCS_MAVLink_Copter.cpp,
mode_guided.cpp) and PX4 (Commander.cpp, offboardCheck.cpp, failsafe.cpp) as emulated
here; docs/sitl.md gives the file and function of every rule and what could not be matched.
"""

from __future__ import annotations

import logging
import math

from sitl import models
from sitl.autopilot import (
    ACC_IGNORE,
    FORCE_SET,
    POS_IGNORE,
    VEL_IGNORE,
    YAW_IGNORE,
    Autopilot,
    CommandRequest,
    FixedWingNav,
    PositionTarget,
    SetModeRequest,
    all_finite,
    as_int,
    enu_from_ned,
    rotate_body_to_ned,
)
from sitl.flavours import Cmd, Frame, Mode, ModeFlag, Nav, Result, Severity, px4_mode
from sitl.px4_response import PX4_SIH, fw_flown_airspeed, fw_speed_filter, mc_velocity_target

log = logging.getLogger(__name__)

LOCAL_FRAMES = (Frame.LOCAL_NED, Frame.LOCAL_OFFSET_NED, Frame.BODY_NED, Frame.BODY_OFFSET_NED)
# ArduPilot's mavlink_coordinate_frame_to_location_alt_frame
ALT_FRAMES = (
    Frame.GLOBAL,
    Frame.GLOBAL_INT,
    Frame.GLOBAL_RELATIVE_ALT,
    Frame.GLOBAL_RELATIVE_ALT_INT,
    Frame.GLOBAL_TERRAIN_ALT,
    Frame.GLOBAL_TERRAIN_ALT_INT,
)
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
class ArduPlane(FixedWingMixin):
    """ArduPlane 4.8 (no quadplane)."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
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
            if as_int(req.params[0]) != 0:  # SPEED_TYPE_AIRSPEED only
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
            if kind == 2:  # HEADING_TYPE_DEFAULT: back to the guided loiter
                self.g_heading = None
                self._enter_guided_loiter()
                return Result.ACCEPTED
            if kind not in (0, 1):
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
            if as_int(req.params[0]) == 0 and speed > 0:
                lo, hi = self.params["AIRSPEED_MIN"], self.params["AIRSPEED_MAX"]
                self.params.set("AIRSPEED_CRUISE", min(max(speed, lo), hi))
                self._apply_guided()
                return Result.ACCEPTED
            return Result.ACCEPTED if as_int(req.params[0]) == 1 and speed > 0 else Result.FAILED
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
        if c == Cmd.NAV_RETURN_TO_LAUNCH:
            self._set_mode(self.flavour.mode("RTL"), now_s)
            return Result.ACCEPTED
        if c == Cmd.NAV_LOITER_UNLIM:
            self._set_mode(self.flavour.mode("LOITER"), now_s)
            return Result.ACCEPTED
        if c == Cmd.MISSION_START:
            if req.params[0] != 0 or req.params[1] != 0:
                return Result.DENIED
            self._set_mode(self.flavour.mode("AUTO"), now_s)
            return Result.ACCEPTED
        return Result.UNSUPPORTED

    def _alt_enu(self, alt: float, frame: int) -> float | None:
        if frame not in ALT_FRAMES or not math.isfinite(alt):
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
        cmd["course_enu_rad" if kind == 0 else "theta_enu_rad"] = theta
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
class ArduCopter(Autopilot):
    """ArduCopter 4.8 (a quad)."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.sp_s = -math.inf  # last velocity/acceleration setpoint (GUID_TIMEOUT)
        self.sp_times_out = False
        self.ground_since_s: float | None = None

    def _here(self) -> tuple[float, float, float]:
        p = self.swarm.pos_enu_m[self.i]
        return float(p[0]), float(p[1]), float(p[2])

    def _hold(self) -> None:
        if not self.swarm.on_ground[self.i]:
            self.swarm.set_multicopter(self.i, pos_enu_m=self._here())

    def _mode_blocker(self, mode: Mode, now_s: float) -> str:
        return "Auto mode requires a mission" if mode.needs == "mission" else ""

    def _enter(self, mode: Mode, now_s: float) -> None:
        self.sp_times_out = False
        if mode.nav in (Nav.LOITER, Nav.GUIDED):
            self._hold()
        elif mode.nav == Nav.LAND:
            self.swarm.land(self.i)
        elif mode.nav == Nav.RTL and not self.swarm.on_ground[self.i]:
            self._start_rtl()

    def _start_rtl(self) -> None:
        hx, hy, _ = self.home_enu_m
        alt = max(self._here()[2], float(self.params["RTL_ALT_M"]))
        stage = {"k": 0, "t": 0.0}

        def guide(now_s: float) -> None:
            x, y, z = self._here()
            if stage["k"] == 0:  # climb
                self.swarm.set_multicopter(self.i, pos_enu_m=(x, y, alt))
                if abs(z - alt) < 0.5:
                    stage["k"] = 1
            if stage["k"] == 1:  # return
                self.swarm.set_multicopter(self.i, pos_enu_m=(hx, hy, alt))
                if math.hypot(x - hx, y - hy) < float(self.params["WP_RADIUS_M"]):
                    stage["k"], stage["t"] = 2, now_s
            if stage["k"] == 2 and now_s - stage["t"] >= self.params["RTL_LOIT_TIME"] / 1000.0:
                stage["k"] = 3
                self.swarm.land(self.i)
                self._guide = None

        self._guide = guide

    def _command(self, req: CommandRequest, now_s: float) -> Result:
        c = req.command
        if c == Cmd.NAV_TAKEOFF:
            alt = req.z
            if not (self.armed and self.mode.name in ("GUIDED", "LOITER", "POSHOLD")):
                return Result.FAILED
            if not self.swarm.on_ground[self.i] or not math.isfinite(alt) or alt <= 0:
                return Result.FAILED
            self.swarm.launch(self.i, alt)
            self.sp_times_out = False
            return Result.ACCEPTED
        if c == Cmd.NAV_LAND:
            self._set_mode(self.flavour.mode("LAND"), now_s)
            return Result.ACCEPTED
        if c == Cmd.NAV_RETURN_TO_LAUNCH:
            self._set_mode(self.flavour.mode("RTL"), now_s)
            return Result.ACCEPTED
        if c == Cmd.NAV_LOITER_UNLIM:
            self._set_mode(self.flavour.mode("LOITER"), now_s)
            return Result.ACCEPTED
        if c == Cmd.DO_CHANGE_SPEED:
            return Result.ACCEPTED if req.params[1] > 0 else Result.FAILED
        if c == Cmd.DO_REPOSITION:
            if req.pos_enu_m is None or not math.isfinite(req.z):
                return Result.DENIED
            if self.mode.nav != Nav.GUIDED and not as_int(req.params[1]) & REPOSITION_CHANGE_MODE:
                return Result.FAILED
            self._set_mode(self.flavour.mode("GUIDED"), now_s)
            if not self.swarm.on_ground[self.i]:
                self.swarm.set_multicopter(self.i, pos_enu_m=(*req.pos_enu_m, req.z))
            return Result.ACCEPTED
        if c == Cmd.MISSION_START:
            return Result.FAILED
        return Result.UNSUPPORTED

    def _position_target(self, req: PositionTarget, now_s: float) -> None:
        # GCS_MAVLINK_Copter::handle_message_set_position_target_local_ned / _global_int
        if self.mode.nav != Nav.GUIDED:
            return
        if not req.global_frame and req.frame not in LOCAL_FRAMES:
            return
        pos_used, vel_used, acc_used = (
            req.uses(POS_IGNORE),
            req.uses(VEL_IGNORE),
            req.uses(ACC_IGNORE),
        )
        if req.type_mask & FORCE_SET and acc_used:
            return
        yaw = float(self.swarm.theta_enu_rad[self.i])
        body = req.frame in (Frame.BODY_NED, Frame.BODY_OFFSET_NED)
        values = [*req.velocity] if vel_used else []
        values += [*req.acceleration] if acc_used else []
        values += [*req.position] if pos_used and not req.global_frame else []
        if not all_finite(*values) or (
            pos_used and req.global_frame and not all_finite(*(req.pos_enu_m or (math.nan,)))
        ):
            log.info("vehicle %d: non-finite setpoint, guided stops", self.sysid)
            self._hold()
            return
        pos = None
        if pos_used:
            if req.pos_enu_m is not None:
                pos = req.pos_enu_m
            else:
                p = rotate_body_to_ned(req.position, yaw) if body else req.position
                origin = self._here() if req.frame != Frame.LOCAL_NED else self.home_enu_m
                e = enu_from_ned((p[0], p[1], p[2]))
                pos = (origin[0] + e[0], origin[1] + e[1], origin[2] + e[2])
        vel = enu_from_ned(rotate_body_to_ned(req.velocity, yaw) if body else req.velocity)
        acc = enu_from_ned(rotate_body_to_ned(req.acceleration, yaw) if body else req.acceleration)
        yaw_cmd = (
            None
            if req.type_mask & YAW_IGNORE or not math.isfinite(req.yaw_rad)
            else math.pi / 2 - req.yaw_rad
        )
        if self.swarm.on_ground[self.i]:
            return  # landed: make_safe_ground_handling, the target is dropped
        if pos is not None:
            self.swarm.set_multicopter(self.i, pos_enu_m=pos, yaw_enu_rad=yaw_cmd)
            self.sp_times_out = vel_used or acc_used
        elif vel_used:
            self.swarm.set_multicopter(
                self.i,
                vel_enu_mps=vel,
                accel_enu_mps2=acc if acc_used else None,
                yaw_enu_rad=yaw_cmd,
            )
            self.sp_times_out = True
        elif acc_used:
            self.swarm.set_multicopter(self.i, accel_enu_mps2=acc, yaw_enu_rad=yaw_cmd)
            self.sp_times_out = True
        else:
            self._hold()  # "input is not valid so stop"
            self.sp_times_out = False
        self.sp_s = now_s

    def _update(self, now_s: float) -> None:
        on_ground = bool(self.swarm.on_ground[self.i])
        if (
            self.mode.nav == Nav.GUIDED
            and self.sp_times_out
            and now_s - self.sp_s > float(self.params["GUID_TIMEOUT"])
        ):
            self.sp_times_out = False  # velocity 0 and hold, as velaccel_control_run does
            self.swarm.set_multicopter(self.i, vel_enu_mps=(0.0, 0.0, 0.0))
        if not self.armed:
            self.ground_since_s = None
            return
        if on_ground and self.mode.nav in (Nav.LAND, Nav.RTL) and self.takeoff_done:
            self.disarm(now_s, reason="Disarming motors: landed")
            return
        taking_off = int(self.swarm.phase[self.i]) == models.TAKEOFF
        if not on_ground or taking_off:
            self.ground_since_s = None
            return
        if self.ground_since_s is None:
            self.ground_since_s = now_s
        delay = float(self.params["DISARM_DELAY"])
        if delay > 0 and now_s - self.ground_since_s >= delay:
            self.disarm(now_s, reason="Auto disarmed")


# ====================================================================== PX4
class PX4(FixedWingMixin):
    """PX4 v1.16, fixed-wing or multicopter (Commander, navigator and offboard rules)."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.fw = self.flavour.fixed_wing
        if self.fw:
            self._fw_init()
        self.sp: PositionTarget | None = None
        self.sp_s = -math.inf
        self.speed_override_mps: float | None = None
        self.user_mode: Mode = self.mode  # the mode a client chose (a failsafe may override)
        self.response = PX4_SIH  # fitted to the real SITL (sitl/px4_response.py)
        self._fw_speed_mps: float | None = None  # TECS's filtered speed target
        self._vel_integ = (0.0, 0.0)  # MC velocity loop integrator (ENU, m/s^2)

    def _roll_limit_deg(self) -> float:
        return float(self.params.get("FW_R_LIM", 50.0) or 50.0)

    def _speed_demand_mps(self) -> float:
        trim = float(self.params["FW_AIRSPD_TRIM"])
        if self.mode.nav != Nav.OFFBOARD and self.speed_override_mps is not None:
            trim = self.speed_override_mps
        return fw_flown_airspeed(trim, self.response)

    def _cruise_mps(self) -> float:
        if self._fw_speed_mps is None:
            self._fw_speed_mps = self._speed_demand_mps()
        return self._fw_speed_mps

    def _here(self) -> tuple[float, float, float]:
        p = self.swarm.pos_enu_m[self.i]
        return float(p[0]), float(p[1]), float(p[2])

    def _on_param(self, name: str, value: float) -> None:
        if name == "FW_R_LIM" and self.fw:
            self.nav.bank_limit_rad = math.radians(value)
        if name == "FW_AIRSPD_TRIM" and self.fw and self.mode.nav == Nav.OFFBOARD:
            self._apply_setpoint()

    # ---------------------------------------------------------------- modes
    def _offboard_ok(self, now_s: float) -> bool:
        return self.sp is not None and now_s - self.sp_s <= float(self.params["COM_OF_LOSS_T"])

    def _mode_blocker(self, mode: Mode, now_s: float) -> str:
        if mode.needs == "offboard" and not self._offboard_ok(now_s):
            return "Switching to Offboard is currently not possible"
        if mode.needs == "rc":
            return f"Switching to {mode.name.title()} is currently not possible: no manual control"
        if mode.needs == "mission":
            return "Switching to Mission is currently not possible: no valid mission"
        return ""

    def _do_set_mode(self, p: tuple[float, float, float, float], now_s: float) -> Result:
        if not as_int(p[0], 0) & ModeFlag.CUSTOM_MODE_ENABLED:
            return Result.ACCEPTED  # Commander ignores non-custom modes (no change)
        main, sub = as_int(p[1]), as_int(p[2], 0)
        if main == 4 and sub == 0:
            sub = 4  # AUTO without a sub mode: MISSION
        return self.request_mode(
            self.flavour.mode_by_number(px4_mode(main, sub if main == 4 else 0)), now_s
        )

    def _set_mode_message(self, req: SetModeRequest, now_s: float) -> Result:
        main, sub = (req.custom_mode >> 16) & 0xFF, (req.custom_mode >> 24) & 0xFF
        return self._do_set_mode((float(req.base_mode), float(main), float(sub), 0.0), now_s)

    def request_mode(self, mode: Mode | None, now_s: float) -> Result:
        # measured on v1.16: unknown modes and modes that cannot run are ACKed ACCEPTED and
        # the mode does not change; disarmed, any mode is taken (arming then checks it)
        if mode is None or not self.booted:
            return Result.ACCEPTED
        blocker = self._mode_blocker(mode, now_s)
        if self.armed and blocker:
            self.say(blocker, Severity.CRITICAL)
            return Result.ACCEPTED
        self.failsafe = ""
        self.user_mode = mode
        self._set_mode(mode, now_s)
        return Result.ACCEPTED

    def _enter(self, mode: Mode, now_s: float) -> None:
        nav = mode.nav
        airborne = not self.swarm.on_ground[self.i]
        self._vel_integ = (0.0, 0.0)
        if nav == Nav.TAKEOFF:
            if self.armed and not airborne:
                self._launch()
            elif airborne:
                self._set_mode(self.flavour.mode("AUTO_LOITER"), now_s)
            return
        if not airborne:
            return
        if nav == Nav.LOITER:
            if self.fw:
                self._loiter_here(float(self.params["NAV_LOITER_RAD"]), False)
            else:
                self.swarm.set_multicopter(self.i, pos_enu_m=self._here())
        elif nav == Nav.LAND:
            self.swarm.land(self.i)
        elif nav == Nav.RTL:
            self._start_rtl()
        elif nav == Nav.OFFBOARD:
            self._apply_setpoint()
        elif nav == Nav.DESCEND:  # no stick input: descend and land
            self.swarm.set_multicopter(
                self.i, vel_enu_mps=(0.0, 0.0, -float(self.params["MPC_Z_VEL_MAX_DN"]))
            )
        elif nav == Nav.CRUISE:
            self._wings_level(None)

    def _takeoff_alt(self) -> float:
        return float(self.params["MIS_TAKEOFF_ALT"])

    def _launch(self) -> None:
        self.swarm.launch(self.i, self._takeoff_alt())
        self.say(f"Using default takeoff altitude: {self._takeoff_alt():.1f} m")

    def _on_armed(self, now_s: float) -> None:
        if self.mode.nav == Nav.TAKEOFF and self.swarm.on_ground[self.i]:
            self._launch()

    def _start_rtl(self) -> None:
        hx, hy, _ = self.home_enu_m
        ret_alt = max(self._here()[2], float(self.params["RTL_RETURN_ALT"]))
        desc_alt = float(self.params["RTL_DESCEND_ALT"])
        delay = float(self.params["RTL_LAND_DELAY"])
        if self.fw:
            radius = float(self.params["NAV_LOITER_RAD"])
            self._go_and_loiter(
                (hx, hy), min(ret_alt, max(desc_alt, self._here()[2])), radius, False
            )
            return
        stage = {"k": 0, "t": 0.0}

        def guide(now_s: float) -> None:
            x, y, z = self._here()
            if stage["k"] == 0:
                self.swarm.set_multicopter(self.i, pos_enu_m=(x, y, ret_alt))
                stage["k"] = 1 if abs(z - ret_alt) < 0.5 else 0
            if stage["k"] == 1:
                self.swarm.set_multicopter(self.i, pos_enu_m=(hx, hy, ret_alt))
                if math.hypot(x - hx, y - hy) < float(self.params["NAV_ACC_RAD"]):
                    stage["k"] = 2
            if stage["k"] == 2:
                self.swarm.set_multicopter(self.i, pos_enu_m=(hx, hy, min(ret_alt, desc_alt)))
                if z <= min(ret_alt, desc_alt) + 0.5:
                    stage["k"], stage["t"] = 3, now_s
            if stage["k"] == 3 and delay >= 0 and now_s - stage["t"] >= delay:
                self.swarm.land(self.i)
                self._guide = None

        self._guide = guide

    # ---------------------------------------------------------------- commands
    def _command(self, req: CommandRequest, now_s: float) -> Result:
        c = req.command
        if c == Cmd.NAV_TAKEOFF:
            result = self.request_mode(self.flavour.mode("AUTO_TAKEOFF"), now_s)
            if math.isfinite(req.z):
                log.info(
                    "vehicle %d: takeoff altitude %.1f (AMSL) approximated by MIS_TAKEOFF_ALT",
                    self.sysid,
                    req.z,
                )
            return result
        if c == Cmd.NAV_LAND:
            return self.request_mode(self.flavour.mode("AUTO_LAND"), now_s)
        if c == Cmd.NAV_RETURN_TO_LAUNCH:
            return self.request_mode(self.flavour.mode("AUTO_RTL"), now_s)
        if c == Cmd.DO_REPOSITION:
            result = self.request_mode(self.flavour.mode("AUTO_LOITER"), now_s)
            if req.pos_enu_m is not None and not self.swarm.on_ground[self.i]:
                alt = (
                    req.z - self.config.origin_alt_amsl_m
                    if math.isfinite(req.z)
                    else self._here()[2]
                )
                if self.fw:
                    self._go_and_loiter(
                        req.pos_enu_m, alt, float(self.params["NAV_LOITER_RAD"]), False
                    )
                else:
                    self.swarm.set_multicopter(self.i, pos_enu_m=(*req.pos_enu_m, alt))
            return result
        if c == Cmd.DO_CHANGE_SPEED:
            speed = req.params[1]
            if self.mode.nav != Nav.OFFBOARD and math.isfinite(speed) and speed > 0 and self.fw:
                lo, hi = self.params["FW_AIRSPD_MIN"], self.params["FW_AIRSPD_MAX"]
                self.speed_override_mps = min(max(speed, lo), hi)
                if self._guide is None:
                    self._enter(self.mode, now_s)
            return Result.ACCEPTED  # in OFFBOARD accepted and ignored (measured)
        if c == Cmd.MISSION_START:
            return Result.TEMPORARILY_REJECTED
        return Result.UNSUPPORTED

    # ---------------------------------------------------------------- offboard
    def _position_target(self, req: PositionTarget, now_s: float) -> None:
        if not req.global_frame and req.frame not in LOCAL_FRAMES:
            return
        used = []
        if req.uses(POS_IGNORE):
            used += list(req.pos_enu_m) if req.pos_enu_m is not None else list(req.position)
        if req.uses(VEL_IGNORE):
            used += list(req.velocity)
        if req.uses(ACC_IGNORE):
            used += list(req.acceleration)
        if not used or not all_finite(*used):
            log.info("vehicle %d: setpoint without finite fields ignored", self.sysid)
            return
        self.sp, self.sp_s = req, now_s
        if self.mode.nav == Nav.OFFBOARD and self.armed:
            self._apply_setpoint()

    def _setpoint_enu(
        self, req: PositionTarget
    ) -> tuple[tuple[float, ...] | None, tuple[float, ...]]:
        yaw = float(self.swarm.theta_enu_rad[self.i])
        body = req.frame in (Frame.BODY_NED, Frame.BODY_OFFSET_NED)
        pos = None
        if req.uses(POS_IGNORE):
            if req.pos_enu_m is not None:
                pos = req.pos_enu_m
            else:
                p = rotate_body_to_ned(req.position, yaw) if body else req.position
                e = enu_from_ned((p[0], p[1], p[2]))
                origin = self.home_enu_m if req.frame == Frame.LOCAL_NED else self._here()
                pos = (origin[0] + e[0], origin[1] + e[1], origin[2] + e[2])
        vel = (0.0, 0.0, 0.0)
        if req.uses(VEL_IGNORE):
            v = rotate_body_to_ned(req.velocity, yaw) if body else req.velocity
            vel = enu_from_ned((v[0], v[1], v[2]))
        return pos, vel

    def _apply_setpoint(self) -> None:
        req = self.sp
        if req is None or self.swarm.on_ground[self.i]:
            return
        pos, vel = self._setpoint_enu(req)
        if self.fw:
            if pos is None:
                return  # velocity-only setpoints are not followed by PX4 fixed-wing (measured)
            if math.hypot(vel[0], vel[1]) > 0.1:
                direction = math.atan2(vel[1], vel[0])
                self._guide = lambda t: self.nav.follow_line(
                    (pos[0], pos[1]), direction, pos[2], self._cruise_mps()
                )
                self._guide(0.0)
            else:
                self._go_and_loiter(
                    (pos[0], pos[1]), pos[2], float(self.params["NAV_LOITER_RAD"]), False
                )
            return
        yaw_cmd = (
            None
            if req.type_mask & YAW_IGNORE or not math.isfinite(req.yaw_rad)
            else math.pi / 2 - req.yaw_rad
        )
        if pos is not None:
            self._guide = None
            self.swarm.set_multicopter(self.i, pos_enu_m=pos, yaw_enu_rad=yaw_cmd)
        elif req.uses(VEL_IGNORE):
            # PX4's velocity loop (sitl/px4_response.py): the acceleration is a feed-forward
            # on the loop's output, not integrated into the velocity setpoint
            acc = enu_from_ned(req.acceleration) if req.uses(ACC_IGNORE) else (0.0, 0.0, 0.0)
            dt = self.config.nav_period_s

            def guide(now_s: float) -> None:
                target, self._vel_integ = mc_velocity_target(
                    (vel[0], vel[1]), (acc[0], acc[1]), self._vel_integ, dt, self.response
                )
                self.swarm.set_multicopter(
                    self.i, vel_enu_mps=(*target, vel[2]), yaw_enu_rad=yaw_cmd
                )

            self._guide = guide
            guide(0.0)
            return
        else:
            self._guide = None
            self.swarm.set_multicopter(
                self.i, accel_enu_mps2=enu_from_ned(req.acceleration), yaw_enu_rad=yaw_cmd
            )

    def _offboard_loss(self, now_s: float) -> None:
        # failsafe.cpp fromOffboardLossActParam(COM_OBL_RC_ACT); the fallback is immediate
        action = int(self.params["COM_OBL_RC_ACT"])
        names = {
            0: "POSCTL",
            1: "ALTCTL",
            2: "STABILIZED",
            3: "AUTO_RTL",
            4: "AUTO_LAND",
            5: "AUTO_LOITER",
        }
        self.failsafe = "offboard"
        if action in (6, 7):
            self.disarm(now_s, force=True, reason="Failsafe: offboard lost, disarming")
            return
        self._set_mode(
            self.flavour.mode(names.get(action, "POSCTL")),
            now_s,
            "Failsafe activated: offboard control lost",
        )

    def disarm(self, now_s: float, force: bool = False, reason: str = "") -> Result:
        result = super().disarm(now_s, force, reason)
        if not self.armed and self.failsafe:
            self.failsafe = ""  # disarmed, the heartbeat shows the chosen mode again (measured)
            self._set_mode(self.user_mode, now_s)
        return result

    def _update(self, now_s: float) -> None:
        if self.fw:
            self._fw_speed_mps = fw_speed_filter(
                self._cruise_mps(), self._speed_demand_mps(), self.config.nav_period_s,
                self.response,
            )  # fmt: skip
        if self.mode.nav == Nav.OFFBOARD and self.armed and not self._offboard_ok(now_s):
            self._offboard_loss(now_s)
        elif (
            self.failsafe == "offboard"
            and self.user_mode.nav == Nav.OFFBOARD
            and self._offboard_ok(now_s)
        ):
            self.failsafe = ""  # the fallback clears when setpoints come back (measured)
            self._set_mode(self.user_mode, now_s, "Offboard control regained")
        if (
            self.mode.nav == Nav.TAKEOFF
            and self.armed
            and int(self.swarm.phase[self.i]) == models.FLYING
        ):
            self.user_mode = self.flavour.mode("AUTO_LOITER")
            self._set_mode(self.user_mode, now_s)
        if not self.armed:
            return
        prflt = float(self.params["COM_DISARM_PRFLT"])
        if (
            not self.takeoff_done
            and prflt > 0
            and self.swarm.on_ground[self.i]
            and int(self.swarm.phase[self.i]) == models.PARKED
            and now_s - self.armed_at_s >= prflt
        ):
            self.disarm(now_s, reason="Disarmed by auto preflight disarming")
            return
        land = float(self.params["COM_DISARM_LAND"])
        if self.landed_at_s is not None and land > 0 and now_s - self.landed_at_s >= land:
            self.disarm(now_s, reason="Disarmed by landing")


FAMILIES: dict[str, type[Autopilot]] = {
    "arduplane": ArduPlane,
    "arducopter": ArduCopter,
    "px4": PX4,
}


def make_autopilot(flavour_family: str) -> type[Autopilot]:
    return FAMILIES[flavour_family]
