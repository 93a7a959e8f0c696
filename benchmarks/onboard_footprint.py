"""The executor's footprint on a companion computer: CPU share of one core and resident memory
of one ``skylane onboard`` flying an emulated ArduPlane at 20 Hz telemetry.

``skylane sitl`` (this interpreter) serves one airborne ArduPlane inside the paper's link;
the executor under test (``--skylane``, default this venv's; e.g. the wheel-only onboard venv
of docs/deploy.md) flies it without Zenoh; both send to a relay (tests/kit/udp_relay.py) that
counts the positions the executor receives and the GUIDED commands the autopilot accepts.
Once the executor commands, its CPU time and RSS are read from /proc for ``--seconds``.
Baselines measured in the same run, with the executor's interpreter: an idle ``python -c``
(the interpreter alone) and an idle process that has imported what the executor imports
(numpy, scipy, pydantic, pymavlink, zenoh, the onboard package) -- the rest is the
executor's own working set and work.

Usage: ``.venv/bin/python benchmarks/onboard_footprint.py [--seconds 20] [--skylane PATH]``
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from tests.kit.udp_relay import Relay  # noqa: E402
from tests.kit.waiting import wait_for  # noqa: E402

LINK = ROOT / "examples" / "paper-link.json"
TICK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")
IMPORTS = ("import numpy, scipy.optimize, scipy.spatial, pydantic, pymavlink.dialects.v20."
           "ardupilotmega, zenoh, onboard.startup, onboard.runner, onboard.zenoh_io, "
           "skylane.commands.onboard")  # fmt: skip


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of ``pid`` so far (/proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def rss_mb(pid: int) -> float:
    """Resident set size of ``pid``, MB (/proc/PID/statm)."""
    return int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * PAGE / 1e6


def measure(pid: int, seconds: float) -> tuple[float, float, float]:
    """(CPU share of one core, mean RSS MB, max RSS MB) of ``pid`` over ``seconds``."""
    c0, t0 = cpu_s(pid), time.monotonic()
    samples = []
    while time.monotonic() - t0 < seconds:
        samples.append(rss_mb(pid))
        time.sleep(0.5)  # the sampling period of a measurement, not a wait for a state
    share = (cpu_s(pid) - c0) / (time.monotonic() - t0)
    return share, sum(samples) / len(samples), max(samples)


def idle_baseline(python: str, code: str, seconds: float, cwd: Path) -> tuple[float, float, float]:
    """The same numbers for ``python -c code`` that then sleeps (the baseline process);
    ``cwd`` outside the repository, so that an installed venv imports its own copy."""
    proc = subprocess.Popen([python, "-c", f"{code}; import sys, time; print('ready', "
                             f"flush=True); time.sleep({seconds + 30})"], cwd=cwd,
                            stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        return measure(proc.pid, seconds)
    finally:
        proc.kill()
        proc.wait()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--skylane", default=str(Path(sys.executable).with_name("skylane")),
                        help="The skylane console script of the install under test.")  # fmt: skip
    args = parser.parse_args()
    with open(args.skylane) as f:  # its interpreter, for the baselines
        python = f.readline().removeprefix("#!").strip()
    work = Path(tempfile.mkdtemp(prefix="skylane-footprint-"))
    spawn = work / "spawn.json"
    spawn.write_text(json.dumps([{"lat_deg": 40.4237, "lon_deg": -86.92061, "alt_m": 200,
                                  "heading_deg": 90}]))  # fmt: skip
    with Relay() as relay:
        sitl = subprocess.Popen(
            [sys.executable, "-m", "skylane", "sitl", "--autopilot", "arduplane",
             "--home", "40.4237,-86.9212,180", "--spawn", str(spawn),
             "--mavlink", f"udpout://127.0.0.1:{relay.autopilot_port}"],
            cwd=ROOT, stdout=subprocess.DEVNULL,
        )  # fmt: skip
        onboard = subprocess.Popen(
            [args.skylane, "onboard", "--mavlink", f"udpout://127.0.0.1:{relay.client_port}",
             "--vehicle", "uav1", "--network", "purdue-demo", "--route", "L1", "--no-zenoh",
             "--protocol", str(LINK), "--connect-timeout-s", "30"],
            cwd=work, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        try:
            wait_for(lambda: onboard.poll() is not None or relay.accepted() >= 20, 90,
                     "the executor commanding")  # fmt: skip
            assert onboard.poll() is None, "the executor stopped"
            pos0, cmd0 = relay.count("autopilot", "GLOBAL_POSITION_INT"), relay.accepted()
            t0 = time.monotonic()
            share, rss_mean, rss_max = measure(onboard.pid, args.seconds)
            elapsed = time.monotonic() - t0
            pos_hz = (relay.count("autopilot", "GLOBAL_POSITION_INT") - pos0) / elapsed
            cmd_hz = (relay.accepted() - cmd0) / elapsed
        finally:
            for proc in (onboard, sitl):
                proc.terminate()
                proc.wait(15)
    bare = idle_baseline(python, "pass", args.seconds, work)
    imported = idle_baseline(python, IMPORTS, args.seconds, work)
    shutil.rmtree(work, ignore_errors=True)  # its flight log included
    load = os.getloadavg()
    print(f"executor {args.skylane} ({os.cpu_count()} cores, load {load[0]:.1f}): "
          f"{pos_hz:.1f} positions/s in, {cmd_hz:.1f} GUIDED commands/s accepted")  # fmt: skip
    print(f"  CPU {share * 100:.1f} % of one core; RSS mean {rss_mean:.0f} MB, max "
          f"{rss_max:.0f} MB over {args.seconds:g} s")  # fmt: skip
    print(f"  baseline idle python: CPU {bare[0] * 100:.1f} %, RSS {bare[1]:.0f} MB "
          f"(executor {rss_mean / bare[1]:.1f}x)")  # fmt: skip
    print(f"  baseline idle python with the executor's imports: CPU {imported[0] * 100:.1f} %, "
          f"RSS {imported[1]:.0f} MB (executor +{rss_mean - imported[1]:.0f} MB, "
          f"{rss_mean / imported[1]:.2f}x)")  # fmt: skip


if __name__ == "__main__":
    main()
