"""A real ArduCopter whose ``skylane onboard`` is killed (SIGKILL) mid-flight and restarted.

Issue 18 item 4, on the real firmware. The copter boots and takes off at 10x (GUIDED +
NAV_TAKEOFF over its own SERIAL1, as tests/real/flight_kit.py does) inside the link of
tests/data/real/arducopter-link.json; ``skylane onboard --config FILE`` (no Zenoh: its route
and protocol come from the config, as a systemd unit restarts it) flies the link on SERIAL0.
Once it flies at speed the SITL goes to 1x (SIM_SPEEDUP; the times below are the
autopilot's, 1 s a wall second from then on, so the new executor's own start-up counts at
its real length) and the executor's process group is killed with SIGKILL: no hand-back.
Seen on SERIAL1 (the test's own MAVLink link): the copter flies on at its last velocity
setpoint until ArduCopter's own guard, GUID_TIMEOUT (read from the firmware, 3 s), stops it
in GUIDED. Then the same command, same config, is started again: it must report FOLLOWING
in its flight log within 5 s (autopilot time) of its process start, and every setpoint it
sends starts from the measured state: none differs from the measured velocity by more than
the entering law allows (tests/onboard/reengage.py), and the copter flies on along the link.

ArduCopter, not PX4, because its speed-up can change in flight: the boot runs at 10x and the
restart at 1x, so the 5 s include the process's start-up (~1.5 s of wall time here); PX4's
PX4_SIM_SPEED_FACTOR is fixed at boot, where the same start-up is 15 s of PX4 time at 10x.
PX4's offboard loss is shown on its emulation (tests/onboard/test_executor_restart.py).
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ardupilot_kit import COPTER_MODES, ArduPilot, Sample

from onboard.flightlog.reader import read_file
from onboard.guidance import GuidanceConfig
from protocols import load_link
from protocols.document.frames import ned_to_link_vectors
from tests.kit.waiting import wait_for
from tests.onboard.reengage import angle_deg, course_of, step_bound_mps

pytestmark = [pytest.mark.real_autopilot, pytest.mark.timeout(240)]
ROOT = Path(__file__).resolve().parents[2]
LINK_FILE = ROOT / "tests" / "data" / "real" / "arducopter-link.json"
ALT_M = 20.0  # take-off height: the link's axis (its origin is this far above home)
BOOT_SPEEDUP = 10.0
RESTART_SPEEDUP = 1.0
REENGAGE_S = 5.0  # issue 18: FOLLOWING within this long of the new executor's start
FLY_ON_S = 4.0  # autopilot seconds flown by the new executor after FOLLOWING
GUIDED = COPTER_MODES["GUIDED"]
SKIP = os.environ.get("SKYLANE_REAL_FLIGHTS", "1") == "0"  # as tests/real/conftest.py


def _spawn(config: Path, log: Path) -> subprocess.Popen[bytes]:
    with log.open("wb") as f:
        return subprocess.Popen(
            [sys.executable, "-m", "skylane", "-v", "onboard", "--config", str(config)],
            stdout=f, stderr=subprocess.STDOUT, start_new_session=True, cwd=ROOT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip


def _kill_group(proc: subprocess.Popen[bytes], sig: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, sig)
    proc.wait(10)


def _flight_log(out: Path) -> Path:
    """The flight log file the executor printed at start (``skylane onboard: flight log``)."""
    for line in out.read_text(errors="replace").splitlines():
        if line.startswith("skylane onboard: flight log "):
            return Path(line.removeprefix("skylane onboard: flight log "))
    raise AssertionError(f"no flight log line in {out}:\n{out.read_text()[-2000:]}")


def _records(path: Path) -> list[dict[str, Any]]:
    return read_file(path)[1] if path.exists() and path.stat().st_size else []


def _boot_at(samples: list[Sample], wall_s: float) -> float:
    """The autopilot's time at a wall time: the last sample by then, plus the wall time
    since at the restart's 1x (at most one sample period, 0.1 s, later)."""
    before = [s for s in samples if s.wall_s <= wall_s]
    last = before[-1] if before else samples[0]
    return last.boot_s + min(max(wall_s - last.wall_s, 0.0), 0.1) * RESTART_SPEEDUP


