"""A Zenoh router: eclipse-zenoh's session opened in ``router`` mode (zenohd's engine).

What ``skylane router`` runs (``skylane/commands/router.py``) and the demo's ``--router``
hub: the configuration is :func:`protocols.wire.zenoh_config.build_config`'s (the same rules
as every other skylane session: a ``--zenoh-config`` file is the base, given endpoints
replace its lists, multicast scouting off) with the mode forced to ``router``. No broker of
our own: Zenoh routes between its clients and peers and, over ``connect`` endpoints, to
other routers (the one-router-per-region mesh of docs/scaling.md).

Zenoh's Python API does not say which port a ``tcp/HOST:0`` listener was given, so the
router's admin space is enabled read-only and its own ``@/<zid>/router`` entry is read
(``locators``, the endpoints it really listens on). Read-only means a remote node may read
that entry (its locators and sessions); under an ACL with ``default_permission: "deny"``
(docs/zenoh-security.md) no rule allows ``@/**``, so only the router's own session can.
"""

from __future__ import annotations

import contextlib
import json
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from protocols.wire.endpoints import EndpointError
from protocols.wire.zenoh_config import (
    ZenohSettings,
    build_config,
    config_endpoints,
    zenoh_reason,
)

log = logging.getLogger("skylane.router")


@dataclass(frozen=True)
class RouterInfo:
    """Who a running router is and where it listens and connects."""

    zid: str
    listen: tuple[str, ...]  # the endpoints it is bound to (a port 0 resolved)
    connect: tuple[str, ...]  # the routers (or peers) it dials


def router_config(settings: ZenohSettings) -> Any:
    """The router's ``zenoh.Config`` (mode ``router`` whatever a file says; admin space on,
    read-only, so that :meth:`Router.info` can read its bound endpoints)."""
    config = build_config(settings, zenoh, default_mode="router")
    file_mode = json.loads(config.get_json("mode"))
    if file_mode not in (None, "router"):
        log.warning("%s says mode %r: opened as a router", settings.config_file, file_mode)
    config.insert_json5("mode", '"router"')
    config.insert_json5("adminspace/enabled", "true")
    config.insert_json5("adminspace/permissions/write", "false")
    return config


class Router:
    """One router session (a context manager); ``on_event(line)`` hears each session that
    opens or closes towards it (a client, a peer or another router)."""

    def __init__(
        self, settings: ZenohSettings, on_event: Callable[[str], None] | None = None
    ) -> None:
        self.settings = settings
        self._config = router_config(settings)
        self._on_event = on_event or (lambda line: log.info("%s", line))
        self._stack = contextlib.ExitStack()
        self.session: Any = None

    def __enter__(self) -> Router:
        try:
            self.session = self._stack.enter_context(zenoh.open(self._config))
        except zenoh.ZError as exc:
            eps = ", ".join([*self.settings.listen, *self.settings.connect])
            where = f" with config {self.settings.config_file}" if self.settings.config_file else ""
            where += f" on {eps}" if eps else ""
            raise EndpointError(
                f"cannot open the Zenoh router{where}: {zenoh_reason(str(exc))}"
            ) from None
        listener = self.session.info.declare_transport_events_listener(
            self._transport_event, history=True
        )
        self._stack.callback(lambda: _quietly(listener.undeclare))
        return self

    def __exit__(self, *_exc: object) -> None:
        self._stack.close()
        self.session = None

    def _transport_event(self, event: Any) -> None:
        try:
            t = event.transport
            what = "opened" if event.kind == zenoh.SampleKind.PUT else "closed"
            self._on_event(f"session {what}: {str(t.whatami).lower()} {t.zid}")
        except Exception:  # a callback on a Zenoh thread must not raise
            log.exception("transport event")

    def info(self, timeout_s: float = 2.0) -> RouterInfo:
        """Its id and endpoints: the bound ones from its admin space (the configured ones
        if the admin space does not answer)."""
        zid = str(self.session.info.zid())
        configured, connect = config_endpoints(self._config.get_json)
        bound: list[str] = []
        for reply in self.session.get(f"@/{zid}/router", timeout=timeout_s):
            if reply.ok is None:
                continue
            with contextlib.suppress(ValueError, AttributeError, TypeError):
                doc = json.loads(reply.ok.payload.to_bytes())
                bound = [str(x) for x in doc.get("locators", [])]
        return RouterInfo(zid, tuple(bound or configured), tuple(connect))

    def links(self) -> list[tuple[str, str]]:
        """The open transports: (what the other end is, its Zenoh id)."""
        return [(str(t.whatami).lower(), str(t.zid)) for t in self.session.info.transports()]


def _quietly(fn: Callable[[], Any]) -> None:
    with contextlib.suppress(zenoh.ZError):
        fn()
