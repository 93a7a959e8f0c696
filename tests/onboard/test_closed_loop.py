"""The pure step in closed loop with the SITL's kinematic fixed-wing (no sockets).

One fixed-wing in the paper's link, starting off speed (14 m/s for |v_hat| = 10) and off centre
(y = 28 m, z = -12 m, inside the boundary layer where the wall potential acts). The executor's
ArduPlane commands (GUIDED_CHANGE_SPEED / _HEADING / _ALTITUDE) drive :class:`sitl.swarm.Swarm`
with ArduPlane's semantics, at 10 Hz. Checks (issue 4): speed within 0.5 m/s of |v_hat| after
60 s, every d_in >= d_b_min throughout, and H non-increasing up to the actuation noise, which
is measured here and bounded (the autopilot's first-order lags make the realised acceleration
trail u, so H may rise by a little between samples; the bound is stated in ACTUATION_NOISE).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from onboard.autopilot.adapters import Adapter, AdapterMemo
from onboard.autopilot.commands import CommandInt
from onboard.executor import step
from onboard.guidance import GuidanceConfig
from onboard.state import ExecutorConfig, Phase, initial_state
from onboard.types import (
    AutopilotKind,
    AutopilotStatus,
    Inputs,
    ModeRequest,
    OwnTelemetry,
    ProtocolOffer,
    SpeedEnvelope,
)
from protocols import parse_link
from protocols.control.kinematics import FixedWingLimits
from protocols.document.frames import link_to_geodetic
from protocols.document.link import Link
from protocols.wire.mavlink_ids import Cmd
from sitl.models import FixedWingParams
from sitl.swarm import Swarm

HOME_BELOW_ORIGIN_M = 100.0  # the SITL's ground (z = 0) is 100 m below the link origin
#: measured: the largest rise of H above its running minimum, as a fraction of H(0)
ACTUATION_NOISE = 0.02


def hamiltonian(q: np.ndarray, p: np.ndarray, link: Link) -> float:
    """H for one vehicle (design.md §2): 1/2 |p - v_hat|^2 + sum_n psi_b(d_in)."""
    d_in = (link.walls.b_m - link.walls.A @ q) / link.walls.norms
    x = d_in - link.d_hat_b_m
    psi_b = np.where(x < 0.0, np.log(np.cosh(np.minimum(x, 0.0))), 0.0)
    return float(0.5 * np.sum((p - link.v_hat_mps) ** 2) + psi_b.sum())


def fly(
    link: Link,
    q0: tuple[float, float, float],
    speed0: float,
    duration_s: float,
    fw: FixedWingParams | None = None,
    course_lead_s: float | None = None,
) -> dict[str, Any]:
    """``fw``: the airframe's response (default FixedWingParams()); ``course_lead_s`` as in
    GuidanceConfig. Returns q, p (ENU), H and the law's u (ENU, zero without guidance)."""
    fw = fw if fw is not None else FixedWingParams()
    swarm = Swarm(["fixedwing"], fw=fw)
    swarm.set_state(0, (q0[0], q0[1], q0[2] + HOME_BELOW_ORIGIN_M), (speed0, 0.0, 0.0))
    envelope = SpeedEnvelope(fw.airspeed_min_mps, fw.airspeed_max_mps)
    limits = FixedWingLimits(
        v_min_mps=envelope.v_min_mps, v_max_mps=envelope.v_max_mps, bank_max_rad=fw.bank_max_rad,
        climb_max_mps=fw.climb_max_mps, sink_max_mps=fw.sink_max_mps,
        accel_max_mps2=fw.accel_max_mps2,
    )  # fmt: skip
    cfg = ExecutorConfig(
        "uav1", link.network, AutopilotKind.ARDUPLANE,
        guidance=GuidanceConfig(limits=limits, envelope=envelope, course_lead_s=course_lead_s),
        route=(link.link_id,),
    )  # fmt: skip
    adapter = Adapter(AutopilotKind.ARDUPLANE, envelope)
    memo = AdapterMemo()
    state = initial_state(cfg)
    mode = "FBWA"
    t0 = 1_765_600_000.0
    offers: tuple[ProtocolOffer, ...] = (ProtocolOffer(t0, "test", link.document),)
    dt = 0.1
    qs, ps, hs, us = [], [], [], []
    for k in range(round(duration_s / dt)):
        now = t0 + k * dt
        pos = np.array(swarm.pos_enu_m[0])
        vel = np.array(swarm.vel_enu_mps[0])
        q = pos - (0.0, 0.0, HOME_BELOW_ORIGIN_M)  # the paper link's axes are ENU
        lat, lon, alt = link_to_geodetic(q[None, :], link)
        tel = OwnTelemetry(
            now, float(lat[0]), float(lon[0]), float(alt[0]), (vel[1], vel[0], -vel[2]),
            airspeed_mps=float(swarm.airspeed_mps[0]),
        )  # fmt: skip
        inputs = Inputs(tel, AutopilotStatus(now, mode, True), protocols=offers)
        offers = ()
        state, out = step(state, inputs, now, cfg)
        assert state.phase in (Phase.ENTERING, Phase.FOLLOWING), (
            state.phase,
            state.failsafe_reason,
        )
        if out.mode_request is ModeRequest.ENGAGE:
            mode = "GUIDED"
        if out.guidance is not None:
            commands, memo = adapter.setpoints(out.guidance, tel, memo)
            for c in commands:
                assert isinstance(c, CommandInt)
                if c.command == Cmd.GUIDED_CHANGE_SPEED:
                    swarm.set_fixed_wing(0, airspeed_mps=c.param2)
                elif c.command == Cmd.GUIDED_CHANGE_HEADING:
                    swarm.set_fixed_wing(
                        0, course_enu_rad=math.radians(90.0 - c.param2), max_lat_accel_mps2=c.param3
                    )
                elif c.command == Cmd.GUIDED_CHANGE_ALTITUDE:
                    alt_home = c.z - (link.origin.alt_m - HOME_BELOW_ORIGIN_M)
                    swarm.set_fixed_wing(0, alt_m=alt_home, alt_rate_mps=c.param3)
        a = out.guidance.accel_ned_mps2 if out.guidance is not None else (0.0, 0.0, 0.0)
        us.append((a[1], a[0], -a[2]))
        qs.append(q)
        ps.append(vel)
        hs.append(hamiltonian(q, vel, link))
        swarm.step(dt)
    return {"q": np.array(qs), "p": np.array(ps), "H": np.array(hs), "u": np.array(us)}


@pytest.mark.timeout(120)
def test_fixed_wing_converges_in_the_paper_link(make_doc) -> None:  # type: ignore[no-untyped-def]
    link = parse_link(make_doc())
    run = fly(link, (50.0, 28.0, -12.0), 14.0, 60.0)
    speed = np.linalg.norm(run["p"], axis=1)
    assert abs(speed[-1] - link.speed_hat_mps) < 0.5
    d_in = (link.walls.b_m[None, :] - run["q"] @ link.walls.A.T) / link.walls.norms[None, :]
    assert d_in.min() >= link.d_b_min_m
    h = run["H"]
    rise = float(np.max(h - np.minimum.accumulate(h)))
    print(f"H(0) = {h[0]:.3f}, H(60 s) = {h[-1]:.4f}, largest rise {rise:.4f} ({rise / h[0]:.2%})")
    assert rise <= ACTUATION_NOISE * h[0]
    assert h[-1] < 0.05 * h[0]
