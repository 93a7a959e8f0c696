"""The aircraft's install: the built wheel with ``skylane[onboard]`` alone, in a fresh venv,
flies one emulated ArduPlane that ``skylane sitl`` of the full (dev) install serves.

It builds the wheel (``python -m build --wheel``), installs ``WHEEL[onboard]`` into a new
venv (pip's cache makes a second run fast), prints the venv's package list and the size of
its site-packages, checks that none of the other extras came along and that a command needing
one says which (``skylane link`` -> 'ground'), then flies: ``skylane sitl`` (this interpreter)
and the venv's ``skylane onboard`` both send to a relay (tests/kit/udp_relay.py, two sockets
on port 0), and the flight is judged by what the autopilot says, its COMMAND_ACKs accepting
the executor's GUIDED commands. About a minute; it runs when CI=true (``make test`` in CI) or
SKYLANE_WHEEL_FLIGHT=1 (``make wheel-flight``).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import venv
from pathlib import Path

import pytest

from tests.kit.processes import skylane_process, stop
from tests.kit.udp_relay import Relay
from tests.kit.waiting import wait_for

ROOT = Path(__file__).resolve().parents[2]
LINK = ROOT / "examples" / "paper-link.json"
#: what must not be in the aircraft's install: the other extras and the test-only clients
NOT_ONBOARD = ("rich", "matplotlib", "mavsdk", "MAVProxy", "pytest", "hypothesis")

pytestmark = [
    pytest.mark.timeout(900),
    pytest.mark.skipif(
        os.environ.get("CI") != "true" and os.environ.get("SKYLANE_WHEEL_FLIGHT") != "1",
        reason="builds and installs a wheel (about a minute): CI=true or SKYLANE_WHEEL_FLIGHT=1",
    ),
]


def _run(cmd: list[str], timeout_s: float, **kw: object) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, **kw)  # type: ignore[call-overload]
    assert proc.returncode == 0, f"{' '.join(cmd)}: exit {proc.returncode}\n{proc.stderr[-3000:]}"
    return proc


def _lean_env() -> dict[str, str]:
    """The environment without anything that would let the venv see the repository."""
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}


def _du_mb(path: Path) -> float:
    total = sum(f.stat().st_size for f in path.rglob("*") if f.is_file() and not f.is_symlink())
    return total / 1e6


def test_onboard_wheel_alone_flies_an_emulated_arduplane(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    times: dict[str, float] = {}
    t0 = time.monotonic()
    dist = tmp_path / "dist"
    # the dev install has the build-system's setuptools: no isolated env to make (CI time)
    _run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(dist),
          str(ROOT)], 600)  # fmt: skip
    (wheel,) = dist.glob("skylane-*.whl")
    times["build"] = time.monotonic() - t0

    t0 = time.monotonic()
    env_dir = tmp_path / "onboard-venv"
    # a venv without pip of its own: this interpreter's pip installs into it (--python),
    # which saves ensurepip; --no-compile saves byte-compiling scipy and numpy (CI time)
    venv.create(env_dir, with_pip=False)
    py = env_dir / "bin" / "python"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--python", str(py)]
    _run([*pip, "install", "--quiet", "--no-compile", f"{wheel}[onboard]"], 600, env=_lean_env())
    times["install"] = time.monotonic() - t0
    listed = _run([*pip, "list", "--format", "json"], 60, env=_lean_env()).stdout
    packages = {p["name"]: p["version"] for p in json.loads(listed)}
    (site,) = (env_dir / "lib").glob("python3*/site-packages")
    size_mb = _du_mb(site)
    with capsys.disabled():
        print(f"\nskylane[onboard] from {wheel.name}: {len(packages)} packages, site-packages "
              f"{size_mb:.0f} MB (build {times['build']:.0f} s, venv + install "
              f"{times['install']:.0f} s)")  # fmt: skip
        for name, version in sorted(packages.items(), key=lambda kv: kv[0].lower()):
            print(f"  {name} {version}")

    assert "skylane" in packages
    probe = "import importlib.util as u, sys; print([m for m in sys.argv[1:] if u.find_spec(m)])"
    found = _run([str(py), "-c", probe, *NOT_ONBOARD], 60, env=_lean_env(), cwd=tmp_path)
    assert found.stdout.strip() == "[]", f"the onboard install brought {found.stdout.strip()}"
    skylane = str(env_dir / "bin" / "skylane")
    missing = subprocess.run([skylane, "link", "check", str(LINK)], capture_output=True,
                             text=True, timeout=60, env=_lean_env(), cwd=tmp_path)  # fmt: skip
    assert missing.returncode == 2
    assert missing.stderr.strip() == (
        "skylane link needs the 'ground' extra: pip install 'skylane[ground]'"
    )

    # the flight: an airborne ArduPlane inside the paper's link, heading along it. GUIDED
    # loiters about the spawn point until the executor takes over; with the loiter radius at
    # its maximum the plane holds its heading meanwhile (a slow start of the executor under
    # load let the default radius carry it out of the tube: "FAILSAFE boundary ... 0.9 m")
    spawn = tmp_path / "spawn.json"
    spawn.write_text(json.dumps([{"lat_deg": 40.4237, "lon_deg": -86.92061, "alt_m": 200,
                                  "heading_deg": 90,
                                  "params": {"WP_LOITER_RAD": 32767}}]))  # fmt: skip
    t0 = time.monotonic()
    with Relay() as relay:
        sitl_args = ["sitl", "--autopilot", "arduplane", "--home", "40.4237,-86.9212,180",
                     "--mavlink", f"udpout://127.0.0.1:{relay.autopilot_port}",
                     "--spawn", str(spawn)]  # fmt: skip
        to_relay = f"udpout://127.0.0.1:{relay.client_port}"
        onboard_cmd = [skylane, "onboard", "--mavlink", to_relay, "--vehicle", "uav1",
                       "--network", "purdue-demo", "--route", "L1", "--no-zenoh",
                       "--protocol", str(LINK), "--connect-timeout-s", "30"]  # fmt: skip
        pipes = {"stdout": subprocess.DEVNULL, "stderr": subprocess.PIPE, "text": True}
        with skylane_process(*sitl_args, **pipes) as sitl_proc:
            onboard = subprocess.Popen(onboard_cmd, env=_lean_env(), cwd=tmp_path, **pipes)  # type: ignore[call-overload]
            try:
                try:
                    wait_for(
                        lambda: onboard.poll() is not None or relay.accepted() >= 20,
                        60,
                        lambda: f"20 GUIDED commands accepted ({dict(relay.acks)})",
                    )
                except AssertionError as exc:  # say what the executor said
                    onboard.kill()
                    said = onboard.communicate(timeout=10)[1][-3000:]
                    raise AssertionError(f"{exc}\nthe executor said:\n{said}") from None
                assert onboard.poll() is None, onboard.communicate(timeout=10)[1][-2000:]
                times["flight"] = time.monotonic() - t0
                assert stop(onboard) == 0  # SIGTERM: hands back and exits cleanly
            finally:
                if onboard.poll() is None:
                    onboard.kill()
                err = onboard.communicate(timeout=10)[1]
            assert stop(sitl_proc) == 0
        assert "Traceback" not in err, err[-2000:]
        assert relay.count("client", "COMMAND_INT") >= relay.accepted() >= 20
        assert relay.count("autopilot", "GLOBAL_POSITION_INT") > 0
    with capsys.disabled():
        print(f"  flew: {relay.accepted()} GUIDED commands accepted by the autopilot in "
              f"{times['flight']:.1f} s; {relay.count('autopilot', 'GLOBAL_POSITION_INT')} "
              f"positions relayed")  # fmt: skip
    shutil.rmtree(env_dir, ignore_errors=True)
