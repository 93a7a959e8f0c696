"""MAVLink 2 at the SITL's edge: frames in, typed requests out; typed replies in, frames out.

Decoding uses pymavlink's generated ardupilotmega dialect class (``parse_buffer`` with
robust parsing: garbage becomes BAD_DATA, never an exception out of here). Encoding does
not go through pymavlink's per-message objects: :class:`Packer` packs a payload with a
precomputed ``struct.Struct`` in wire order, truncates trailing zeros (MAVLink 2), and
appends the CRC (pymavlink's fastcrc MCRF4XX) with the message's CRC_EXTRA; the frames are
byte-identical to pymavlink's and about 5x cheaper (benchmarks/sitl.py).

Geodesy (lat/lon <-> the SITL's local ENU about its home) is pymap3d's.
"""

from __future__ import annotations

import logging
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from operator import itemgetter
from typing import Any

import pymap3d
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from pymavlink.generator import mavcrc

from protocols.wire.mavlink_ids import Cmd, Frame, Msg
from protocols.wire.mavlink_signing import IFLAG_SIGNED
from protocols.wire.tlog import tlog_record as tlog_record  # sitl.core writes tlogs with it
from sitl.firmware import requests as rq
from sitl.firmware.params import ParamValue
from sitl.link_signing import LinkSigning, SetupSigning

log = logging.getLogger(__name__)

_crc16 = mavcrc.mcrf4xx
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")

MSG_CLASSES: dict[Msg, Any] = {
    Msg.HEARTBEAT: mavlink2.MAVLink_heartbeat_message,
    Msg.SYS_STATUS: mavlink2.MAVLink_sys_status_message,
    Msg.SYSTEM_TIME: mavlink2.MAVLink_system_time_message,
    Msg.PARAM_VALUE: mavlink2.MAVLink_param_value_message,
    Msg.GPS_RAW_INT: mavlink2.MAVLink_gps_raw_int_message,
    Msg.ATTITUDE: mavlink2.MAVLink_attitude_message,
    Msg.LOCAL_POSITION_NED: mavlink2.MAVLink_local_position_ned_message,
    Msg.GLOBAL_POSITION_INT: mavlink2.MAVLink_global_position_int_message,
    Msg.MISSION_COUNT: mavlink2.MAVLink_mission_count_message,
    Msg.VFR_HUD: mavlink2.MAVLink_vfr_hud_message,
    Msg.COMMAND_ACK: mavlink2.MAVLink_command_ack_message,
    Msg.BATTERY_STATUS: mavlink2.MAVLink_battery_status_message,
    Msg.AUTOPILOT_VERSION: mavlink2.MAVLink_autopilot_version_message,
    Msg.HOME_POSITION: mavlink2.MAVLink_home_position_message,
    Msg.MESSAGE_INTERVAL: mavlink2.MAVLink_message_interval_message,
    Msg.EXTENDED_SYS_STATE: mavlink2.MAVLink_extended_sys_state_message,
    Msg.ADSB_VEHICLE: mavlink2.MAVLink_adsb_vehicle_message,
    Msg.EKF_STATUS_REPORT: mavlink2.MAVLink_ekf_status_report_message,
    Msg.STATUSTEXT: mavlink2.MAVLink_statustext_message,
    Msg.OBSTACLE_DISTANCE_3D: mavlink2.MAVLink_obstacle_distance_3d_message,
}


