"""Record the real PX4 v1.16 SIH step responses into tests/data/real/px4-*.json.

    .venv/bin/python tests/real/record_px4_steps.py mc   # -> tests/data/real/px4-mc-steps.json
    .venv/bin/python tests/real/record_px4_steps.py fw   # -> tests/data/real/px4-fw-steps.json

Multicopter (sihsim_quadx): takeoff, OFFBOARD with zero velocity, then velocity steps (north
5 m/s, east 3 m/s, stop), then the setpoints stop (offboard loss). Fixed-wing
(sihsim_airplane): takeoff, OFFBOARD with a position + velocity carrot due east at the trim
airspeed, a 90 deg course step (carrot due north), then FW_AIRSPD_TRIM steps 15 -> 18 -> 12.
Every sample is stamped with PX4's own time (time_boot_ms, simulated seconds), so the record
does not depend on the speed factor. tests/sitl/test_px4_response_fit.py replays the same
setpoint schedule through the emulation and compares.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import pymap3d
from pymavlink import mavutil

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from protocols.wire.mavlink_ids import Cmd  # noqa: E402
from tests.kit.waiting import wait_for  # noqa: E402
from tests.real import px4_kit  # noqa: E402

HOME = (40.4237, -86.9212, 200.0)
OFFBOARD = (6, 0)
TYPE_VEL = 0b110111000111  # velocity only (3527)
TYPE_VEL_ACC = 0b110000000111  # velocity + acceleration (3079)
TYPE_POS_VEL = 0b110111000000  # position + velocity (3520)


class Vehicle:
    """A pymavlink client of one PX4 instance, clocked by PX4's time_boot_ms."""

    def __init__(self, port: int) -> None:
        self.m = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=250, source_component=191
        )
        self.t_s = 0.0
        self.pos: Any = None
        self.mode = 0
        self.armed = False
        self.events: list[dict[str, Any]] = []
        self.samples: list[dict[str, Any]] = []
        self.airspeed = math.nan
        self.sp: dict[str, Any] | None = None

    def pump(self, wall_s: float = 0.0) -> None:
        end = time.monotonic() + wall_s
        while True:
            msg = self.m.recv_match(blocking=wall_s > 0, timeout=max(end - time.monotonic(), 0))
            if msg is None:
                if time.monotonic() >= end:
                    return
                continue
            name = msg.get_type()
            if name == "GLOBAL_POSITION_INT":
                self.t_s = msg.time_boot_ms / 1000.0
                self.pos = msg
                self.samples.append(
                    {
                        "t_s": self.t_s,
                        "lat_deg": msg.lat * 1e-7,
                        "lon_deg": msg.lon * 1e-7,
                        "alt_m": msg.alt * 1e-3,
                        "vel_ned_mps": [msg.vx / 100, msg.vy / 100, msg.vz / 100],
                        "airspeed_mps": self.airspeed,
                        "mode": self.mode,
                        "sp": self.sp,
                    }
                )
            elif name == "VFR_HUD":
                self.airspeed = float(msg.airspeed)
            elif name == "HEARTBEAT" and msg.get_srcComponent() == 1 and msg.type != 6:
                if msg.custom_mode != self.mode:
                    self.events.append({"t_s": self.t_s, "mode": msg.custom_mode})
                self.mode = msg.custom_mode
                self.armed = bool(msg.base_mode & 128)
            elif name == "COMMAND_ACK":
                self.events.append({"t_s": self.t_s, "ack": msg.command, "result": msg.result})
            elif name == "STATUSTEXT":
                self.events.append({"t_s": self.t_s, "text": msg.text})
            if wall_s <= 0 and time.monotonic() >= end:
                return

    def command(self, cmd: int, *p: float) -> None:
        params = [*p, *([0.0] * (7 - len(p)))]
        self.m.mav.command_long_send(1, 1, cmd, 0, *params)

    def wait(self, cond: Any, timeout_s: float, what: str) -> None:
        """Until ``cond()``, streaming the setpoint and reading PX4 meanwhile."""

        def done() -> bool:
            if cond():
                return True
            self.send_sp()
            self.pump(0.02)  # reads for 0.02 s: the poll's own pace
            return False

        wait_for(done, timeout_s, what, poll_s=0.0)

    def run_for(self, sim_s: float) -> None:
        t_end = self.t_s + sim_s
        self.wait(lambda: self.t_s >= t_end, sim_s + 30.0, f"{sim_s} s of PX4 time")

    def send_sp(self) -> None:
        sp = self.sp
        if sp is None:
            return
        if sp["kind"] == "vel":
            acc = sp.get("accel_ned_mps2")
            self.m.mav.set_position_target_local_ned_send(
                0, 1, 1, 1, TYPE_VEL if acc is None else TYPE_VEL_ACC, 0, 0, 0,
                *sp["vel_ned_mps"], *(acc or (0, 0, 0)), 0, 0,
            )  # fmt: skip
        else:
            self.m.mav.set_position_target_global_int_send(
                0, 1, 1, 5, TYPE_POS_VEL, round(sp["lat_deg"] * 1e7), round(sp["lon_deg"] * 1e7),
                sp["alt_m"], *sp["vel_ned_mps"], 0, 0, 0, 0, 0,
            )  # fmt: skip

    def set_param(self, name: str, value: float) -> None:
        self.m.mav.param_set_send(1, 1, name.encode(), value, 9)
        self.events.append({"t_s": self.t_s, "param": name, "value": value})

    def takeoff(self) -> None:
        self.wait(lambda: self.pos is not None, 60, "telemetry")
        self.m.mav.command_long_send(1, 1, 511, 0, 33, 1e6 / 20, 0, 0, 0, 0, 0)
        self.m.mav.command_long_send(1, 1, 511, 0, 74, 1e6 / 20, 0, 0, 0, 0, 0)

        def armed() -> bool:  # asked again until PX4's estimator lets it arm
            if self.armed:
                return True
            self.command(Cmd.COMPONENT_ARM_DISARM, 1)
            self.pump(0.3)
            return False

        wait_for(armed, 60, "arming", poll_s=0.0)
        self.command(Cmd.NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        self.wait(lambda: self.mode == 0x2040000, 10, "AUTO_TAKEOFF")
        self.wait(lambda: self.mode == 0x3040000, 120, "AUTO_LOITER after takeoff")
        self.run_for(3.0)

    def offboard(self) -> None:
        self.send_sp()
        self.pump(0.02)
        self.command(Cmd.DO_SET_MODE, 1, *OFFBOARD)
        self.wait(lambda: self.mode == 0x60000, 10, "OFFBOARD")


def carrot(v: Vehicle, course_deg: float, speed_mps: float, alt_m: float, ahead_m: float) -> None:
    """A position + velocity setpoint ahead_m ahead of the vehicle on a course."""
    c = math.radians(course_deg)
    lat, lon, _ = pymap3d.enu2geodetic(
        ahead_m * math.sin(c), ahead_m * math.cos(c), 0.0,
        v.pos.lat * 1e-7, v.pos.lon * 1e-7, 0.0,
    )  # fmt: skip
    vel = [speed_mps * math.cos(c), speed_mps * math.sin(c), 0.0]
    v.sp = {"kind": "pos_vel", "lat_deg": float(lat), "lon_deg": float(lon), "alt_m": alt_m,
            "vel_ned_mps": vel, "course_deg": course_deg}  # fmt: skip


def record_mc(v: Vehicle) -> dict[str, Any]:
    v.takeoff()
    v.sp = {"kind": "vel", "vel_ned_mps": [0.0, 0.0, 0.0]}
    v.offboard()
    v.run_for(3.0)
    schedule = []
    for vel, dur in (([5.0, 0.0, 0.0], 10.0), ([5.0, 3.0, 0.0], 8.0), ([0.0, 0.0, 0.0], 8.0)):
        v.sp = {"kind": "vel", "vel_ned_mps": vel}
        schedule.append({"t_s": v.t_s, "vel_ned_mps": vel})
        v.run_for(dur)
    lost_at = v.t_s
    v.sp = None
    v.wait(lambda: v.mode != 0x60000, 30, "offboard loss fallback")
    fell_back = v.t_s
    v.run_for(2.0)
    return {"schedule": schedule, "offboard_lost_at_s": lost_at, "fallback_at_s": fell_back}


def record_fw(v: Vehicle) -> dict[str, Any]:
    v.takeoff()
    alt = v.pos.alt * 1e-3
    carrot(v, 90.0, 15.0, alt, 200.0)
    v.offboard()
    schedule = []

    def fly(course: float, sim_s: float) -> None:
        t_end = v.t_s + sim_s
        while v.t_s < t_end:
            carrot(v, course, 15.0, alt, 200.0)
            v.run_for(0.5)

    schedule.append({"t_s": v.t_s, "course_deg": 90.0})
    fly(90.0, 25.0)
    schedule.append({"t_s": v.t_s, "course_deg": 0.0})
    fly(0.0, 25.0)
    for trim in (18.0, 12.0):
        v.set_param("FW_AIRSPD_TRIM", trim)
        schedule.append({"t_s": v.t_s, "course_deg": 0.0, "trim_mps": trim})
        fly(0.0, 30.0)
    return {"schedule": schedule, "alt_m": alt}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("kind", choices=["mc", "fw"])
    ap.add_argument("--firmware", default=str(ROOT.parent / "shared" / "firmware"))
    ap.add_argument("--speed", type=float, default=px4_kit.SPEED_FACTOR)
    ap.add_argument("--out")
    args = ap.parse_args()
    model = "sihsim_quadx" if args.kind == "mc" else "sihsim_airplane"
    out = Path(args.out or ROOT / "tests" / "data" / "real" / f"px4-{args.kind}-steps.json")
    with px4_kit.port_lock(), tempfile.TemporaryDirectory() as tmp:
        proc = px4_kit.start_px4(Path(args.firmware), Path(tmp), 0, model, HOME,
                                 speed_factor=args.speed)  # fmt: skip
        try:
            v = Vehicle(proc.api_port)
            result = record_mc(v) if args.kind == "mc" else record_fw(v)
        finally:
            px4_kit.kill_group(proc.proc)
    doc = {
        "firmware": "PX4 v1.16.0 SIH " + model,
        "speed_factor": args.speed,
        "home": HOME,
        "recorded_by": "tests/real/record_px4_steps.py " + args.kind,
        **result,
        "events": v.events,
        "samples": v.samples,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, separators=(",", ":")))
    print(f"{out}: {len(v.samples)} samples, {len(v.events)} events")


if __name__ == "__main__":
    main()
