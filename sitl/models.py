"""Vehicle models of the built-in SITL: parameters and one vectorised sub-step per kind.

Both models work on arrays over all N vehicles of a :class:`sitl.swarm.Swarm` (local ENU
frame about home, metres, z up; angles CCW from east). They are pure: arrays in, arrays out,
no clock, no I/O, no per-vehicle Python loop. The swarm owns the state and the commands.

Fixed-wing: the paper's eq. (1) (``protocols.control.vehicle_kinematics``) under an emulated inner
loop. The loop turns commands into the paper's inputs (a, turn rate, delta) with first-order
responses and limits:

- airspeed: first order (``tau_airspeed_s``) toward the command clipped to [0, max], with
  |a| <= ``accel_max_mps2``;
- lateral: a heading or ground-course hold (turn-rate demand ``heading_kp * error``) or a
  commanded turn rate; the demand becomes a bank demand atan(v turn_rate / g) limited to
  min(bank_max, atan(max_lat_accel / g)); the bank follows it first order (``tau_bank_s``);
  the turn rate is the coordinated turn g tan(bank) / v, hence |turn rate| <= g tan(bank_max)/v;
- vertical: an altitude hold (``alt_kp`` times the error, limited to a per-vehicle rate) or
  a commanded climb rate, clipped to [-sink_max, climb_max], reached first order
  (``tau_climb_s``).

Stall: an airborne fixed-wing whose airspeed is below ``airspeed_min_mps`` is ``stalled``.
While stalled it levels its wings (bank demand 0, no turning), ignores vertical commands and
sinks toward -``sink_max_mps`` (first order); airspeed control keeps running, so it recovers
as soon as its airspeed command takes it back above the minimum.

Multicopter: a point mass whose velocity follows a target first order (``tau_vel_s``) with
acceleration feed-forward, horizontal |dv/dt| <= ``accel_max_mps2``, |dvz/dt| <=
``accel_z_max_mps2``; the target is a commanded velocity (integrating the commanded
acceleration, clipped to speed, climb and sink limits) or a position hold (ArduPilot's
sqrt controller: P loop near the target, a speed it can brake from further away). The yaw
follows the velocity direction above 1 m/s (or holds a commanded yaw) at <= ``yaw_rate_max``.

Defaults and their sources (ArduPilot master): ArduPlane's SITL plane
``Tools/autotest/models/plane.parm`` (AIRSPEED_CRUISE 22, AIRSPEED_MIN 10, AIRSPEED_MAX 30);
``ArduPlane/Parameters.cpp`` LIM_ROLL_CD default 4500 (45 deg; plane.parm raises it to 6500);
``libraries/AP_TECS/AP_TECS.cpp`` CLMB_MAX 5, SINK_MAX 5, TIME_CONST 5 s (alt_kp = 1/5),
LAND_SINK 0.25; TKOFF_ALT 50 m, LAND_FLARE_ALT 3 m. ArduCopter ``libraries/AC_WPNav/AC_WPNav.cpp``
WPNAV_SPEED 1000 cm/s, WPNAV_ACCEL 250 cm/s^2, WPNAV_SPEED_UP 250, WPNAV_SPEED_DN 150,
WPNAV_ACCEL_Z 100 cm/s^2 (GUIDED velocity control uses these limits); PSC_POSXY_P and
PSC_POSZ_P 1.0; ATC_SLEW_YAW 6000 cd/s; LAND_SPEED 50 cm/s below LAND_ALT_LOW 10 m.
Chosen here, not firmware values: every time constant except TECS's, accel_max_mps2 of the
plane, heading_kp, the copter takeoff altitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from protocols.control.vehicle_kinematics import THETA, V, W, Z, step_hold, wrap_pi
from protocols.document.link import FloatArray

BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int8]

G_MPS2 = 9.80665
# below this airspeed the coordinated-turn formula g tan(bank)/v is evaluated at this speed
V_FLOOR_MPS = 1.0

# flight phases (Swarm.phase)
PARKED, TAKEOFF, FLYING, LANDING = 0, 1, 2, 3
# fixed-wing lateral modes
LAT_HEADING, LAT_COURSE, LAT_RATE = 0, 1, 2
# fixed-wing vertical modes
VERT_ALT, VERT_CLIMB = 0, 1
# multicopter modes
MC_VEL, MC_POS = 0, 1
# multicopter yaw modes
YAW_FOLLOW, YAW_FIXED = 0, 1


@dataclass(frozen=True)
class FixedWingParams:
    """Airframe and inner-loop parameters of the kinematic fixed-wing (SI units)."""

    airspeed_min_mps: float = 10.0  # AIRSPEED_MIN (stall), plane.parm
    airspeed_max_mps: float = 30.0  # AIRSPEED_MAX, plane.parm
    cruise_mps: float = 22.0  # AIRSPEED_CRUISE, plane.parm
    bank_max_rad: float = math.radians(45.0)  # LIM_ROLL_CD 4500 (firmware default)
    climb_max_mps: float = 5.0  # TECS_CLMB_MAX
    sink_max_mps: float = 5.0  # TECS_SINK_MAX
    accel_max_mps2: float = 2.0  # longitudinal |dv/dt| on the ground roll (chosen)
    # airborne |dv/dt|; None: accel_max_mps2. ArduPlane's TECS ramps its speed demand (fitted
    # to the real SITL: 0.6 m/s^2, docs/real-autopilots.md)
    airspeed_accel_max_mps2: float | None = None
    tau_airspeed_s: float = 2.0
    tau_climb_s: float = 1.0
    tau_bank_s: float = 0.5
    heading_kp: float = 1.0  # heading error (rad) -> turn-rate demand (rad/s)
    alt_kp: float = 0.2  # altitude error (m) -> climb demand (m/s); 1 / TECS_TIME_CONST
    takeoff_alt_m: float = 50.0  # TKOFF_ALT
    rotate_speed_mps: float | None = None  # None: 1.1 * airspeed_min_mps
    flare_alt_m: float = 3.0  # LAND_FLARE_ALT
    land_sink_mps: float = 0.25  # TECS_LAND_SINK

    def __post_init__(self) -> None:
        if not 0.0 < self.airspeed_min_mps < self.airspeed_max_mps:
            raise ValueError("need 0 < airspeed_min_mps < airspeed_max_mps")
        if not 0.0 < self.bank_max_rad < math.radians(85.0):
            raise ValueError("bank_max_rad must be in (0, 85 deg)")
        for name in ("climb_max_mps", "sink_max_mps", "accel_max_mps2", "tau_airspeed_s",
                     "tau_climb_s", "tau_bank_s", "heading_kp", "alt_kp"):  # fmt: skip
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0")
        if self.airspeed_accel_max_mps2 is not None and not self.airspeed_accel_max_mps2 > 0.0:
            raise ValueError("airspeed_accel_max_mps2 must be > 0 or None")

    @property
    def rotate_mps(self) -> float:
        """Ground-roll speed at which a launched plane lifts off (m/s)."""
        if self.rotate_speed_mps is not None:
            return self.rotate_speed_mps
        return 1.1 * self.airspeed_min_mps

    def max_turn_rate_rps(self, airspeed_mps: float) -> float:
        """Coordinated-turn rate at full bank, g tan(bank_max) / v (rad/s)."""
        return G_MPS2 * math.tan(self.bank_max_rad) / max(airspeed_mps, V_FLOOR_MPS)


@dataclass(frozen=True)
class MulticopterParams:
    """Limits and response of the kinematic multicopter (SI units)."""

    speed_max_mps: float = 10.0  # WPNAV_SPEED 1000 cm/s
    accel_max_mps2: float = 2.5  # WPNAV_ACCEL 250 cm/s^2
    climb_max_mps: float = 2.5  # WPNAV_SPEED_UP 250 cm/s
    sink_max_mps: float = 1.5  # WPNAV_SPEED_DN 150 cm/s
    accel_z_max_mps2: float = 1.0  # WPNAV_ACCEL_Z 100 cm/s^2
    tau_vel_s: float = 0.5  # velocity response (chosen)
    pos_kp: float = 1.0  # PSC_POSXY_P
    pos_z_kp: float = 1.0  # PSC_POSZ_P
    yaw_rate_max_rps: float = math.radians(60.0)  # ATC_SLEW_YAW 6000 cd/s
    takeoff_alt_m: float = 10.0  # chosen (NAV_TAKEOFF gives its own)
    land_speed_mps: float = 0.5  # LAND_SPEED 50 cm/s
    land_alt_low_m: float = 10.0  # LAND_ALT_LOW 1000 cm

    def __post_init__(self) -> None:
        for name in ("speed_max_mps", "accel_max_mps2", "climb_max_mps", "sink_max_mps",
                     "accel_z_max_mps2", "tau_vel_s", "pos_kp", "pos_z_kp",
                     "yaw_rate_max_rps", "land_speed_mps"):  # fmt: skip
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0")


@dataclass(frozen=True)
class FixedWingCommands:
    """Per-vehicle fixed-wing commands (arrays of length N, written by the swarm)."""

    airspeed_mps: FloatArray
    lat_mode: IntArray
    lat_target: FloatArray  # heading/course (rad) or turn rate (rad/s)
    bank_limit_rad: FloatArray
    vert_mode: IntArray
    alt_m: FloatArray
    alt_rate_mps: FloatArray  # max |climb| while holding an altitude
    climb_mps: FloatArray

    @classmethod
    def empty(cls, n: int, p: FixedWingParams) -> FixedWingCommands:
        return cls(
            airspeed_mps=np.full(n, p.cruise_mps),
            lat_mode=np.zeros(n, np.int8),
            lat_target=np.zeros(n),
            bank_limit_rad=np.full(n, p.bank_max_rad),
            vert_mode=np.zeros(n, np.int8),
            alt_m=np.zeros(n),
            alt_rate_mps=np.full(n, max(p.climb_max_mps, p.sink_max_mps)),
            climb_mps=np.zeros(n),
        )


@dataclass(frozen=True)
class MulticopterCommands:
    """Per-vehicle multicopter commands (arrays, written by the swarm)."""

    mode: IntArray
    vel_mps: FloatArray  # (N, 3) velocity target, advanced by accel_mps2 each sub-step
    accel_mps2: FloatArray  # (N, 3) feed-forward
    pos_m: FloatArray  # (N, 3) position-hold target
    yaw_mode: IntArray
    yaw_rad: FloatArray

    @classmethod
    def empty(cls, n: int) -> MulticopterCommands:
        return cls(
            mode=np.full(n, MC_POS, np.int8),
            vel_mps=np.zeros((n, 3)),
            accel_mps2=np.zeros((n, 3)),
            pos_m=np.zeros((n, 3)),
            yaw_mode=np.zeros(n, np.int8),
            yaw_rad=np.zeros(n),
        )


@dataclass(frozen=True)
class SubstepResult:
    """New state of every vehicle after one sub-step of one model (arrays of length N)."""

    kin: FloatArray  # (N, 6) [x, y, z, v, theta, w]
    vel_enu_mps: FloatArray  # (N, 3) ground velocity
    bank_rad: FloatArray
    stalled: BoolArray
    lifted_off: BoolArray  # left the ground in this sub-step


def fixed_wing_substep(
    kin: FloatArray,
    bank_rad: FloatArray,
    on_ground: BoolArray,
    phase: IntArray,
    cmd: FixedWingCommands,
    p: FixedWingParams,
    h_s: float,
    wind_enu_mps: FloatArray,
    wind_is_zero: bool,
) -> SubstepResult:
    """One fixed-wing sub-step of ``h_s`` seconds for all N rows (see the module docstring).

    Rows on the ground either stay put (parked) or, in phase TAKEOFF, roll along theta at
    ``accel_max_mps2`` until ``rotate_mps`` and lift off (the wheels ignore the wind).
    """
    v = kin[:, V]
    th = kin[:, THETA]
    z = kin[:, Z]
    w = kin[:, W]
    any_ground = bool(on_ground.any())
    stalled = (v < p.airspeed_min_mps) & ~on_ground
    any_stalled = bool(stalled.any())
    level = (stalled | on_ground) if any_ground else stalled

    # lateral: heading / course hold or turn rate -> bank demand -> bank -> turn rate
    if wind_is_zero:
        current = th  # course == heading
    else:
        course = np.arctan2(v * np.sin(th) + wind_enu_mps[1], v * np.cos(th) + wind_enu_mps[0])
        current = np.where(cmd.lat_mode == LAT_COURSE, course, th)
    turn_dem = np.where(
        cmd.lat_mode == LAT_RATE, cmd.lat_target, p.heading_kp * wrap_pi(cmd.lat_target - current)
    )
    v_safe = np.maximum(v, V_FLOOR_MPS)
    bank_dem = _clip(np.arctan(v_safe * turn_dem / G_MPS2), -cmd.bank_limit_rad, cmd.bank_limit_rad)
    if any_stalled or any_ground:
        bank_dem = np.where(level, 0.0, bank_dem)
    bank_new = bank_rad + (1.0 - math.exp(-h_s / p.tau_bank_s)) * (bank_dem - bank_rad)
    turn_rate = G_MPS2 * np.tan(bank_new) / v_safe

    # longitudinal: first order toward the command, acceleration limited
    dv_max = p.accel_max_mps2 * h_s
    dv_air = dv_max if p.airspeed_accel_max_mps2 is None else p.airspeed_accel_max_mps2 * h_s
    dv = _clip(
        (1.0 - math.exp(-h_s / p.tau_airspeed_s))
        * (_clip(cmd.airspeed_mps, 0.0, p.airspeed_max_mps) - v),
        -dv_air,
        dv_air,
    )

    # vertical: altitude hold or climb rate, landing and stall overrides, first order
    w_alt = _clip(p.alt_kp * (cmd.alt_m - z), -cmd.alt_rate_mps, cmd.alt_rate_mps)
    w_dem = np.where(cmd.vert_mode == VERT_CLIMB, cmd.climb_mps, w_alt)
    landing = phase == LANDING
    if landing.any():
        descent = np.where(z > p.flare_alt_m, -p.sink_max_mps, -p.land_sink_mps)
        w_dem = np.where(landing, descent, w_dem)
    if any_stalled:
        w_dem = np.where(stalled, -p.sink_max_mps, w_dem)
    w_dem = _clip(w_dem, -p.sink_max_mps, p.climb_max_mps)
    w_new = w_dem + (w - w_dem) * math.exp(-h_s / p.tau_climb_s)

    new = step_hold(kin, dv / h_s, turn_rate, (w_new - w) / h_s, h_s, wind_enu_mps)
    vel = np.empty((kin.shape[0], 3))
    vel[:, 0] = new[:, V] * np.cos(new[:, THETA]) + wind_enu_mps[0]
    vel[:, 1] = new[:, V] * np.sin(new[:, THETA]) + wind_enu_mps[1]
    vel[:, 2] = new[:, W] + wind_enu_mps[2]
    lifted = np.zeros(kin.shape[0], dtype=bool)

    if any_ground:
        rolling = on_ground & (phase == TAKEOFF)
        v_roll = np.where(rolling, v + dv_max, 0.0)
        step_m = np.where(rolling, v + 0.5 * dv_max, 0.0) * h_s
        g = on_ground
        new[g, 0] = kin[g, 0] + step_m[g] * np.cos(th[g])
        new[g, 1] = kin[g, 1] + step_m[g] * np.sin(th[g])
        new[g, 2] = kin[g, 2]
        new[g, V] = v_roll[g]
        new[g, THETA] = th[g]
        new[g, W] = 0.0
        bank_new[g] = 0.0
        vel[g, 0] = v_roll[g] * np.cos(th[g])
        vel[g, 1] = v_roll[g] * np.sin(th[g])
        vel[g, 2] = 0.0
        lifted = rolling & (v_roll >= p.rotate_mps)
    return SubstepResult(new, vel, bank_new, stalled, lifted)


def multicopter_substep(
    kin: FloatArray,
    vel_enu_mps: FloatArray,
    on_ground: BoolArray,
    phase: IntArray,
    cmd: MulticopterCommands,
    p: MulticopterParams,
    h_s: float,
    wind_enu_mps: FloatArray,
) -> tuple[SubstepResult, FloatArray]:
    """One multicopter sub-step for all N rows; also returns the advanced velocity targets.

    The steady wind does not move a multicopter (its position loop rejects it); it only
    changes the reported airspeed ``kin[:, V] = |v_horizontal - wind_horizontal|``.
    """
    pos = kin[:, :3]
    pos_mode = (cmd.mode == MC_POS)[:, None]
    # velocity target: a position hold (ArduPilot's sqrt controller, braking planned at half
    # the acceleration limit so the velocity lag does not overshoot) or the commanded
    # velocity advanced by the feed-forward
    err = cmd.pos_m - pos
    hold = np.empty_like(pos)
    brake_h, brake_z = 0.5 * p.accel_max_mps2, 0.5 * p.accel_z_max_mps2
    hold[:, :2] = (
        err[:, :2] * _sqrt_gain(np.hypot(err[:, 0], err[:, 1]), p.pos_kp, brake_h)[:, None]
    )
    hold[:, 2] = err[:, 2] * _sqrt_gain(np.abs(err[:, 2]), p.pos_z_kp, brake_z)
    previous = np.where(pos_mode, hold, cmd.vel_mps)
    target = np.where(pos_mode, hold, cmd.vel_mps + cmd.accel_mps2 * h_s)
    landing = phase == LANDING
    if landing.any():
        descent = np.where(pos[:, 2] > p.land_alt_low_m, -p.sink_max_mps, -p.land_speed_mps)
        target[:, 2] = np.where(landing, descent, target[:, 2])
        previous[:, 2] = np.where(landing, descent, previous[:, 2])
    _clip_velocity(target, p)
    _clip_velocity(previous, p)
    new_vel_sp = np.where(pos_mode, cmd.vel_mps, target)

    # the error to the (moving) target decays first order: a ramp target is tracked without
    # lag (the feed-forward), then the acceleration limits apply
    decay = math.exp(-h_s / p.tau_vel_s)
    dv = target - (previous - vel_enu_mps) * decay - vel_enu_mps
    dv_h = np.hypot(dv[:, 0], dv[:, 1])
    lim = p.accel_max_mps2 * h_s
    dv[:, :2] *= np.minimum(1.0, lim / np.maximum(dv_h, 1e-12))[:, None]
    dv_z = p.accel_z_max_mps2 * h_s
    dv[:, 2] = _clip(dv[:, 2], -dv_z, dv_z)
    if on_ground.any():
        dv[on_ground] = 0.0
    vel = vel_enu_mps + dv

    # yaw follows the horizontal velocity (or a fixed target) at a limited rate
    yaw = kin[:, THETA]
    moving = np.hypot(vel[:, 0], vel[:, 1]) > 1.0
    yaw_dem = np.where(
        cmd.yaw_mode == YAW_FIXED,
        cmd.yaw_rad,
        np.where(moving, np.arctan2(vel[:, 1], vel[:, 0]), yaw),
    )
    r = p.yaw_rate_max_rps * h_s
    new = np.empty_like(kin)
    new[:, :3] = pos + (0.5 * h_s) * (vel_enu_mps + vel)
    new[:, V] = np.hypot(vel[:, 0] - wind_enu_mps[0], vel[:, 1] - wind_enu_mps[1])
    new[:, THETA] = wrap_pi(yaw + _clip(wrap_pi(yaw_dem - yaw), -r, r))
    new[:, W] = vel[:, 2]
    if on_ground.any():
        new[on_ground, V] = 0.0
    n = kin.shape[0]
    zeros = np.zeros(n)
    result = SubstepResult(new, vel, zeros, np.zeros(n, dtype=bool), np.zeros(n, dtype=bool))
    return result, new_vel_sp


def _clip(x: FloatArray, lo: FloatArray | float, hi: FloatArray | float) -> FloatArray:
    """np.clip without its per-call overhead (about 2x faster on short arrays)."""
    out: FloatArray = np.minimum(np.maximum(x, lo), hi)
    return out


def _clip_velocity(vel: FloatArray, p: MulticopterParams) -> None:
    """Clip velocity targets (N, 3) in place to speed_max, climb_max and sink_max."""
    speed_h = np.hypot(vel[:, 0], vel[:, 1])
    vel[:, :2] *= np.minimum(1.0, p.speed_max_mps / np.maximum(speed_h, 1e-12))[:, None]
    vel[:, 2] = _clip(vel[:, 2], -p.sink_max_mps, p.climb_max_mps)


def _sqrt_gain(err_m: FloatArray, kp: float, accel_mps2: float) -> FloatArray:
    """Speed / error of ArduPilot's sqrt_controller (AP_Math/control.cpp).

    kp * error near the target; sqrt(2 accel (|error| - accel / (2 kp^2))) beyond accel / kp^2,
    so the speed is one the vehicle can still brake from within ``accel_mps2``.
    """
    linear_m = accel_mps2 / kp**2
    far = np.sqrt(2.0 * accel_mps2 * np.maximum(err_m - 0.5 * linear_m, 0.0)) / np.maximum(
        err_m, 1e-12
    )
    out: FloatArray = np.where(err_m > linear_m, far, kp)
    return out
