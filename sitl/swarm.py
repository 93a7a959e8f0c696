"""N vehicles of mixed kinds stepped together, deterministically (sitl-interface.md).

All state lives in arrays over the vehicles; :meth:`Swarm.step` runs a fixed number of equal
sub-steps of vectorised numpy (no per-vehicle Python loop, no dict or set iteration), so the
same commands, seed and step sizes give bit-for-bit the same states. Per-vehicle commands
(:meth:`set_fixed_wing`, :meth:`set_multicopter`, :meth:`launch`, :meth:`land`) are O(1)
writes into command arrays and stay in force until changed.

Public state attributes are read-only views that the swarm updates in place: read them
freely (copy them if you keep them across steps), never write them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from protocols.control.vehicle_kinematics import THETA, V, W, state_from_velocity
from protocols.document.link import FloatArray
from sitl import models
from sitl.models import (
    FLYING,
    LANDING,
    PARKED,
    TAKEOFF,
    FixedWingCommands,
    FixedWingParams,
    MulticopterCommands,
    MulticopterParams,
)

KINDS = ("fixedwing", "multicopter")
# a takeoff is complete at this fraction of its target altitude
TAKEOFF_DONE_FRACTION = 0.95


@dataclass(frozen=True)
class SwarmSnapshot:
    """Copies of every state array at one instant (for logs, tests, comparisons)."""

    time_s: float
    pos_enu_m: FloatArray
    vel_enu_mps: FloatArray
    airspeed_mps: FloatArray
    theta_enu_rad: FloatArray
    bank_rad: FloatArray
    accel_enu_mps2: FloatArray
    on_ground: npt.NDArray[np.bool_]
    stalled: npt.NDArray[np.bool_]
    phase: npt.NDArray[np.int8]

    def as_vector(self) -> FloatArray:
        """Every field flattened into one float64 vector (for np.array_equal)."""
        parts = [np.array([self.time_s])]
        for name in ("pos_enu_m", "vel_enu_mps", "airspeed_mps", "theta_enu_rad", "bank_rad",
                     "accel_enu_mps2", "on_ground", "stalled", "phase"):  # fmt: skip
            parts.append(np.asarray(getattr(self, name), dtype=np.float64).ravel())
        return np.concatenate(parts)


def _readonly(a: np.ndarray) -> np.ndarray:
    view = a.view()
    view.flags.writeable = False
    return view


def _finite(name: str, *values: float) -> None:
    for value in values:
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value!r}")


def _vec3(name: str, value: Sequence[float] | FloatArray) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (3,):
        raise ValueError(f"{name} must have 3 components, got {arr.shape}")
    _finite(name, *arr.tolist())
    return arr


class Swarm:
    """N fixed-wing and multicopter vehicles in a local ENU frame about home (z = 0 ground).

    Parameters
    ----------
    kinds : sequence of "fixedwing" | "multicopter"
        One entry per vehicle; vehicle i is index i everywhere.
    fw, mc : FixedWingParams, MulticopterParams
        Shared parameters of each kind.
    wind_enu_mps : (3,) sequence
        Steady wind (m/s), ENU.
    substep_s : float
        Longest physics sub-step (s); ``step(dt)`` uses ceil(dt / substep_s) equal sub-steps.
    seed : int, optional
        Seeds ``self.rng`` (for sensors); the physics itself uses no randomness.

    Every vehicle starts parked at the origin; place it with :meth:`set_state`.
    """

    def __init__(
        self,
        kinds: Sequence[str],
        *,
        fw: FixedWingParams | None = None,
        mc: MulticopterParams | None = None,
        wind_enu_mps: Sequence[float] = (0.0, 0.0, 0.0),
        substep_s: float = 0.02,
        seed: int | None = None,
    ) -> None:
        kinds = tuple(kinds)
        bad = sorted({k for k in kinds if k not in KINDS})
        if bad:
            raise ValueError(f"unknown vehicle kinds {bad}; expected one of {KINDS}")
        if not substep_s > 0.0:
            raise ValueError("substep_s must be > 0")
        self.kinds = kinds
        self.n = n = len(kinds)
        self.fw = fw if fw is not None else FixedWingParams()
        self.mc = mc if mc is not None else MulticopterParams()
        self.substep_s = float(substep_s)
        self.rng = np.random.default_rng(seed)
        self._is_fw = np.array([k == "fixedwing" for k in kinds], dtype=bool)
        self._n_fw = int(self._is_fw.sum())
        self._wind = np.zeros(3)
        self.set_wind(wind_enu_mps)

        self._kin = np.zeros((n, 6))
        self._vel = np.zeros((n, 3))
        self._acc = np.zeros((n, 3))
        self._bank = np.zeros(n)
        self._on_ground = np.ones(n, dtype=bool)
        self._stalled = np.zeros(n, dtype=bool)
        self._phase = np.full(n, PARKED, dtype=np.int8)
        self._takeoff_alt = np.zeros(n)
        self.fw_cmd = FixedWingCommands.empty(n, self.fw)
        self.mc_cmd = MulticopterCommands.empty(n)
        self.time_s = 0.0
        self.steps = 0

        self.is_fixed_wing = _readonly(self._is_fw)
        self.pos_enu_m = _readonly(self._kin[:, :3])
        self.airspeed_mps = _readonly(self._kin[:, V])
        self.theta_enu_rad = _readonly(self._kin[:, THETA])
        self.vel_enu_mps = _readonly(self._vel)
        self.climb_mps = _readonly(self._vel[:, 2])
        self.accel_enu_mps2 = _readonly(self._acc)
        self.bank_rad = _readonly(self._bank)
        self.on_ground = _readonly(self._on_ground)
        self.stalled = _readonly(self._stalled)
        self.phase = _readonly(self._phase)

    # ------------------------------------------------------------------ state and wind
    @property
    def wind_enu_mps(self) -> FloatArray:
        """The steady wind (3,), m/s (a copy)."""
        return self._wind.copy()

    def set_wind(self, wind_enu_mps: Sequence[float]) -> None:
        """Set the steady wind (m/s, ENU); takes effect at the next sub-step."""
        self._wind = _vec3("wind_enu_mps", wind_enu_mps)
        self._wind_is_zero = not bool(np.any(self._wind))

    @property
    def course_enu_rad(self) -> FloatArray:
        """Ground course atan2(vn, ve) of every vehicle (N,), rad CCW from east."""
        out: FloatArray = np.arctan2(self._vel[:, 1], self._vel[:, 0])
        return out

    def kind(self, i: int) -> str:
        return self.kinds[i]

    def _check(self, i: int, fixed_wing: bool | None = None) -> int:
        if not 0 <= i < self.n:
            raise IndexError(f"vehicle index {i} out of range 0..{self.n - 1}")
        if fixed_wing is not None and bool(self._is_fw[i]) != fixed_wing:
            raise ValueError(f"vehicle {i} is a {self.kinds[i]}")
        return int(i)

    def set_state(
        self,
        i: int,
        pos_enu_m: Sequence[float],
        vel_enu_mps: Sequence[float] = (0.0, 0.0, 0.0),
        *,
        on_ground: bool = False,
        theta_enu_rad: float | None = None,
    ) -> None:
        """Place vehicle i (spawn or reset) and make it hold what it is doing.

        Airborne: a fixed-wing holds its airspeed, heading and altitude, a multicopter its
        velocity (or its position when the velocity is zero). ``on_ground=True`` parks it
        (velocity 0) until :meth:`launch`.
        ``theta_enu_rad`` sets the heading when the air velocity gives none (or on ground).
        """
        i = self._check(i)
        pos = _vec3("pos_enu_m", pos_enu_m)
        vel = np.zeros(3) if on_ground else _vec3("vel_enu_mps", vel_enu_mps)
        if theta_enu_rad is not None:
            _finite("theta_enu_rad", theta_enu_rad)
        row = state_from_velocity(pos[None, :], vel[None, :], None if on_ground else self._wind)[0]
        if theta_enu_rad is not None and (on_ground or row[V] == 0.0):
            row[THETA] = theta_enu_rad
        self._kin[i] = row
        self._vel[i] = vel
        self._acc[i] = 0.0
        self._bank[i] = 0.0
        self._on_ground[i] = on_ground
        self._phase[i] = PARKED if on_ground else FLYING
        self._stalled[i] = bool(
            self._is_fw[i] and not on_ground and row[V] < self.fw.airspeed_min_mps
        )
        if self._is_fw[i]:
            c = self.fw_cmd
            c.airspeed_mps[i] = row[V] if row[V] > 0.0 and not on_ground else self.fw.cruise_mps
            c.lat_mode[i], c.lat_target[i] = models.LAT_HEADING, row[THETA]
            c.bank_limit_rad[i] = self.fw.bank_max_rad
            c.vert_mode[i], c.alt_m[i] = models.VERT_ALT, pos[2]
            c.alt_rate_mps[i] = max(self.fw.climb_max_mps, self.fw.sink_max_mps)
        else:
            m = self.mc_cmd  # hold the spawn velocity if any, else the spawn position
            m.mode[i] = models.MC_VEL if np.any(vel) else models.MC_POS
            m.pos_m[i] = pos
            m.vel_mps[i] = vel
            m.accel_mps2[i] = 0.0
            m.yaw_mode[i] = models.YAW_FOLLOW

    # ------------------------------------------------------------------ commands
    def _abort_landing(self, i: int) -> None:
        if self._phase[i] == LANDING:
            self._phase[i] = FLYING

    def set_fixed_wing(
        self,
        i: int,
        *,
        airspeed_mps: float | None = None,
        theta_enu_rad: float | None = None,
        course_enu_rad: float | None = None,
        max_lat_accel_mps2: float | None = None,
        turn_rate_rps: float | None = None,
        alt_m: float | None = None,
        alt_rate_mps: float | None = None,
        climb_mps: float | None = None,
    ) -> None:
        """Command fixed-wing i; each axis keeps its last command until changed.

        Parameters (all optional, SI units)
        ----------
        airspeed_mps : horizontal airspeed target, clipped to [0, airspeed_max] (the model
            does not refuse speeds below the stall speed: the autopilot emulation should).
        theta_enu_rad : air-relative heading to hold (ArduPlane HEADING_TYPE_HEADING).
        course_enu_rad : ground course to hold (HEADING_TYPE_COURSE_OVER_GROUND).
        max_lat_accel_mps2 : with a heading or course, bank limit atan(value / g) (>= 0).
        turn_rate_rps : a turn rate instead (limited to g tan(bank_max) / v by the bank).
        alt_m : altitude to hold (z, m above home); ``alt_rate_mps`` limits the climb or sink
            toward it (ArduPlane's GUIDED_CHANGE_ALTITUDE param3; None: the airframe's limits).
        climb_mps : a climb rate instead (negative sinks), clipped to [-sink_max, climb_max].

        Raises ValueError on a non-finite value, on two lateral or two vertical commands in
        one call, or if vehicle i is not a fixed-wing.
        """
        i = self._check(i, fixed_wing=True)
        c = self.fw_cmd
        given = {k: v for k, v in (("airspeed_mps", airspeed_mps), ("theta_enu_rad", theta_enu_rad),
                                   ("course_enu_rad", course_enu_rad),
                                   ("max_lat_accel_mps2", max_lat_accel_mps2),
                                   ("turn_rate_rps", turn_rate_rps), ("alt_m", alt_m),
                                   ("alt_rate_mps", alt_rate_mps), ("climb_mps", climb_mps))
                 if v is not None}  # fmt: skip
        for name, value in given.items():
            _finite(name, value)
        lateral = [k for k in ("theta_enu_rad", "course_enu_rad", "turn_rate_rps") if k in given]
        if len(lateral) > 1 or (alt_m is not None and climb_mps is not None):
            raise ValueError(f"one lateral and one vertical command per call, got {sorted(given)}")
        if airspeed_mps is not None:
            c.airspeed_mps[i] = airspeed_mps
        if theta_enu_rad is not None or course_enu_rad is not None:
            c.lat_mode[i] = models.LAT_HEADING if theta_enu_rad is not None else models.LAT_COURSE
            c.lat_target[i] = theta_enu_rad if theta_enu_rad is not None else course_enu_rad
            c.bank_limit_rad[i] = self.fw.bank_max_rad
        if max_lat_accel_mps2 is not None:
            c.bank_limit_rad[i] = min(
                self.fw.bank_max_rad, math.atan(max(max_lat_accel_mps2, 0.0) / models.G_MPS2)
            )
        if turn_rate_rps is not None:
            c.lat_mode[i], c.lat_target[i] = models.LAT_RATE, turn_rate_rps
            c.bank_limit_rad[i] = self.fw.bank_max_rad
        if alt_m is not None:
            c.vert_mode[i], c.alt_m[i] = models.VERT_ALT, alt_m
            c.alt_rate_mps[i] = (
                abs(alt_rate_mps)
                if alt_rate_mps is not None
                else max(self.fw.climb_max_mps, self.fw.sink_max_mps)
            )
            self._abort_landing(i)
        if climb_mps is not None:
            c.vert_mode[i], c.climb_mps[i] = models.VERT_CLIMB, climb_mps
            self._abort_landing(i)

    def set_multicopter(
        self,
        i: int,
        *,
        vel_enu_mps: Sequence[float] | None = None,
        accel_enu_mps2: Sequence[float] | None = None,
        pos_enu_m: Sequence[float] | None = None,
        yaw_enu_rad: float | None = None,
    ) -> None:
        """Command multicopter i: a velocity (+ acceleration feed-forward) or a position hold.

        ``vel_enu_mps`` (m/s) with optional ``accel_enu_mps2`` (m/s^2, integrated into the
        velocity target between calls, as ArduCopter's GUIDED does) selects velocity
        tracking; ``accel_enu_mps2`` alone keeps the current velocity target;
        ``pos_enu_m`` (m) selects a position hold and takes precedence. ``yaw_enu_rad``
        holds a yaw; without it the yaw follows the velocity. Limits come from
        :class:`MulticopterParams`. Raises ValueError on non-finite input.
        """
        i = self._check(i, fixed_wing=False)
        m = self.mc_cmd
        if yaw_enu_rad is not None:
            _finite("yaw_enu_rad", yaw_enu_rad)
            m.yaw_mode[i], m.yaw_rad[i] = models.YAW_FIXED, yaw_enu_rad
        if pos_enu_m is not None:
            m.pos_m[i] = _vec3("pos_enu_m", pos_enu_m)
            m.mode[i] = models.MC_POS
            m.accel_mps2[i] = 0.0
            self._abort_landing(i)
        elif vel_enu_mps is not None or accel_enu_mps2 is not None:
            if vel_enu_mps is not None:
                m.vel_mps[i] = _vec3("vel_enu_mps", vel_enu_mps)
            elif m.mode[i] != models.MC_VEL:
                m.vel_mps[i] = self._vel[i]
            m.accel_mps2[i] = (
                _vec3("accel_enu_mps2", accel_enu_mps2) if accel_enu_mps2 is not None else 0.0
            )
            m.mode[i] = models.MC_VEL
            self._abort_landing(i)

    def launch(self, i: int, alt_m: float | None = None) -> bool:
        """Take off a parked vehicle toward ``alt_m`` (default: the kind's takeoff altitude).

        A fixed-wing rolls along its heading at accel_max to its rotate speed, lifts off and
        climbs at up to climb_max holding that heading at cruise airspeed; a multicopter
        climbs vertically and then holds position. Phase TAKEOFF becomes FLYING at 95 % of
        the target altitude. Returns False (and does nothing) if the vehicle is not parked.
        """
        i = self._check(i)
        if self._phase[i] != PARKED:
            return False
        fw = bool(self._is_fw[i])
        alt = float(alt_m) if alt_m is not None else (self.fw if fw else self.mc).takeoff_alt_m
        _finite("alt_m", alt)
        self._phase[i] = TAKEOFF
        self._takeoff_alt[i] = alt
        if fw:
            c = self.fw_cmd
            c.airspeed_mps[i] = self.fw.cruise_mps
            c.lat_mode[i], c.lat_target[i] = models.LAT_HEADING, self._kin[i, THETA]
            c.bank_limit_rad[i] = self.fw.bank_max_rad
            c.vert_mode[i], c.alt_m[i] = models.VERT_ALT, alt
            c.alt_rate_mps[i] = self.fw.climb_max_mps
        else:
            self._on_ground[i] = False
            m = self.mc_cmd
            m.mode[i] = models.MC_POS
            m.pos_m[i] = (self._kin[i, 0], self._kin[i, 1], alt)
        return True

    def land(self, i: int) -> bool:
        """Descend to the ground and park (phase LANDING until touchdown).

        A fixed-wing keeps its airspeed and lateral commands and sinks at sink_max down to
        the flare altitude, then at land_sink; a multicopter holds its horizontal position and
        descends at sink_max, then at land_speed below land_alt_low. At z <= 0 the vehicle
        parks (velocity 0). Returns False if it is not airborne.
        """
        i = self._check(i)
        if self._on_ground[i]:
            return False
        self._phase[i] = LANDING
        if not self._is_fw[i]:
            m = self.mc_cmd
            m.mode[i] = models.MC_POS
            m.pos_m[i] = self._kin[i, :3]
        return True

    # ------------------------------------------------------------------ stepping
    def step(self, dt_s: float) -> None:
        """Advance every vehicle by ``dt_s`` seconds in ceil(dt_s / substep_s) equal sub-steps."""
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
        n_sub = max(1, math.ceil(dt_s / self.substep_s - 1e-9))
        h = dt_s / n_sub
        for _ in range(n_sub):
            self._substep(h)
        self.time_s += dt_s
        self.steps += 1

    def _substep(self, h: float) -> None:
        n_mc = self.n - self._n_fw
        old_vel = self._vel.copy()
        if self._n_fw:
            fw = models.fixed_wing_substep(
                self._kin, self._bank, self._on_ground, self._phase, self.fw_cmd, self.fw, h,
                self._wind, self._wind_is_zero,
            )  # fmt: skip
        if n_mc:
            mc, vel_sp = models.multicopter_substep(
                self._kin, self._vel, self._on_ground, self._phase, self.mc_cmd, self.mc, h,
                self._wind,
            )  # fmt: skip
            self.mc_cmd.vel_mps[:] = vel_sp
        if n_mc == 0:
            res = fw
        elif self._n_fw == 0:
            res = mc
        else:
            f = self._is_fw
            res = models.SubstepResult(
                np.where(f[:, None], fw.kin, mc.kin),
                np.where(f[:, None], fw.vel_enu_mps, mc.vel_enu_mps),
                np.where(f, fw.bank_rad, mc.bank_rad),
                fw.stalled & f,
                fw.lifted_off & f,
            )
        kin, vel = res.kin, res.vel_enu_mps
        ground = self._on_ground
        if ground.any():
            parked = ground & (self._phase == PARKED)
            if parked.any():
                kin[parked] = self._kin[parked]
                kin[parked, V] = 0.0
                kin[parked, W] = 0.0
                vel[parked] = 0.0
        self._kin[:] = kin
        self._vel[:] = vel
        self._bank[:] = res.bank_rad
        self._stalled[:] = res.stalled
        np.subtract(vel, old_vel, out=self._acc)
        self._acc /= h
        if res.lifted_off.any():
            self._on_ground[res.lifted_off] = False
        self._phase_transitions()

    def _phase_transitions(self) -> None:
        z = self._kin[:, 2]
        down = (z < 0.0) & ~self._on_ground
        if down.any():  # touchdown (a landing, or flying into the ground): park
            self._kin[down, 2] = 0.0
            self._kin[down, V] = 0.0
            self._kin[down, W] = 0.0
            self._vel[down] = 0.0
            self._bank[down] = 0.0
            self._stalled[down] = False
            self._on_ground[down] = True
            self._phase[down] = PARKED
        done = (
            (self._phase == TAKEOFF)
            & ~self._on_ground
            & (z >= TAKEOFF_DONE_FRACTION * self._takeoff_alt)
        )
        if done.any():
            self._phase[done] = FLYING

    # ------------------------------------------------------------------ outputs
    def snapshot(self) -> SwarmSnapshot:
        """Copies of all state arrays now."""
        return SwarmSnapshot(
            self.time_s, self._kin[:, :3].copy(), self._vel.copy(), self._kin[:, V].copy(),
            self._kin[:, THETA].copy(), self._bank.copy(), self._acc.copy(),
            self._on_ground.copy(), self._stalled.copy(), self._phase.copy(),
        )  # fmt: skip

    def attitude(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(roll_rad, pitch_rad, yaw_enu_rad) of every vehicle, each (N,).

        Fixed-wing: roll = bank (right wing down positive), pitch = flight-path angle
        atan2(w, v) (no angle of attack), yaw = air heading. Multicopter: the tilt that
        produces the last step's acceleration (nose down to accelerate forward), yaw =
        ``theta_enu_rad``. Yaw is CCW from east (compass = 90 deg - yaw).
        """
        yaw = self._kin[:, THETA].copy()
        # bank_rad is positive in a counter-clockwise (left) turn; roll is right wing down
        roll = -self._bank
        pitch = np.arctan2(self._kin[:, W], np.maximum(self._kin[:, V], models.V_FLOOR_MPS))
        if self._n_fw < self.n:
            a = self._acc
            c, s = np.cos(yaw), np.sin(yaw)
            fwd = a[:, 0] * c + a[:, 1] * s
            right = a[:, 0] * s - a[:, 1] * c
            lift = models.G_MPS2 + a[:, 2]
            mc = ~self._is_fw
            pitch = np.where(mc, -np.arctan2(fwd, lift), pitch)
            roll = np.where(mc, np.arctan2(right, np.hypot(lift, fwd)), roll)
        return roll, pitch, yaw
