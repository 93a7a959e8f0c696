"""The airframes ``--airframe`` names: each one's fitted autopilot loop and executor settings.

An airframe's closed loop is what flies the protocol's acceleration u: the executor turns u
into setpoints (``onboard.guidance.to_guidance`` and the autopilot's adapter), the emulated
autopilot turns those into the kinematic model's commands (``sitl.firmware``), and the model
(``sitl.models``) moves. The constants here are the ones those packages use, taken from them:

- ``double-integrator``: the paper's model, p' = u (today's ``link check``).
- ``arduplane``: ``sitl.core.ARDUPLANE_RESPONSE`` (course gain 0.30/s, bank lag 0.38 s,
  TECS speed ramp 0.6 m/s^2, climb lag 1.9 s; fitted to the real ArduPlane 4.8 SITL) on the
  plane's parameter defaults (AIRSPEED_MAX 30, ROLL_LIMIT_DEG 65, TECS_CLMB/SINK_MAX 5);
  executor: GUIDED_CHANGE_SPEED/ALTITUDE/HEADING at 10 Hz, course lead
  ``onboard.config.ARDUPLANE_COURSE_LEAD_S``.
- ``px4-fixed-wing``: PX4 v1.16 SIH airplane (FW_AIRSPD_STALL 7, FW_AIRSPD_MAX 20, FW_R_LIM
  50): the carrot setpoint followed along its line, the speed through FW_AIRSPD_TRIM, the
  trim-to-flown map and TECS's 4 s speed filter (``sitl.firmware.px4_response``).
- ``arducopter``: ``sitl.models.MulticopterParams`` (WPNAV_SPEED 10 m/s, WPNAV_ACCEL
  2.5 m/s^2, velocity lag 0.5 s); executor: velocity p + u lead with u as feed-forward.
- ``px4-multicopter``: the same airframe under PX4's fitted velocity loop (kp 2.7, drag 0.9,
  ki 0.4: ``sitl.firmware.px4_response``) and the adapter's drag feed-forward 0.8/s.

The fixed-wings' minimum airspeed parameter is set, as an operator would for a link (and as
the fixed-wing tests do), to the link's v_min, floored at the parameter's documented minimum
(ArduPlane AIRSPEED_MIN >= 5 m/s) or, for PX4, at 10 m/s, the lowest trim airspeed whose
flown speed was measured (below it the trim-to-flown map is an extrapolation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from onboard.autopilot.adapters import Adapter
from onboard.config import ARDUPLANE_COURSE_LEAD_S, RunnerConfig
from onboard.guidance import GuidanceConfig
from onboard.types import AutopilotKind, SpeedEnvelope
from protocols.control.kinematics import FixedWingLimits
from protocols.document.link import Link
from protocols.errors import UserError
from sitl.core import ARDUPLANE_RESPONSE, fixed_wing_params
from sitl.firmware.autopilot import AutopilotConfig
from sitl.firmware.flavours import FLAVOURS
from sitl.firmware.px4_response import PX4_SIH, Px4Response
from sitl.models import FixedWingParams, MulticopterParams

DOUBLE_INTEGRATOR = "double-integrator"
NAMES = (DOUBLE_INTEGRATOR, "arduplane", "arducopter", "px4-multicopter", "px4-fixed-wing")
#: the PX4 airplane's lowest FW_AIRSPD_TRIM whose flown airspeed was measured (m/s)
PX4_FW_LOWEST_MEASURED_TRIM_MPS = 10.0
#: ArduPlane's AIRSPEED_MIN documented minimum (m/s)
ARDUPLANE_AIRSPEED_MIN_FLOOR_MPS = 5.0


#: the executor's default settings (what `skylane onboard` flies without flags)
_EXECUTOR = RunnerConfig(mavlink="udpin://127.0.0.1:1", vehicle="analysis", network="analysis")


class UnknownAirframe(UserError):
    """``--airframe`` names no airframe."""


@dataclass(frozen=True)
class Airframe:
    """One airframe's closed loop: plant model, autopilot emulation and executor settings.

    ``kind`` is ``"double-integrator"``, ``"fixed-wing"`` or ``"multicopter"``.
    ``envelope_mps`` is the (min, max) airspeed the executor clamps its speed window to (the
    autopilot's parameters; None: no envelope, multicopters). ``speed_range_mps`` is what the
    airframe can fly in level flight (for the design search), ``accel_max_mps2`` the
    along-track acceleration its loop realises at most, ``command_accel_max_mps2`` the
    largest acceleration of the law the executor passes on unclipped (fixed-wings: its
    ``accel_max_mps2`` limit of the feedback linearisation; multicopters: WPNAV_ACCEL, the
    velocity loop's limit): a protocol asking for more is not flown as designed.
    """

    name: str
    kind: str
    autopilot: AutopilotKind | None
    fixed_wing: FixedWingParams | None = None
    multicopter: MulticopterParams | None = None
    px4: Px4Response | None = None
    envelope_mps: tuple[float, float] | None = None
    speed_range_mps: tuple[float, float] = (0.0, math.inf)
    accel_max_mps2: float = math.inf
    command_accel_max_mps2: float = math.inf
    guidance: GuidanceConfig | None = None
    adapter: Adapter | None = None
    control_period_s: float = 0.05  # the executor steps on each position sample (20 Hz)
    nav_period_s: float = AutopilotConfig().nav_period_s
    substep_s: float = 0.02  # sitl.swarm.Swarm's default physics sub-step

    @property
    def setpoint_period_s(self) -> float:
        """Least time between setpoints sent (the adapter's; 0 for the double integrator)."""
        return 0.0 if self.adapter is None else self.adapter.setpoint_period_s

    @property
    def is_double_integrator(self) -> bool:
        return self.kind == DOUBLE_INTEGRATOR


def _defaults(flavour: str) -> dict[str, float]:
    return {p.name: float(p.default) for p in FLAVOURS[flavour].params}


def _guidance(kind: AutopilotKind, envelope: tuple[float, float] | None) -> GuidanceConfig:
    """The executor's guidance configuration for ``kind``, as ``onboard.config`` builds it."""
    cfg = _EXECUTOR
    lo, hi = envelope if envelope is not None else (1.0, 100.0)
    limits = FixedWingLimits(
        v_min_mps=lo,
        v_max_mps=hi,
        bank_max_rad=math.radians(cfg.bank_max_deg),
        climb_max_mps=cfg.climb_max_mps,
        sink_max_mps=cfg.sink_max_mps,
        accel_max_mps2=cfg.accel_max_mps2,
    )
    return GuidanceConfig(
        lead_s=cfg.lead_s,
        course_lead_s=ARDUPLANE_COURSE_LEAD_S if kind is AutopilotKind.ARDUPLANE else None,
        fixed_wing=kind.is_fixed_wing,
        limits=limits if kind.is_fixed_wing else None,
        envelope=None if envelope is None else SpeedEnvelope(*envelope),
        climb_max_mps=cfg.climb_max_mps,
        sink_max_mps=cfg.sink_max_mps,
    )


def airframe(name: str, link: Link | None = None) -> Airframe:
    """The airframe ``name`` (one of :data:`NAMES`), its envelope set for ``link``.

    Raises
    ------
    UnknownAirframe
        If ``name`` is not one of :data:`NAMES`.
    """
    if name == DOUBLE_INTEGRATOR:
        return Airframe(name, DOUBLE_INTEGRATOR, None)
    v_min_link = link.v_min_mps if link is not None else 0.0
    if name == "arduplane":
        params = _defaults("arduplane")
        if link is not None:
            params["AIRSPEED_MIN"] = max(v_min_link, ARDUPLANE_AIRSPEED_MIN_FLOOR_MPS)
        env = (params["AIRSPEED_MIN"], params["AIRSPEED_MAX"])
        kind = AutopilotKind.ARDUPLANE
        fw = fixed_wing_params(FLAVOURS["arduplane"], params)
        return Airframe(
            name,
            "fixed-wing",
            kind,
            fixed_wing=fw,
            envelope_mps=env,
            speed_range_mps=env,
            accel_max_mps2=float(ARDUPLANE_RESPONSE["airspeed_accel_max_mps2"]),
            command_accel_max_mps2=_EXECUTOR.accel_max_mps2,
            guidance=_guidance(kind, env),
            adapter=Adapter(kind, _envelope(env)),
        )
    if name == "px4-fixed-wing":
        params = _defaults("px4-fixedwing")
        lowest = PX4_FW_LOWEST_MEASURED_TRIM_MPS
        params["FW_AIRSPD_MIN"] = max(v_min_link, lowest)
        env = (params["FW_AIRSPD_MIN"], params["FW_AIRSPD_MAX"])
        kind = AutopilotKind.PX4_FW
        fw = fixed_wing_params(FLAVOURS["px4-fixedwing"], params)
        flown = (PX4_SIH.fw_trim_speed_mps[0][1], PX4_SIH.fw_trim_speed_mps[-1][1])
        return Airframe(
            name, "fixed-wing", kind, fixed_wing=fw, px4=PX4_SIH, envelope_mps=env,
            speed_range_mps=flown, accel_max_mps2=fw.accel_max_mps2,
            command_accel_max_mps2=_EXECUTOR.accel_max_mps2,
            guidance=_guidance(kind, env), adapter=Adapter(kind, _envelope(env)),
        )  # fmt: skip
    if name in ("arducopter", "px4-multicopter"):
        mc = MulticopterParams()
        kind = AutopilotKind.ARDUCOPTER if name == "arducopter" else AutopilotKind.PX4_MC
        return Airframe(
            name, "multicopter", kind, multicopter=mc,
            px4=PX4_SIH if kind is AutopilotKind.PX4_MC else None,
            speed_range_mps=(0.0, mc.speed_max_mps), accel_max_mps2=mc.accel_max_mps2,
            command_accel_max_mps2=mc.accel_max_mps2,
            guidance=_guidance(kind, None), adapter=Adapter(kind, None),
        )  # fmt: skip
    raise UnknownAirframe(f"--airframe {name!r}: expected one of {', '.join(NAMES)}")


def _envelope(env: tuple[float, float]) -> SpeedEnvelope:
    return SpeedEnvelope(*env)
