"""Autopilot emulation of one vehicle: arming, modes, takeoff, loiter, RTL, land, guided/offboard.

A pure state machine over typed requests (what ``mavlink_io`` decodes from MAVLink) and
typed replies (what it encodes back). It flies its vehicle through the :class:`Swarm`
command interface and reads the swarm's state; it never sees a frame or a socket. Time
comes in as ``now_s`` (simulated seconds) so lockstep runs repeat exactly.

The common part (this module) handles the PARAM protocol, message intervals and requests,
arming and the mode table; :mod:`sitl.firmware.families` holds each firmware family's command and
mode semantics (ArduPlane, ArduCopter, PX4). Numbers and behaviours and where they come
from: docs/sitl.md.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import ClassVar

from protocols.wire.mavlink_ids import (
    Cmd,
    LandedState,
    ModeFlag,
    Msg,
    Result,
    Severity,
    SystemState,
)
from sitl import models
from sitl.firmware.boot import BootSequence
from sitl.firmware.flavours import (
    ARDUPILOT_STREAM_GROUPS,
    DATA_STREAM_GROUPS,
    STREAMABLE,
    Flavour,
    Mode,
    Nav,
)
from sitl.firmware.params import ParamTable, ParamType, ParamValue, decode_bytewise, encode_bytewise
from sitl.firmware.requests import (
    FORCE_ARM_MAGIC,
    Ack,
    AttitudeTarget,
    CommandRequest,
    MessageInterval,
    MissionCount,
    MissionRequestList,
    ParamRequestList,
    ParamRequestRead,
    ParamSetRequest,
    PositionTarget,
    Reply,
    Request,
    RequestDataStream,
    SendMessage,
    SetModeRequest,
    StatusText,
    StreamControl,
    as_int,
)
from sitl.swarm import Swarm

log = logging.getLogger(__name__)

# ArduPilot answers a read by name, and echoes a set, with param_index -1 (65535 on the wire)
ECHO_INDEX = 65535


@dataclass(frozen=True)
class AutopilotConfig:
    """Emulation settings that are not firmware parameters (SI units).

    ``prearm_delay_s``: arming is refused for this long after boot, as the firmware does
    while its sensors settle (measured here: ArduPlane ~20 s, ArduCopter ~40 s, PX4 ~12 s;
    the SITL default is short so tests are quick). ``origin_alt_amsl_m`` is the SITL home's
    altitude (z = 0 of the ENU frame).
    """

    prearm_delay_s: float = 2.0
    strict_param_ranges: bool = True
    origin_alt_amsl_m: float = 0.0
    nav_period_s: float = 0.1


class Autopilot:
    """The emulated autopilot of vehicle ``index`` of ``swarm``.

    Subclasses (:mod:`sitl.firmware.families`) implement ``_command`` (flavour commands),
    ``_mode_change`` rules, ``_enter`` (what a mode does) and ``_update`` (timeouts and
    guidance, run every ``config.nav_period_s``); ``MODE_COMMANDS`` names the commands that
    only switch to a mode (accepted at once).
    """

    MODE_COMMANDS: ClassVar[dict[int, str]] = {}

    def __init__(
        self,
        index: int,
        flavour: Flavour,
        swarm: Swarm,
        streams: StreamControl,
        *,
        sysid: int,
        now_s: float = 0.0,
        config: AutopilotConfig | None = None,
        param_overrides: dict[str, float] | None = None,
    ) -> None:
        self.i = index
        self.flavour = flavour
        self.swarm = swarm
        self.streams = streams
        self.sysid = sysid
        self.config = config or AutopilotConfig()
        overrides = {flavour.sysid_param: float(sysid), **(param_overrides or {})}
        self.params = ParamTable(
            flavour.params, overrides, strict_ranges=self.config.strict_param_ranges
        )
        self.params.on_change(self._param_changed)
        self.boot_s = now_s
        self.booted = False
        self.boot_seq = BootSequence.of(flavour, now_s + flavour.boot_s, self.config.prearm_delay_s)
        self.armed = False
        self.armed_at_s = 0.0
        self.mode: Mode = flavour.mode(flavour.boot_mode)
        self.mode_since_s = now_s
        pos = swarm.pos_enu_m[index]
        self.home_enu_m = (float(pos[0]), float(pos[1]), 0.0)
        self.home_set = True
        self.takeoff_done = not bool(swarm.on_ground[index])
        self.landed_at_s: float | None = None
        self.failsafe = ""
        self._next_nav_s = now_s
        self._guide: Callable[[float], None] | None = None
        self._pending: list[Reply] = []
        self.battery_used_mah = 0.0
        self._last_tick_s = now_s
        self._default_streams()
        self._init_family()

    def _init_family(self) -> None:
        """The family's own state, set up at the end of ``__init__`` (subclasses override)."""

    def mark_ready(self, now_s: float) -> None:
        """Booted and ready at once (a vehicle spawned flying)."""
        self.booted = True
        self.boot_seq = BootSequence.of(self.flavour, now_s, 0.0)

    # ------------------------------------------------------------------ state for telemetry
    @property
    def custom_mode(self) -> int:
        return self.mode.number

    @property
    def base_mode(self) -> int:
        flags = self.mode.flags
        if self.armed:
            flags |= ModeFlag.SAFETY_ARMED
        return int(flags)

    def system_status(self, now_s: float) -> SystemState:
        if not self.booted or (
            self.flavour.standby_when_ready and not self.boot_seq.prearm_ok(now_s)
        ):
            return self.flavour.boot_state
        if self.failsafe:
            return SystemState.CRITICAL
        return SystemState.ACTIVE if self.armed else SystemState.STANDBY

    @property
    def landed_state(self) -> LandedState:
        if self.swarm.on_ground[self.i]:
            return LandedState.ON_GROUND
        phase = int(self.swarm.phase[self.i])
        if phase == models.TAKEOFF:
            return LandedState.TAKEOFF
        if phase == models.LANDING:
            return LandedState.LANDING
        return LandedState.IN_AIR

    def time_boot_ms(self, now_s: float) -> int:
        return max(0, int((now_s - self.boot_s) * 1000.0)) & 0xFFFFFFFF

    def battery_remaining_pct(self) -> int:
        cap = self.params.get("BATT_CAPACITY", 3300.0) or 3300.0
        return max(0, min(100, round(100.0 * (1.0 - self.battery_used_mah / cap))))

    # ------------------------------------------------------------------ the interface
    def handle(self, req: Request, now_s: float) -> list[Reply]:
        """Answer one decoded request (never raises for bad input)."""
        out: list[Reply] = []
        if isinstance(req, CommandRequest):
            try:
                result = self._common_command(req, now_s, out)
            except (ValueError, OverflowError) as exc:  # NaN or absurd values where numbers count
                log.info("vehicle %d: command %d refused: %s", self.sysid, req.command, exc)
                result = Result.DENIED
            out.insert(0, Ack(req.command, result, req.source_system, req.source_component))
        elif isinstance(req, SetModeRequest):
            result = self._set_mode_message(req, now_s)
            out.append(Ack(self.flavour.ack_set_mode_msg_as, result))
        elif isinstance(req, PositionTarget):
            self._position_target(req, now_s)
        elif isinstance(req, AttitudeTarget):
            self._attitude_target(req, now_s)
        elif isinstance(req, ParamRequestList):
            out.extend(v for k in range(len(self.params)) if (v := self._param_value(k)))
        elif isinstance(req, ParamRequestRead):
            k = req.index if req.index >= 0 else self._param_index(req.name)
            value = self._param_value(k) if k is not None else None
            if value is not None and req.index < 0 and self.flavour.is_ardupilot:
                value = replace(value, index=ECHO_INDEX)
            if value is not None:
                out.append(value)
        elif isinstance(req, ParamSetRequest):
            out.extend(self._param_set(req))
        elif isinstance(req, RequestDataStream):
            self._request_data_stream(req)
        elif isinstance(req, MissionRequestList):
            out.append(MissionCount(0, req.mission_type))  # no missions are stored
        out.extend(self._pending)
        self._pending.clear()
        return out

    def tick(self, now_s: float) -> list[Reply]:
        """Advance timers and guidance to ``now_s``; returns status texts to send."""
        prev_s, self._last_tick_s = self._last_tick_s, now_s
        dt = now_s - prev_s
        if self.armed and dt > 0.0:
            # a rough consumption model: 10 A while armed (BATTERY_STATUS only)
            self.battery_used_mah += 10.0 * dt / 3.6
        if not self.booted and now_s - self.boot_s >= self.flavour.boot_s:
            self.booted = True
            self._set_mode(self.flavour.mode(self.flavour.initial_mode), now_s)
        home = self.boot_seq.home_known
        if self.flavour.is_ardupilot and home(now_s) and not home(prev_s):
            self._pending.append(SendMessage(Msg.HOME_POSITION))  # sent to every link (measured)
        if now_s >= self._next_nav_s:
            self._next_nav_s = now_s + self.config.nav_period_s
            self._track_ground(now_s)
            self._update(now_s)
            if self._guide is not None:
                self._guide(now_s)
        out, self._pending = self._pending, []
        return out

    def say(self, text: str, severity: Severity = Severity.INFO) -> None:
        self._pending.append(StatusText(severity, text))

    # ------------------------------------------------------------------ commands
    def _common_command(self, req: CommandRequest, now_s: float, out: list[Reply]) -> Result:
        c = req.command
        if c == Cmd.COMPONENT_ARM_DISARM:
            force = req.params[1] == FORCE_ARM_MAGIC
            if req.params[0] == 1.0:
                return self.arm(now_s, force)
            if req.params[0] == 0.0:
                return self.disarm(now_s, force)
            return Result.DENIED
        if c == Cmd.DO_SET_MODE:
            return self._do_set_mode(req.params, now_s)
        if c == Cmd.REQUEST_MESSAGE:
            msg_id = int(req.params[0]) if math.isfinite(req.params[0]) else -1
            if not self.flavour.sends(msg_id):
                return Result.FAILED
            out.append(SendMessage(Msg(msg_id)))
            return Result.ACCEPTED
        if c == Cmd.REQUEST_AUTOPILOT_CAPABILITIES:
            out.append(SendMessage(Msg.AUTOPILOT_VERSION))
            return Result.ACCEPTED
        if c == Cmd.GET_HOME_POSITION:
            out.append(SendMessage(Msg.HOME_POSITION))
            return Result.ACCEPTED
        if c == Cmd.SET_MESSAGE_INTERVAL:
            return self._set_message_interval(req.params[0], req.params[1])
        if c == Cmd.GET_MESSAGE_INTERVAL:
            msg_id = as_int(req.params[0])
            sent = self.flavour.sends(msg_id)
            interval = self.streams.interval(Msg(msg_id)) if sent else math.inf
            out.append(
                MessageInterval(msg_id, -1 if math.isinf(interval) else round(interval * 1e6))
            )
            return Result.ACCEPTED
        if c == Cmd.DO_SET_HOME:
            if req.params[0] == 1.0:
                pos = self.swarm.pos_enu_m[self.i]
                self.home_enu_m = (float(pos[0]), float(pos[1]), 0.0)
            elif req.pos_enu_m is not None:
                self.home_enu_m = (req.pos_enu_m[0], req.pos_enu_m[1], 0.0)
            else:
                return Result.DENIED
            out.append(SendMessage(Msg.HOME_POSITION))
            return Result.ACCEPTED
        mode_name = self.MODE_COMMANDS.get(c)
        if mode_name is not None:  # a command that only switches mode
            self._set_mode(self.flavour.mode(mode_name), now_s)
            return Result.ACCEPTED
        return self._command(req, now_s)

    def _command(self, req: CommandRequest, now_s: float) -> Result:
        return Result.UNSUPPORTED

    def _set_message_interval(self, msg_id_f: float, interval_us: float) -> Result:
        msg_id = int(msg_id_f) if math.isfinite(msg_id_f) else -1
        if not self.flavour.sends(msg_id) or not math.isfinite(interval_us):
            return self.flavour.unknown_interval
        msg = Msg(msg_id)
        if interval_us < 0:
            self.streams.set_interval(msg, math.inf)
        elif interval_us == 0:
            self.streams.set_interval(msg, self._default_interval(msg))
        else:
            self.streams.set_interval(msg, max(interval_us * 1e-6, 1e-3))
        return Result.ACCEPTED

    # ------------------------------------------------------------------ arming
    def arm(self, now_s: float, force: bool = False) -> Result:
        if self.armed:
            return Result.ACCEPTED
        reason = "" if force else self._arm_refusal(now_s)
        if reason:
            self.say(reason, Severity.CRITICAL)
            return self.flavour.arm_refused
        self.armed = True
        self.armed_at_s = now_s
        self.landed_at_s = None
        self.takeoff_done = not bool(self.swarm.on_ground[self.i])
        self.say("Arming motors" if self.flavour.is_ardupilot else "Armed by external command")
        self._on_armed(now_s)
        return Result.ACCEPTED

    def disarm(self, now_s: float, force: bool = False, reason: str = "") -> Result:
        if not self.armed:
            return Result.ACCEPTED
        if not force and not self.swarm.on_ground[self.i]:
            self.say(
                "Disarm: vehicle is flying"
                if self.flavour.is_ardupilot
                else "Disarming denied: not landed"
            )
            return self.flavour.arm_refused
        self.armed = False
        self._guide = None
        if not self.swarm.on_ground[self.i]:
            self.swarm.land(self.i)  # motors off in the air: it comes down
        self.say(
            reason
            or ("Disarming motors" if self.flavour.is_ardupilot else "Disarmed by external command")
        )
        return Result.ACCEPTED

    def _arm_refusal(self, now_s: float) -> str:
        if refusal := self.boot_seq.refusal(self.flavour.is_ardupilot, self.booted, now_s):
            return refusal
        if not self.mode.armable:
            return "Arm: Mode not armable"
        return self._mode_blocker(self.mode, now_s)

    def _mode_blocker(self, mode: Mode, now_s: float) -> str:
        """Why ``mode`` cannot run now ('' if it can)."""
        return ""

    def _on_armed(self, now_s: float) -> None:
        """A hook: ArduPlane TAKEOFF and PX4 AUTO_TAKEOFF launch when armed."""

    # ------------------------------------------------------------------ modes
    def _do_set_mode(self, p: tuple[float, float, float, float], now_s: float) -> Result:
        base = as_int(p[0])
        if base < 0 or not base & ModeFlag.CUSTOM_MODE_ENABLED:
            return Result.DENIED
        mode = self.flavour.mode_by_number(as_int(p[1]))
        return self.request_mode(mode, now_s)

    def _set_mode_message(self, req: SetModeRequest, now_s: float) -> Result:
        if not req.base_mode & ModeFlag.CUSTOM_MODE_ENABLED:
            return Result.DENIED
        return self.request_mode(self.flavour.mode_by_number(req.custom_mode), now_s)

    def request_mode(self, mode: Mode | None, now_s: float) -> Result:
        """A mode change asked for by a client (ArduPilot rules; PX4 overrides)."""
        if mode is None or mode.nav == Nav.INIT:
            return Result.FAILED
        if not self.booted:  # taken, and replaced by the initial mode at the end of boot
            self._set_mode(mode, now_s)
            return Result.ACCEPTED
        blocker = self._mode_blocker(mode, now_s)
        if blocker:
            self.say(blocker, Severity.WARNING)
            return Result.FAILED
        self._set_mode(mode, now_s)
        return Result.ACCEPTED

    def _touch_down(self) -> None:
        """The last stage of a return: land where it is and stop guiding."""
        self.swarm.land(self.i)
        self._guide = None

    def _set_mode(self, mode: Mode, now_s: float, reason: str = "") -> None:
        changed = mode != self.mode
        self.mode = mode
        self.mode_since_s = now_s
        self._guide = None
        if reason:
            self.say(reason, Severity.WARNING)
        self._enter(mode, now_s)
        if changed and self.booted:
            self._pending.append(SendMessage(Msg.HEARTBEAT))

    def _enter(self, mode: Mode, now_s: float) -> None:
        """Start what ``mode`` does (subclasses)."""

    def _update(self, now_s: float) -> None:
        """Timeouts and failsafes (subclasses)."""

    def _position_target(self, req: PositionTarget, now_s: float) -> None:
        """Setpoints (subclasses); firmware ignores them where they do not apply."""

    def _attitude_target(self, req: AttitudeTarget, now_s: float) -> None:
        """Attitude setpoints (subclasses); ignored where they do not apply."""

    def _track_ground(self, now_s: float) -> None:
        on_ground = bool(self.swarm.on_ground[self.i])
        if not on_ground:
            if int(self.swarm.phase[self.i]) == models.FLYING:
                self.takeoff_done = True
            self.landed_at_s = None
        elif self.landed_at_s is None and self.takeoff_done:
            self.landed_at_s = now_s

    # ------------------------------------------------------------------ parameters
    def _param_index(self, name: str) -> int | None:
        v = self.params.value_of(name)
        return None if v is None else v.index

    def _param_value(self, k: int | None) -> ParamValue | None:
        if k is None:
            return None
        v = self.params.value_at(k)
        if v is None or not self.flavour.bytewise_params or v.type == ParamType.REAL32:
            return v
        return replace(v, value=encode_bytewise(v.value, v.type))

    def _param_set(self, req: ParamSetRequest) -> list[Reply]:
        current = self.params.value_of(req.name)
        if current is None:
            return []  # both firmwares stay silent on unknown names
        value = req.value
        if self.flavour.bytewise_params:
            value = decode_bytewise(req.value, current.type)
        outcome = self.params.set(req.name, value)
        out: list[Reply] = []
        if outcome.reason:
            out.append(StatusText(Severity.WARNING, outcome.reason[:50]))
        if outcome.reply is not None:
            v = self._param_value(outcome.reply.index)
            if v is not None and self.flavour.is_ardupilot:
                v = replace(v, index=ECHO_INDEX)  # GCS::send_parameter_value
            if v is not None:
                out.append(v)
        return out

    def _param_changed(self, name: str, value: float) -> None:
        if name.startswith("MAV1_"):
            group = name[5:]
            for msg in ARDUPILOT_STREAM_GROUPS.get(group, ()):
                self.streams.set_interval(msg, 1.0 / value if value > 0 else math.inf)
        self._on_param(name, value)

    def _on_param(self, name: str, value: float) -> None:
        """Parameters that change behaviour at once (subclasses)."""

    # ------------------------------------------------------------------ streams
    def _default_interval(self, msg: Msg) -> float:
        if msg == Msg.HEARTBEAT:
            return 1.0
        rates = self.flavour.stream_rates
        if rates:
            rate = rates.get(msg, 0.0)
        else:
            rate = 0.0
            for group, msgs in ARDUPILOT_STREAM_GROUPS.items():
                if msg in msgs:
                    rate = float(self.params.get(f"MAV1_{group}", 0.0) or 0.0)
        return 1.0 / rate if rate > 0 else math.inf

    def _default_streams(self) -> None:
        for msg in STREAMABLE:
            self.streams.set_interval(msg, self._default_interval(msg))

    def _request_data_stream(self, req: RequestDataStream) -> None:
        if not self.flavour.is_ardupilot:
            return  # PX4 does not implement REQUEST_DATA_STREAM
        rate = max(0, min(50, int(req.rate_hz))) if req.start else 0
        for group in DATA_STREAM_GROUPS.get(req.stream_id, ()):
            name = f"MAV1_{group}"
            if name in self.params:
                self.params.set(name, float(rate))
                for msg in ARDUPILOT_STREAM_GROUPS.get(group, ()):
                    self.streams.set_interval(msg, 1.0 / rate if rate > 0 else math.inf)
