"""PX4's command and mode semantics (Commander.cpp, offboardCheck.cpp, failsafe.cpp) on top of
:class:`sitl.firmware.autopilot.Autopilot`; docs/sitl.md gives the file and function of every
rule."""

from __future__ import annotations

import logging
import math

from protocols.wire.mavlink_ids import Cmd, Frame, ModeFlag, Result, Severity
from sitl import models
from sitl.firmware.common import (
    LOCAL_FRAMES,
    FixedWingMixin,
)
from sitl.firmware.flavours import PX4_AUTO_MISSION, PX4_MAIN_AUTO, Mode, Nav, px4_mode
from sitl.firmware.px4_response import (
    PX4_SIH,
    fw_flown_airspeed,
    fw_speed_filter,
    mc_velocity_target,
)
from sitl.firmware.requests import (
    ACC_IGNORE,
    ATTITUDE_IGNORE,
    POS_IGNORE,
    VEL_IGNORE,
    YAW_IGNORE,
    AttitudeTarget,
    CommandRequest,
    PositionTarget,
    SetModeRequest,
    all_finite,
    as_int,
    enu_from_ned,
    rotate_body_to_ned,
)

log = logging.getLogger(__name__)


class PX4(FixedWingMixin):
    """PX4 v1.16, fixed-wing or multicopter (Commander, navigator and offboard rules)."""

    def _init_family(self) -> None:
        self.fw = self.flavour.fixed_wing
        if self.fw:
            self._fw_init()
        self.sp: PositionTarget | AttitudeTarget | None = None
        self.sp_s = -math.inf
        self.speed_override_mps: float | None = None
        self.user_mode: Mode = self.mode  # the mode a client chose (a failsafe may override)
        # UserModeIntention::_nav_state_after_disarming: LAND and RTL chosen in flight are
        # left for the mode chosen before them once disarmed (measured: LAND -> HOLD after
        # HOLD -> LAND, LAND -> OFFBOARD after OFFBOARD -> LAND; tests/conformance)
        self.after_disarm: Mode = self.mode
        self.response = PX4_SIH  # fitted to the real SITL (sitl/firmware/px4_response.py)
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
        if main == PX4_MAIN_AUTO and sub == 0:
            sub = PX4_AUTO_MISSION  # AUTO without a sub mode: MISSION
        return self.request_mode(
            self.flavour.mode_by_number(px4_mode(main, sub if main == PX4_MAIN_AUTO else 0)), now_s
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
        self._intend(mode)
        self._set_mode(mode, now_s)
        return Result.ACCEPTED

    def _intend(self, mode: Mode) -> None:
        if not (self.armed and mode.nav in (Nav.LAND, Nav.RTL)):
            self.after_disarm = mode
        self.user_mode = mode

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
                self._touch_down()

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

    def _attitude_target(self, req: AttitudeTarget, now_s: float) -> None:
        """An attitude stream keeps OFFBOARD alive as a position stream does (offboardCheck);
        flown as :meth:`_apply_setpoint` says."""
        if req.type_mask & ATTITUDE_IGNORE or not all_finite(*req.q_wxyz, req.thrust):
            log.info("vehicle %d: attitude setpoint without a finite attitude ignored", self.sysid)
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
        if isinstance(req, AttitudeTarget):
            # the executor's wings-level hold for the switch into OFFBOARD
            # (onboard.autopilot.adapters):
            # emulated as straight and level at the cruise speed, not as attitude dynamics
            self._guide = None
            if self.fw:
                self._wings_level(None)
            else:
                self.swarm.set_multicopter(self.i, vel_enu_mps=(0.0, 0.0, 0.0))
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
            # PX4's velocity loop (sitl/firmware/px4_response.py): the acceleration is a
            # feed-forward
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
        if not self.armed and result == Result.ACCEPTED:
            # disarmed, the heartbeat shows the chosen mode again (measured), LAND and RTL
            # giving way to the mode before them (UserModeIntention::onDisarm)
            self.failsafe = ""
            self.user_mode = self.after_disarm
            if self.mode != self.user_mode:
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
            self._intend(self.flavour.mode("AUTO_LOITER"))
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
