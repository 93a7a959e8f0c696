"""``skylane ground ARGS`` for the city run, with every fleet vehicle admitted into every link.

The command itself (skylane.cli.main, the same process ``python -m skylane ground`` runs),
with one change made before it starts: the monitor's admission verdict
(``ground.monitor.core.admitted``) holds every vehicle whose id starts with ``--admitted-prefix``
(default ``v``: the fast-path fleet of benchmarks/city_fleet_io.py) as granted into the link
it is inside, as if it had asked the admission service at its entrance (what
benchmarks/ground_monitor.py does with ``Monitor.authorise``). So a city run measures
admitted traffic, the steady state, and not the alert storm of ten thousand vehicles that
never asked (benchmarks/city.py ``--unadmitted`` runs the plain command and shows that one).
Any other vehicle (the injected breach pairs ``x<k>a/b``) is judged as usual.

Run: ``python benchmarks/city_shard.py [--admitted-prefix P] GROUND-ARGS...``.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import ground.monitor.core as monitor_core  # noqa: E402
from skylane.cli import main  # noqa: E402


def admit_prefix(prefix: str) -> None:
    """Make the monitor hold every vehicle named ``prefix...`` as admitted where it is."""
    judged = monitor_core.admitted  # the name core.py calls; an AttributeError if it moved

    def admitted(vid: str, *args: Any, **kwargs: Any) -> Any:
        return None if vid.startswith(prefix) else judged(vid, *args, **kwargs)

    monitor_core.admitted = admitted  # type: ignore[assignment]


if __name__ == "__main__":
    argv = sys.argv[1:]
    prefix = "v"
    if argv[:1] == ["--admitted-prefix"]:
        prefix, argv = argv[1], argv[2:]
    admit_prefix(prefix)
    sys.exit(main(["ground", *argv]))
