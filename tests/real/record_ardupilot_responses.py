"""Record the real ArduPlane / ArduCopter step responses into tests/data/real/ardupilot-*.json.

    .venv/bin/python tests/real/record_ardupilot_responses.py [--firmware DIR] [--speedup 10]

ArduPlane (GUIDED, after a TAKEOFF-mode launch): a 90 deg course change
(GUIDED_CHANGE_HEADING, course over ground, max lateral acceleration ``LAT_ACCEL_MPS2``), a
5 m/s airspeed change (GUIDED_CHANGE_SPEED) and a 20 m climb (GUIDED_CHANGE_ALTITUDE with
param3 0, the fastest). ArduCopter (GUIDED, after NAV_TAKEOFF): a 4 m/s north velocity step
(SET_POSITION_TARGET_LOCAL_NED, velocity + zero acceleration, the executor's type mask).
Times are the autopilot's (GLOBAL_POSITION_INT.time_boot_ms, i.e. simulated seconds), taken
from the first sample after the command's COMMAND_ACK. tests/sitl/test_response_fit.py
replays the same commands into the emulation and compares the times to 90 %.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # tests.kit

from ardupilot_kit import PLANE_MODES, ArduPilot, Gcs, Sample

from tests.kit.waiting import wait_for

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "tests" / "data" / "real"
HOME = (40.4237, -86.9212, 150.0, 0.0)  # lat, lon, alt AMSL, heading (north)
LAT_ACCEL_MPS2 = 9.81  # GUIDED_CHANGE_HEADING param3: a 45 deg bank limit
PLANE_SPEED_MPS = 20.0
PLANE_CRUISE_ALT_M = 60.0  # above home
COPTER_ALT_M = 20.0
WINDOW_S = 40.0  # simulated seconds recorded after each step
SETTLE_S = 20.0  # simulated seconds before each step


def course_deg(s: Sample) -> float:
    return math.degrees(math.atan2(s.vel_ned_mps[1], s.vel_ned_mps[0])) % 360.0


def wait_sim(g: Gcs, seconds: float, feed: Any = None) -> None:
    """Wait ``seconds`` of the autopilot's time (its boot clock), calling ``feed`` meanwhile."""
    start = g.latest()
    assert start is not None
    t_end = start.boot_s + seconds

    def done() -> bool:
        if feed is not None:
            feed()
        s = g.latest()
        return s is not None and s.boot_s >= t_end

    wait_for(done, seconds * 2 + 30, f"{seconds} simulated s", poll_s=0.05)


def t90(series: list[tuple[float, float]], start: float, delta: float) -> float:
    """First time the response has moved 90 % of ``delta`` from ``start``."""
    for t, v in series:
        if (v - start) * math.copysign(1.0, delta) >= 0.9 * abs(delta):
            return t
    return math.nan


def unwrap_deg(values: list[float]) -> list[float]:
    out = [values[0]]
    for v in values[1:]:
        d = (v - out[-1] + 180.0) % 360.0 - 180.0
        out.append(out[-1] + d)
    return out


def step(
    g: Gcs, name: str, send: Any, value: Any, delta: float, feed: Any = None
) -> dict[str, Any]:
    """Send a step command, record ``WINDOW_S`` of the response, return the record."""
    before = g.latest()
    assert before is not None
    x0 = value(before)
    t_sent = time.monotonic()
    send()
    wait_for(lambda: g.ack_of(send.command, t_sent) is not None, 5.0, f"{name} ack")
    result = g.ack_of(send.command, t_sent)
    first = wait_for(
        lambda: next((s for s in g.series() if s.wall_s > t_sent), None), 5.0, "sample"
    )
    t0 = first.boot_s
    wait_sim(g, WINDOW_S, feed)
    samples = [s for s in g.series() if t0 - 2.0 <= s.boot_s <= t0 + WINDOW_S]
    ts = [round(s.boot_s - t0, 3) for s in samples]
    vs = [value(s) for s in samples]
    if name == "heading":
        vs = unwrap_deg(vs)
        x0 = vs[next(i for i, t in enumerate(ts) if t >= 0.0)]
    series = [(t, v) for t, v in zip(ts, vs, strict=True) if t >= 0.0]
    rec = {
        "command": send.describe,
        "ack_result": result,
        "start": round(x0, 3),
        "delta": delta,
        "t90_s": round(t90(series, x0, delta), 3),
        "t_s": ts,
        "value": [round(v, 3) for v in vs],
    }
    print(f"{name}: ack {result}, start {x0:.2f}, t90 {rec['t90_s']} s", file=sys.stderr)
    return rec


