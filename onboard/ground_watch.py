"""The ground as an executor sees it: the route it sends, and whether its route's shards are
up (pure).

:func:`parse_route` reads the operator's route (``skylane.route/1``, the ground's format).

A sharded ground (``skylane ground --links ...``) holds one Zenoh liveliness token per link
it serves, ``skylane/<net>/ground/link/<link>``. For an executor the ground is *up* while
every link of its route is held (before it has a route: while any link is), so killing one
shard is noticed only by the aircraft whose routes use that shard's links.

An older ground holds only ``skylane/<net>/ground/alive``: until the first link token is
seen, that token decides, as before. Once a link token has been seen the ground is a
sharded one, and ``ground/alive`` (which every shard also holds for one release, for older
executors) is ignored: it would stay up while the shard of this route is gone.

:class:`GroundWatch` is fed the tokens' appearances and disappearances and the route by the
Zenoh edge (``onboard.zenoh_io``, under its lock) and answers what the runner passes the
executor as the ``ground`` source: when the ground was last up.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field


def parse_route(
    payload: bytes, network: str | None = None, vehicle: str | None = None
) -> tuple[str, ...] | str:
    """A route: ``skylane.route/1`` ``{"network", "vehicle", "links": [...]}`` (the ground's
    format) or a bare JSON list of link ids. Returns the link ids, or why not."""
    try:
        doc = json.loads(payload)
    except (UnicodeDecodeError, ValueError) as exc:
        return f"route is not JSON: {exc}"
    if isinstance(doc, dict):
        for key, mine in (("network", network), ("vehicle", vehicle)):
            if mine is not None and key in doc and doc[key] != mine:
                return f"route is for {key} {doc[key]!r}, not {mine!r}"
    links = doc.get("links") if isinstance(doc, dict) else doc
    if not isinstance(links, list) or not links or not all(isinstance(x, str) and x for x in links):
        return 'route must be a non-empty JSON list of link ids (or {"links": [...]})'
    return tuple(links)


@dataclass
class GroundWatch:
    """The ground's liveliness as this vehicle needs it (mutable; the caller locks).

    Attributes
    ----------
    held : set of str
        Links whose shard's token is present.
    sharded : bool
        A link token has been seen (the ``ground/alive`` token is then ignored).
    alive : bool or None
        The ``ground/alive`` token (None: never seen).
    route : tuple of str
        The links whose shards must be up (empty: any link).
    last_up_s : float or None
        When the ground was last known up (None: never).
    """

    held: set[str] = field(default_factory=set)
    sharded: bool = False
    alive: bool | None = None
    route: tuple[str, ...] = ()
    last_up_s: float | None = None

    def up(self) -> bool | None:
        """Up now (None: no ground ever seen)."""
        if self.sharded:
            if self.route:
                return all(link in self.held for link in self.route)
            return bool(self.held)
        return self.alive

    def missing(self) -> tuple[str, ...]:
        """The route's links no shard holds now (for log lines)."""
        return tuple(link for link in self.route if link not in self.held)

    def _change(self, before: bool | None, now_s: float) -> tuple[bool | None, bool | None]:
        after = self.up()
        if before or after:  # up until now, or up from now
            self.last_up_s = now_s
        return before, after

    def link(self, link_id: str, up: bool, now_s: float) -> tuple[bool | None, bool | None]:
        """A shard's link token appeared (``up``) or went. Returns (up before, up now);
        ``(False, True)``: the ground came back (the edge asks for protocols and route again)."""
        before = self.up()
        self.sharded = True
        if up:
            self.held.add(link_id)
        else:
            self.held.discard(link_id)
        return self._change(before, now_s)

    def ground_alive(self, up: bool, now_s: float) -> tuple[bool | None, bool | None]:
        """The ``ground/alive`` token appeared or went (as :meth:`link`)."""
        before = self.up()
        self.alive = up
        return self._change(before, now_s)

    def follow(self, route: tuple[str, ...], now_s: float) -> tuple[bool | None, bool | None]:
        """The vehicle's route is now ``route`` (as :meth:`link`)."""
        before = self.up()
        self.route = route
        return self._change(before, now_s)

    def seen_s(self, now_s: float) -> float | None:
        """``now_s`` while up, else when last up; None if never up."""
        if self.up():
            self.last_up_s = now_s
        return self.last_up_s
