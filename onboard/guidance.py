"""From own telemetry and neighbours to a :class:`~onboard.types.Guidance`, for one link.

Pure numerics around the protocols package: own state into the link frame
(:class:`protocols.document.frames.LinkFrame`), the APF law
(:func:`protocols.control.apf.acceleration_for`),
the fixed-wing feedback linearisation (:mod:`protocols.control.kinematics`), back to NED and
compass.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from onboard import link_floats
from onboard.link_floats import Mat3, Vec3
from onboard.types import Guidance, OwnTelemetry, SpeedEnvelope
from protocols.control.apf import acceleration_for
from protocols.control.kinematics import FixedWingLimits, to_fixed_wing
from protocols.control.potentials import wall_planes
from protocols.document.frames import LinkFrame
from protocols.document.link import FloatArray, Link

#: the course target lies at most this far from the course flown: beyond 180 deg an
#: autopilot would turn the short way round, the wrong one
MAX_COURSE_AHEAD_RAD = math.radians(90.0)


@dataclass(frozen=True)
class GuidanceConfig:
    """How the protocol's acceleration becomes setpoints.

    ``lead_s``: setpoints are the state ``lead_s`` ahead under u (speed v + a lead_s, course
    theta + omega lead_s, ...), so that the autopilot's own loops deliver about u.
    ``limits`` are the fixed-wing limits of the kinematics conversion (None for multicopters).
    The entering law steers into the set A (where the walls exert nothing) at
    ``enter_lateral_gain_per_s`` and tracks the resulting velocity with ``enter_gain_per_s``.
    The fixed-wing speed, climb and altitude targets are references kept within
    ``speed_band_mps``, ``climb_band_mps`` and ``alt_band_m`` of the measured state
    (:func:`to_guidance`).
    """

    lead_s: float = 1.0
    #: how far ahead the course target lies under the turn rate, s; None: ``lead_s``. A
    #: course-holding autopilot turns at about its gain x the course error, so the target
    #: must lie turn_rate / gain ahead for the turn rate to be realised: ArduPlane's course
    #: loop was measured at 0.30/s (docs/real-autopilots.md), so a target one second ahead
    #: realised 30 % of the law's turn (onboard/config.py sets it per autopilot)
    course_lead_s: float | None = None
    fixed_wing: bool = True
    limits: FixedWingLimits | None = None
    envelope: SpeedEnvelope | None = None
    enter_gain_per_s: float = 0.3
    enter_lateral_gain_per_s: float = 0.05
    climb_max_mps: float = 5.0
    sink_max_mps: float = 5.0
    speed_band_mps: float = 3.0
    climb_band_mps: float = 2.0
    alt_band_m: float = 10.0


def speed_window(link: Link, envelope: SpeedEnvelope | None) -> tuple[float, float] | str:
    """[lo, hi] = [v_min, v_max] of the link ∩ the airframe's envelope, or why |v_hat| is outside.

    Returns a reason string (for a refusal) when the intersection cannot fly |v_hat|.
    """
    lo, hi = link.v_min_mps, link.v_max_mps
    if envelope is not None:
        lo, hi = max(lo, envelope.v_min_mps), min(hi, envelope.v_max_mps)
    v_hat = link_floats.of(link).speed_hat_mps  # link.speed_hat_mps, computed once
    if not lo <= v_hat <= hi:
        env = (
            ""
            if envelope is None
            else f" ∩ airframe [{envelope.v_min_mps:g}, {envelope.v_max_mps:g}]"
        )
        return (
            f"link {link.link_id} needs |v_hat| = {v_hat:g} m/s but "
            f"[{link.v_min_mps:g}, {link.v_max_mps:g}]{env} m/s cannot fly it"
        )
    return lo, hi


def ned_to_link_rotation(telemetry: OwnTelemetry, link: Link) -> FloatArray:
    """R (3, 3) with ``v_link = v_ned @ R`` at the vehicle (and ``v_ned = v_link @ R.T``):
    :meth:`protocols.document.frames.LinkFrame.ned_rotation` (the local NED frame turns
    with position), exact, so a step's three vector conversions cost a matrix product each."""
    return LinkFrame.of(link).ned_rotation(telemetry.lat_deg, telemetry.lon_deg)


