"""What niceness does to a child that is a session of its own (tests/kit/priority.py).

Four busy loops, each started with ``start_new_session=True`` as the real-firmware tests start
PX4 and the executors, run for ``--seconds``; the first is niced to 10, either inside the child
(``os.nice``, what tests/real/px4_kit.py did until stop 23) or on its session's autogroup
(:func:`tests.kit.priority.set_session_nice`). Printed: the niced loop's CPU time over the mean
of the other three, measured in the same run (1.0: the nice did nothing).

Usage: ``.venv/bin/python benchmarks/session_nice.py [--seconds 4]``
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.kit.priority import set_session_nice

HOG = [sys.executable, "-c", "while True: pass"]
NICE = 10


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def share(mode: str, seconds: float, n: int = 4) -> float:
    """The niced loop's CPU time over the others' mean (``mode``: "thread" or "session")."""
    procs = []
    try:
        for k in range(n):
            niced = k == 0
            pre = (lambda: os.nice(NICE) and None) if niced and mode == "thread" else None
            p = subprocess.Popen(HOG, start_new_session=True, preexec_fn=pre)
            if niced and mode == "session":
                set_session_nice(p.pid, NICE)
            procs.append(p)
        time.sleep(seconds)  # the measurement window itself, not a wait for a condition
        cpu = [_cpu_s(p.pid) for p in procs]
    finally:
        for p in procs:
            p.kill()
            p.wait()
    others = sum(cpu[1:]) / (n - 1)
    return cpu[0] / others if others else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=4.0)
    args = ap.parse_args()
    print(f"{os.cpu_count()} cores, 4 busy sessions, one niced to {NICE}:")
    for mode, how in (("thread", "os.nice in the child"), ("session", "its autogroup")):
        print(f"  {how:22s} niced / others CPU time = {share(mode, args.seconds):.2f}")


if __name__ == "__main__":
    main()
