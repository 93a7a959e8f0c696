"""Telemetry frames from the swarm's state, computed for many vehicles at once.

For each message kind the values of every vehicle that is due are computed with numpy in one
go (geodetic positions through pymap3d once per tick), then packed row by row with
:class:`sitl.mavlink_io.Packer`. Conventions at this edge: the SITL works in ENU about its
home; MAVLink wants NED velocities, compass headings (clockwise from north) and
roll-right-positive attitudes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from protocols.wire.mavlink_ids import Frame, Msg
from sitl.firmware.autopilot import Autopilot
from sitl.mavlink_io import PACKERS, Geodesy, VehicleLink
from sitl.sensors import AdsbReports, Detections, enu_to_body_frd
from sitl.swarm import Swarm

# SYS_STATUS sensors: gyro, accel, mag, baro, GPS, rate/attitude/yaw/z/xy control, motors,
# AHRS, battery, all present and enabled from boot. Healthy as the boot sequence says
# (sitl.firmware.boot.BootSequence): the IMU and the rest at the end of boot, GPS
# later, PREARM_CHECK once arming is possible (MAVSDK's health and is_armable read exactly
# these bits: telemetry_impl.cpp process_sys_status)
_SENSORS = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mav.MAV_SYS_STATUS_SENSOR_GPS
    | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mav.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mav.MAV_SYS_STATUS_AHRS
    | mav.MAV_SYS_STATUS_SENSOR_BATTERY
)
_GPS = mav.MAV_SYS_STATUS_SENSOR_GPS
_PREARM = mav.MAV_SYS_STATUS_PREARM_CHECK
_AIRSPEED = mav.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
_INT16 = (-32768, 32767)
_EKF_ATT = mav.EKF_ATTITUDE
_EKF_NAV = (mav.EKF_VELOCITY_HORIZ | mav.EKF_VELOCITY_VERT | mav.EKF_POS_HORIZ_REL
            | mav.EKF_POS_HORIZ_ABS | mav.EKF_POS_VERT_ABS)  # fmt: skip
_EKF_PRED = mav.EKF_PRED_POS_HORIZ_REL | mav.EKF_PRED_POS_HORIZ_ABS
ADSB_FLAGS = (
    mav.ADSB_FLAGS_VALID_COORDS
    | mav.ADSB_FLAGS_VALID_ALTITUDE
    | mav.ADSB_FLAGS_VALID_HEADING
    | mav.ADSB_FLAGS_VALID_VELOCITY
    | mav.ADSB_FLAGS_VALID_CALLSIGN
    | mav.ADSB_FLAGS_VALID_SQUAWK
    | mav.ADSB_FLAGS_VERTICAL_VELOCITY_VALID
)
ADSB_EMITTER_UAV = mav.ADSB_EMITTER_TYPE_UAV
ADSB_ALT_GEOMETRIC = mav.ADSB_ALTITUDE_TYPE_GEOMETRIC
DISTANCE_SENSOR_UNKNOWN = mav.MAV_DISTANCE_SENSOR_UNKNOWN


def _i32(x: Any, scale: float = 1.0) -> list[int]:
    """Rounded int32 values of x * scale (NaN -> 0, clipped): a wild state cannot break a frame."""
    v = np.nan_to_num(
        np.asarray(x, dtype=np.float64) * scale, nan=0.0, posinf=2**31 - 1, neginf=-(2**31)
    )
    out: list[int] = np.clip(np.rint(v), -(2**31), 2**31 - 1).astype(np.int64).tolist()
    return out


def _cd(deg: Any) -> Any:
    """Compass centi-degrees in [0, 36000)."""
    return np.mod(np.rint(np.nan_to_num(np.asarray(deg, dtype=np.float64)) * 100.0), 36000).astype(
        np.int64
    )


def compass_deg(theta_enu_rad: Any) -> Any:
    return np.mod(90.0 - np.degrees(theta_enu_rad), 360.0)


class Telemetry:
    """Builds telemetry frames of vehicles from a Swarm and their Autopilots."""

    def __init__(
        self,
        geo: Geodesy,
        swarm: Swarm,
        autopilots: Sequence[Autopilot],
        links: Sequence[VehicleLink],
        start_unix_s: float,
    ) -> None:
        self.geo = geo
        self.swarm = swarm
        self.aps = autopilots
        self.links = links
        self.start_unix_s = start_unix_s
        self._tick_s = math.nan
        self._geod: tuple[Any, Any, Any] | None = None
        self._att: tuple[Any, Any, Any] | None = None
        self.callsigns = [f"SL{ap.sysid:04d}".encode() for ap in autopilots]

    def begin_tick(self, now_s: float) -> None:
        """Drop the per-tick caches (positions and attitudes are computed once per tick)."""
        self._tick_s = now_s
        self._geod = None
        self._att = None

    def geodetic(self) -> tuple[Any, Any, Any]:
        if self._geod is None:
            p = self.swarm.pos_enu_m
            self._geod = self.geo.to_geodetic(p[:, 0], p[:, 1], p[:, 2])
        return self._geod

    def attitude(self) -> tuple[Any, Any, Any]:
        """(roll right-positive, pitch up-positive, yaw NED) of all vehicles, rad."""
        if self._att is None:
            roll, pitch, yaw_enu = self.swarm.attitude()
            yaw = np.mod(math.pi / 2 - yaw_enu + math.pi, 2 * math.pi) - math.pi
            self._att = (roll, pitch, yaw)
        return self._att

    def yaw_rate_ned(self, idx: Any) -> Any:
        v = np.maximum(self.swarm.airspeed_mps[idx], 1.0)
        rate = 9.80665 * np.tan(self.swarm.bank_rad[idx]) / v
        return np.where(self.swarm.is_fixed_wing[idx], -rate, 0.0)

    # ------------------------------------------------------------------ per message
    def frames(self, msg: Msg, idx: Sequence[int], now_s: float) -> list[tuple[int, bytes]]:
        """Frames of ``msg`` for vehicles ``idx`` (a message kind it cannot build: none)."""
        build = getattr(self, f"_{msg.name.lower()}", None)
        if msg == Msg.HOME_POSITION:  # nothing to send before home is known (both firmwares)
            idx = [i for i in idx if self.aps[i].boot_seq.home_known(now_s)]
        if build is None or not idx:
            return []
        rows = build(np.asarray(idx, dtype=np.int64), now_s)
        packer = PACKERS[msg]
        out = []
        for i, values in zip(idx, rows, strict=True):
            out.append((i, self.links[i].frame_payload(msg, packer.payload(values))))
        return out

    def _heartbeat(self, idx: Any, now_s: float) -> list[tuple[Any, ...]]:
        rows = []
        for i in idx.tolist():
            ap = self.aps[i]
            rows.append(
                (
                    int(ap.flavour.vehicle_type),
                    int(ap.flavour.autopilot),
                    ap.base_mode,
                    ap.custom_mode,
                    int(ap.system_status(now_s)),
                    3,
                )
            )
        return rows

    def _boot_ms(self, idx: Any, now_s: float) -> list[int]:
        return [self.aps[i].time_boot_ms(now_s) for i in idx.tolist()]

    def _attitude(self, idx: Any, now_s: float) -> list[tuple[Any, ...]]:
        roll, pitch, yaw = self.attitude()
        yr = self.yaw_rate_ned(idx)
        return [
            (t, r, p, y, 0.0, 0.0, w)
            for t, r, p, y, w in zip(
                self._boot_ms(idx, now_s),
                roll[idx].tolist(),
                pitch[idx].tolist(),
                yaw[idx].tolist(),
                yr.tolist(),
                strict=True,
            )
        ]

    def _ned(self, idx: Any) -> tuple[Any, Any]:
        p = self.swarm.pos_enu_m[idx]
        home = np.array([self.aps[i].home_enu_m for i in idx.tolist()]).reshape(-1, 3)
        d = p - home
        pos_ned = np.stack([d[:, 1], d[:, 0], -d[:, 2]], axis=1)
        v = self.swarm.vel_enu_mps[idx]
        vel_ned = np.stack([v[:, 1], v[:, 0], -v[:, 2]], axis=1)
        return pos_ned, vel_ned

    def _local_position_ned(self, idx: Any, now_s: float) -> list[tuple[Any, ...]]:
        pos, vel = self._ned(idx)
        return [
            (t, *p, *v)
            for t, p, v in zip(self._boot_ms(idx, now_s), pos.tolist(), vel.tolist(), strict=True)
        ]

    def _global_position_int(self, idx: Any, now_s: float) -> list[tuple[Any, ...]]:
        lat, lon, alt = self.geodetic()
        _, vel = self._ned(idx)
        vcm = np.clip(np.rint(np.nan_to_num(vel * 100.0)), *_INT16).astype(np.int64)
        _, _, yaw = self.attitude()
        hdg = _cd(np.degrees(yaw[idx]))
        rel = self.swarm.pos_enu_m[idx, 2] - np.array(
            [self.aps[i].home_enu_m[2] for i in idx.tolist()]
        )
        return [
            (t, la, lo, al, r, *v, h)
            for t, la, lo, al, r, v, h in zip(
                self._boot_ms(idx, now_s),
                _i32(lat[idx], 1e7),
                _i32(lon[idx], 1e7),
                _i32(alt[idx], 1000.0),
                _i32(rel, 1000.0),
                vcm.tolist(),
                hdg.tolist(),
                strict=True,
            )
        ]

    def _gps_raw_int(self, idx: Any, now_s: float) -> list[tuple[Any, ...]]:
        lat, lon, alt = self.geodetic()
        v = self.swarm.vel_enu_mps[idx]
        speed = np.hypot(v[:, 0], v[:, 1])
        gs = np.clip(np.rint(np.nan_to_num(speed * 100)), 0, 65534).astype(np.int64)
        course = np.where(speed > 0.2, np.arctan2(v[:, 1], v[:, 0]), self.swarm.theta_enu_rad[idx])
        cog = _cd(compass_deg(course))
        t_us = int((self.start_unix_s + now_s) * 1e6)
        # ArduPilot: no fix until its GPS is detected; PX4's SIH GPS has a 3-D fix from the
        # first message although SYS_STATUS shows it unhealthy (measured, record_boot.py)
        fix = [3 if ap.boot_seq.gps_ok(now_s) or not ap.flavour.is_ardupilot else 0
               for ap in (self.aps[i] for i in idx.tolist())]  # fmt: skip
        return [
            (t_us, f, la, lo, al, 121, 200, g, c, 10, 0, 300, 500, 100, 0, 0)
            for f, la, lo, al, g, c in zip(
                fix,
                _i32(lat[idx], 1e7),
                _i32(lon[idx], 1e7),
                _i32(alt[idx], 1000.0),
                gs.tolist(),
                cog.tolist(),
                strict=True,
            )
        ]

    def _vfr_hud(self, idx: Any, now_s: float) -> list[tuple[Any, ...]]:
        _, _, alt = self.geodetic()
        v = self.swarm.vel_enu_mps[idx]
        gs = np.hypot(v[:, 0], v[:, 1])
        _, _, yaw = self.attitude()
        hdg = np.rint(np.mod(np.degrees(yaw[idx]), 360.0)).astype(np.int64) % 360
        rows = []
        for k, i in enumerate(idx.tolist()):
            ap = self.aps[i]
            flying = not bool(self.swarm.on_ground[i])
            throttle = (60 if v[k, 2] > 0.5 else 45) if ap.armed and flying else 0
            rows.append(
                (
                    float(self.swarm.airspeed_mps[i]),
                    float(gs[k]),
                    int(hdg[k]),
                    throttle,
                    float(alt[i]),
                    float(v[k, 2]),
                )
            )
        return rows

    def _battery(self, ap: Autopilot) -> tuple[int, int, int]:
        pct = ap.battery_remaining_pct()
        mv = int(12600 - 2400 * (1.0 - pct / 100.0))
        current_ca = 1000 if ap.armed else 0
        return mv, current_ca, pct

    def _sys_status(self, idx: Any, now_s: float) -> list[tuple[Any, ...]]:
        rows = []
        for i in idx.tolist():
            ap = self.aps[i]
            sensors = _SENSORS | (_AIRSPEED if ap.flavour.fixed_wing else 0)
            boot = ap.boot_seq
            health = 0
            if boot.sensors_ok(now_s):
                health = sensors & ~_GPS
                health |= _GPS if boot.gps_ok(now_s) else 0
            health |= _PREARM if boot.prearm_ok(now_s) else 0
            mv, ca, pct = self._battery(ap)
            rows.append(
                (
                    sensors | _PREARM,
                    sensors | _PREARM,
                    health,
                    200,
                    mv,
                    ca,
                    pct,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            )
        return rows

    def _battery_status(self, idx: Any, now_s: float) -> list[tuple[Any, ...]]:
        rows = []
        for i in idx.tolist():
            ap = self.aps[i]
            mv, ca, pct = self._battery(ap)
            cells = [mv] + [65535] * 9
            rows.append(
                (0, 0, 1, 32767, cells, ca, int(ap.battery_used_mah), -1, pct, 0, 1, [0] * 4, 0, 0)
            )
        return rows

    def _system_time(self, idx: Any, now_s: float) -> list[tuple[Any, ...]]:
        t_us = int((self.start_unix_s + now_s) * 1e6)
        return [(t_us, t) for t in self._boot_ms(idx, now_s)]

    def _extended_sys_state(self, idx: Any, now_s: float) -> list[tuple[Any, ...]]:
        return [(0, int(self.aps[i].landed_state)) for i in idx.tolist()]

    def _ekf_status_report(self, idx: Any, now_s: float) -> list[tuple[Any, ...]]:
        """ArduPilot's EKF as the boot sequence goes: attitude once booted, velocity and
        position once GPS is healthy, the predicted absolute position once ready to arm."""
        rows = []
        for i in idx.tolist():
            ap = self.aps[i]
            boot = ap.boot_seq
            flags = _EKF_ATT if boot.sensors_ok(now_s) else 0
            flags |= _EKF_NAV if boot.gps_ok(now_s) else 0
            flags |= _EKF_PRED if boot.prearm_ok(now_s) else 0
            rows.append((flags, 0.02, 0.02, 0.02, 0.02, 0.0, 0.0))
        return rows

    def _home_position(self, idx: Any, now_s: float) -> list[tuple[Any, ...]]:
        rows = []
        t_us = int((self.start_unix_s + now_s) * 1e6)
        for i in idx.tolist():
            ap = self.aps[i]
            e, n, u = ap.home_enu_m
            lat, lon, alt = self.geo.to_geodetic(e, n, u)
            if ap.flavour.is_ardupilot:  # ArduPilot leaves the local fields NaN (measured)
                local, q = [math.nan] * 3, [math.nan] * 4
            else:
                local, q = [n, e, -u], [1.0, 0.0, 0.0, 0.0]
            rows.append(
                (
                    *_i32([float(lat), float(lon)], 1e7),
                    _i32(float(alt), 1000.0),
                    *local,
                    q,
                    0.0,
                    0.0,
                    0.0,
                    t_us,
                )
            )
        return rows

    def _autopilot_version(self, idx: Any, now_s: float) -> list[tuple[Any, ...]]:
        rows = []
        for i in idx.tolist():
            f = self.aps[i].flavour
            uid = 0x534B590000000000 | self.aps[i].sysid  # "SKY" + sysid: unique per vehicle
            rows.append(
                (
                    f.capabilities,
                    f.flight_sw_version,
                    0,
                    0,
                    0,
                    list(f.custom_version),
                    [0] * 8,
                    [0] * 8,
                    0,
                    0,
                    uid,
                    [0] * 18,
                )
            )
        return rows

    # ------------------------------------------------------------------ sensing
    def adsb_payloads(self, reports: Sequence[AdsbReports]) -> list[list[bytes]]:
        """ADSB_VEHICLE payloads of one round of reports, per receiver.

        A transmitter's broadcast carries one position and velocity error for every receiver
        (sitl.sensors), so each transmitter's payload is built once per round and shared.
        """
        nonempty = [r for r in reports if r.ids.size]
        if not nonempty:
            return [[] for _ in reports]
        ids = np.concatenate([r.ids for r in nonempty])
        uniq, first = np.unique(ids, return_index=True)
        p = np.concatenate([r.pos_enu_m for r in nonempty])[first]
        v = np.concatenate([r.vel_enu_mps for r in nonempty])[first]
        lat, lon, alt = self.geo.to_geodetic(p[:, 0], p[:, 1], p[:, 2])
        hdg = _cd(compass_deg(np.arctan2(v[:, 1], v[:, 0]))).tolist()
        speed = np.nan_to_num(np.hypot(v[:, 0], v[:, 1]) * 100)
        hv = np.clip(np.rint(speed), 0, 65535).astype(np.int64).tolist()
        vv = np.clip(np.rint(np.nan_to_num(v[:, 2] * 100)), *_INT16).astype(np.int64).tolist()
        pack = PACKERS[Msg.ADSB_VEHICLE].struct.pack
        lats, lons, alts = _i32(lat, 1e7), _i32(lon, 1e7), _i32(alt, 1000.0)
        payload = {}
        for k, j in enumerate(uniq.tolist()):
            # wire order of ADSB_VEHICLE: ICAO, lat, lon, altitude, heading, hor_velocity,
            # ver_velocity, flags, squawk, altitude_type, callsign, emitter_type, tslc
            payload[j] = pack(
                0x5C0000 | self.aps[j].sysid,
                lats[k],
                lons[k],
                alts[k],
                hdg[k],
                hv[k],
                vv[k],
                ADSB_FLAGS,
                1200,
                ADSB_ALT_GEOMETRIC,
                self.callsigns[j],
                ADSB_EMITTER_UAV,
                1,
            )
        return [[payload[j] for j in r.ids.tolist()] for r in reports]

    def frames_of(self, receiver: int, msg: Msg, payloads: Sequence[bytes]) -> list[bytes]:
        link = self.links[receiver]
        return [link.frame_payload(msg, p) for p in payloads]

    def obstacle_frames(
        self, receiver: int, det: Detections, now_s: float, range_m: float
    ) -> list[bytes]:
        """OBSTACLE_DISTANCE_3D frames (body FRD, m), one per detected vehicle."""
        if det.ids.size == 0:
            return []
        roll, pitch, yaw_ned = self.attitude()
        yaw_enu = math.pi / 2 - float(yaw_ned[receiver])
        frd = enu_to_body_frd(det.rel_enu_m, yaw_enu, float(pitch[receiver]), float(roll[receiver]))
        packer = PACKERS[Msg.OBSTACLE_DISTANCE_3D]
        link = self.links[receiver]
        t = self.aps[receiver].time_boot_ms(now_s)
        out = []
        for j, (x, y, z) in zip(det.ids.tolist(), frd.tolist(), strict=True):
            wire = (
                t,
                x,
                y,
                z,
                0.0,
                float(range_m),
                self.aps[j].sysid & 0xFFFF,
                DISTANCE_SENSOR_UNKNOWN,
                int(Frame.BODY_FRD),
            )
            out.append(link.frame_payload(Msg.OBSTACLE_DISTANCE_3D, packer.struct.pack(*wire)))
        return out
