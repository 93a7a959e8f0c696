"""The web map's ``[HOST:]PORT`` address: parsed, and whether it stays on this machine."""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass

from protocols.errors import UserError

DEFAULT_HOST = "127.0.0.1"


class WebError(UserError):
    """A bad ``--web`` address, or the web map cannot be served there (one line, exit 2)."""


@dataclass(frozen=True)
class WebAddress:
    """Where the web map listens (port 0: any free port, the bound one is logged)."""

    host: str
    port: int

    @property
    def loopback(self) -> bool:
        """Whether only this machine can reach it (127.0.0.0/8, ::1, localhost)."""
        if self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False

    def url(self, port: int | None = None) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port if port is None else port}/"


def parse_web_address(text: str) -> WebAddress:
    """``PORT``, ``HOST:PORT`` or ``[IPv6]:PORT``; the host defaults to 127.0.0.1.

    Raises
    ------
    WebError
        Naming what is wrong with ``text``.
    """
    raw = text.strip()
    host, port_text = DEFAULT_HOST, raw
    if raw.startswith("["):
        end = raw.find("]")
        if end < 0 or raw[end + 1 : end + 2] != ":":
            raise WebError(f"--web {text!r}: expected [IPv6]:PORT")
        host, port_text = raw[1:end], raw[end + 2 :]
    elif ":" in raw:
        host, port_text = raw.rsplit(":", 1)
        if ":" in host:
            raise WebError(f"--web {text!r}: write an IPv6 host in brackets, [::1]:8080")
    if not host:
        raise WebError(f"--web {text!r}: the host before ':' is empty")
    if not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise WebError(f"--web {text!r}: the port must be a number from 0 to 65535")
    return WebAddress(host, int(port_text))
