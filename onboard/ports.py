"""The runner's two sides as typed ports: what :class:`onboard.runner.Runner` needs of each.

:class:`MavlinkPort` is the autopilot side (``onboard.autopilot.mavlink_io.MavlinkLink``, a
real link or one whose frames go to memory), :class:`ZenohPort` the ground and neighbours
side (``onboard.zenoh_io.ZenohIO``, or an in-memory bus in a lockstep run: the demo's fast
mode and the tests, ``skylane.lockstep``). Both are ``typing.Protocol``s, so a stand-in is
checked by its shape, with no inheritance and no ``type: ignore``.
"""

from __future__ import annotations

import asyncio
from collections.abc import Sequence
from typing import NamedTuple, Protocol

from onboard.autopilot.commands import AutopilotCommand
from onboard.autopilot.telemetry import TelemetryStore
from onboard.types import AdmissionRequest, Alert, NeighbourObservation, ProtocolOffer
from protocols.wire.endpoints import Endpoint
from protocols.wire.state import VehicleState


class ZenohInbox(NamedTuple):
    """What arrived over Zenoh since the last drain.

    Attributes
    ----------
    protocols : list of ProtocolOffer
        Protocol documents, in arrival order.
    neighbours : list of NeighbourObservation
        Other vehicles' states as sightings.
    route : tuple of str or None
        The latest route, None if none arrived.
    seen_s : float or None
        When the source last showed it is alive (executor clock, s), None if never.
    """

    protocols: list[ProtocolOffer]
    neighbours: list[NeighbourObservation]
    route: tuple[str, ...] | None
    seen_s: float | None


class MavlinkPort(Protocol):
    """The autopilot side: decoded telemetry in, typed commands out."""

    @property
    def endpoint(self) -> Endpoint:
        """Where the autopilot is (for log lines and errors)."""
        ...

    @property
    def store(self) -> TelemetryStore:
        """Latest telemetry, and the sightings and ACKs since the last drain."""
        ...

    @property
    def position_event(self) -> asyncio.Event:
        """Set at each new GLOBAL_POSITION_INT (the runner steps on it)."""
        ...

    def send_command(self, cmd: AutopilotCommand) -> None:
        """Send one command to the autopilot."""
        ...

    def send_heartbeat(self) -> None:
        """Send our HEARTBEAT (once a second)."""
        ...


class ZenohPort(Protocol):
    """The ground and neighbours side: protocols, route, grants and states in; own state,
    alerts and admission requests out."""

    def drain(self) -> ZenohInbox:
        """What arrived since the last drain."""
        ...

    def granted(self, now_unix_s: float) -> frozenset[str]:
        """Links whose granted entry slot has begun at ``now_unix_s``."""
        ...

    def watch_links(self, link_ids: Sequence[str]) -> None:
        """Follow these links' protocols (subscribe, and get the current version)."""
        ...

    def publish_state(self, state: VehicleState) -> None:
        """Publish own state."""
        ...

    def publish_alert(self, alert: Alert) -> None:
        """Publish an alert."""
        ...

    def request_admission(self, request: AdmissionRequest) -> None:
        """Ask the ground for an entry slot."""
        ...
