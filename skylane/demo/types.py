"""What several demo modules share: the run's options and its progress report (a leaf).

:class:`DemoOptions` is what ``skylane demo`` asks for; :class:`Progress` is what the
transports and the ``--fast`` mode report to the progress display while they run.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocols.wire.faults import FaultConfig
from skylane.demo.chaos import ChaosStep

ROOT = Path(__file__).resolve().parents[2]


def _examples_dir() -> Path:
    """``examples/`` of the checkout, else the copy a wheel installs under ``share/skylane``."""
    checkout = ROOT / "examples"
    if checkout.is_dir():
        return checkout
    return Path(sys.prefix) / "share" / "skylane" / "examples"


DEFAULT_LINK = _examples_dir() / "paper-link.json"


@dataclass(frozen=True)
class DemoOptions:
    """One demo run (see ``skylane demo --help``; times in simulated seconds or minutes)."""

    minutes: float = 10.0
    speedup: float = 3.0
    out: Path = Path("demo-out")
    per_period: int = 2
    period_s: float = 20.0
    fast: bool = False
    seed: int = 0
    hosts: int = 2
    link_path: Path = DEFAULT_LINK
    rogue_at_s: float | None = None
    swap_at_s: float | None = None
    swap_v_hat_mps: tuple[float, float, float] = (15.0, 0.0, 0.0)
    plots: bool = True
    faults: FaultConfig | None = None  # --loss, --jitter-ms, ...: see skylane.commands.options
    web: str | None = None  # --web [HOST:]PORT: the ground's page (skylane.demo.web)
    #: kill -9 and restart parts during a run through the transports (skylane.demo.chaos)
    chaos: tuple[ChaosStep, ...] = ()
    router: bool = False  # --router: a `skylane router` process is the Zenoh hub
    #: --wind PEAK[@START-END]: gusts on the SITL's physics (sitl.wind.GustConfig fields)
    wind: dict[str, Any] | None = None
    #: --admission: "fixed" (the certified lambda and the requests' kappa) or "adaptive"
    #: (ground.adaptive: also what the traffic shows)
    admission: str = "fixed"

    def plan_extra(self) -> dict[str, Any]:
        """What the plan carries for these options in ``Plan.extra`` (wind, admission)."""
        extra: dict[str, Any] = {"admission": self.admission}
        if self.wind is not None:
            extra["wind"] = dict(self.wind)
        return extra


@dataclass
class Progress:
    """What the progress display shows (updated about 4 times per wall second)."""

    sim_s: float
    duration_s: float
    wall_s: float
    entered: int
    exited: int
    inside: int
    violations: int
    phase: str = "running"


ProgressFn = Callable[[Progress], None]