def _speed(s: Sample) -> float:
    return math.hypot(s.vel_ned_mps[0], s.vel_ned_mps[1])


@pytest.mark.skipif(SKIP, reason="real flights turned off (SKYLANE_REAL_FLIGHTS=0)")
def test_a_killed_executor_is_caught_by_guid_timeout_and_its_restart_re_engages(
    ardupilot_firmware: Path, tmp_path: Path
) -> None:
    t_start = time.monotonic()
    link = load_link(LINK_FILE)
    o = link.origin
    lat, lon, _ = pymap3d.enu2geodetic(5.0, 0.0, 0.0, o.lat_deg, o.lon_deg, o.alt_m - ALT_M)
    home = (float(lat), float(lon), o.alt_m - ALT_M, 90.0)
    ap = ArduPilot(ardupilot_firmware, "copter", tmp_path / "ap", 6, home, speedup=BOOT_SPEEDUP)
    numbers: dict[str, float] = {}
    procs: list[subprocess.Popen[bytes]] = []
    try:
        ap.start()
        ap.connect()
        ap.takeoff(ALT_M, 120)
        guid_timeout_s = ap.g.param("GUID_TIMEOUT")
        config = tmp_path / "onboard.toml"  # what a systemd unit's ExecStart would read
        config.write_text(
            f'mavlink = "udpin://127.0.0.1:{ap.serial0_port}"\nvehicle = "v1"\n'
            f'network = "{link.network}"\nroute = "{link.link_id}"\nno-zenoh = true\n'
            f'protocol = ["{LINK_FILE}"]\nclock = "autopilot"\nspeedup = {BOOT_SPEEDUP:g}\n'
            f'rate-hz = 50\nflight-log = "{tmp_path}/logs/"\n'
        )
        first = _spawn(config, tmp_path / "onboard-1.log")
        procs.append(first)
        out_1 = tmp_path / "onboard-1.log"
        wait_for(lambda: first.poll() is None and (s := ap.g.latest()) is not None
                 and _speed(s) >= 0.8 * link.speed_hat_mps, 60,
                 lambda: f"flying the link: {out_1.read_text()[-1500:]}")  # fmt: skip
        ap.set_speedup(RESTART_SPEEDUP)

        # kill -9: the executor hands nothing back
        _kill_group(first, signal.SIGKILL)
        wall_kill = time.monotonic()
        t_kill = _boot_at(ap.g.series(), wall_kill)
        first_log = _records(_flight_log(tmp_path / "onboard-1.log"))
        assert any(r["kind"] == "phase" and r["to"] == "FOLLOWING" for r in first_log)
        kinds = {r["kind"] for r in first_log}
        assert not kinds & {"stop", "failsafe"}, kinds  # killed: no hand-back, no stop

        # the autopilot's own guard: GUID_TIMEOUT after the last setpoint the copter stops
        wait_for(lambda: (s := ap.g.latest()) is not None and _speed(s) < 0.3, 20,
                 "the copter stopped by GUID_TIMEOUT")  # fmt: skip
        after = [s for s in ap.g.series() if s.boot_s >= t_kill]
        v_kill = _speed(after[0])
        t_slow = next(s.boot_s for s in after if _speed(s) < 0.9 * v_kill)
        t_half = next(s.boot_s for s in after if _speed(s) < 0.5 * v_kill)
        numbers |= {"speed_at_kill_mps": round(v_kill, 2), "guid_timeout_s": guid_timeout_s,
                    "slowing_after_s": round(t_slow - t_kill, 2),
                    "half_speed_after_s": round(t_half - t_kill, 2)}  # fmt: skip
        # flew on until the guard (the last setpoint went out at most one step before the
        # kill; the samples' times are 0.1 s apart), then braked: nothing else stopped it
        assert guid_timeout_s - 0.3 <= t_slow - t_kill <= guid_timeout_s + 1.5, numbers
        assert all(s.mode == GUIDED and s.armed for s in after), "left GUIDED or disarmed"

        # the same command again (systemd's Restart=): it re-engages within REENGAGE_S
        wall_spawn = time.monotonic()
        second = _spawn(config, tmp_path / "onboard-2.log")
        procs.append(second)
        follow_wall: list[float] = []

        def following() -> bool:
            assert second.poll() is None, (tmp_path / "onboard-2.log").read_text()[-2000:]
            out = (tmp_path / "onboard-2.log").read_text(errors="replace")
            if "flight log " not in out:
                return False
            recs = _records(_flight_log(tmp_path / "onboard-2.log"))
            if any(r["kind"] == "phase" and r["to"] == "FOLLOWING" for r in recs):
                follow_wall.append(time.monotonic())
                return True
            return False

        wait_for(following, 30, lambda: (tmp_path / "onboard-2.log").read_text()[-2000:],
                 poll_s=0.02)  # fmt: skip
        t_spawn = _boot_at(ap.g.series(), wall_spawn)
        t_follow = _boot_at(ap.g.series(), follow_wall[0])
        numbers["reengaged_after_s"] = round(t_follow - t_spawn, 2)
        wait_for(lambda: ap.g.latest().boot_s >= t_follow + FLY_ON_S, 30, "flying on")  # type: ignore[union-attr]
        _kill_group(second, signal.SIGTERM)
        assert numbers["reengaged_after_s"] <= REENGAGE_S, numbers

        # every setpoint of the new executor starts from the measured state
        cfg = GuidanceConfig(fixed_wing=False)
        worst = {"excess_mps": -math.inf, "speed_step_mps": 0.0, "course_step_deg": 0.0}
        commanding = [r for r in _records(_flight_log(tmp_path / "onboard-2.log"))
                      if r["kind"] == "sample" and r["setpoint"] is not None]  # fmt: skip
        assert commanding, "the restarted executor sent no setpoints"
        for r in commanding:
            sp = r["setpoint"]
            c = math.radians(sp["course_deg"])
            v_sp = np.array([sp["speed_mps"] * math.cos(c), sp["speed_mps"] * math.sin(c)])
            v_ned = np.array(r["vel_ned_mps"], dtype=float)
            v = math.hypot(*v_ned[:2])
            bound = step_bound_mps(np.array(r["q_m"]), np.array(r["p_mps"]), link, cfg)
            excess = float(np.linalg.norm(v_sp - v_ned[:2])) - bound
            worst["excess_mps"] = max(worst["excess_mps"], excess)
            worst["speed_step_mps"] = max(worst["speed_step_mps"], abs(sp["speed_mps"] - v))
            if v > 1.0:  # a course is defined
                step = angle_deg(sp["course_deg"], course_of(v_ned))
                worst["course_step_deg"] = max(worst["course_step_deg"], step)
        numbers |= {k: round(v, 3) for k, v in worst.items()}
        numbers["first_setpoint_mps"] = round(commanding[0]["setpoint"]["speed_mps"], 2)
        # 0.05 m/s: the log's rounding and a climb term (the bound is horizontal and 3-D)
        assert worst["excess_mps"] <= 0.05, numbers
        # and the autopilot flies it: along the link again, in GUIDED
        flown = [s for s in ap.g.series() if t_follow <= s.boot_s <= t_follow + FLY_ON_S]
        p_link = ned_to_link_vectors(np.array([s.vel_ned_mps for s in flown]), link)
        numbers["speed_after_mps"] = round(float(p_link[-1, 0]), 2)
        assert p_link[-1, 0] >= 1.0, numbers
        assert all(s.mode == GUIDED for s in flown)
    finally:
        for p in procs:
            if p.poll() is None:
                _kill_group(p, signal.SIGKILL)
        ap.stop()
    numbers["wall_s"] = round(time.monotonic() - t_start, 1)
    print(f"[arducopter restart] {numbers}")
