"""Fixtures of the browser tests: headless Chromium (Debian's, driven by Playwright), a real
``skylane ground --web`` fed by SITL aircraft and their executors over Zenoh, and a recorded
demo run for the replay.

Everything listens on 127.0.0.1. The live picture is one module-scoped fixture shared by the
tests of ``test_live_map.py``; the recorded run (``skylane demo --fast``) starts with the
session and runs meanwhile, so the replay test mostly finds it done.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.kit.waiting import wait_for

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = "/usr/bin/chromium"
#: what the machine probe ran Chromium with (design.md section 9): no background traffic
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip
NET = "purdue-demo"
LINK = "L1"
TOKEN = "test-token-5b1f"
#: the recorded run: 30 simulated s, one aircraft every 5 s, so the report's snapshots (one
#: per period) at 15, 20, 25 and 30 s have aircraft in the link
DEMO_ARGS = (
    "--fast",
    "--minutes",
    "0.5",
    "--period-s",
    "5",
    "--vehicles-per-period",
    "1",
    "--seed",
    "3",
)
URL_LINE = re.compile(r"web map on (http://\S+)")


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ----------------------------------------------------------------------------- the browser
@pytest.fixture(scope="module")
def chromium() -> Iterator[Any]:
    """A headless Chromium (``/usr/bin/chromium``); skipped only off CI without it.

    Module-scoped, not session-scoped: Playwright's sync API keeps an asyncio loop running in
    the main thread while it is open, and a test after it on the same xdist worker that calls
    ``asyncio.run`` (``skylane onboard`` in-process) would fail on that loop.
    """
    if not Path(CHROMIUM).exists():
        if os.geteuid() == 0 or os.environ.get("CI"):
            pytest.fail(f"{CHROMIUM} is missing: `make test` installs Debian's chromium as root")
        pytest.skip(f"{CHROMIUM} is missing (apt-get install chromium, as root)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield browser
        browser.close()


class Page:
    """A page with its console errors and every request it made."""

    def __init__(self, browser: Any) -> None:
        self.context = browser.new_context(viewport={"width": 1400, "height": 900})
        self.page = self.context.new_page()
        self.errors: list[str] = []
        self.requests: list[str] = []
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.errors.append(f"page error: {e}"))
        self.context.on("request", lambda r: self.requests.append(r.url))

    def js(self, expr: str, arg: Any = None) -> Any:
        return self.page.evaluate(expr, arg)

    def close(self) -> None:
        self.context.close()


# ----------------------------------------------------------------------------- the ground
class Ground:
    """``skylane ground --web`` as a child process (restartable on the same ports)."""

    def __init__(self, tmp: Path, network: Path, routes: Path) -> None:
        self.tmp, self.network, self.routes = tmp, network, routes
        self.zenoh_port = _free_tcp_port()
        self.endpoint = f"tcp/127.0.0.1:{self.zenoh_port}"
        self.web_port = 0
        self.url = ""
        self.proc: subprocess.Popen[bytes] | None = None
        self.starts = 0

    def start(self) -> None:
        self.spawn()
        self.wait_url()

    def spawn(self) -> None:
        """Start the process (:meth:`wait_url` waits until it serves)."""
        self.starts += 1
        self.log = log = self.tmp / f"ground{self.starts}.log"
        args = [
            sys.executable, "-m", "skylane", "ground", "--network", str(self.network),
            "--routes", str(self.routes), "--no-view", "--no-journal", "--lambda-trials", "1",
            "--tick-s", "0.05", "--zenoh-listen", self.endpoint,
            "--web", f"127.0.0.1:{self.web_port}", "--web-token", TOKEN,
        ]  # fmt: skip
        self.proc = subprocess.Popen(args, stderr=log.open("wb"), cwd=ROOT)

    def wait_url(self) -> None:
        log = self.log

        def url() -> str | None:
            assert self.proc is not None
            if self.proc.poll() is not None:
                raise AssertionError(f"skylane ground exited: {log.read_text()[-2000:]}")
            text = log.read_text(errors="replace")
            m = URL_LINE.search(text)
            return m.group(1) if m and "serving" in text else None

        self.url = wait_for(url, 60, "skylane ground to print its web map URL")
        self.web_port = int(self.url.split(":")[2].split("/")[0])

    @property
    def base(self) -> str:
        return self.url.split("?")[0]

    def stop(self) -> int:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.stop()


# ----------------------------------------------------------------------------- the aircraft
def _sitl_config(link: Any, n: int) -> Any:
    """``n`` ArduPlanes flying east in ``link`` at x = 60 m, y spaced by 25 m."""
    import numpy as np

    from protocols.document.frames import link_to_geodetic
    from sitl.config import SitlConfig, VehicleSpec
    from sitl.firmware.autopilot import AutopilotConfig
    from sitl.firmware.flavours import FLAVOURS
    from sitl.mavlink_io import Geodesy

    home = Geodesy(link.origin.lat_deg, link.origin.lon_deg, link.origin.alt_m - 100.0)
    specs = []
    for k in range(n):
        q = np.array([[60.0 - 10.0 * k, 12.5 - 25.0 * k, 0.0]])
        lat, lon, alt = link_to_geodetic(q, link)
        e, nn, u = home.to_enu(lat[0], lon[0], alt[0])
        specs.append(
            VehicleSpec(
                flavour=FLAVOURS["arduplane"],
                sysid=k + 1,
                pos_enu_m=(float(e), float(nn), float(u)),
                vel_enu_mps=(10.0, 0.0, 0.0),
                heading_deg=90.0,
                on_ground=False,
            )
        )
    return SitlConfig(
        home=home, vehicles=tuple(specs), autopilot=AutopilotConfig(prearm_delay_s=0.0)
    )


class Fleet:
    """SITL aircraft with one executor each (``onboard.startup.start``, what ``skylane
    onboard`` runs), on an event loop in a thread; :meth:`stop_one` ends one executor."""

    def __init__(self, link: Any, endpoint: str, vehicles: list[str]) -> None:
        from sitl.serve_io import BackgroundSitl
        from sitl.udp_io import free_udp_port_base

        self.vehicles = vehicles
        self.mport = free_udp_port_base(len(vehicles))
        self.sitl = BackgroundSitl(
            _sitl_config(link, len(vehicles)), f"udpout://127.0.0.1:{self.mport}", 1.0
        )
        self.endpoint = endpoint
        self.loop = asyncio.new_event_loop()
        self.stops: dict[str, asyncio.Event] = {}
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._main, daemon=True)

    def _main(self) -> None:
        from onboard.config import RunnerConfig
        from onboard.startup import start

        async def one(k: int, vehicle: str) -> None:
            cfg = RunnerConfig(
                mavlink=f"udpin://127.0.0.1:{self.mport + k}",
                vehicle=vehicle,
                network=NET,
                zenoh_connect=(self.endpoint,),
            )
            stop = self.stops[vehicle] = asyncio.Event()
            async with contextlib.AsyncExitStack() as stack:
                runner = await start(cfg, stack)
                await runner.run(stop)

        async def main() -> None:
            self.all_stop = asyncio.Event()
            tasks = [asyncio.create_task(one(k, v)) for k, v in enumerate(self.vehicles)]
            await self.all_stop.wait()
            for ev in self.stops.values():
                ev.set()
            await asyncio.gather(*tasks, return_exceptions=True)

        asyncio.set_event_loop(self.loop)
        try:
            self.loop.run_until_complete(main())
        except BaseException as exc:  # reported by the tests that need the fleet
            self.error = exc

    def __enter__(self) -> Fleet:
        self.sitl.__enter__()
        self.thread.start()
        return self

    def stop_one(self, vehicle: str) -> None:
        wait_for(lambda: vehicle in self.stops, 10, f"{vehicle}'s executor to start")
        self.loop.call_soon_threadsafe(self.stops[vehicle].set)

    def __exit__(self, *exc: object) -> None:
        with contextlib.suppress(RuntimeError):
            self.loop.call_soon_threadsafe(lambda: self.all_stop.set())
        self.thread.join(15)
        self.sitl.__exit__(None, None, None)


class Wire:
    """A Zenoh peer beside the ground: when each state and alert went by (wall clock)."""

    def __init__(self, endpoint: str) -> None:
        from ground.zenoh_io import open_session
        from protocols.wire import topics
        from protocols.wire.zenoh_config import ZenohSettings

        self.lock = threading.Lock()
        self.states: list[tuple[float, dict[str, Any]]] = []
        self.alerts: list[tuple[float, dict[str, Any]]] = []
        self.session = open_session(ZenohSettings(connect=(endpoint,)))
        self.subs = [
            self.session.declare_subscriber(topics.states_selector(NET), self._state),
            self.session.declare_subscriber(topics.alerts_selector(NET), self._alert),
        ]

    def _state(self, sample: Any) -> None:
        with self.lock:
            self.states.append((time.time(), json.loads(sample.payload.to_bytes())))

    def _alert(self, sample: Any) -> None:
        with self.lock:
            self.alerts.append((time.time(), json.loads(sample.payload.to_bytes())))

    def first_state_s(self, vehicle: str) -> float | None:
        with self.lock:
            return next((t for t, s in self.states if s["vehicle"] == vehicle), None)

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


class Live:
    def __init__(self, ground: Ground, fleet: Fleet, wire: Wire, page: Page) -> None:
        self.ground, self.fleet, self.wire, self.page = ground, fleet, wire, page


@pytest.fixture(scope="module")
def live(
    request: pytest.FixtureRequest, recorded_run: Any, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Live]:
    """The ground (with --web and a token), two SITL aircraft and their executors, a Zenoh
    peer watching the wire and one page open on the map (opened before any aircraft)."""
    from protocols import load_link

    tmp = tmp_path_factory.mktemp("web-live")
    network = ROOT / "examples" / "paper-link.json"
    link = load_link(network)
    vehicles = ["uav1", "uav2"]
    routes = tmp / "routes.json"
    routes.write_text(json.dumps({v: [LINK] for v in vehicles}))
    ground = Ground(tmp, network, routes)
    ground.spawn()  # it starts while the browser does
    try:
        chromium = request.getfixturevalue("chromium")
        ground.wait_url()
    except BaseException:
        ground.close()
        raise
    page = Page(chromium)
    wire = Wire(ground.endpoint)
    try:
        page.page.goto(ground.url)
        wait_for(lambda: page.js("window.skylane.conn") == "live", 10, "the page to go live")
        with Fleet(link, ground.endpoint, vehicles) as fleet:
            yield Live(ground, fleet, wire, page)
    finally:
        page.close()
        wire.close()
        ground.close()


# ----------------------------------------------------------------------------- a recorded run
class RecordedRun:
    """``skylane demo --fast`` into a temporary folder, started at once, awaited on demand."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.log = out.parent / f"{out.name}.log"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "skylane", "demo", *DEMO_ARGS, "--out", str(out)],
            stdout=self.log.open("wb"),
            stderr=subprocess.STDOUT,
            cwd=ROOT,
        )

    def wait(self, timeout_s: float = 240.0) -> dict[str, Any]:
        code = self.proc.wait(timeout_s)
        assert code == 0, self.log.read_text(errors="replace")[-3000:]
        report: dict[str, Any] = json.loads((self.out / "report.json").read_text())
        return report

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture(scope="session")
def recorded_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RecordedRun]:
    run = RecordedRun(tmp_path_factory.mktemp("web-demo") / "out")
    try:
        yield run
    finally:
        run.close()


def copy_screenshot(png: Path) -> None:
    """With SKYLANE_WRITE_SCREENSHOT=1, the README's picture is replaced by ``png``."""
    if os.environ.get("SKYLANE_WRITE_SCREENSHOT") == "1":
        dest = ROOT / "docs" / "img" / "web-map.png"
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(png, dest)
