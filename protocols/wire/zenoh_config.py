"""The Zenoh configuration of every skylane process, built in one place.

A :class:`ZenohSettings` is what the command line gathers (``--zenoh-connect``,
``--zenoh-listen``, ``--zenoh-config``); :func:`build_config` turns it into a
``zenoh.Config`` with the same rules for the ground, the executors and the demo:

- without a file the mode is the caller's ``default_mode`` (the ground and SITL-side tools
  are peers; an executor that only connects is a ``client`` of the ground, see
  :func:`executor_mode`);
- with a file (TLS and access control, docs/zenoh-security.md) the file is the base: its
  mode and endpoints stand unless endpoints are given, which replace the file's lists;
- multicast scouting is off whatever the file says (tests and fields alike name their peers).

This module does not import zenoh: :func:`build_config` is handed the ``zenoh`` module by
the ``*_io.py`` edge that calls it, so the rules stay testable and pure while the one
function that applies them is shared by every edge.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from protocols.errors import UserError
from protocols.wire.endpoints import EndpointError


class ZenohConfigError(UserError, ValueError):
    """A ``--zenoh-config`` file that cannot be read or that Zenoh refuses."""


@dataclass(frozen=True)
class ZenohSettings:
    """Where a session listens and connects, and the optional config file it starts from.

    Attributes
    ----------
    connect, listen : tuple of str
        Zenoh locators (``tcp/127.0.0.1:7447``); empty: the file's (or none).
    config_file : str or None
        A JSON5 (or JSON, YAML) Zenoh config file, the base of the configuration.
    """

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "connect", tuple(self.connect))
        object.__setattr__(self, "listen", tuple(self.listen))
        for ep in (*self.connect, *self.listen):
            check_locator(ep)

    def inserts(self, default_mode: str) -> list[tuple[str, str]]:
        """The (key, JSON5 value) pairs laid over the file (or over Zenoh's defaults)."""
        out: list[tuple[str, str]] = []
        if self.config_file is None:
            out.append(("mode", json.dumps(default_mode)))
        out.append(("scouting/multicast/enabled", "false"))
        for key, endpoints in (
            ("connect/endpoints", self.connect),
            ("listen/endpoints", self.listen),
        ):
            if endpoints:
                out.append((key, json.dumps(list(endpoints))))
        return out


def executor_mode(settings: ZenohSettings) -> str:
    """An executor's mode without a file: ``client`` when it only connects (to the ground,
    which then routes the other vehicles' states to it: a peer that connects to a peer gets
    that peer's own publications only), ``peer`` when it listens."""
    return "client" if settings.connect and not settings.listen else "peer"


def check_locator(endpoint: str) -> None:
    """Raise :class:`EndpointError` unless ``endpoint`` reads ``PROTOCOL/ADDRESS``."""
    proto, slash, address = endpoint.partition("/")
    if not slash or not proto or not address:
        raise EndpointError(
            f"bad Zenoh endpoint {endpoint!r}: expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447"
        )


def build_config(settings: ZenohSettings, zenoh: Any, *, default_mode: str = "peer") -> Any:
    """A ``zenoh.Config`` for ``settings``; ``zenoh`` is the zenoh module (injected).

    Raises
    ------
    ZenohConfigError
        The config file cannot be read or Zenoh refuses it.
    EndpointError
        Zenoh refuses an endpoint.
    """
    if settings.config_file is None:
        config = zenoh.Config()
    else:
        try:
            config = zenoh.Config.from_file(str(settings.config_file))
        except zenoh.ZError as exc:
            raise ZenohConfigError(
                f"Zenoh config {settings.config_file}: {zenoh_reason(str(exc))}"
            ) from None
    for key, value in settings.inserts(default_mode):
        try:
            config.insert_json5(key, value)
        except zenoh.ZError as exc:
            # the list as Python shows it (['tcp/...']): the message the ground always gave
            shown = json.loads(value)
            raise EndpointError(
                f"bad Zenoh endpoint in {shown}: {zenoh_reason(str(exc))}"
            ) from None
    return config


def config_endpoints(get_json: Callable[[str], str]) -> tuple[list[str], list[str]]:
    """The (listen, connect) endpoints a config holds for its mode (``get_json`` is the
    config's own ``get_json``), for logs and for waiting on one of them."""
    mode = json.loads(get_json("mode")) or "peer"
    out: list[list[str]] = []
    for key in ("listen/endpoints", "connect/endpoints"):
        value = json.loads(get_json(key))
        if isinstance(value, dict):  # per-mode lists: {"router": [...], "peer": [...]}
            value = value.get(mode, [])
        out.append([str(v) for v in value] if isinstance(value, list) else [])
    return out[0], out[1]


def zenoh_reason(message: str) -> str:
    """Zenoh's error message on one line, without its Rust source locations.

    ``message`` is ``str()`` of a ``zenoh.ZError``; every transport prints it in its
    one-line errors.
    """
    text = message
    m = re.search(r'msg: "((?:[^"\\]|\\.)*)"', text)
    if m:
        where = re.search(r"line: (\d+), column: (\d+)", text)
        text = m.group(1).replace('\\"', '"')
        if where:
            text += f" (line {where.group(1)}, column {where.group(2)})"
    else:
        pest = re.search(r"-->\s*(\d+):(\d+)", text)
        expected = re.search(r"=\s*([^\n]+)", text)
        if pest and expected:  # a JSON5 syntax error, drawn over several lines
            text = f"line {pest.group(1)}, column {pest.group(2)}: {expected.group(1)}"
    text = re.sub(r"\s+at /\S+?\.rs:\d+\.?", "", text)
    return " ".join(text.split()).rstrip(".")
