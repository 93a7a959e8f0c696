"""Airframe closed loops, vectorised: the executor's setpoints, the autopilot, the model.

One :class:`Loop` holds N vehicles (every trial or copy of a study at once) in the link
frame, taken as the model's local ENU frame (x along the link, z up: a level link). Each
control period (the executor's step, 20 Hz) :meth:`Loop.control` turns the protocol's
acceleration u (N, 3) into what that airframe's executor and autopilot make of it, and
:meth:`Loop.advance` moves the vehicles. What each step does is the project's own code, in
array form:

- fixed-wing executor (``onboard.guidance.to_guidance``): u -> (a, turn rate, climb accel)
  by ``protocols.control.kinematics.to_fixed_wing`` under the executor's limits; the speed
  reference ``ref += (a - K (ref - v)) dt`` within the speed band, clamped to the speed
  window; the course target ``theta + turn_rate course_lead``; the climb and altitude
  references. ArduPlane (``onboard.autopilot.adapters``, ``sitl.firmware.arduplane``):
  airspeed, course-over-ground with the bank limit atan(max(v |omega|, 0.5) / g), altitude,
  sent at the adapter's 10 Hz. PX4 fixed-wing: the carrot line followed with a 40 m
  look-ahead (``sitl.firmware.fixed_wing_nav.follow_line``), FW_AIRSPD_TRIM re-sent at most
  once a second when it moves by 0.25 m/s, its flown airspeed through TECS's filter.
- multicopter executor: velocity p + u lead (scaled into v_max) with u as feed-forward;
  ArduCopter integrates the feed-forward into its velocity target, PX4 runs its fitted
  velocity loop on it (``sitl.firmware.px4_response.mc_velocity_target``) every nav period.
- models: ``sitl.models.fixed_wing_substep`` / ``multicopter_substep`` themselves, in
  ceil(dt / substep) equal sub-steps as ``sitl.swarm.Swarm.step`` takes them.
- double integrator: RK4 on u (``protocols.control.sim.rk4_step``), as the paper's analysis.

Left out (the analysis assumes them away): sensing noise and delay (the executor sees every
vehicle's true state at its step), wind, the entering law (entrants start inside the tube),
telemetry quantisation.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from onboard.guidance import MAX_COURSE_AHEAD_RAD, speed_window
from protocols.control.kinematics import to_fixed_wing
from protocols.control.sim import rk4_step
from protocols.document.link import FloatArray, Link
from protocols.errors import UserError
from sitl import models
from skylane.analysis.airframes import Airframe

Accel = Callable[[FloatArray, FloatArray], FloatArray]
G = models.G_MPS2
#: slack on the setpoint and nav schedules (times are sums of control periods)
_TOL_S = 1e-9


class AirframeCannotFly(UserError):
    """The airframe's speed envelope cannot fly the link's |v_hat|."""


def _no_dissipation(p: FloatArray) -> float:
    return 0.0


class Loop:
    """N vehicles under one airframe's closed loop (the base class: the double integrator)."""

    def __init__(self, af: Airframe, link: Link) -> None:
        self.af = af
        self.link = link
        self.q = np.zeros((0, 3))
        self.p = np.zeros((0, 3))

    @property
    def n(self) -> int:
        return int(self.q.shape[0])

    def add(self, q_m: FloatArray, p_mps: FloatArray) -> None:
        """Append vehicles at positions (k, 3) and velocities (k, 3), flying straight."""
        self.q = np.concatenate([self.q, q_m])
        self.p = np.concatenate([self.p, p_mps])

    def keep(self, mask: np.ndarray) -> None:
        """Keep only the vehicles where ``mask`` (N,) is true."""
        self.q, self.p = self.q[mask], self.p[mask]

    def control(self, u_mps2: FloatArray, t_s: float) -> None:
        """The executor's step at ``t_s`` on the protocol's acceleration u (N, 3)."""

    def advance(self, dt_s: float, accel: Accel) -> None:
        """Move every vehicle ``dt_s`` seconds (``accel`` is the law, for the double integrator)."""
        self.q, self.p, _ = rk4_step(self.q, self.p, dt_s, accel, _no_dissipation)


class _RowLoop(Loop):
    """A loop whose per-vehicle state is a set of arrays, one row per vehicle."""

    def _rows(self) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def _set_rows(self, rows: dict[str, np.ndarray]) -> None:
        raise NotImplementedError

    def _append(self, new: dict[str, np.ndarray]) -> None:
        old = self._rows()
        self._set_rows({key: np.concatenate([old[key], new[key]]) for key in old})

    def keep(self, mask: np.ndarray) -> None:
        self._set_rows({key: value[mask] for key, value in self._rows().items()})


