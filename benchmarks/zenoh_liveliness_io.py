"""How soon a freshly opened Zenoh session sees the liveliness tokens its router holds.

A ground shard asks ``liveliness().get("skylane/<net>/ground/link/*")`` at start to refuse a
link another shard serves (ground/zenoh_io.claim_links). Here: one router and one peer holding
a token, all on tcp/127.0.0.1; ``--sessions`` times a new peer opens and ``get``s in a loop
until the token comes. Printed: how many first ``get``s answered nothing, and the time from
the end of open to the first answer (median, max). Run:
``.venv/bin/python benchmarks/zenoh_liveliness_io.py --sessions 30``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from loopback import free_port  # noqa: E402

from protocols.wire.zenoh_config import ZenohSettings, build_config  # noqa: E402

KEY = "skylane/bench/ground/link/L1"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=30)
    args = ap.parse_args()
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(build_config(ZenohSettings(listen=(ep,)), zenoh, default_mode="router"))
    holder = zenoh.open(build_config(ZenohSettings(connect=(ep,)), zenoh))
    token = holder.liveliness().declare_token(KEY)
    time.sleep(0.5)  # a benchmark's warm-up: the holder's token reaches the router
    first_empty = 0
    delays_ms: list[float] = []
    for _ in range(args.sessions):
        with zenoh.open(build_config(ZenohSettings(connect=(ep,)), zenoh)) as s:
            t0 = time.perf_counter()
            tries = 0
            while time.perf_counter() - t0 < 2.0:
                tries += 1
                if any(r.ok is not None for r in s.liveliness().get(KEY, timeout=1.0)):
                    break
            delays_ms.append((time.perf_counter() - t0) * 1e3)
            first_empty += tries > 1
    token.undeclare()
    holder.close()
    router.close()
    print(f"{args.sessions} fresh sessions: {first_empty} first get(s) answered nothing; "
          f"open returned to first answer median {statistics.median(delays_ms):.1f} ms, "
          f"max {max(delays_ms):.1f} ms")  # fmt: skip


if __name__ == "__main__":
    main()
