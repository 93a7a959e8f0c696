"""A ground station's live picture for the web map: its scene and, when asked, a frame.

:class:`StationPicture` is what ``skylane ground --web`` and ``skylane demo --web`` serve
(:mod:`ground.web.server_io` asks it for a frame at the push rate) and what the demo records
(:mod:`ground.web.recording`). No transport, no clock of its own: the frame's time is the
monitor's last tick.
"""

from __future__ import annotations

from typing import Any

from protocols import Network

from ..station import GroundStation
from .frame import build_frame
from .scene import build_scene, network_origin


class StationPicture:
    """Scene and frames of one :class:`~ground.station.GroundStation`.

    Parameters
    ----------
    station : GroundStation
    tiles : str, optional
        A base-map tile URL template for the page (none is fetched without one).
    extra : dict, optional
        More fields for the scene (the demo's run epoch, say).
    """

    def __init__(
        self,
        station: GroundStation,
        *,
        tiles: str | None = None,
        extra: dict[str, Any] | None = None,
    ) -> None:
        self.station = station
        self.tiles = tiles
        self.extra = dict(extra or {})
        self._seq = 0
        self._scene: dict[str, Any] | None = None
        self.scene_versions: dict[str, int] = {}

    def _network(self) -> Network:
        links = self.station.broadcaster.links
        return Network(name=self.station.name, links=dict(links), document={})

    def _key_id(self) -> str | None:
        signer = self.station.broadcaster.signer
        return None if signer is None else signer.key_id

    def _c_star(self) -> dict[str, float]:
        links = self.station.broadcaster.links
        return {lid: self.station.constants(link)[0] for lid, link in links.items()}

    def scene(self) -> dict[str, Any]:
        """The scene (rebuilt when a link's version changed: a swap or a reload)."""
        versions = {lid: lk.version for lid, lk in self.station.broadcaster.links.items()}
        if self._scene is None or versions != self.scene_versions:
            self._scene = build_scene(
                self._network(),
                c_star=self._c_star(),
                key_id=self._key_id(),
                tiles=self.tiles,
                extra={**self.extra, "versions": versions},
            )
            self.scene_versions = versions
        return self._scene

    def frame(self) -> dict[str, Any]:
        """The picture now, as one ``skylane.web.frame/1`` document."""
        snapshot, states = self.station.picture()
        self._seq += 1
        doc = build_frame(
            snapshot,
            states,
            network_origin(self._network()),
            c_star=self._c_star(),
            entries=self.station.upcoming_entries(),
            key_id=self._key_id(),
            seq=self._seq,
        )
        doc["scene_versions"] = self.scene_versions or None
        return doc
