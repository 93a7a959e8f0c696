"""MAVProxy connects headless to the SITL and reads the flight mode and a parameter.

MAVProxy's --non-interactive flag stops it reading stdin, so the test runs it without that
flag and writes commands to its stdin through a pipe (readline falls back to plain input).
"""

from __future__ import annotations

import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from sitl.config import SitlConfig, VehicleSpec
from sitl.firmware.flavours import FLAVOURS
from sitl.mavlink_io import Geodesy
from sitl.serve_io import BackgroundSitl
from sitl.udp_io import free_udp_port_base

MAVPROXY = Path(sys.executable).with_name("mavproxy.py")
pytestmark = [
    pytest.mark.timeout(90),
    pytest.mark.skipif(not MAVPROXY.exists(), reason="mavproxy is not installed in this venv"),
]


class Lines:
    """A subprocess's stdout lines, read by a thread, waited for with deadlines."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.q: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        assert proc.stdout is not None
        self._t = threading.Thread(target=self._pump, args=(proc.stdout,), daemon=True)
        self._t.start()

    def _pump(self, stream) -> None:  # type: ignore[no-untyped-def]
        for line in stream:
            self.q.put(line.rstrip("\n"))

    def wait_for(self, text: str, timeout_s: float = 20.0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.q.get(timeout=0.2)
            except queue.Empty:
                continue
            self.seen.append(line)
            if text in line:
                return line
        raise AssertionError(f"MAVProxy never printed {text!r}; it printed: {self.seen[-20:]}")


def test_mavproxy_reads_mode_and_parameter(tmp_path: Path) -> None:
    port = free_udp_port_base(1)
    config = SitlConfig(Geodesy(40.4144, -86.9290, 180.0), (VehicleSpec(FLAVOURS["arduplane"], 1),))
    with BackgroundSitl(config, f"udpout://127.0.0.1:{port}", 5.0):
        proc = subprocess.Popen(
            [
                sys.executable,
                str(MAVPROXY),
                "--master",
                f"udpin:127.0.0.1:{port}",
                "--default-modules",
                "param,mode,cmdlong",
            ],
            cwd=tmp_path,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        out = Lines(proc)
        assert proc.stdin is not None
        try:
            out.wait_for("Detected vehicle 1:1")
            out.wait_for("Mode MANUAL")  # after INITIALISING, as ArduPlane does at boot
            count = len(FLAVOURS["arduplane"].params)
            out.wait_for(f"Received {count} parameters")
            proc.stdin.write("param show AIRSPEED_MAX\n")
            proc.stdin.flush()
            line = out.wait_for("AIRSPEED_MAX")
            assert float(line.split()[-1]) == 30.0
            proc.stdin.write("mode GUIDED\n")
            proc.stdin.flush()
            out.wait_for("DO_SET_MODE: ACCEPTED")
            out.wait_for("Mode GUIDED")
        finally:
            proc.stdin.close()  # EOF on stdin ends MAVProxy
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
