"""Zenoh key expressions of design.md section 4, built in one place (ground, vehicles, demo).

Pure string building: the transports (``ground.zenoh_io``, ``onboard.zenoh_io``) and the demo
use these, so a key has one spelling everywhere. Every name that goes into a key has already
been checked against the schema's name pattern (no ``/``, ``*``, ``$``, ``?``, ``#``), so
plain string formatting is safe here.
"""

from __future__ import annotations

PREFIX = "skylane"


def protocol_key(net: str, link_id: str) -> str:
    """``skylane/<net>/link/<link>/protocol``: a link's protocol document (put and get)."""
    return f"{PREFIX}/{net}/link/{link_id}/protocol"


def protocols_selector(net: str) -> str:
    """What a late joiner ``get``s to receive every link's current protocol."""
    return f"{PREFIX}/{net}/link/*/protocol"


def route_key(net: str, vehicle: str) -> str:
    """``skylane/<net>/route/<vehicle>``: the operator's link sequence for a vehicle."""
    return f"{PREFIX}/{net}/route/{vehicle}"


def routes_selector(net: str) -> str:
    return f"{PREFIX}/{net}/route/*"


def state_key(net: str, vehicle: str) -> str:
    """``skylane/<net>/vehicle/<vehicle>/state``: a vehicle's published state."""
    return f"{PREFIX}/{net}/vehicle/{vehicle}/state"


def states_selector(net: str) -> str:
    return f"{PREFIX}/{net}/vehicle/*/state"


def admission_key(net: str, link_id: str) -> str:
    """``skylane/<net>/admission/<link>``: entry requests (get) and grants (reply)."""
    return f"{PREFIX}/{net}/admission/{link_id}"


def admissions_selector(net: str) -> str:
    return f"{PREFIX}/{net}/admission/*"


def alert_key(net: str, kind: str, vehicle: str) -> str:
    """``skylane/<net>/alert/<kind>/<vehicle>``: one monitor alert."""
    return f"{PREFIX}/{net}/alert/{kind}/{vehicle}"


def alerts_selector(net: str) -> str:
    return f"{PREFIX}/{net}/alert/**"


def alive_key(net: str, vehicle: str) -> str:
    """``skylane/<net>/alive/<vehicle>``: a vehicle's liveliness token."""
    return f"{PREFIX}/{net}/alive/{vehicle}"


def alives_selector(net: str) -> str:
    return f"{PREFIX}/{net}/alive/*"


def swap_key(net: str, link_id: str) -> str:
    """``skylane/<net>/ground/swap/<link>``: operator's protocol swap, a query to the ground.

    Not in design.md section 4: it is the operator's channel to a running ground station, the
    payload is the new link document and the reply says which version went out (or why not).
    """
    return f"{PREFIX}/{net}/ground/swap/{link_id}"


def swaps_selector(net: str) -> str:
    return f"{PREFIX}/{net}/ground/swap/*"


def route_command_key(net: str, vehicle: str) -> str:
    """``skylane/<net>/ground/route/<vehicle>``: operator's route assignment (a query)."""
    return f"{PREFIX}/{net}/ground/route/{vehicle}"


def route_commands_selector(net: str) -> str:
    return f"{PREFIX}/{net}/ground/route/*"


def last_segment(key: str, index: int) -> str:
    """The ``index``-th ``/``-separated chunk of a concrete key (negative counts from the end)."""
    return str(key).split("/")[index]
