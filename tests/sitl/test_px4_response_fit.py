"""The PX4 emulation against the real PX4 v1.16 SIH step responses (no firmware needed).

tests/data/real/px4-mc-steps.json and px4-fw-steps.json were recorded from the real SITL by
tests/real/record_px4_steps.py. Each test replays the record's setpoint schedule through the
lockstep SITL (real MAVLink frames, the same rates and timeouts: COM_OF_LOSS_T is 10 s in the
record because PX4's rcS multiplies it by PX4_SIM_SPEED_FACTOR 10) and checks every response
metric of the emulation within 25 % of the real one. docs/real-autopilots.md tabulates both.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sitl.config import SitlConfig, VehicleSpec
from sitl.core import Sitl
from sitl.firmware.autopilot import AutopilotConfig
from sitl.firmware.flavours import FLAVOURS
from sitl.mavlink_io import Geodesy

DATA = Path(__file__).resolve().parents[1] / "data" / "real"
TOLERANCE = 0.25
OFFBOARD = 0x60000
SP_PERIOD_S = 0.2  # the recorder's setpoint period in PX4 time (50 Hz wall at speed 10)
TYPE_VEL_MASK = 0b110111000111
TYPE_POS_VEL_MASK = 0b110111000000


def _load(name: str) -> dict[str, Any]:
    return json.loads((DATA / name).read_text())


def _series(samples: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.array([s["t_s"] for s in samples])
    vel = np.array([s["vel_ned_mps"] for s in samples])
    mode = np.array([s["mode"] for s in samples])
    return t, vel, mode


def _mean(t: np.ndarray, x: np.ndarray, lo: float, hi: float) -> float:
    sel = (t >= lo) & (t <= hi)
    assert sel.any(), f"no samples in [{lo}, {hi}]"
    return float(x[sel].mean())


def _first(t: np.ndarray, cond: np.ndarray, t0: float) -> float:
    hit = cond & (t >= t0)
    assert hit.any(), "the response never got there"
    return float(t[np.argmax(hit)] - t0)


def mc_metrics(doc: dict[str, Any]) -> dict[str, float]:
    """Velocity step metrics: rise, fast plateau, slow creep, the stop's integrator bump."""
    t, vel, _ = _series(doc["samples"])
    s1, s2, s3 = (s["t_s"] for s in doc["schedule"])
    v1 = doc["schedule"][0]["vel_ned_mps"][0]
    v2 = doc["schedule"][1]["vel_ned_mps"][1]
    return {
        "t50_s": _first(t, vel[:, 0] >= 0.5 * v1, s1),
        "ratio_3s": _mean(t, vel[:, 0], s1 + 2.5, s1 + 3.5) / v1,
        "ratio_9s": _mean(t, vel[:, 0], s1 + 8.5, s1 + 9.5) / v1,
        "east_ratio_7s": _mean(t, vel[:, 1], s2 + 6.0, s2 + 7.5) / v2,
        "stop_bump_mps": float(vel[(t >= s3 + 2.0) & (t <= s3 + 7.0), 0].max()),
        "loss_fallback_s": doc["fallback_at_s"] - doc["offboard_lost_at_s"],
    }


def fw_metrics(doc: dict[str, Any]) -> dict[str, float]:
    """Course step and FW_AIRSPD_TRIM steps: turn time, speeds per trim, the slow-down."""
    t, vel, _ = _series(doc["samples"])
    gs = np.hypot(vel[:, 0], vel[:, 1])
    course = np.degrees(np.arctan2(vel[:, 1], vel[:, 0]))
    _, c1, up, down = (s["t_s"] for s in doc["schedule"])
    v15 = _mean(t, gs, up - 10.0, up)
    v18 = _mean(t, gs, down - 10.0, down)
    v12 = _mean(t, gs, down + 20.0, down + 30.0)
    target = v18 + 0.63 * (v12 - v18)
    return {
        "turn90_t63_s": _first(t, np.abs(course) <= 90.0 * 0.37, c1),
        "speed_trim15_mps": v15,
        "speed_trim18_mps": v18,
        "speed_trim12_mps": v12,
        "slow_down_mps": v18 - v12,
        "slow_down_t63_s": _first(t, gs <= target, down),
    }


class Replay:
    """One emulated PX4 vehicle in lockstep, fed real MAVLink frames, sampled at 20 Hz."""

    def __init__(self, flavour: str, spec: dict[str, Any]) -> None:
        home = Geodesy(40.4237, -86.9212, 200.0)
        vehicle = VehicleSpec(FLAVOURS[flavour], 1, on_ground=False, **spec)
        config = SitlConfig(home, (vehicle,), start_unix_s=1.7e9,
                            autopilot=AutopilotConfig(prearm_delay_s=0.0))  # fmt: skip
        self.sitl = Sitl(config, lambda i, data: None)
        self.tx = mav.MAVLink(None, 250, 191)
        self.ap = self.sitl.autopilots[0]
        self.samples: list[dict[str, Any]] = []
        self.sp: Callable[[], Any] | None = None
        self._next_sp = 0.0

    def send(self, msg: Any) -> None:
        self.sitl.receive(0, msg.pack(self.tx))

    def run_for(self, dt_s: float) -> None:
        end = self.sitl.time_s + dt_s
        while self.sitl.time_s < end - 1e-9:
            if self.sp is not None and self.sitl.time_s >= self._next_sp - 1e-9:
                self.send(self.sp())
                self._next_sp = self.sitl.time_s + SP_PERIOD_S
            self.sitl.advance(0.05)
            v = self.sitl.swarm.vel_enu_mps[0]
            vel_ned = [float(v[1]), float(v[0]), -float(v[2])]
            self.samples.append(
                {"t_s": self.sitl.time_s, "mode": self.ap.mode.number, "vel_ned_mps": vel_ned}
            )

    def offboard(self) -> None:
        self.run_for(SP_PERIOD_S)
        self.send(mav.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0))
        self.run_for(1.0)
        assert self.ap.mode.number == OFFBOARD


