"""Start and stop the real PX4 v1.16 SITL (SIH) from ../shared/firmware/px4, for tests/real.

Each instance runs in its own scratch directory laid out as firmware/README.md says (a copy
of ``bin/px4`` with its module links and ``etc/``), in its own process group, so that a
teardown kills everything it started. Instance N sends its API link from udp 14580 + N to
14540 + N and its ground-station link from 18570 + N to 14550 (measured: every instance to
14550, not 14550 + N as the firmware README says); :func:`port_lock` serialises every user of
those fixed ports on this machine (other test runs may share it), :func:`ports_busy` checks.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import signal
import socket
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from tests.kit.waiting import wait_for

API_PORT_BASE = 14540
GCS_PORT = 14550  # every instance's ground-station link sends here
GCS_LOCAL_PORT_BASE = 18570  # ... from 18570 + N (where commands to instance N go)
SPEED_FACTOR = 10.0
#: PX4 runs at the ordinary priority, its executors above it (px4_flight.EXECUTOR_NICE). Until
#: stop 23 PX4 was started at nice 10 from inside its own session, which with Linux autogroups
#: changes nothing against other sessions (tests/kit/priority.py, benchmarks/session_nice.py).
#: Niced on its session's autogroup it did lose the CPU, and a starved PX4 does not run slower:
#: its clock is the wall clock times its speed factor, so after a stall its time jumps (the
#: executors saw 5.8-8.7 s of PX4 time pass in 1-2 s, found no step in between, and PX4 left
#: OFFBOARD after COM_OF_LOSS_T; measured in a rehearsal of stop 24)
LOCK_PATH = Path("/tmp/skylane-px4-ports.lock")
#: set on every instance: no ulog (the logger and its file writer took 11 % of a core per
#: instance at speed factor 5, a sixth of its CPU; measured with SIH quads); the tests read
#: the flight over MAVLink. SKYLANE_PX4_ULOG=1 keeps PX4's default (a ulog from arming, in
#: the instance's scratch directory under log/) to look into a flight afterwards.
QUIET_PARAMS = {} if os.environ.get("SKYLANE_PX4_ULOG") == "1" else {"SDLOG_MODE": -1.0}


def px4_dir(firmware: Path) -> Path:
    return firmware / "px4"


def available(firmware: Path | None) -> str:
    """Empty when the PX4 SITL can run, else why not (a skip reason)."""
    if firmware is None:
        return "no firmware folder"
    binary = px4_dir(firmware) / "bin" / "px4"
    if not binary.exists():
        return f"{binary} is absent"
    if not os.access(binary, os.X_OK):
        return f"{binary} is not executable"
    if shutil.which("bc") is None:
        return "PX4's rcS needs `bc` to scale its timeouts with PX4_SIM_SPEED_FACTOR"
    return ""


def layout(firmware: Path, root: Path) -> Path:
    """A scratch copy of the PX4 SITL under ``root`` (bin/ with the module links, etc/)."""
    src = px4_dir(firmware)
    (root / "bin").mkdir(parents=True, exist_ok=True)
    for name in ("px4", "px4-alias.sh"):  # once: a running px4 cannot be overwritten
        if (src / "bin" / name).exists() and not (root / "bin" / name).exists():
            shutil.copy2(src / "bin" / name, root / "bin" / name)
    if not (root / "etc").exists():
        shutil.copytree(src / "etc", root / "etc", symlinks=True)
    for link in (src / "links.txt").read_text().split():
        target = root / "bin" / link
        if not target.exists():
            target.symlink_to("px4")
    return root


def ports_busy(instances: range | list[int]) -> list[int]:
    """The fixed PX4 ports (API 14540 + N, GCS 14550) of ``instances`` already bound."""
    busy = []
    for port in sorted({GCS_PORT, *(API_PORT_BASE + n for n in instances)}):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                busy.append(port)
    return busy


@contextlib.contextmanager
def port_lock(timeout_s: float = 600.0) -> Iterator[None]:
    """Exclusive use of the PX4 ports on this machine (a lock file shared by all test runs)."""
    with LOCK_PATH.open("a") as f:

        def locked() -> bool:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return False
            return True

        wait_for(locked, timeout_s, f"{LOCK_PATH}, held by another run", poll_s=0.2)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


@dataclass
class Px4Process:
    instance: int
    model: str
    proc: subprocess.Popen[bytes]
    workdir: Path

    @property
    def api_port(self) -> int:
        return API_PORT_BASE + self.instance

    def log_tail(self, n: int = 30) -> str:
        path = self.workdir / "px4.log"
        lines = path.read_text(errors="replace").splitlines() if path.exists() else []
        return "\n".join(lines[-n:])


def start_px4(
    firmware: Path,
    root: Path,
    instance: int,
    model: str,
    home: tuple[float, float, float],
    *,
    speed_factor: float = SPEED_FACTOR,
    params: dict[str, float] | None = None,
) -> Px4Process:
    """Start ``px4 -d -i instance`` with the SIH ``model`` (sihsim_quadx | sihsim_airplane).

    ``home`` is (lat deg, lon deg, alt m AMSL); ``params`` (over :data:`QUIET_PARAMS`) become
    PX4_PARAM_<name> variables (rcS sets them after the airframe's defaults).
    """
    tree = layout(firmware, root / "px4")
    work = root / f"run{instance}"
    work.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env.update(
        PX4_SIM_MODEL=model,
        PX4_SIMULATOR="sihsim",
        PX4_SIM_SPEED_FACTOR=f"{speed_factor:g}",
        PX4_HOME_LAT=f"{home[0]:.7f}",
        PX4_HOME_LON=f"{home[1]:.7f}",
        PX4_HOME_ALT=f"{home[2]:.2f}",
    )
    for name, value in {**QUIET_PARAMS, **(params or {})}.items():
        env[f"PX4_PARAM_{name}"] = f"{value:g}"
    log = (work / "px4.log").open("wb")
    proc = subprocess.Popen(
        [str(tree / "bin" / "px4"), "-d", "-i", str(instance), str(tree / "etc")],
        cwd=work,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    log.close()
    return Px4Process(instance, model, proc, work)


def kill_group(proc: subprocess.Popen[bytes], grace_s: float = 3.0) -> None:
    """SIGTERM the process group of ``proc`` (started with start_new_session), then SIGKILL."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(grace_s)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(grace_s)
