"""The live view renders links, vehicles, min separation, entries and alerts."""

from __future__ import annotations

import numpy as np
from ground_testkit import state_of
from rich.console import Console

from ground.monitor import Monitor
from ground.view import render


def test_view_shows_links_vehicles_separation_and_alerts(paper_link, clock) -> None:
    mon = Monitor({paper_link.link_id: paper_link})
    v = paper_link.v_hat_mps
    for i, q in enumerate(([100.0, 0.0, 0.0], [100.0, 1.25, 0.0])):
        mon.ingest(state_of(paper_link, f"uav{i}", np.array(q), v, clock.t, 0), clock.t)
    mon.tick(clock.t)
    console = Console(record=True, width=160)
    console.print(
        render(
            mon.snapshot(),
            "purdue-demo",
            "listen tcp/127.0.0.1:7447",
            {"L1": [(clock.t + 20.0, ("uav9",))]},
        )
    )
    text = console.export_text()
    for needle in ("L1", "uav0", "uav1", "1.25", "separation", "rogue", "+20 s uav9"):
        assert needle in text
