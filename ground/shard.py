"""What one ground shard owns: its links, its name, the tiles it hears, its monitor's rate.

A network is served by one or more ground shards (``skylane ground --links L1,L2``,
docs/deploy.md "Sharding the ground"); each owns a set of links: their broadcast, admission
and monitoring. It hears the vehicle states of the tiles any point within ``margin_m`` of its
links' tubes (entrance and exit boxes included) can be in
(:func:`protocols.wire.cells.tiles_covering_link`, one subscription per tile), the margin being
the largest r* of its links plus 50 m: every neighbour that can act on a vehicle of its links
(within r*) is heard, and a vehicle approaching an entrance is heard before it asks.

Pure: no transport, no clock (the rate gate is given the receive time).
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass

from protocols import Link, Network, link_to_document
from protocols.errors import UserError
from protocols.wire.cells import Tile, cell_of, tile_of, tiles_covering_link

#: added to the largest r* of the owned links: what the shard hears beyond its tubes
HEARING_MARGIN_M = 50.0


class ShardError(UserError):
    """A shard's links cannot be served (unknown, empty, already served): one line."""


@dataclass(frozen=True)
class Shard:
    """One ground shard's share of a network.

    Attributes
    ----------
    name : str
        Its name (``--name``; default the first owned link, or ``ground`` when it owns every
        link): the ``<shard>`` of ``ground/stats/<shard>``.
    links : tuple of str
        The owned link ids, in the network's order.
    every_link : bool
        It owns every link of the network (the unsharded ground).
    margin_m : float
        How far beyond its links' tubes it hears states: max r* of its links + 50 m.
    tiles : frozenset of (int, int)
        The state tiles it subscribes to (protocols.wire.cells).
    """

    name: str
    links: tuple[str, ...]
    every_link: bool
    margin_m: float
    tiles: frozenset[Tile]

    def owns(self, link_id: str) -> bool:
        return link_id in self.links

    def hears(self, lat_deg: float, lon_deg: float) -> bool:
        """Whether a state at this position is in one of the shard's tiles (a state that came
        on the legacy all-vehicles key is ingested only then, like one on a tile key)."""
        try:
            return tile_of(cell_of(lat_deg, lon_deg)) in self.tiles
        except ValueError:  # beyond the latitudes UTM flies at: no tile
            return False

    def unheard(self, lat_deg: float, lon_deg: float) -> bool:
        """A state a shard of some links does not take (the ground of every link takes all)."""
        return not self.every_link and not self.hears(lat_deg, lon_deg)


def shard_of(network: Network, links: Sequence[str] = (), name: str | None = None) -> Shard:
    """The shard serving ``links`` of ``network`` (empty: every link).

    Raises
    ------
    ShardError
        A link id is not in the network (named, with the network's ids), or ``name`` is not
        a usable key chunk.
    """
    ids = list(network.links)
    unknown = [lid for lid in links if lid not in network.links]
    if unknown:
        raise ShardError(
            f"ground: --links: {', '.join(repr(u) for u in unknown)} not in network "
            f"{network.name!r} (its links: {', '.join(ids)})"
        )
    wanted = set(links)
    owned = tuple(lid for lid in ids if lid in wanted) if wanted else tuple(ids)
    every = set(owned) == set(ids)
    shard_name = name or ("ground" if not wanted else owned[0] if owned else "ground")
    if not shard_name or any(c in shard_name for c in "/*$?#") or shard_name.strip() != shard_name:
        raise ShardError(f"ground: --name {shard_name!r}: must be one key chunk (no / * $ ? #)")
    margin = max(network.links[lid].r_star_m for lid in owned) + HEARING_MARGIN_M
    tiles: set[Tile] = set()
    for lid in owned:
        tiles |= _tiles_of(network.links[lid], margin)
    return Shard(shard_name, owned, every, float(margin), frozenset(tiles))


_TILES: dict[tuple[str, float], frozenset[Tile]] = {}


def _tiles_of(link: Link, margin_m: float) -> frozenset[Tile]:
    """tiles_covering_link, remembered by the link's content (it takes ~50 ms a link; a
    ground restarted in one process, a reload and the tests ask again for the same links)."""
    key = (json.dumps(link_to_document(link), sort_keys=True), margin_m)
    if key not in _TILES:
        _TILES[key] = tiles_covering_link(link, margin_m)
    return _TILES[key]


class RateGate:
    """At most ``rate_hz`` states per vehicle into the monitor, by receive time.

    Time is cut into slots of ``1 / rate_hz`` s; the first state of a vehicle in a slot
    passes, the others of that slot are dropped before they are decoded. A vehicle that
    publishes at least ``rate_hz`` thus passes about ``rate_hz`` (at 10 Hz into 5 Hz slots:
    exactly one in two), one that publishes slower passes every state. ``rate_hz`` 0: no gate.
    Thread-safe (Zenoh calls back from several threads).

    Why not Zenoh's own ``downsampling`` interceptor: its budget is per rule, not per key
    (benchmarks/zenoh_downsampling_io.py: two vehicles' keys at 10 Hz under one 2 Hz rule
    got 1.8 Hz together, all of it the first vehicle's), so with one rule per tile a
    vehicle would be starved by its neighbours.
    """

    FORGET_S = 60.0

    def __init__(self, rate_hz: float) -> None:
        if not (rate_hz >= 0.0 and math.isfinite(rate_hz)):
            raise ValueError(f"rate_hz must be >= 0, got {rate_hz!r}")
        self.rate_hz = rate_hz
        self._slot: dict[str, int] = {}
        self._lock = threading.Lock()
        self._pruned_s = -math.inf
        self.dropped = 0

    def admit(self, vehicle: str, rx_s: float) -> bool:
        """Whether the state of ``vehicle`` received at ``rx_s`` goes on to the monitor."""
        if self.rate_hz == 0.0:
            return True
        slot = math.floor(rx_s * self.rate_hz)
        with self._lock:
            if self._slot.get(vehicle) == slot:
                self.dropped += 1
                return False
            self._slot[vehicle] = slot
            if rx_s - self._pruned_s > self.FORGET_S:  # vehicles long gone
                self._pruned_s = rx_s
                oldest = math.floor((rx_s - self.FORGET_S) * self.rate_hz)
                self._slot = {v: s for v, s in self._slot.items() if s >= oldest}
            return True