class Packer:
    """Packs one message type's payload from values in pymavlink field order.

    Array fields take a sequence (char arrays take bytes or str). Values must already be
    in range for their C types (the telemetry code clips them).
    """

    def __init__(self, cls: Any) -> None:
        self.msgid: int = cls.id
        self.crc_extra = bytes([cls.crc_extra])
        self.struct = struct.Struct(cls.unpacker.format)
        order = sorted(range(len(cls.orders)), key=lambda k: cls.orders[k])  # wire -> field
        self._wire = itemgetter(*order) if len(order) > 1 else (lambda v: (v[order[0]],))
        types = [cls.fieldtypes[k] for k in order]  # fieldtypes are in field order
        lengths = list(cls.array_lengths)  # array_lengths are in wire order
        self._arrays = [
            (pos, n)
            for pos, (n, t) in enumerate(zip(lengths, types, strict=True))
            if n > 0 and t != "char"
        ]
        self._chars = [
            pos for pos, (n, t) in enumerate(zip(lengths, types, strict=True)) if t == "char"
        ]
        self.id_lo, self.id_hi = self.msgid & 0xFFFF, self.msgid >> 16

    def payload(self, values: Sequence[Any]) -> bytes:
        wire = self._wire(values)
        if self._arrays or self._chars:
            flat: list[Any] = []
            arrays = dict(self._arrays)
            for pos, v in enumerate(wire):
                if pos in arrays:
                    flat.extend(v)
                elif pos in self._chars:
                    flat.append(v.encode("ascii", "replace") if isinstance(v, str) else bytes(v))
                else:
                    flat.append(v)
            return self.struct.pack(*flat)
        return self.struct.pack(*wire)


PACKERS: dict[Msg, Packer] = {m: Packer(c) for m, c in MSG_CLASSES.items()}


def frame_bytes(
    packer: Packer, payload: bytes, sysid: int, compid: int, seq: int, incompat: int = 0
) -> bytes:
    """A MAVLink 2 frame around ``payload`` (trailing zeros truncated), without a signature.

    ``incompat`` 0x01 (IFLAG_SIGNED) marks a frame that a signature will follow: the flag is
    inside the CRC, so it is set before the CRC is computed.
    """
    p = payload.rstrip(b"\x00") or b"\x00"
    header = _HEADER.pack(
        mavlink2.PROTOCOL_MARKER_V2,
        len(p),
        incompat,
        0,
        seq,
        sysid,
        compid,
        packer.id_lo,
        packer.id_hi,
    )
    body = header[1:] + p
    return header[:1] + body + _CRC.pack(_crc16(body + packer.crc_extra, 0xFFFF))


