"""MAVProxy headless against an autopilot: connect, `mode`, `arm throttle`, `param show`,
`wp list`, as a user types them; its printed answers go into the transcript.

MAVProxy runs as a process (``--master udpin:127.0.0.1:PORT``), reading commands from a
pipe on stdin (its --non-interactive flag would stop it reading them); ``--out`` forwards the
autopilot's stream to a :class:`tests.conformance.client_io.Client`, which records modes,
armed states and health and tells the scenario when the autopilot is armable. Waits are on
MAVProxy's printed lines, with deadlines.
"""

from __future__ import annotations

import queue
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

from tests.conformance.client_io import Client

MAVPROXY = Path(sys.executable).with_name("mavproxy.py")
MODULES = "param,mode,cmdlong,arm,wp"


class MavProxy:
    """One MAVProxy process; ``wait_line`` waits for a printed line matching a regex."""

    def __init__(self, master_url: str, out_port: int, cwd: Path) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, str(MAVPROXY), "--master", master_url.replace("udpin://", "udpin:"),
             "--out", f"udpout:127.0.0.1:{out_port}", "--default-modules", MODULES],
            cwd=cwd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, start_new_session=True,
        )  # fmt: skip
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        self._t = threading.Thread(target=self._pump, daemon=True, name="mavproxy-out")
        self._t.start()

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def type(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def wait_line(self, pattern: str, timeout_s: float) -> re.Match[str]:
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.2)
            except queue.Empty:
                continue
            self.seen.append(line)
            if (m := rx.search(line)) is not None:
                return m
        raise AssertionError(f"MAVProxy never printed /{pattern}/; last lines: {self.seen[-15:]}")

    def close(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()  # EOF ends MAVProxy
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def scenario(mp: MavProxy, c: Client, param: str, timeout_s: float) -> None:
    """The user's session; each command's answer becomes a step of ``c``'s transcript."""
    steps = c.tr.steps
    mp.wait_line(r"Detected vehicle 1:1", timeout_s)
    steps["connect"] = "detected vehicle 1:1"
    mp.wait_line(r"Received \d+ parameters|Got \d+ parameters|parameters from FTP", timeout_s)
    steps["parameter download"] = "received"
    mp.type(f"param show {param}")
    m = mp.wait_line(rf"\b{param}\s+(\S+)", timeout_s)
    steps["param show"] = f"{param} {float(m.group(1)):g}"
    mp.type("wp list")
    m = mp.wait_line(r"(Requesting \d+ waypoints|No waypoints|Saved \d+ waypoints)", timeout_s)
    steps["wp list"] = re.sub(r" t=.*", "", m.group(1))
    c.wait("armable (MAVProxy's stream)", lambda: "armable" in c.health, timeout_s)
    mp.type("mode GUIDED")
    mp.wait_line(r"Mode GUIDED|GUIDED>", timeout_s)
    steps["mode GUIDED"] = "GUIDED"
    # ArduCopter may refuse GUIDED arming while its EKF lacks a position (docs/sitl.md):
    # type it again, as a user does, until MAVProxy prints ARMED
    deadline = time.monotonic() + timeout_s
    while True:
        mp.type("arm throttle")
        try:
            mp.wait_line(r"\bARMED\b", 3.0)
            break
        except AssertionError:
            if time.monotonic() > deadline:
                raise
    steps["arm throttle"] = "ARMED"
    mp.type("disarm")
    mp.wait_line(r"\bDISARMED\b", timeout_s)
    steps["disarm"] = "DISARMED"