def own_in_link(telemetry: OwnTelemetry, link: Link) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Own position (m) and velocity (m/s) in ``link``'s frame, each (3,), and the rotation R
    of :func:`ned_to_link_rotation`."""
    frame = LinkFrame.of(link)
    q = frame.point(telemetry.lat_deg, telemetry.lon_deg, telemetry.alt_m)
    rot = frame.ned_rotation(telemetry.lat_deg, telemetry.lon_deg)
    p = np.asarray(telemetry.vel_ned_mps, dtype=np.float64) @ rot
    return q, p, rot


def protocol_acceleration(
    q_m: FloatArray | Vec3,
    p_mps: FloatArray | Vec3,
    q_neighbours_m: FloatArray | tuple[Vec3, ...],
    link: Link,
) -> FloatArray:
    """The link protocol's u for this vehicle (link frame, m/s^2); tuples of floats (a step's)
    take :func:`~protocols.control.apf.acceleration_for`'s float path without arrays."""
    return np.asarray(acceleration_for(q_m, p_mps, q_neighbours_m, link), dtype=np.float64)


def entering_acceleration(
    q_m: FloatArray, p_mps: FloatArray, link: Link, cfg: GuidanceConfig
) -> FloatArray:
    """Fly v_hat, steering laterally into the set A (every wall at least d_hat_b away).

    A vehicle already in A keeps its lane: steering every entrant onto the link axis (as this
    law did before) brought vehicles side by side at the entrance to within r* of each other
    downstream, and so into each other's potential, for no reason the protocol gives. The
    lateral target is the nearest point of A for a tube whose walls are pairwise orthogonal
    or parallel (every example link); for other polygons it moves toward A all the same.
    """
    unit, offsets = wall_planes(link)
    short = np.maximum(link.d_hat_b_m - (offsets - unit @ q_m), 0.0)  # m inside each wall's range
    into_a = -(short @ unit)  # the displacement into A (walls are parallel to v_hat: lateral)
    correction = cfg.enter_lateral_gain_per_s * into_a
    norm = float(np.linalg.norm(correction))
    cap = 0.8 * link.speed_hat_mps  # keep the along-link component positive
    if norm > cap:
        correction *= cap / norm
    p_des = link.v_hat_mps + correction
    result: FloatArray = cfg.enter_gain_per_s * (p_des - p_mps)
    if cfg.fixed_wing:
        result[:2] = _turn_toward(p_des[:2], p_mps[:2], cfg.enter_gain_per_s)
    return result


def _turn_toward(p_des_mps: FloatArray, p_mps: FloatArray, gain_per_s: float) -> FloatArray:
    """Horizontal entering acceleration of a fixed-wing: speed toward |p_des|, turn toward it.

    The vector law ``g (p_des - p)`` has the along-track part ``g (|p_des| cos e - |p|)`` for a
    course e off p_des: an airplane engaged 60 deg off the link's direction was told to slow
    toward half of |v_hat|, and the real PX4 airplane went from 11.7 to 9.2 m/s, below its
    FW_AIRSPD_MIN of 10 (measured: docs/real-autopilots.md). Here the along-track part tracks the
    speed, ``g (|p_des| - |p|)``, and the cross-track part is the vector law's, ``g |p_des|
    sin e``, with its full size past 90 deg so that an airplane flying away still turns.
    Aligned, both laws agree to first order in e."""
    v = float(np.hypot(p_mps[0], p_mps[1]))
    if v < 0.5:  # no course to turn from
        out: FloatArray = gain_per_s * (p_des_mps - p_mps)
        return out
    t = p_mps / v
    n = np.array([-t[1], t[0]])  # left of the course
    along, across = float(p_des_mps @ t), float(p_des_mps @ n)
    speed_des = float(np.hypot(p_des_mps[0], p_des_mps[1]))
    a_n = across if along >= 0.0 else math.copysign(speed_des, across)
    turned: FloatArray = gain_per_s * ((speed_des - v) * t + a_n * n)
    return turned


