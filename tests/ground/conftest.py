"""Fixtures of the ground tests: links, a state factory, free ports, a running ground."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import Any

import pytest
from ground_testkit import EXAMPLES, FakeClock, free_port, link_from, paper_doc

from protocols import Link, Network


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def paper_link() -> Link:
    return link_from(paper_doc())


@pytest.fixture
def demo_network() -> Network:
    from ground.network import load_network_file

    return load_network_file(EXAMPLES / "network-demo.json")


class RunningGround:
    def __init__(self, station: Any, endpoint: str, session: Any, node: Any) -> None:
        self.station, self.endpoint, self.session, self.node = station, endpoint, session, node


@pytest.fixture
def running_ground(demo_network: Network) -> Iterator[RunningGround]:
    """A ground station for examples/network-demo.json on a free loopback port."""
    import time

    from ground.station import GroundStation
    from ground.zenoh_io import GroundNode, open_session
    from protocols.wire.zenoh_config import ZenohSettings

    station = GroundStation(
        demo_network, clock=time.time, lambda_for=lambda link: 2.0, c_star_for=lambda link: 8.0
    )
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    stop = threading.Event()
    with open_session(ZenohSettings(listen=[endpoint])) as session:
        try:
            with GroundNode(station, session) as node:
                thread = threading.Thread(target=node.run, args=(stop, 0.05), daemon=True)
                thread.start()
                yield RunningGround(station, endpoint, session, node)
                stop.set()
                thread.join(5.0)
        finally:
            stop.set()


@pytest.fixture
def client(running_ground: RunningGround) -> Iterator[Any]:
    from ground.zenoh_io import open_session
    from protocols.wire.zenoh_config import ZenohSettings

    with open_session(ZenohSettings(connect=[running_ground.endpoint])) as session:
        yield session
