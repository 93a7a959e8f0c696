"""What a Zenoh sample costs a Python subscriber, by how its callback is declared.

A ground shard subscribes one key expression per tile (issue 16), and zenoh-python runs a
plain Python callable through a channel and a thread of its own per subscriber
(``zenoh.handlers.Callback(f, indirect=True)``, the default); ``indirect=False`` calls it on
Zenoh's own runtime thread. This measures the subscriber process's CPU per sample both ways:
a publisher process (a peer on 127.0.0.1) puts ``--rate`` states per second spread over
``--keys`` keys, each a real ``skylane.state/1`` payload, and the subscriber (a peer that
listens) decodes each one with ``protocols.wire.state.decode``, as the ground does. Printed:
samples received, CPU s per sample, and the ratio of the two ways (plain / direct).

Run: ``.venv/bin/python benchmarks/zenoh_callbacks_io.py [--rate 5000] [--keys 16]
[--seconds 5]``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import zenoh  # noqa: E402
from loopback import free_port  # noqa: E402

from protocols.wire.state import VehicleState, decode  # noqa: E402


def _config(listen: str | None = None, connect: str | None = None) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    conf.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    return conf


def _payload(k: int) -> bytes:
    return VehicleState(
        vehicle=f"v{k}", network="bench", link="L1", state="FOLLOWING", mode="GUIDED",
        t_unix_s=1765600000.25, lat_deg=40.4237, lon_deg=-86.9212, alt_m=230.0,
        vel_ned_mps=(0.0, 10.0, 0.0), q_link_m=(120.5, -3.2, 0.4), p_link_mps=(10.0, 0.0, 0.0),
        seq=k,
    ).encode()  # fmt: skip


def _publish(endpoint: str, rate: float, keys: int, seconds: float, ready: object) -> None:
    session = zenoh.open(_config(connect=endpoint))
    try:
        pubs = [session.declare_publisher(f"bench/state/{t}") for t in range(keys)]
        payloads = [_payload(k) for k in range(1000)]
        ready.wait(10)  # type: ignore[attr-defined]
        period = 1.0 / rate
        t0 = time.monotonic()
        n = 0
        while (now := time.monotonic()) - t0 < seconds:
            due = int((now - t0) / period)
            while n < due:
                pubs[n % keys].put(payloads[n % len(payloads)])
                n += 1
            time.sleep(0.001)
    finally:
        session.close()


def measure(direct: bool, rate: float, keys: int, seconds: float, port: int) -> tuple[int, float]:
    """(samples, subscriber CPU s per sample) for one way of declaring the callbacks."""
    endpoint = f"tcp/127.0.0.1:{port}"
    session = zenoh.open(_config(listen=endpoint))
    count = [0]
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        decode(sample.payload.to_bytes())
        with lock:
            count[0] += 1

    handler = zenoh.handlers.Callback(on_sample, indirect=False) if direct else on_sample
    subs = [session.declare_subscriber(f"bench/state/{t}", handler) for t in range(keys)]
    ctx = multiprocessing.get_context("spawn")
    ready = ctx.Event()
    proc = ctx.Process(target=_publish, args=(endpoint, rate, keys, seconds, ready))
    proc.start()
    time.sleep(1.0)  # the publisher's session connects (a benchmark, not a test)
    cpu0 = time.process_time()
    ready.set()
    proc.join(seconds + 30)
    time.sleep(0.5)  # the last samples in flight
    cpu = time.process_time() - cpu0
    for s in subs:
        s.undeclare()
    session.close()
    return count[0], cpu / max(count[0], 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=5000.0, help="samples per second (5000)")
    ap.add_argument("--keys", type=int, default=16, help="subscribers / keys (16)")
    ap.add_argument("--seconds", type=float, default=5.0, help="publishing time (5)")
    args = ap.parse_args()
    sent = int(args.rate * args.seconds)
    results = {}
    for direct in (False, True):
        n, per = measure(direct, args.rate, args.keys, args.seconds, free_port())
        name = "Callback(indirect=False)" if direct else "plain callable (a thread each)"
        results[direct] = per
        print(f"{name:32s} {n}/{sent} samples, {per * 1e6:.1f} us CPU per sample")
    print(f"plain / direct CPU per sample: {results[False] / results[True]:.2f}x")


if __name__ == "__main__":
    main()