def predict_own(q_m: Any, p_mps: Any, age_s: float, horizon_s: float) -> Any:
    """Own position ``age_s`` after the telemetry was taken, at constant velocity (m, (3,)).

    The neighbours are predicted to the step's time (:func:`onboard.neighbours.positions_in_link`);
    own position must be taken at the same time, or a late or lost telemetry sample shifts
    every distance the law sees by |p| x age (5 m at 10 m/s after 0.5 s). ``horizon_s``
    bounds the extrapolation (the telemetry failsafe's limit)."""
    dt = min(max(age_s, 0.0), horizon_s)
    if isinstance(q_m, tuple):  # a step's floats (link_floats.own_state): the same sums
        (qx, qy, qz), (px, py, pz) = q_m, p_mps
        return (qx + px * dt, qy + py * dt, qz + pz * dt)
    predicted: FloatArray = q_m + p_mps * dt
    return predicted


def hold_guidance(last: Guidance, now_s: float) -> Guidance:
    """The last setpoints again, without acceleration: hold speed, course and climb.

    What the executor flies while its own telemetry is late but not yet stale enough for the
    failsafe: a law evaluated on a position it can only extrapolate would integrate its
    speed reference on guesses. Holding a constant velocity is also what every neighbour
    predicts for this vehicle from its last published state, so their predictions stay right.
    """
    return replace(last, t_s=now_s, accel_ned_mps2=(0.0, 0.0, 0.0))


def _vec3(v: Any) -> Vec3:
    if isinstance(v, tuple):  # a step's own floats (onboard.link_floats)
        return v
    x, y, z = v.tolist() if isinstance(v, np.ndarray) else v
    return float(x), float(y), float(z)


def _mat3(m: Any) -> Mat3:
    if isinstance(m, tuple):
        return m
    rows = m.tolist() if isinstance(m, np.ndarray) else m
    return _vec3(rows[0]), _vec3(rows[1]), _vec3(rows[2])