def _substeps(af: Airframe, dt_s: float) -> tuple[int, float]:
    n_sub = max(1, math.ceil(dt_s / af.substep_s - 1e-9))
    return n_sub, dt_s / n_sub


def _window(af: Airframe, link: Link) -> tuple[float, float]:
    assert af.guidance is not None
    window = speed_window(link, af.guidance.envelope)
    if isinstance(window, str):
        raise AirframeCannotFly(f"airframe {af.name}: {window}")
    return window


class FixedWingLoop(_RowLoop):
    """ArduPlane or PX4 fixed-wing: executor references, adapter, autopilot, kinematic model."""

    def __init__(self, af: Airframe, link: Link) -> None:
        super().__init__(af, link)
        assert af.fixed_wing is not None and af.guidance is not None and af.adapter is not None
        self.fw = af.fixed_wing
        self.cfg = af.guidance
        self.lo, self.hi = _window(af, link)
        self.px4 = af.px4
        n = 0
        self.kin = np.zeros((n, 6))
        self.bank = np.zeros(n)
        self.cmd = models.FixedWingCommands.empty(n, self.fw)
        self.speed_ref, self.climb_ref, self.alt_ref = np.zeros(n), np.zeros(n), np.zeros(n)
        self.fresh = np.zeros(n, dtype=bool)
        self.sent_s = np.zeros(n)
        # PX4: the trim sent, when, TECS's filtered speed, the carrot line
        self.trim, self.trim_s, self.fw_speed = np.zeros(n), np.zeros(n), np.zeros(n)
        self.line = np.zeros((n, 3))  # point x, point y, direction
        self._next_nav_s = 0.0

    # ------------------------------------------------------------------ rows
    def _rows(self) -> dict[str, np.ndarray]:
        c = self.cmd
        return {
            "kin": self.kin, "bank": self.bank, "airspeed": c.airspeed_mps,
            "lat_mode": c.lat_mode, "lat_target": c.lat_target, "bank_limit": c.bank_limit_rad,
            "vert_mode": c.vert_mode, "alt": c.alt_m, "alt_rate": c.alt_rate_mps,
            "climb": c.climb_mps, "speed_ref": self.speed_ref, "climb_ref": self.climb_ref,
            "alt_ref": self.alt_ref, "fresh": self.fresh, "sent_s": self.sent_s,
            "trim": self.trim, "trim_s": self.trim_s, "fw_speed": self.fw_speed,
            "line": self.line, "q": self.q, "p": self.p,
        }  # fmt: skip

    def _set_rows(self, rows: dict[str, np.ndarray]) -> None:
        self.kin, self.bank = rows["kin"], rows["bank"]
        self.cmd = models.FixedWingCommands(
            airspeed_mps=rows["airspeed"], lat_mode=rows["lat_mode"],
            lat_target=rows["lat_target"], bank_limit_rad=rows["bank_limit"],
            vert_mode=rows["vert_mode"], alt_m=rows["alt"], alt_rate_mps=rows["alt_rate"],
            climb_mps=rows["climb"],
        )  # fmt: skip
        self.speed_ref, self.climb_ref, self.alt_ref = (
            rows["speed_ref"], rows["climb_ref"], rows["alt_ref"],
        )  # fmt: skip
        self.fresh, self.sent_s = rows["fresh"], rows["sent_s"]
        self.trim, self.trim_s, self.fw_speed = rows["trim"], rows["trim_s"], rows["fw_speed"]
        self.line, self.q, self.p = rows["line"], rows["q"], rows["p"]

    def add(self, q_m: FloatArray, p_mps: FloatArray) -> None:
        k = q_m.shape[0]
        v = np.hypot(p_mps[:, 0], p_mps[:, 1])
        theta = np.arctan2(p_mps[:, 1], p_mps[:, 0])
        kin = np.column_stack([q_m, v, theta, p_mps[:, 2]])
        # an airborne autopilot holding its course, speed and altitude until the first setpoint
        new = {
            "kin": kin, "bank": np.zeros(k), "airspeed": v.copy(),
            "lat_mode": np.full(k, models.LAT_COURSE, np.int8), "lat_target": theta.copy(),
            "bank_limit": np.full(k, self.fw.bank_max_rad),
            "vert_mode": np.full(k, models.VERT_ALT, np.int8), "alt": q_m[:, 2].copy(),
            "alt_rate": np.full(k, max(self.fw.climb_max_mps, self.fw.sink_max_mps)),
            "climb": np.zeros(k), "speed_ref": np.zeros(k), "climb_ref": np.zeros(k),
            "alt_ref": np.zeros(k), "fresh": np.zeros(k, dtype=bool),
            "sent_s": np.full(k, -math.inf), "trim": np.full(k, math.nan),
            "trim_s": np.full(k, -math.inf), "fw_speed": v.copy(),
            "line": np.column_stack([q_m[:, 0], q_m[:, 1], theta]), "q": q_m, "p": p_mps,
        }  # fmt: skip
        self._append(new)

    # ------------------------------------------------------------------ executor
    def control(self, u_mps2: FloatArray, t_s: float) -> None:
        if self.n == 0:
            return
        if self.px4 is not None and t_s >= self._next_nav_s - _TOL_S:
            self._px4_nav()
            self._next_nav_s = t_s + self.af.nav_period_s
        cfg, lim = self.cfg, self.cfg.limits
        assert lim is not None
        p, q = self.p, self.q
        lead, dt = cfg.lead_s, self.af.control_period_s
        v = np.hypot(p[:, 0], p[:, 1])
        theta = np.arctan2(p[:, 1], p[:, 0])
        fw = to_fixed_wing(u_mps2, np.maximum(v, 0.5), theta, lim, climb_mps=p[:, 2])
        accel, turn, climb_acc = fw.accel_mps2, fw.turn_rate_rps, fw.climb_accel_mps2
        gain = self.link.K_per_s
        ref = self.speed_ref + (accel - gain * (self.speed_ref - v)) * dt
        ref = np.clip(ref, v - cfg.speed_band_mps, v + cfg.speed_band_mps)
        speed = np.clip(np.where(self.fresh, ref, v + accel * lead), self.lo, self.hi)
        course_lead = lead if cfg.course_lead_s is None else cfg.course_lead_s
        theta_cmd = theta + np.clip(turn * course_lead, -MAX_COURSE_AHEAD_RAD, MAX_COURSE_AHEAD_RAD)
        w, alt = p[:, 2], q[:, 2]
        w_ref = np.clip(self.climb_ref + climb_acc * dt, w - cfg.climb_band_mps,
                        w + cfg.climb_band_mps)  # fmt: skip
        climb = np.where(
            self.fresh,
            np.clip(w_ref, -cfg.sink_max_mps, cfg.climb_max_mps),
            np.clip(w + climb_acc * lead, -cfg.sink_max_mps, cfg.climb_max_mps),
        )
        alt_g = np.where(
            self.fresh,
            np.clip(self.alt_ref + climb * dt, alt - cfg.alt_band_m, alt + cfg.alt_band_m),
            alt,
        )
        self.speed_ref, self.climb_ref, self.alt_ref = speed, climb, alt_g
        self.fresh = np.ones(self.n, dtype=bool)
        alt_m = alt_g + climb * lead
        send = t_s - self.sent_s >= 0.9 * self.af.setpoint_period_s - _TOL_S
        if not send.any():
            return
        self.sent_s = np.where(send, t_s, self.sent_s)
        env = self.af.envelope_mps
        assert env is not None
        airspeed = np.clip(speed, env[0], env[1])  # no wind: airspeed = ground speed
        c = self.cmd
        if self.px4 is None:  # ArduPlane: GUIDED_CHANGE_SPEED, _ALTITUDE, _HEADING (course)
            assert self.af.adapter is not None
            lat_accel = np.maximum(speed * np.abs(turn), self.af.adapter.min_lat_accel_mps2)
            bank = np.minimum(self.fw.bank_max_rad, np.arctan(lat_accel / G))
            c.airspeed_mps[:] = np.where(send, airspeed, c.airspeed_mps)
            c.lat_target[:] = np.where(send, theta_cmd, c.lat_target)
            c.bank_limit_rad[:] = np.where(send, bank, c.bank_limit_rad)
            c.alt_m[:] = np.where(send, alt_m, c.alt_m)
            return
        self._px4_setpoint(send, speed, theta_cmd, climb, alt_m, airspeed, t_s)

    # ------------------------------------------------------------------ PX4 fixed-wing
    def _px4_setpoint(
        self,
        send: np.ndarray,
        speed: FloatArray,
        theta_cmd: FloatArray,
        climb: FloatArray,
        alt_m: FloatArray,
        trim_target: FloatArray,
        t_s: float,
    ) -> None:
        ad = self.af.adapter
        assert ad is not None
        dist = np.maximum(speed * ad.carrot_s, ad.carrot_min_m)
        cx = self.q[:, 0] + dist * np.cos(theta_cmd)
        cy = self.q[:, 1] + dist * np.sin(theta_cmd)
        alt_c = alt_m + climb * (dist / np.maximum(speed, 1.0) - self.cfg.lead_s)
        line = np.column_stack([cx, cy, theta_cmd])
        self.line = np.where(send[:, None], line, self.line)
        self.cmd.alt_m[:] = np.where(send, alt_c, self.cmd.alt_m)
        due = t_s - self.trim_s >= ad.trim_interval_s - _TOL_S
        changed = np.isnan(self.trim) | (np.abs(trim_target - self.trim) >= ad.trim_step_mps)
        new_trim = send & due & changed
        self.trim = np.where(new_trim, trim_target, self.trim)
        self.trim_s = np.where(new_trim, t_s, self.trim_s)
        self._follow_line()

    def _flown(self) -> FloatArray:
        """The SIH airplane's level-flight airspeed per trim (px4_response.fw_flown_airspeed)."""
        assert self.px4 is not None
        pts = np.asarray(self.px4.fw_trim_speed_mps)
        trim = np.where(np.isnan(self.trim), self.fw_speed, self.trim)
        k = np.clip(np.searchsorted(pts[1:-1, 0], trim, side="left") + 1, 1, len(pts) - 1)
        (t0, v0), (t1, v1) = pts[k - 1].T, pts[k].T
        flown: FloatArray = v0 + (v1 - v0) * (trim - t0) / (t1 - t0)
        return np.where(np.isnan(self.trim), self.fw_speed, flown)

    def _px4_nav(self) -> None:
        """PX4's nav update: TECS's speed filter toward the flown trim speed, the line again."""
        assert self.px4 is not None
        decay = math.exp(-self.af.nav_period_s / self.px4.fw_speed_tau_s)
        target = self._flown()
        self.fw_speed = target + (self.fw_speed - target) * decay
        self._follow_line()

    def _follow_line(self) -> None:
        """``FixedWingNav.follow_line`` on every row's carrot line (40 m look-ahead)."""
        px, py, direction = self.line.T
        c, s = np.cos(direction), np.sin(direction)
        left = c * (self.q[:, 1] - py) - s * (self.q[:, 0] - px)
        cmd = self.cmd
        cmd.lat_target[:] = direction - np.arctan(left / 40.0)
        cmd.airspeed_mps[:] = self.fw_speed
        cmd.bank_limit_rad[:] = self.fw.bank_max_rad  # FW_R_LIM, the nav's and the model's

    # ------------------------------------------------------------------ model
    def advance(self, dt_s: float, accel: Accel) -> None:
        if self.n == 0:
            return
        n_sub, h = _substeps(self.af, dt_s)
        ground = np.zeros(self.n, dtype=bool)
        phase = np.full(self.n, models.FLYING, np.int8)
        wind = np.zeros(3)
        for _ in range(n_sub):
            res = models.fixed_wing_substep(
                self.kin, self.bank, ground, phase, self.cmd, self.fw, h, wind, True
            )
            self.kin, self.bank = res.kin, res.bank_rad
            vel = res.vel_enu_mps
        self.q = self.kin[:, :3].copy()
        self.p = vel


