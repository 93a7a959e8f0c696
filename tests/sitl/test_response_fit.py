"""The SITL's ArduPlane / ArduCopter emulation against the real firmware's step responses.

tests/data/real/ardupilot-{plane,copter}.json hold what the real SITL binaries did
(recorded by tests/real/record_ardupilot_responses.py): a 90 deg course change, a 5 m/s
airspeed change and a 20 m climb in ArduPlane GUIDED, a 4 m/s velocity step in ArduCopter
GUIDED. Here the same commands go, as MAVLink frames, into the lockstep emulation, and the
times to 90 % of each change must agree within 25 %. No firmware is needed.

    .venv/bin/python tests/sitl/test_response_fit.py   # prints real vs emulated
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
SAMPLE_S = 0.1
HOME = Geodesy(40.4237, -86.9212, 150.0)


def _record(name: str) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads((DATA / f"ardupilot-{name}.json").read_text())
    return doc


def t90(times_s: np.ndarray, values: np.ndarray, start: float, delta: float) -> float:
    """First time the response has moved 90 % of ``delta`` from ``start`` (nan if never)."""
    moved = (values - start) * math.copysign(1.0, delta) >= 0.9 * abs(delta)
    return float(times_s[np.argmax(moved)]) if moved.any() else math.nan


class Lockstep:
    """One emulated vehicle, spawned flying in GUIDED, driven by MAVLink frames."""

    def __init__(self, flavour: str, pos: tuple[float, float, float],
                 vel: tuple[float, float, float], heading_deg: float) -> None:  # fmt: skip
        spec = VehicleSpec(FLAVOURS[flavour], 1, pos_enu_m=pos, vel_enu_mps=vel,
                           heading_deg=heading_deg, on_ground=False)  # fmt: skip
        cfg = SitlConfig(HOME, (spec,), start_unix_s=1.7e9,
                         autopilot=AutopilotConfig(prearm_delay_s=0.0))  # fmt: skip
        self.acks: list[tuple[int, int]] = []
        self.rx = mav.MAVLink(None)
        self.rx.robust_parsing = True
        self.sitl = Sitl(cfg, self._sink)
        self.tx = mav.MAVLink(None, 255, 190)

    def _sink(self, i: int, data: bytes) -> None:
        for m in self.rx.parse_buffer(data) or []:
            if m.get_type() == "COMMAND_ACK":
                self.acks.append((int(m.command), int(m.result)))

    def ack_of(self, command: int, p1: float, p2: float, p3: float, frame: int,
               z: float) -> int:  # fmt: skip
        self.acks.clear()
        self.command_int(command, p1, p2, p3, z=z, frame=frame)
        return next(r for c, r in self.acks if c == command)

    def send(self, msg: Any) -> None:
        self.sitl.receive(0, msg.pack(self.tx))

    def command_int(self, command: int, p1: float = 0, p2: float = 0, p3: float = 0,
                    z: float = 0.0, frame: int = 0) -> None:  # fmt: skip
        self.send(mav.MAVLink_command_int_message(1, 1, frame, command, 0, 0, p1, p2, p3, 0,
                                                  0, 0, z))  # fmt: skip

    def run(
        self, seconds: float, value: Callable[[], float], feed: Callable[[], None] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        ts, vs = [0.0], [value()]
        for k in range(1, round(seconds / SAMPLE_S) + 1):
            if feed is not None:
                feed()
            self.sitl.advance(SAMPLE_S)
            ts.append(k * SAMPLE_S)
            vs.append(value())
        return np.array(ts), np.array(vs)


def emulate_plane(record: dict[str, Any]) -> dict[str, float]:
    """Replay the recorded ArduPlane steps; emulated t90 per step (simulated s)."""
    setup = record["setup"]
    alt0 = float(setup["alt_above_home_m"])
    v0 = float(setup["airspeed_mps"])
    steps = record["steps"]
    out: dict[str, float] = {}
    for name, step in steps.items():
        sim = Lockstep("arduplane", (0.0, 0.0, alt0), (0.0, v0, 0.0), 0.0)
        swarm = sim.sitl.swarm
        alt_amsl = HOME.alt_m + alt0
        sim.command_int(43002, 0, 0.0, float(steps["heading"]["command"]["param3"]))
        sim.command_int(43000, 0, v0)
        sim.command_int(43001, 0, 0, 0, z=alt_amsl)
        sim.run(20.0, lambda: 0.0)
        cmd = step["command"]
        if name == "heading":

            def value(swarm: Any = swarm) -> float:
                v = swarm.vel_enu_mps[0]
                return math.degrees(math.atan2(v[0], v[1]))

            sim.command_int(43002, 0, float(cmd["param2"]), float(cmd["param3"]))
        elif name == "airspeed":

            def value(swarm: Any = swarm) -> float:
                return float(swarm.airspeed_mps[0])

            sim.command_int(43000, 0, float(cmd["param2"]))
        else:

            def value(swarm: Any = swarm) -> float:
                return float(swarm.pos_enu_m[0][2])

            sim.command_int(43001, 0, 0, float(cmd["param3"]), z=float(cmd["z_amsl_m"]))
        start = value()
        ts, vs = sim.run(40.0, value)
        out[name] = t90(ts, vs, start, float(step["delta"]))
    return out


def emulate_copter(record: dict[str, Any]) -> dict[str, float]:
    alt0 = float(record["setup"]["alt_above_home_m"])
    step = record["steps"]["velocity"]
    cmd = step["command"]
    sim = Lockstep("arducopter", (0.0, 0.0, alt0), (0.0, 0.0, 0.0), 0.0)
    swarm = sim.sitl.swarm
    vel = [0.0, 0.0, 0.0]

    def feed() -> None:
        sim.send(mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, int(cmd["frame"]), int(cmd["type_mask"]), 0, 0, 0, *vel,
            *cmd["accel_ned_mps2"], 0, 0))  # fmt: skip

    sim.run(10.0, lambda: 0.0, feed)
    vel[:] = [float(v) for v in cmd["vel_ned_mps"]]

    def north() -> float:
        return float(swarm.vel_enu_mps[0][1])

    start = north()
    ts, vs = sim.run(40.0, north, feed)
    return {"velocity": t90(ts, vs, start, float(step["delta"]))}


CASES = [("plane", "heading"), ("plane", "airspeed"), ("plane", "altitude"),
         ("copter", "velocity")]  # fmt: skip


@pytest.fixture(scope="module")
def emulated() -> dict[str, dict[str, float]]:
    return {"plane": emulate_plane(_record("plane")), "copter": emulate_copter(_record("copter"))}


@pytest.mark.parametrize(("vehicle", "step"), CASES)
def test_emulated_time_to_90_percent_matches_the_real_firmware(
    emulated: dict[str, dict[str, float]], vehicle: str, step: str
) -> None:
    real = float(_record(vehicle)["steps"][step]["t90_s"])
    assert math.isfinite(real) and real > 0.0
    ours = emulated[vehicle][step]
    assert math.isfinite(ours), f"{vehicle} {step}: the emulation never reached 90 %"
    assert abs(ours - real) <= TOLERANCE * real, (vehicle, step, real, ours)


@pytest.mark.parametrize(("vehicle", "mode"), [("plane", "TAKEOFF"), ("plane", "GUIDED"),
                                               ("copter", "GUIDED")])  # fmt: skip
def test_emulated_acks_match_the_real_firmware(vehicle: str, mode: str) -> None:
    """Every recorded GUIDED_CHANGE_* (and neighbour) case gets the real firmware's result."""
    cases = _record(vehicle)["acks"][mode]
    flavour = "arduplane" if vehicle == "plane" else "arducopter"
    vel = (0.0, 20.0, 0.0) if vehicle == "plane" else (0.0, 0.0, 0.0)
    sim = Lockstep(flavour, (0.0, 0.0, 60.0), vel, 0.0)
    if mode != "GUIDED":
        sim.send(mav.MAVLink_command_long_message(1, 1, 176, 0, 1, 13, 0, 0, 0, 0, 0))
    got = [sim.ack_of(c["command"], c["param1"], c["param2"], c["param3"], c["frame"], c["z"])
           for c in cases]  # fmt: skip
    assert got == [c["result"] for c in cases], cases


def test_the_recorded_responses_reach_their_targets() -> None:
    """The records are whole: every step ACCEPTED and settled near its commanded change."""
    for vehicle, step in CASES:
        rec = _record(vehicle)["steps"][step]
        assert rec["ack_result"] == 0
        values = np.array(rec["value"])
        final = float(np.median(values[-20:]))
        assert abs(final - rec["start"] - rec["delta"]) < 0.1 * abs(rec["delta"]), (vehicle, step)


if __name__ == "__main__":
    got = {"plane": emulate_plane(_record("plane")), "copter": emulate_copter(_record("copter"))}
    print(f"{'vehicle':8} {'step':9} {'real t90 s':>10} {'emulated':>9} {'ratio':>6}")
    for vehicle, step in CASES:
        real = float(_record(vehicle)["steps"][step]["t90_s"])
        ours = got[vehicle][step]
        print(f"{vehicle:8} {step:9} {real:10.2f} {ours:9.2f} {ours / real:6.2f}")