def to_guidance(
    u_link: FloatArray | Vec3,
    telemetry: OwnTelemetry,
    p_mps: FloatArray | Vec3,
    link: Link,
    window: tuple[float, float],
    cfg: GuidanceConfig,
    now_s: float,
    rot: FloatArray | Mat3 | None = None,
    *,
    speed_ref_mps: float | None = None,
    climb_ref_mps: float | None = None,
    alt_ref_m: float | None = None,
    dt_s: float = 0.0,
    speed_gain_per_s: float = 0.0,
) -> Guidance:
    """Express the acceleration ``u_link`` as every setpoint form an adapter may use.

    ``rot`` is :func:`ned_to_link_rotation` at the vehicle (computed when not given); arrays
    or tuples (:func:`onboard.link_floats.own_state`'s) are taken alike.

    Fixed-wing speed: an autopilot's speed loop is a lag (tau ~ 2 s), so commanding
    ``v + a lead`` would realise only ``a lead / tau``. Instead the speed target is a reference
    integrated with the commanded acceleration, ``ref += a dt`` (``speed_ref_mps`` from the
    previous step), kept within ``speed_band_mps`` of the measured speed against wind-up, so
    the speed changes at the protocol's rate whatever the lag. The reference integrates the
    law taken at the reference speed, ``ref += (a - g (ref - v)) dt`` with ``g`` the law's own
    velocity gain (``speed_gain_per_s``: K, or the entering gain), since both laws are linear
    in the speed: the reference then flies the double integrator's speed profile and the
    autopilot lags it without overshoot. Integrating ``a`` of the measured speed alone wound
    the reference up while the airframe lagged: an entrant at 8.2 m/s found its reference at
    11.9 m/s by the time it reached v_hat = 10 and overshot to 10.9 m/s against a law asking
    for -0.09 m/s^2, which the monitor rightly called a malfunction (issue 18).

    Fixed-wing height: the same reference, one integration further. The climb target is
    ``climb_ref += u_z dt`` (within ``climb_band_mps`` of the measured climb) and the altitude
    target ``alt_ref += climb_ref dt`` (within ``alt_band_m`` of the measured altitude);
    ``alt_m`` is ``alt_ref + climb lead``. Before, both were taken from the measured state
    (climb ``w + u_z lead``, altitude ``alt + climb lead``), so an altitude-holding autopilot
    was asked to descend whenever it sank: the real PX4 airplane's TECS, given a carrot that
    much below it, sank at ~1.8 m/s for 12 s after engaging and then sat on the floor of the
    set A (docs/real-autopilots.md). With the references, a sink the protocol did not ask
    for is an altitude error the autopilot closes."""
    lf = link_floats.of(link)
    if rot is None:
        lat, lon, alt = telemetry.lat_deg, telemetry.lon_deg, telemetry.alt_m
        rot_f = link_floats.own_state(lf, lat, lon, alt, (0.0, 0.0, 0.0))[2]
    else:
        rot_f = _mat3(rot)
    # on floats (link_floats: equal to the numpy products to rounding)
    ux, uy, uz = _vec3(u_link)
    px, py, pz = _vec3(p_mps)
    lead = cfg.lead_s
    lo, hi = window
    u_ned = link_floats.mat_vec(rot_f, (ux, uy, uz))
    cx, cy, cz = px + ux * lead, py + uy * lead, pz + uz * lead
    speed3 = math.sqrt(cx * cx + cy * cy + cz * cz)
    if speed3 > hi:
        scale = hi / speed3
        cx, cy, cz = cx * scale, cy * scale, cz * scale
    v = math.hypot(px, py)
    theta = math.atan2(py, px)
    if cfg.fixed_wing and cfg.limits is not None:
        fw = to_fixed_wing(
            np.array([[ux, uy, uz]]),
            np.array([max(v, 0.5)]),
            np.array([theta]),
            cfg.limits,
            climb_mps=np.array([pz]),
        )
        accel = float(np.asarray(fw.accel_mps2).reshape(-1)[0])
        turn_rate = float(np.asarray(fw.turn_rate_rps).reshape(-1)[0])
        climb_accel = float(np.asarray(fw.climb_accel_mps2).reshape(-1)[0])
        if speed_ref_mps is None:
            ref = v + accel * lead
        else:
            ref = speed_ref_mps + (accel - speed_gain_per_s * (speed_ref_mps - v)) * dt_s
            ref = min(max(ref, v - cfg.speed_band_mps), v + cfg.speed_band_mps)
        speed = min(max(ref, lo), hi)
        course_lead = lead if cfg.course_lead_s is None else cfg.course_lead_s
        ahead = min(max(turn_rate * course_lead, -MAX_COURSE_AHEAD_RAD), MAX_COURSE_AHEAD_RAD)
        theta_cmd = theta + ahead
    else:
        speed = math.hypot(cx, cy)
        theta_cmd = math.atan2(cy, cx)
        turn_rate = 0.0
        climb_accel = uz
    w = pz
    alt = telemetry.alt_m
    if cfg.fixed_wing and climb_ref_mps is not None and alt_ref_m is not None:
        w_ref = climb_ref_mps + climb_accel * dt_s
        w_ref = min(max(w_ref, w - cfg.climb_band_mps), w + cfg.climb_band_mps)
        climb = min(max(w_ref, -cfg.sink_max_mps), cfg.climb_max_mps)
        alt = min(max(alt_ref_m + climb * dt_s, alt - cfg.alt_band_m), alt + cfg.alt_band_m)
    else:
        climb = min(max(w + climb_accel * lead, -cfg.sink_max_mps), cfg.climb_max_mps)
    if cfg.fixed_wing:
        # the fixed-wing command is speed + course + climb: make the velocity form agree
        cx, cy, cz = speed * math.cos(theta_cmd), speed * math.sin(theta_cmd), climb
    vel_ned = link_floats.mat_vec(rot_f, (cx, cy, cz))
    course = link_floats.heading_deg(lf, theta_cmd) % 360.0
    return Guidance(
        t_s=now_s,
        link_id=link.link_id,
        accel_ned_mps2=u_ned,
        vel_ned_mps=vel_ned,
        speed_mps=speed,
        course_deg=course,
        turn_rate_rps=turn_rate,
        climb_mps=climb,
        alt_m=alt + climb * lead,
        lat_deg=telemetry.lat_deg,
        lon_deg=telemetry.lon_deg,
        lead_s=lead,
    )