def emulate_mc(real: dict[str, Any]) -> dict[str, Any]:
    r = Replay("px4-multicopter", {"pos_enu_m": (0.0, 0.0, 10.0),
                                   "params": {"COM_OF_LOSS_T": 10.0}})  # fmt: skip
    vel = [0.0, 0.0, 0.0]

    def sp() -> Any:
        return mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, TYPE_VEL_MASK, 0, 0, 0, *vel, 0, 0, 0, 0, 0
        )

    r.sp = sp
    r.offboard()
    r.run_for(3.0)
    schedule = []
    ends = [s["t_s"] for s in real["schedule"][1:]] + [real["offboard_lost_at_s"]]
    for step, end in zip(real["schedule"], ends, strict=True):
        vel[:] = step["vel_ned_mps"]
        schedule.append({"t_s": r.sitl.time_s, "vel_ned_mps": list(vel)})
        r.run_for(end - step["t_s"])
    lost = r.sitl.time_s
    r.sp = None
    r.run_for(real["fallback_at_s"] - real["offboard_lost_at_s"] + 3.0)
    t, _, mode = _series(r.samples)
    fallback = float(t[np.argmax((t > lost) & (mode != OFFBOARD))])
    return {"schedule": schedule, "offboard_lost_at_s": lost, "fallback_at_s": fallback,
            "samples": r.samples}  # fmt: skip


def emulate_fw(real: dict[str, Any]) -> dict[str, Any]:
    alt = real["alt_m"] - real["home"][2]
    v0 = 13.0  # the real plane's speed at the trim default when the record starts
    r = Replay("px4-fixedwing", {"pos_enu_m": (0.0, 0.0, alt), "vel_enu_mps": (v0, 0.0, 0.0),
                                 "params": {"COM_OF_LOSS_T": 10.0}})  # fmt: skip
    course = [90.0]
    carrot: list[float] = []

    def refresh() -> None:  # the recorder's carrot: 200 m ahead on the course, every 0.5 s
        c = math.radians(course[0])
        p = r.sitl.swarm.pos_enu_m[0]
        carrot[:] = [float(p[1]) + 200.0 * math.cos(c), float(p[0]) + 200.0 * math.sin(c)]

    def sp() -> Any:
        c = math.radians(course[0])
        return mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, TYPE_POS_VEL_MASK, carrot[0], carrot[1], -alt,
            15.0 * math.cos(c), 15.0 * math.sin(c), 0, 0, 0, 0, 0, 0,
        )  # fmt: skip

    def fly(sim_s: float) -> None:
        end = r.sitl.time_s + sim_s
        while r.sitl.time_s < end - 1e-9:
            refresh()
            r.run_for(min(0.5, end - r.sitl.time_s))

    refresh()
    r.sp = sp
    r.offboard()
    sched = real["schedule"]
    out = []
    for k, step in enumerate(sched):
        if "trim_mps" in step:
            r.send(mav.MAVLink_param_set_message(1, 1, b"FW_AIRSPD_TRIM", step["trim_mps"], 9))
        course[0] = step["course_deg"]
        out.append({**step, "t_s": r.sitl.time_s})
        end = sched[k + 1]["t_s"] if k + 1 < len(sched) else real["samples"][-1]["t_s"]
        fly(end - step["t_s"])
    return {"schedule": out, "samples": r.samples}


def _compare(real: dict[str, float], emulated: dict[str, float]) -> None:
    lines = [f"{k:18s} real {real[k]:8.3f}  emulated {emulated[k]:8.3f}" for k in real]
    print("\n".join(lines))
    bad = {k: (real[k], emulated[k]) for k in real
           if abs(emulated[k] - real[k]) > TOLERANCE * abs(real[k])}  # fmt: skip
    assert not bad, f"emulation off by more than {TOLERANCE:.0%}: {bad}"


@pytest.mark.timeout(120)
def test_px4_multicopter_velocity_steps_match_the_real_px4() -> None:
    real = _load("px4-mc-steps.json")
    _compare(mc_metrics(real), mc_metrics(emulate_mc(real)))


@pytest.mark.timeout(120)
def test_px4_fixed_wing_course_and_trim_steps_match_the_real_px4() -> None:
    real = _load("px4-fw-steps.json")
    _compare(fw_metrics(real), fw_metrics(emulate_fw(real)))
