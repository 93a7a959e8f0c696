"""Print what a client sees of an autopilot's first seconds: the boot sequence, real or emulated.

    .venv/bin/python tests/conformance/record_boot.py px4-multicopter real
    .venv/bin/python tests/conformance/record_boot.py arducopter emulated

One line per change, stamped with the autopilot's own clock (s since boot): HEARTBEAT
system status, mode and armed state, the MAVSDK-derived health flags (SYS_STATUS present
and healthy, the PREARM_CHECK bit, HOME_POSITION received), the GPS fix type, STATUSTEXTs;
and, once a second of autopilot time, an ARM command (and GUIDED/OFFBOARD mode request for
ArduPilot) with its COMMAND_ACK result, until arming succeeds (then it disarms). This is
how docs/sitl.md's boot sequences were measured.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from tests.conformance import targets  # noqa: E402
from tests.conformance.transcript import Transcript  # noqa: E402
from tests.real.conftest import firmware_dir  # noqa: E402

ARM, DO_SET_MODE = 400, 176


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("flavour", choices=["px4-multicopter", "px4-fixedwing", "arducopter",
                                        "arduplane"])  # fmt: skip
    ap.add_argument("kind", choices=["real", "emulated"])
    ap.add_argument("--seconds", type=float, default=60.0, help="autopilot seconds to watch")
    args = ap.parse_args()
    tr = Transcript("boot", args.kind)
    tr.window_s = (-1.0, 1e9)  # every frame: first arrivals are printed at the end
    targets.ON_CHANGE = lambda t, what: print(f"{t:7.2f} {what}", flush=True)
    with (
        tempfile.TemporaryDirectory() as tmp,
        targets.target(args.kind, args.flavour, tr, firmware_dir(), Path(tmp)) as c,
    ):
        if c.flavour.is_ardupilot:
            c.request_data_streams(4)
        armed_once = False
        while c.t_s < args.seconds:
            if not armed_once:
                if c.flavour.is_ardupilot:
                    r = c.command(DO_SET_MODE, *c.mode_params("GUIDED"))
                    print(f"{c.t_s:7.2f} GUIDED -> {r}", flush=True)
                if "home" not in c.health:  # as MAVSDK does, until it has one
                    r = c.command(512, 242.0)  # REQUEST_MESSAGE HOME_POSITION
                    print(f"{c.t_s:7.2f} REQUEST_MESSAGE HOME_POSITION -> {r}", flush=True)
                w0 = time.monotonic()
                r = c.command(ARM, 1.0)
                print(f"{c.t_s:7.2f} ARM -> {r} ({time.monotonic() - w0:.1f} s wall)", flush=True)
                if r == 0:
                    armed_once = True
                    print(f"{c.t_s:7.2f} DISARM -> {c.command(ARM, 0.0)}", flush=True)
            c.wait_sim(1.0, 60.0)  # one try per second of autopilot time
    firsts = sorted((st.first_s, name) for name, st in tr.messages.items())
    rates = {n: (st.count - 1) / (st.last_s - st.first_s) for n, st in tr.messages.items()
             if st.count > 2 and st.last_s > st.first_s}  # fmt: skip
    print("rates (per autopilot second):", ", ".join(f"{n} {r:.1f}" for n, r in rates.items()))
    print("first arrivals:", ", ".join(f"{name} {t:.2f}" for t, name in firsts))
    print("first true:", {k: round(v, 2) for k, v in sorted(tr.health.items(), key=lambda x: x[1])})


if __name__ == "__main__":
    main()