#: COMMAND_INT cases whose COMMAND_ACK is recorded: (command, param1, param2, param3, frame, z)
PLANE_ACK_CASES = [
    (43000, 0, 21.0, 0, 0, 0.0),  # in range
    (43000, 0, 40.0, 0, 0, 0.0),  # above AIRSPEED_MAX
    (43000, 0, 9.0, 0, 0, 0.0),  # below AIRSPEED_MIN
    (43000, 1, 21.0, 0, 0, 0.0),  # ground speed type
    (43001, 0, 0, 0, 0, 212.0),  # AMSL, fastest
    (43001, 0, 0, 0, 0, 0.0),  # z 0
    (43001, 0, 0, 0, 1, 212.0),  # a local frame
    (43002, 0, 10.0, 5.0, 0, 0.0),  # course
    (43002, 0, 400.0, 5.0, 0, 0.0),  # outside [0, 360)
    (43002, 5, 10.0, 5.0, 0, 0.0),  # unknown heading type
    (22, 0, 0, 0, 0, 30.0),  # NAV_TAKEOFF (quadplanes only)
    (31999, 0, 0, 0, 0, 0.0),  # unknown
]
COPTER_ACK_CASES = [
    (43000, 0, 5.0, 0, 0, 0.0),
    (43002, 0, 10.0, 5.0, 0, 0.0),
    (31999, 0, 0, 0, 0, 0.0),
]


def ack_cases(g: Gcs, cases: list[tuple[float, ...]]) -> list[dict[str, Any]]:
    """Send each COMMAND_INT case, record its COMMAND_ACK result."""
    out = []
    for c, p1, p2, p3, frame, z in cases:
        t0 = time.monotonic()
        g.command_int(int(c), p1, p2, p3, z=z, frame=int(frame))
        wait_for(lambda c=c, t0=t0: g.ack_of(int(c), t0) is not None, 5.0, f"ack of {c}")
        result = g.ack_of(int(c), t0)
        out.append({"command": int(c), "param1": p1, "param2": p2, "param3": p3,
                    "frame": int(frame), "z": z, "result": result})  # fmt: skip
    return out


class Send:
    def __init__(self, command: int, describe: dict[str, Any], fn: Any) -> None:
        self.command, self.describe, self.fn = command, describe, fn

    def __call__(self) -> None:
        self.fn()


@contextlib.contextmanager
def _autopilot(fw: Path, kind: str, speedup: float) -> Iterator[ArduPilot]:
    """A real ArduPilot SITL (``kind``: plane or copter) at HOME, connected; stopped after."""
    ap = ArduPilot(fw, kind, Path(tempfile.mkdtemp()), 0, HOME, speedup=speedup).start()
    try:
        ap.connect()
        yield ap
    finally:
        ap.stop()


