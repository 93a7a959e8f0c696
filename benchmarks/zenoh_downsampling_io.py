"""Is Zenoh's downsampling budget per key or per rule? (issue 16 item 3, spec B).

Two peers on tcp/127.0.0.1 (scouting off): a subscriber whose session has one ingress
``downsampling`` rule ``skylane/<net>/vehicle/*/state`` at ``--rule-hz``, and a publisher
putting ``--vehicles`` vehicles' keys under that rule at ``--rate-hz`` each for
``--seconds``. Printed: per vehicle, the states received per second, and their sum.

If the budget is per key, every vehicle gets about ``--rule-hz``; if it is per rule, they
get about ``--rule-hz`` together. Run:
``.venv/bin/python benchmarks/zenoh_downsampling_io.py --vehicles 2 --rate-hz 10 --rule-hz 2``.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from loopback import free_port  # noqa: E402

from protocols.wire.zenoh_config import ZenohSettings, build_config  # noqa: E402

NET = "bench"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=2)
    ap.add_argument("--rate-hz", type=float, default=10.0)
    ap.add_argument("--rule-hz", type=float, default=2.0)
    ap.add_argument("--seconds", type=float, default=5.0)
    args = ap.parse_args()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sub_conf = build_config(ZenohSettings(listen=(endpoint,)), zenoh)
    selector = f"skylane/{NET}/vehicle/*/state"
    rule = [{"flows": ["ingress"], "messages": ["put"],
             "rules": [{"key_expr": selector, "freq": args.rule_hz}]}]  # fmt: skip
    sub_conf.insert_json5("downsampling", json.dumps(rule))
    counts: Counter[str] = Counter()
    lock = threading.Lock()
    window = [0.0, 0.0]

    def on_sample(sample: zenoh.Sample) -> None:
        now = time.time()
        if window[0] <= now <= window[1]:
            with lock:
                counts[str(sample.key_expr).split("/")[3]] += 1

    with zenoh.open(sub_conf) as sub_session:
        sub = sub_session.declare_subscriber(selector, on_sample)
        pub_conf = build_config(ZenohSettings(connect=(endpoint,)), zenoh)
        with zenoh.open(pub_conf) as pub_session:
            ids = [f"v{k}" for k in range(args.vehicles)]
            pubs = [pub_session.declare_publisher(f"skylane/{NET}/vehicle/{v}/state") for v in ids]
            time.sleep(1.0)  # a benchmark's warm-up, not a test: declarations propagate
            start = time.time()
            window[:] = [start + 0.5, start + 0.5 + args.seconds]
            period = 1.0 / args.rate_hz
            k = 0
            while time.time() < window[1] + 0.2:
                for n, pub in enumerate(pubs):
                    pub.put(json.dumps({"v": ids[n], "seq": k}))
                k += 1
                delay = start + k * period - time.time()
                if delay > 0:
                    time.sleep(delay)
        sub.undeclare()
    total = sum(counts.values())
    version = importlib.metadata.version("eclipse-zenoh")
    print(f"eclipse-zenoh {version}: "
          f"{args.vehicles} keys at {args.rate_hz:g} Hz each under one rule at "
          f"{args.rule_hz:g} Hz, {args.seconds:g} s")  # fmt: skip
    for v in ids:
        print(f"  {v}: {counts[v] / args.seconds:.2f} Hz received")
    print(f"  all keys together: {total / args.seconds:.2f} Hz")
    per_key = all(abs(counts[v] / args.seconds - args.rule_hz) < 0.5 * args.rule_hz for v in ids)
    print("budget: " + ("per key" if per_key else "per rule (or other)"))


if __name__ == "__main__":
    main()
