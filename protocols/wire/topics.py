"""Zenoh key expressions of design.md section 4, built in one place (ground, vehicles, demo).

Pure string building: the transports (``ground.zenoh_io``, ``onboard.zenoh_io``) and the demo
use these, so a key has one spelling everywhere. Every name that goes into a key has already
been checked against the schema's name pattern (no ``/``, ``*``, ``$``, ``?``, ``#``), so
plain string formatting is safe here.

Each kind of key is one :class:`Topic` (its template under ``skylane/<net>/``); the functions
below are its ``key`` and ``selector``, named as every caller knows them.
"""

from __future__ import annotations

from dataclasses import dataclass

PREFIX = "skylane"


@dataclass(frozen=True)
class Topic:
    """A kind of key: ``template`` after ``skylane/<net>/``, ``{}`` where a name goes.

    Attributes
    ----------
    template : str
        E.g. ``"link/{}/protocol"``; ``{}`` are filled in order (link, vehicle, kind...).
    wildcard : str
        What the selector puts for the names: ``*`` (one chunk each) or ``**`` (the rest).
    """

    template: str
    wildcard: str = "*"

    def key(self, net: str, *names: str) -> str:
        """The concrete key of ``names`` in network ``net``."""
        return f"{PREFIX}/{net}/" + self.template.format(*names)

    def selector(self, net: str) -> str:
        """Every key of this kind in ``net`` (what a subscriber, queryable or late joiner uses)."""
        if self.wildcard == "**":
            return f"{PREFIX}/{net}/" + self.template.split("{}")[0] + "**"
        return self.key(net, *["*"] * self.template.count("{}"))


#: ``skylane/<net>/link/<link>/protocol``: a link's protocol document (put and get)
PROTOCOL = Topic("link/{}/protocol")
#: ``skylane/<net>/link/<link>/certificate``: the certificate the protocol was analysed in
#: (a ``skylane.certificate-ref/1`` object, protocols/wire/certificate.py; put and get)
CERTIFICATE = Topic("link/{}/certificate")
#: ``skylane/<net>/route/<vehicle>``: the operator's link sequence for a vehicle
ROUTE = Topic("route/{}")
#: ``skylane/<net>/vehicle/<vehicle>/state``: a vehicle's published state
STATE = Topic("vehicle/{}/state")
#: ``skylane/<net>/admission/<link>``: entry requests (get) and grants (reply)
ADMISSION = Topic("admission/{}")
#: ``skylane/<net>/alert/<kind>/<vehicle>``: one monitor alert
ALERT = Topic("alert/{}/{}", wildcard="**")
#: ``skylane/<net>/alive/<vehicle>``: a vehicle's liveliness token
ALIVE = Topic("alive/{}")
#: ``skylane/<net>/ground/swap/<link>``: the operator's protocol swap, a query to the ground.
#: Not in design.md section 4: it is the operator's channel to a running ground station, the
#: payload is the new link document and the reply says which version went out (or why not).
SWAP = Topic("ground/swap/{}")
#: ``skylane/<net>/ground/route/<vehicle>``: the operator's route assignment (a query)
ROUTE_COMMAND = Topic("ground/route/{}")
#: ``skylane/<net>/ground/alive``: the ground's liveliness token (executors see it go and
#: come back: a ground outage, then a late-joiner resynchronisation)
GROUND_ALIVE = Topic("ground/alive")
#: ``skylane/<net>/state/<tile>/<cell>/<vehicle>``: a vehicle's published state, keyed by
#: where it is (protocols/wire/cells.py: the tile and cell chunks of its position), so that
#: a subscriber names only the neighbourhood it needs. Publishers also put the legacy
#: :data:`STATE` key for one release.
CELL_STATE = Topic("state/{}/{}/{}")
#: ``skylane/<net>/ground/link/<link>``: the liveliness token of the ground shard that owns
#: ``link`` (held while the shard runs; executors watch the links of their route)
GROUND_LINK = Topic("ground/link/{}")
#: ``skylane/<net>/ground/stats/<shard>``: a ground shard's load, a JSON object each second
GROUND_STATS = Topic("ground/stats/{}")

protocol_key, protocols_selector = PROTOCOL.key, PROTOCOL.selector
certificate_key, certificates_selector = CERTIFICATE.key, CERTIFICATE.selector
route_key, routes_selector = ROUTE.key, ROUTE.selector
state_key, states_selector = STATE.key, STATE.selector
admission_key, admissions_selector = ADMISSION.key, ADMISSION.selector
alert_key, alerts_selector = ALERT.key, ALERT.selector
alive_key, alives_selector = ALIVE.key, ALIVE.selector
swap_key, swaps_selector = SWAP.key, SWAP.selector
route_command_key, route_commands_selector = ROUTE_COMMAND.key, ROUTE_COMMAND.selector
ground_link_key, ground_links_selector = GROUND_LINK.key, GROUND_LINK.selector
ground_stats_key, ground_stats_selector = GROUND_STATS.key, GROUND_STATS.selector


def cell_state_key(net: str, tile: str, cell: str, vehicle: str) -> str:
    """``skylane/<net>/state/<tile>/<cell>/<vehicle>`` from the chunks of
    :func:`protocols.wire.cells.tile_chunk` and :func:`~protocols.wire.cells.cell_chunk`."""
    return CELL_STATE.key(net, tile, cell, vehicle)


def cell_states_selector(net: str, tile: str, cell: str) -> str:
    """``skylane/<net>/state/<tile>/<cell>/*``: every vehicle's state in one cell (an
    executor declares one subscriber per cell of its neighbourhood)."""
    return CELL_STATE.key(net, tile, cell, "*")


def tile_states_selector(net: str, tile: str) -> str:
    """``skylane/<net>/state/<tile>/*/*``: every vehicle's state in one tile (a ground
    shard's subscription, one per tile its links can reach)."""
    return CELL_STATE.key(net, tile, "*", "*")


def cell_states_all_selector(net: str) -> str:
    """``skylane/<net>/state/*/*/*``: every cell-keyed state of the network (a recorder's)."""
    return CELL_STATE.selector(net)


def last_segment(key: str, index: int) -> str:
    """The ``index``-th ``/``-separated chunk of a concrete key (negative counts from the end)."""
    return str(key).split("/")[index]