class MulticopterLoop(_RowLoop):
    """ArduCopter or PX4 multicopter: velocity + feed-forward setpoints, the kinematic model."""

    def __init__(self, af: Airframe, link: Link) -> None:
        super().__init__(af, link)
        assert af.multicopter is not None and af.guidance is not None
        self.mc = af.multicopter
        self.lo, self.hi = _window(af, link)
        self.kin = np.zeros((0, 6))
        self.cmd = models.MulticopterCommands.empty(0)
        self.integ = np.zeros((0, 2))
        self.sp_vel = np.zeros((0, 3))
        self.sp_acc = np.zeros((0, 3))
        self._next_nav_s = 0.0

    def _rows(self) -> dict[str, np.ndarray]:
        c = self.cmd
        return {
            "kin": self.kin, "mode": c.mode, "vel": c.vel_mps, "acc": c.accel_mps2,
            "pos": c.pos_m, "yaw_mode": c.yaw_mode, "yaw": c.yaw_rad, "integ": self.integ,
            "sp_vel": self.sp_vel, "sp_acc": self.sp_acc, "q": self.q, "p": self.p,
        }  # fmt: skip

    def _set_rows(self, r: dict[str, np.ndarray]) -> None:
        self.kin = r["kin"]
        self.cmd = models.MulticopterCommands(r["mode"], r["vel"], r["acc"], r["pos"],
                                              r["yaw_mode"], r["yaw"])  # fmt: skip
        self.integ, self.sp_vel, self.sp_acc = r["integ"], r["sp_vel"], r["sp_acc"]
        self.q, self.p = r["q"], r["p"]

    def add(self, q_m: FloatArray, p_mps: FloatArray) -> None:
        k = q_m.shape[0]
        kin = np.column_stack([q_m, np.hypot(p_mps[:, 0], p_mps[:, 1]),
                               np.arctan2(p_mps[:, 1], p_mps[:, 0]), p_mps[:, 2]])  # fmt: skip
        new = {
            "kin": kin, "mode": np.full(k, models.MC_VEL, np.int8), "vel": p_mps.copy(),
            "acc": np.zeros((k, 3)), "pos": q_m.copy(), "yaw_mode": np.zeros(k, np.int8),
            "yaw": np.zeros(k), "integ": np.zeros((k, 2)), "sp_vel": p_mps.copy(),
            "sp_acc": np.zeros((k, 3)), "q": q_m, "p": p_mps,
        }  # fmt: skip
        self._append(new)

    def control(self, u_mps2: FloatArray, t_s: float) -> None:
        if self.n == 0:
            return
        px4 = self.af.px4
        if px4 is not None and t_s >= self._next_nav_s - _TOL_S:
            self._px4_guide()
            self._next_nav_s = t_s + self.af.nav_period_s
        assert self.af.guidance is not None
        p_cmd = self.p + u_mps2 * self.af.guidance.lead_s
        speed3 = np.linalg.norm(p_cmd, axis=1)
        p_cmd *= np.where(speed3 > self.hi, self.hi / np.maximum(speed3, 1e-12), 1.0)[:, None]
        if px4 is None:  # ArduCopter GUIDED: velocity + acceleration, integrated between
            self.cmd.vel_mps[:] = p_cmd
            self.cmd.accel_mps2[:] = u_mps2
            return
        ad = self.af.adapter
        assert ad is not None
        acc = u_mps2.copy()
        acc[:, :2] += ad.px4_mc_drag_ff_per_s * p_cmd[:, :2]
        self.sp_vel, self.sp_acc = p_cmd, acc
        self._px4_guide()

    def _px4_guide(self) -> None:
        """PX4's velocity loop on the last setpoint (px4_response.mc_velocity_target)."""
        r = self.af.px4
        assert r is not None
        den = r.mc_kp_per_s + r.mc_drag_per_s
        cmd = self.sp_vel[:, :2]
        target = (r.mc_kp_per_s * cmd + self.sp_acc[:, :2] + self.integ) / den
        lim = r.mc_integrator_max_mps2
        self.integ = np.clip(
            self.integ + r.mc_ki_per_s2 * (cmd - target) * self.af.nav_period_s, -lim, lim
        )
        self.cmd.vel_mps[:, :2] = target
        self.cmd.vel_mps[:, 2] = self.sp_vel[:, 2]
        self.cmd.accel_mps2[:] = 0.0

    def advance(self, dt_s: float, accel: Accel) -> None:
        if self.n == 0:
            return
        n_sub, h = _substeps(self.af, dt_s)
        ground = np.zeros(self.n, dtype=bool)
        phase = np.full(self.n, models.FLYING, np.int8)
        wind = np.zeros(3)
        vel = self.p
        for _ in range(n_sub):
            res, vel_sp = models.multicopter_substep(
                self.kin, vel, ground, phase, self.cmd, self.mc, h, wind
            )
            self.cmd.vel_mps[:] = vel_sp
            self.kin, vel = res.kin, res.vel_enu_mps
        self.q = self.kin[:, :3].copy()
        self.p = vel


def make_loop(af: Airframe, link: Link) -> Loop:
    """The closed loop of ``af`` on ``link`` (no vehicles yet: :meth:`Loop.add` them).

    Raises
    ------
    AirframeCannotFly
        If the airframe's speed envelope cannot fly the link's |v_hat|.
    """
    if af.is_double_integrator:
        return Loop(af, link)
    if af.kind == "fixed-wing":
        return FixedWingLoop(af, link)
    return MulticopterLoop(af, link)
