"""ArduCopter's command and mode semantics (GCS_MAVLink_Copter.cpp, mode_guided.cpp) on top of
:class:`sitl.firmware.autopilot.Autopilot`; docs/sitl.md gives the file and function of every
rule."""

from __future__ import annotations

import logging
import math
from typing import ClassVar

from protocols.wire.mavlink_ids import Cmd, Frame, Result
from sitl import models
from sitl.firmware.autopilot import Autopilot
from sitl.firmware.common import (
    LOCAL_FRAMES,
    REPOSITION_CHANGE_MODE,
)
from sitl.firmware.flavours import Mode, Nav
from sitl.firmware.requests import (
    ACC_IGNORE,
    FORCE_SET,
    POS_IGNORE,
    VEL_IGNORE,
    YAW_IGNORE,
    CommandRequest,
    PositionTarget,
    all_finite,
    as_int,
    enu_from_ned,
    rotate_body_to_ned,
)

log = logging.getLogger(__name__)


class ArduCopter(Autopilot):
    """ArduCopter 4.8 (a quad)."""

    MODE_COMMANDS: ClassVar[dict[int, str]] = {
        Cmd.NAV_LAND: "LAND",
        Cmd.NAV_RETURN_TO_LAUNCH: "RTL",
        Cmd.NAV_LOITER_UNLIM: "LOITER",
    }

    def _init_family(self) -> None:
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
                self._touch_down()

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
