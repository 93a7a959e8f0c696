"""The web map's options (``--web [HOST:]PORT``, ``--web-token``, ``--web-rate-hz``,
``--tiles``), shared by ``skylane ground``, ``skylane demo`` and ``skylane replay``, and
serving a picture with them (:mod:`ground.web`)."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any

import click

from ground.web.address import WebAddress, WebError, parse_web_address
from skylane.commands.options import F


def _address(_ctx: click.Context, _param: click.Parameter, value: str | None) -> Any:
    return None if value is None else parse_web_address(value)


def web_options(what: str, *, required: bool = False) -> Callable[[F], F]:
    """The four web-map options of a command that serves ``what``."""

    def wrap(f: F) -> F:
        for option in reversed([
            click.option("--web", "web", metavar="[HOST:]PORT", callback=_address,
                         required=required,
                         help=f"Serve {what} as a web page (read-only) on PORT, on 127.0.0.1 "
                         "unless HOST is given (0.0.0.0: every interface; then set "
                         "--web-token). PORT 0 takes a free port; the URL is printed."),
            click.option("--web-token", metavar="TOKEN", default=None,
                         envvar="SKYLANE_WEB_TOKEN", show_envvar=True,
                         help="Every request must carry it (open the printed URL, which "
                         "has ?token=...); without it anyone who reaches the port sees the "
                         "picture."),
            click.option("--web-rate-hz", default=5.0, show_default=True,
                         type=click.FloatRange(0.5, 30.0),
                         help="Frames pushed to each page per second (one frame per period, "
                         "whatever the number of vehicles)."),
            click.option("--tiles", metavar="URL", default=None, callback=_tiles,
                         help="A base-map tile server, e.g. http://127.0.0.1:8080/{z}/{x}/{y}.png "
                         "(a local one, for a field laptop). Without it the page draws no "
                         "base map and fetches nothing but this server."),
        ]):  # fmt: skip
            f = option(f)
        return f

    return wrap


def _tiles(_ctx: click.Context, _param: click.Parameter, tiles: str | None) -> str | None:
    if tiles is not None and not all(k in tiles for k in ("{z}", "{x}", "{y}")):
        raise WebError(f"--tiles {tiles!r}: the URL needs {{z}}, {{x}} and {{y}}")
    if tiles is not None and not tiles.startswith(("http://", "https://")):
        raise WebError(f"--tiles {tiles!r}: expected an http:// or https:// URL")
    return tiles


def page_url(url: str, token: str | None) -> str:
    return url + (f"?token={token}" if token else "")


@contextlib.contextmanager
def serving(
    source: Any,
    address: WebAddress | None,
    *,
    token: str | None,
    rate_hz: float,
    who: str,
    recording: Callable[[], bytes] | None = None,
) -> Iterator[str | None]:
    """Serve ``source`` on ``address`` for the block (nothing if None); yields the page URL.

    Prints the URL, and a warning when the page is reachable from other machines without a
    token.
    """
    if address is None:
        yield None
        return
    from ground.web.server_io import WebServer

    if not address.loopback and token is None:
        click.echo(
            f"{who}: warning: the web map on {address.host} is reachable from other machines "
            "and has no --web-token: anyone who reaches it sees every aircraft",
            err=True,
        )
    with WebServer(source, address, token=token, rate_hz=rate_hz, recording=recording) as server:
        url = page_url(server.url, token)
        click.echo(f"{who}: web map on {url}", err=True)
        yield url


def serve_station(
    station: Any,
    web: WebAddress | None = None,
    web_token: str | None = None,
    web_rate_hz: float = 5.0,
    tiles: str | None = None,
) -> contextlib.AbstractContextManager[str | None]:
    """``skylane ground``'s page: a :class:`~ground.station.GroundStation`'s picture served
    with the values of :func:`web_options` (nothing when ``web`` is None)."""
    from ground.web.picture import StationPicture

    picture = StationPicture(station, tiles=tiles)
    return serving(picture, web, token=web_token, rate_hz=web_rate_hz, who="skylane ground")