@dataclass(frozen=True)
class Geodesy:
    """The SITL's home: local ENU (m) <-> WGS84 through pymap3d."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def to_enu(self, lat_deg: Any, lon_deg: Any, alt_m: Any) -> tuple[Any, Any, Any]:
        e, n, u = pymap3d.geodetic2enu(
            lat_deg, lon_deg, alt_m, self.lat_deg, self.lon_deg, self.alt_m
        )
        return e, n, u

    def to_geodetic(self, e_m: Any, n_m: Any, u_m: Any) -> tuple[Any, Any, Any]:
        lat, lon, alt = pymap3d.enu2geodetic(e_m, n_m, u_m, self.lat_deg, self.lon_deg, self.alt_m)
        return lat, lon, alt


# commands whose param5/param6 (COMMAND_INT x/y) are a latitude and longitude
LOCATION_COMMANDS = frozenset(
    (
        Cmd.NAV_WAYPOINT,
        Cmd.NAV_LOITER_UNLIM,
        Cmd.NAV_LAND,
        Cmd.NAV_TAKEOFF,
        Cmd.DO_SET_HOME,
        Cmd.DO_REPOSITION,
    )
)


def _text(value: Any) -> str:
    if isinstance(value, bytes):
        value = value.decode("ascii", "replace")
    return str(value).split("\x00", 1)[0].strip()


class VehicleLink:
    """One vehicle's MAVLink endpoint: a parser for what arrives, sequence numbers for what leaves.

    Parameters
    ----------
    sysid, compid : int
        The vehicle's identity (HEARTBEAT source).
    geodesy : Geodesy
        For global coordinates in commands and setpoints.
    """

    def __init__(self, sysid: int, compid: int, geodesy: Geodesy) -> None:
        self.sysid = sysid
        self.compid = compid
        self.geo = geodesy
        self.seq = 0
        self.bad_frames = 0
        self.ignored = 0
        # MAVLink 2 signing (sitl.link_signing): off until a key or SETUP_SIGNING
        self.signing = LinkSigning(sysid)
        self._new_parser()

    def _new_parser(self) -> None:
        self._mav = mavlink2.MAVLink(None, self.sysid, self.compid)
        self._mav.robust_parsing = True

    # ---------------------------------------------------------------- out
    def frame(self, msg: Msg, values: Sequence[Any]) -> bytes:
        packer = PACKERS[msg]
        return self.frame_payload(msg, packer.payload(values))

    def frame_payload(self, msg: Msg, payload: bytes) -> bytes:
        if self.signing.signer is None:
            out = frame_bytes(PACKERS[msg], payload, self.sysid, self.compid, self.seq)
        else:
            unsigned = frame_bytes(
                PACKERS[msg], payload, self.sysid, self.compid, self.seq, IFLAG_SIGNED
            )
            out = self.signing.sign(unsigned)
        self.seq = (self.seq + 1) & 0xFF
        return out

    def encode_reply(self, reply: rq.Reply, now_boot_ms: int) -> bytes | None:
        """Frames for the replies that carry their own data (SendMessage is telemetry's)."""
        if isinstance(reply, rq.Ack):
            return self.frame(
                Msg.COMMAND_ACK,
                (
                    reply.command & 0xFFFF,
                    int(reply.result),
                    0,
                    0,
                    reply.target_system & 0xFF,
                    reply.target_component & 0xFF,
                ),
            )
        if isinstance(reply, ParamValue):
            return self.frame(
                Msg.PARAM_VALUE,
                (
                    reply.name.encode("ascii"),
                    float(reply.value),
                    int(reply.type),
                    reply.count,
                    reply.index,
                ),
            )
        if isinstance(reply, rq.StatusText):
            return self.frame(Msg.STATUSTEXT, (int(reply.severity), reply.text[:50], 0, 0))
        if isinstance(reply, rq.MessageInterval):
            return self.frame(Msg.MESSAGE_INTERVAL, (reply.msg_id & 0xFFFF, int(reply.interval_us)))
        if isinstance(reply, rq.MissionCount):
            return self.frame(
                Msg.MISSION_COUNT,
                (
                    reply.target_system,
                    reply.target_component,
                    reply.count,
                    reply.mission_type & 0xFF,
                ),
            )
        return None

    # ---------------------------------------------------------------- in
    def feed(self, data: bytes) -> list[rq.Request | SetupSigning]:
        """Parse a datagram; returns the requests addressed to this vehicle (never raises).

        Every datagram is parsed on its own (clients send whole frames per datagram), so a
        truncated or garbage datagram cannot swallow the start of the next one.
        """
        mav = self._mav
        if mav.buf_len():
            mav.buf, mav.buf_index = bytearray(), 0
            mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
            mav.have_prefix_error = False
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception as exc:  # a parser state we cannot trust any more
            log.debug("vehicle %d: parser error %r, resetting", self.sysid, exc)
            self._new_parser()
            self.bad_frames += 1
            return []
        out: list[rq.Request | SetupSigning] = []
        for m in msgs:
            if self.signing.signer is not None and not self._signed_ok(m):
                continue  # unsigned, forged or replayed: changes nothing
            try:
                req = self._translate(m)
            except Exception as exc:  # absurd field values: ignore the message, keep going
                log.info("vehicle %d: ignored %s: %r", self.sysid, m.get_type(), exc)
                req = None
                self.ignored += 1
            if req is not None:
                out.append(req)
        return out

    def _signed_ok(self, m: Any) -> bool:
        if m.get_type() == "BAD_DATA":
            return True  # counted as a bad frame by _translate
        return self.signing.accept(
            bytes(m.get_msgbuf()),
            lambda: f"{m.get_type()} from {m.get_srcSystem()}/{m.get_srcComponent()}",
        )

    def _for_me(self, m: Any) -> bool:
        target = getattr(m, "target_system", 0)
        if target not in (0, self.sysid):
            return False
        comp = getattr(m, "target_component", 0)
        return comp in (0, self.compid)

    def _translate(self, m: Any) -> rq.Request | SetupSigning | None:
        t = m.get_type()
        if t in ("BAD_DATA", "UNKNOWN") or t.startswith("UNKNOWN"):
            self.bad_frames += 1
            return None
        if not self._for_me(m):
            self.ignored += 1
            return None
        src = (m.get_srcSystem(), m.get_srcComponent())
        if t == "COMMAND_LONG":
            pos = None
            if m.command in LOCATION_COMMANDS:
                pos = self._latlon_to_enu(m.param5, m.param6)
            return rq.CommandRequest(
                m.command,
                (m.param1, m.param2, m.param3, m.param4),
                m.param5,
                m.param6,
                m.param7,
                None,
                pos,
                *src,
            )
        if t == "COMMAND_INT":
            pos = None
            if m.command in LOCATION_COMMANDS and m.frame in rq.GLOBAL_FRAMES:
                pos = self._latlon_to_enu(m.x * 1e-7, m.y * 1e-7)
            return rq.CommandRequest(
                m.command,
                (m.param1, m.param2, m.param3, m.param4),
                float(m.x),
                float(m.y),
                m.z,
                m.frame,
                pos,
                *src,
            )
        if t == "SET_MODE":
            return rq.SetModeRequest(m.base_mode, m.custom_mode)
        if t == "SET_POSITION_TARGET_LOCAL_NED":
            return rq.PositionTarget(
                m.coordinate_frame,
                m.type_mask,
                (m.x, m.y, m.z),
                (m.vx, m.vy, m.vz),
                (m.afx, m.afy, m.afz),
                m.yaw,
                m.yaw_rate,
            )
        if t == "SET_POSITION_TARGET_GLOBAL_INT":
            target: tuple[float, float, float] | None = None
            if m.coordinate_frame in rq.GLOBAL_FRAMES:
                xy = self._latlon_to_enu(m.lat_int * 1e-7, m.lon_int * 1e-7)
                z = (
                    m.alt - self.geo.alt_m
                    if m.coordinate_frame in (Frame.GLOBAL, Frame.GLOBAL_INT)
                    else m.alt
                )
                if xy is not None:
                    target = (xy[0], xy[1], float(z))
            return rq.PositionTarget(
                m.coordinate_frame,
                m.type_mask,
                (0.0, 0.0, 0.0),
                (m.vx, m.vy, m.vz),
                (m.afx, m.afy, m.afz),
                m.yaw,
                m.yaw_rate,
                target,
            )
        if t == "SET_ATTITUDE_TARGET":
            q = tuple(float(v) for v in m.q)
            return rq.AttitudeTarget(m.type_mask, (q[0], q[1], q[2], q[3]), float(m.thrust))
        if t == "PARAM_REQUEST_LIST":
            return rq.ParamRequestList()
        if t == "PARAM_REQUEST_READ":
            return rq.ParamRequestRead(_text(m.param_id), m.param_index)
        if t == "PARAM_SET":
            return rq.ParamSetRequest(_text(m.param_id), m.param_value, m.param_type)
        if t == "REQUEST_DATA_STREAM":
            return rq.RequestDataStream(m.req_stream_id, m.req_message_rate, bool(m.start_stop))
        if t == "MISSION_REQUEST_LIST":
            return rq.MissionRequestList(getattr(m, "mission_type", 0))
        if t == "SETUP_SIGNING":
            return SetupSigning(bytes(m.secret_key), int(m.initial_timestamp), *src)
        return None

    def _latlon_to_enu(self, lat_deg: float, lon_deg: float) -> tuple[float, float] | None:
        if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
            return None
        if abs(lat_deg) > 90.0 or abs(lon_deg) > 180.0 or (lat_deg == 0.0 and lon_deg == 0.0):
            return None
        e, n, _ = self.geo.to_enu(lat_deg, lon_deg, self.geo.alt_m)
        return float(e), float(n)