def record_plane(fw: Path, speedup: float) -> dict[str, Any]:
    with _autopilot(fw, "plane", speedup) as ap:
        g = ap.g
        for msg_id in (33, 74):
            g.set_interval(msg_id, 50.0)
        params = {
            n: g.param(n)
            for n in (
                "AIRSPEED_MIN",
                "AIRSPEED_MAX",
                "AIRSPEED_CRUISE",
                "ROLL_LIMIT_DEG",
                "TECS_CLMB_MAX",
                "TECS_SINK_MAX",
            )
        }
        t_boot = time.monotonic()
        ap.takeoff(PLANE_CRUISE_ALT_M, 120)
        acks = {"TAKEOFF": ack_cases(g, PLANE_ACK_CASES)}
        g.set_mode(PLANE_MODES["GUIDED"])
        acks["GUIDED"] = ack_cases(g, PLANE_ACK_CASES)
        alt_amsl = HOME[2] + PLANE_CRUISE_ALT_M

        def heading(deg: float) -> Send:
            return Send(
                43002,
                {"id": 43002, "param1": 0, "param2": deg, "param3": LAT_ACCEL_MPS2},
                lambda: g.command_int(43002, 0, deg, LAT_ACCEL_MPS2),
            )

        def speed(v: float) -> Send:
            return Send(43000, {"id": 43000, "param1": 0, "param2": v},
                        lambda: g.command_int(43000, 0, v))  # fmt: skip

        def altitude(z: float) -> Send:
            return Send(43001, {"id": 43001, "frame": 0, "param3": 0, "z_amsl_m": z},
                        lambda: g.command_int(43001, 0, 0, 0, z=z, frame=0))  # fmt: skip

        for s in (heading(0.0), speed(PLANE_SPEED_MPS), altitude(alt_amsl)):
            s()
            wait_for(lambda s=s: g.ack_of(s.command, time.monotonic() - 1) == 0, 5, "setup")
        wait_sim(g, SETTLE_S)
        steps = {}
        steps["heading"] = step(g, "heading", heading(90.0), course_deg, 90.0)
        wait_sim(g, 5.0)
        steps["airspeed"] = step(
            g, "airspeed", speed(PLANE_SPEED_MPS + 5.0), lambda s: s.airspeed_mps, 5.0
        )
        steps["altitude"] = step(
            g, "altitude", altitude(alt_amsl + 20.0), lambda s: s.alt_m - HOME[2], 20.0
        )
        return {
            "firmware": "ArduPlane 4.8-dev SITL (--model plane, plane.parm)",
            "speedup": speedup,
            "params": params,
            "setup": {
                "course_deg": 0.0,
                "airspeed_mps": PLANE_SPEED_MPS,
                "alt_above_home_m": PLANE_CRUISE_ALT_M,
            },
            "wall_s_boot_to_guided": round(time.monotonic() - t_boot, 2),
            "acks": acks,
            "steps": steps,
        }


def record_copter(fw: Path, speedup: float) -> dict[str, Any]:
    with _autopilot(fw, "copter", speedup) as ap:
        g = ap.g
        g.set_interval(33, 50.0)
        params = {n: g.param(n) for n in ("WP_SPD", "GUID_TIMEOUT")}
        ap.takeoff(COPTER_ALT_M, 120)
        wait_for(
            lambda: (s := g.latest()) is not None and s.alt_m - HOME[2] > COPTER_ALT_M - 0.5,
            60,
            "copter at altitude",
        )
        vel = {"v": 0.0}

        def feed() -> None:
            g.send(
                g.mav.set_position_target_local_ned_encode(
                    0, g.sysid, 1, 1, 3079, 0, 0, 0, vel["v"], 0, 0, 0, 0, 0, 0, 0
                )
            )

        wait_sim(g, 10.0, feed)
        acks = {"GUIDED": ack_cases(g, COPTER_ACK_CASES)}

        class VelStep(Send):
            def __init__(self) -> None:
                super().__init__(511, {"type_mask": 3079, "frame": 1, "vel_ned_mps": [4, 0, 0],
                                       "accel_ned_mps2": [0, 0, 0]}, self.go)  # fmt: skip

            def go(self) -> None:
                vel["v"] = 4.0
                feed()
                # a cheap acknowledged command marks the step time on the ack clock
                g.command_long(511, 33, 2e4)

        steps = {"velocity": step(g, "velocity", VelStep(), lambda s: s.vel_ned_mps[0], 4.0, feed)}
        return {
            "firmware": "ArduCopter 4.8-dev SITL (--model quad, copter.parm)",
            "speedup": speedup,
            "params": params,
            "setup": {"alt_above_home_m": COPTER_ALT_M},
            "acks": acks,
            "steps": steps,
        }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default_fw = os.environ.get("SKYLANE_FIRMWARE", str(ROOT.parent / "shared" / "firmware"))
    parser.add_argument("--firmware", default=default_fw)
    parser.add_argument("--speedup", type=float, default=10.0)
    parser.add_argument("--only", choices=["plane", "copter"])
    args = parser.parse_args()
    fw = Path(args.firmware)
    OUT.mkdir(parents=True, exist_ok=True)
    for name, fn in (("plane", record_plane), ("copter", record_copter)):
        if args.only and args.only != name:
            continue
        rec = fn(fw, args.speedup)
        rec["recorded_by"] = "tests/real/record_ardupilot_responses.py"
        path = OUT / f"ardupilot-{name}.json"
        path.write_text(json.dumps(rec, indent=1) + "\n")
        print(f"wrote {path}", file=sys.stderr)


if __name__ == "__main__":
    main()
