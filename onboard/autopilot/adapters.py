"""Autopilot adapters: the executor's :class:`~onboard.types.Guidance` as typed MAVLink commands.

Pure (design.md §5). ``mavlink_io`` packs the returned dataclasses into messages.

======================  ===========  ========================================================
autopilot               mode         setpoints
======================  ===========  ========================================================
ArduPlane               GUIDED       COMMAND_INT GUIDED_CHANGE_SPEED (43000, airspeed),
                                     _ALTITUDE (43001, AMSL, climb rate), _HEADING (43002,
                                     course over ground, max lateral accel a = v |omega|)
ArduCopter              GUIDED       SET_POSITION_TARGET_LOCAL_NED velocity + acceleration
PX4 multicopter         OFFBOARD     SET_POSITION_TARGET_LOCAL_NED velocity + acceleration
PX4 fixed-wing          OFFBOARD     SET_POSITION_TARGET_GLOBAL_INT carrot (position ahead on
                                     the course + velocity); speed through FW_AIRSPD_TRIM
======================  ===========  ========================================================
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

import pymap3d

from onboard.autopilot import commands as cmd
from onboard.autopilot.commands import AutopilotCommand, CommandInt, CommandLong
from onboard.autopilot.modes import custom_mode, requested_mode
from onboard.types import AutopilotKind, Guidance, ModeRequest, OwnTelemetry, SpeedEnvelope
from protocols.wire.mavlink_ids import Cmd, HeadingType, ModeFlag, Msg, SpeedType

#: (message id, rate Hz) requested with SET_MESSAGE_INTERVAL
STREAMS = (
    (Msg.GLOBAL_POSITION_INT, 20.0),
    (Msg.ATTITUDE, 10.0),
    (Msg.VFR_HUD, 10.0),
    (Msg.SYS_STATUS, 1.0),
)

#: what PX4's onboard-mode link streams by default that the executor does not read: ~1600
#: messages/s of wall time at PX4_SIM_SPEED_FACTOR 5 (HIGHRES_IMU and ATTITUDE_QUATERNION
#: 50 Hz each, LOCAL_POSITION_NED, ODOMETRY 30 Hz, ...; measured on v1.16), which three
#: Python executors on a loaded 2-core host could not parse: their sockets overflowed and
#: dropped HEARTBEATs (a false "HEARTBEAT lost" failsafe) and command ACKs
PX4_UNUSED_STREAMS = (
    Msg.HIGHRES_IMU,
    Msg.ATTITUDE_QUATERNION,
    Msg.LOCAL_POSITION_NED,
    Msg.ODOMETRY,
    Msg.ALTITUDE,
    Msg.DISTANCE_SENSOR,
    Msg.ATTITUDE_TARGET,
    Msg.POSITION_TARGET_LOCAL_NED,
    Msg.SERVO_OUTPUT_RAW,
    Msg.GPS_RAW_INT,
    Msg.ESTIMATOR_STATUS,
    Msg.EXTENDED_SYS_STATE,
    Msg.SCALED_PRESSURE,
)

#: parameters holding the airspeed envelope, in order of preference (min, max)
ENVELOPE_PARAMS: dict[AutopilotKind, tuple[tuple[str, str], ...]] = {
    AutopilotKind.ARDUPLANE: (("AIRSPEED_MIN", "AIRSPEED_MAX"), ("ARSPD_FBW_MIN", "ARSPD_FBW_MAX")),
    AutopilotKind.PX4_FW: (("FW_AIRSPD_MIN", "FW_AIRSPD_MAX"),),
    AutopilotKind.ARDUCOPTER: (),
    AutopilotKind.PX4_MC: (),
}


@dataclass(frozen=True)
class AdapterMemo:
    """What the adapter remembers between setpoints (PX4 FW: the last trim airspeed sent;
    fixed-wings: the low-passed airspeed - ground speed, i.e. the head wind)."""

    trim_mps: float | None = None
    trim_t_s: float = -math.inf
    wind_mps: float | None = None
    wind_t_s: float = -math.inf


@dataclass(frozen=True)
class Adapter:
    """Translate guidance for one autopilot kind.

    Parameters
    ----------
    kind : AutopilotKind
    envelope : SpeedEnvelope or None
        The airframe's airspeed range read from its parameters (fixed-wing); speeds are
        clamped into it.
    min_lat_accel_mps2 : float
        Floor of ArduPlane's max lateral acceleration so that a zero turn rate still lets it
        hold the course.
    carrot_s, carrot_min_m : float
        PX4 fixed-wing: the carrot is max(speed carrot_s, carrot_min_m) ahead on the course.
    trim_step_mps, trim_interval_s : float
        PX4 fixed-wing: FW_AIRSPD_TRIM is re-sent when it changes by at least the step, at
        most once per interval.
    px4_mc_drag_ff_per_s : float
        PX4 multicopter: horizontal acceleration feed-forward per m/s of commanded velocity.
        The real PX4 v1.16 (SIH quad) settles at ~75 % of a velocity command within 3 s and
        creeps up over ~10 s on its integrator (drag against a P loop); a feed-forward of
        0.8 /s x the command cancels the drag: 97 % within 1.5 s (docs/real-autopilots.md).
    hold_pitch_deg, hold_thrust : float
        PX4 fixed-wing, until the autopilot reports OFFBOARD: the wings-level attitude and
        thrust streamed instead of the carrot (:meth:`setpoints`).
    wind_tau_s : float
        Fixed-wing: time constant (s) of the low-pass on airspeed - ground speed that turns
        the ground-speed target into an airspeed. Unfiltered, the instantaneous difference
        (+-1 m/s as the aircraft pitches) went straight into ArduPlane's TECS speed demand
        at every command, and the real ArduPlane porpoised (+-3 m/s vertical, ground speed
        +-2 m/s about v_hat; measured); wind changes far slower.
    """

    kind: AutopilotKind
    envelope: SpeedEnvelope | None = None
    min_lat_accel_mps2: float = 0.5
    carrot_s: float = 4.0
    carrot_min_m: float = 60.0
    trim_step_mps: float = 0.25
    trim_interval_s: float = 1.0
    px4_mc_drag_ff_per_s: float = 0.8
    hold_pitch_deg: float = 3.0
    hold_thrust: float = 0.7  # the SIH airplane's loiter throttle was 75-80 % (measured)
    wind_tau_s: float = 5.0

    @property
    def setpoint_period_s(self) -> float:
        """Least time between setpoints: ArduPlane 10 Hz (three COMMAND_INTs, each ACKed),
        the velocity and carrot streams 20 Hz (PX4's offboard rule, design.md §5)."""
        return 0.1 if self.kind is AutopilotKind.ARDUPLANE else 0.05

    @property
    def engage_mode(self) -> str:
        return requested_mode(self.kind, ModeRequest.ENGAGE)

    def mode_command(self, request: ModeRequest) -> CommandLong:
        """MAV_CMD_DO_SET_MODE for an abstract request (custom mode of this autopilot)."""
        main, sub = custom_mode(self.kind, requested_mode(self.kind, request))
        flag = float(ModeFlag.CUSTOM_MODE_ENABLED)
        return CommandLong(Cmd.DO_SET_MODE, (flag, float(main), float(sub), 0.0, 0.0, 0.0, 0.0))

    def wind(
        self, guidance: Guidance, telemetry: OwnTelemetry | None, memo: AdapterMemo
    ) -> AdapterMemo:
        """``memo`` with the head wind (airspeed - ground speed, m/s) low-passed over
        ``wind_tau_s`` up to ``guidance.t_s`` (restarted after a gap of more than tau)."""
        if telemetry is None or telemetry.airspeed_mps is None:
            return memo
        n, e, _ = telemetry.vel_ned_mps
        raw = telemetry.airspeed_mps - math.hypot(n, e)
        dt = guidance.t_s - memo.wind_t_s
        if memo.wind_mps is None or not 0.0 <= dt <= self.wind_tau_s:
            return replace(memo, wind_mps=raw, wind_t_s=guidance.t_s)
        wind = memo.wind_mps + (raw - memo.wind_mps) * dt / (self.wind_tau_s + dt)
        return replace(memo, wind_mps=wind, wind_t_s=guidance.t_s)

    def airspeed_target(
        self, guidance: Guidance, telemetry: OwnTelemetry | None, memo: AdapterMemo | None = None
    ) -> float:
        """Ground-speed target to airspeed, clamped into the envelope: adds the head wind of
        ``memo`` (:meth:`wind`), or without one the instantaneous airspeed - groundspeed."""
        speed = guidance.speed_mps
        if memo is not None and memo.wind_mps is not None:
            speed += memo.wind_mps
        elif telemetry is not None and telemetry.airspeed_mps is not None:
            n, e, _ = telemetry.vel_ned_mps
            speed += telemetry.airspeed_mps - math.hypot(n, e)
        if self.envelope is not None:
            speed = min(max(speed, self.envelope.v_min_mps), self.envelope.v_max_mps)
        return speed

    def setpoints(
        self,
        guidance: Guidance,
        telemetry: OwnTelemetry | None,
        memo: AdapterMemo,
        *,
        in_mode: bool = True,
    ) -> tuple[tuple[AutopilotCommand, ...], AdapterMemo]:
        """The commands for one step of guidance, and the updated memo.

        Guidance holding a NaN or an infinity gives no command at all (the autopilot's own
        setpoint timeout then holds the vehicle): the decoders already refuse such inputs,
        this is the last line before the wire.

        ``in_mode``: whether the autopilot's HEARTBEAT already shows :attr:`engage_mode`. A
        PX4 fixed-wing is sent a wings-level attitude (``hold_pitch_deg``, ``hold_thrust``,
        yaw on the course) until it does, and the carrot from then on. PX4 v1.16 switches
        from its own mode (AUTO_LOITER) to OFFBOARD on a position stream before its position
        controller has an offboard setpoint: in 1 of ~10 hand-overs (measured, ulog) its first
        OFFBOARD cycle ran on the navigator's last setpoint, whose velocity is (0, 0, 0), and
        normalised it to NaN; the roll slew-rate limiter after NPFG then held that NaN for the
        rest of the flight, so the attitude setpoint stayed NaN, the airplane flew on with
        its loiter bank and throttle and spiralled into the ground ("Attitude failure (roll)",
        docs/real-autopilots.md). An attitude stream puts that controller out of the loop
        (its mode "other", which also resets the limiter to the measured roll) for the
        switch; the carrot then arrives as its first position setpoint."""
        if not _finite_guidance(guidance):
            return (), memo
        if self.kind is AutopilotKind.PX4_FW and not in_mode:
            return (self._px4_fixed_wing_hold(guidance),), memo
        if self.kind is AutopilotKind.ARDUPLANE:
            memo = self.wind(guidance, telemetry, memo)
            return self._arduplane(guidance, telemetry, memo), memo
        if self.kind is AutopilotKind.ARDUCOPTER:
            target = cmd.PositionTargetLocalNed(
                cmd.TYPE_MASK_VEL_ACCEL, guidance.vel_ned_mps, guidance.accel_ned_mps2
            )
            return (target,), memo
        if self.kind is AutopilotKind.PX4_MC:
            return (self._px4_multicopter(guidance),), memo
        return self._px4_fixed_wing(guidance, telemetry, memo)

    def _arduplane(
        self, g: Guidance, telemetry: OwnTelemetry | None, memo: AdapterMemo
    ) -> tuple[AutopilotCommand, ...]:
        heading = g.course_deg % 360.0
        if heading >= 360.0:  # -1e-17 % 360 == 360.0
            heading = 0.0
        lat_accel = max(g.speed_mps * abs(g.turn_rate_rps), self.min_lat_accel_mps2)
        return (
            CommandInt(
                Cmd.GUIDED_CHANGE_SPEED,
                param1=SpeedType.AIRSPEED,
                param2=self.airspeed_target(g, telemetry, memo),
            ),
            # param3 0: the fastest rate. ArduPlane clamps its altitude demand, every loop, to
            # within param3 x dt of the CURRENT altitude (ModeGuided::update_target_altitude),
            # so a rate at the guidance's small climb rate left TECS no altitude to hold: the
            # real ArduPlane porpoised +-3 m/s vertically and its ground speed swung +-2 m/s
            # (measured). The guidance already limits the altitude 1 s ahead to the climb and
            # sink limits, and TECS to TECS_CLMB_MAX / TECS_SINK_MAX.
            CommandInt(Cmd.GUIDED_CHANGE_ALTITUDE, param3=0.0, z=g.alt_m),
            CommandInt(
                Cmd.GUIDED_CHANGE_HEADING,
                param1=HeadingType.COURSE_OVER_GROUND,
                param2=heading,
                param3=lat_accel,
            ),
        )

    def _px4_multicopter(self, g: Guidance) -> cmd.PositionTargetLocalNed:
        """Velocity + acceleration, the horizontal acceleration plus the drag feed-forward."""
        (vn, ve, _), (an, ae, ad) = g.vel_ned_mps, g.accel_ned_mps2
        k = self.px4_mc_drag_ff_per_s
        return cmd.PositionTargetLocalNed(
            cmd.TYPE_MASK_VEL_ACCEL, g.vel_ned_mps, (an + k * vn, ae + k * ve, ad)
        )

    def _px4_fixed_wing(
        self, g: Guidance, telemetry: OwnTelemetry | None, memo: AdapterMemo
    ) -> tuple[tuple[AutopilotCommand, ...], AdapterMemo]:
        distance = max(g.speed_mps * self.carrot_s, self.carrot_min_m)
        course = math.radians(g.course_deg)
        east, north = distance * math.sin(course), distance * math.cos(course)
        lat, lon, _ = pymap3d.enu2geodetic(east, north, 0.0, g.lat_deg, g.lon_deg, 0.0)
        alt = g.alt_m + g.climb_mps * (distance / max(g.speed_mps, 1.0) - g.lead_s)
        carrot = cmd.PositionTargetGlobalInt(
            cmd.TYPE_MASK_POS_VEL,
            lat_int=round(float(lat) * 1e7),
            lon_int=round(float(lon) * 1e7),
            alt_m=alt,
            vel_ned_mps=g.vel_ned_mps,
        )
        commands: list[AutopilotCommand] = [carrot]
        memo = self.wind(g, telemetry, memo)
        trim = self.airspeed_target(g, telemetry, memo)
        due = g.t_s - memo.trim_t_s >= self.trim_interval_s
        changed = memo.trim_mps is None or abs(trim - memo.trim_mps) >= self.trim_step_mps
        if due and changed:
            commands.append(cmd.ParamSet("FW_AIRSPD_TRIM", trim))
            memo = replace(memo, trim_mps=trim, trim_t_s=g.t_s)
        return tuple(commands), memo

    def _px4_fixed_wing_hold(self, g: Guidance) -> cmd.AttitudeTarget:
        """Wings level at ``hold_pitch_deg``, yaw on the commanded course, ``hold_thrust``."""
        half_pitch = math.radians(self.hold_pitch_deg) / 2.0
        half_yaw = math.radians(g.course_deg) / 2.0
        # ZYX Euler (roll 0, pitch, yaw) to a quaternion (w, x, y, z)
        cp, sp, cy, sy = (math.cos(half_pitch), math.sin(half_pitch), math.cos(half_yaw),
                          math.sin(half_yaw))  # fmt: skip
        return cmd.AttitudeTarget((cp * cy, -sp * sy, sp * cy, cp * sy), self.hold_thrust)


def _finite_guidance(g: Guidance) -> bool:
    return all(
        map(math.isfinite, (*g.accel_ned_mps2, *g.vel_ned_mps, g.speed_mps, g.course_deg,
                            g.turn_rate_rps, g.climb_mps, g.alt_m, g.lat_deg, g.lon_deg, g.lead_s))
    )  # fmt: skip


def envelope_from_params(kind: AutopilotKind, params: Mapping[str, float]) -> SpeedEnvelope | None:
    """The airspeed envelope from the autopilot's parameters, None when not a fixed-wing or
    the parameters are missing."""
    for lo_name, hi_name in ENVELOPE_PARAMS[kind]:
        if lo_name in params and hi_name in params:
            lo, hi = float(params[lo_name]), float(params[hi_name])
            if 0.0 < lo <= hi < math.inf:
                return SpeedEnvelope(lo, hi)
    return None


def envelope_param_names(kind: AutopilotKind) -> list[str]:
    """Every parameter name that may hold ``kind``'s airspeed envelope (none for copters)."""
    return [n for pair in ENVELOPE_PARAMS[kind] for n in pair]


def stream_requests(kind: AutopilotKind | None = None) -> tuple[CommandLong, ...]:
    """SET_MESSAGE_INTERVAL commands for the telemetry the executor needs; on PX4 also the
    ones that turn off (interval -1) what its onboard link streams that the executor never
    reads (:data:`PX4_UNUSED_STREAMS`)."""
    wanted = tuple(
        CommandLong(Cmd.SET_MESSAGE_INTERVAL, (float(msg), 1e6 / hz, 0, 0, 0, 0, 0))
        for msg, hz in STREAMS
    )
    if kind not in (AutopilotKind.PX4_MC, AutopilotKind.PX4_FW):
        return wanted
    off = tuple(
        CommandLong(Cmd.SET_MESSAGE_INTERVAL, (float(msg), -1.0, 0, 0, 0, 0, 0))
        for msg in PX4_UNUSED_STREAMS
    )
    return wanted + off
