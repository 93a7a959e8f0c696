"""The web map's server (aiohttp): the page, its scene, and one frame pushed at a bounded rate.

Read-only: GET and HEAD only; any other method (POST, PUT, DELETE, ...) is refused with 405.
With a token every request for the page or its data must carry it (``?token=`` or
``Authorization: Bearer``), else 401 (the page's script and style under ``/static/`` carry no
data and need none). Routes:

=====================  ==============================================================
``/``                  the page (``static/index.html``; assets under ``/static/``)
``/api/scene``         the scene (:mod:`ground.web.scene`), ``skylane.web.scene/1``
``/api/frame``         one frame now (:mod:`ground.web.frame`), ``skylane.web.frame/1``
``/api/events``        server-sent events: one ``frame`` event per period (5 Hz by
                       default), the same JSON as ``/api/frame``, built once per period
                       whatever the number of pages watching
``/api/recording``     in a replay: every recorded frame (a JSON array)
=====================  ==============================================================

The server runs on its own event loop in a thread (:class:`WebServer`, a context manager),
beside a ground whose loop is a plain thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import logging
import threading
from collections.abc import Awaitable, Callable
from importlib import resources
from pathlib import Path
from typing import Any, Protocol
from urllib.parse import urlsplit

from aiohttp import web

from .address import WebAddress, WebError

log = logging.getLogger(__name__)
STATIC = Path(str(resources.files("ground.web") / "static"))
READ_METHODS = frozenset({"GET", "HEAD"})
DEFAULT_RATE_HZ = 5.0


class Source(Protocol):
    """What a server shows: a scene, and frames (live) or a recording (replay)."""

    def scene(self) -> dict[str, Any]: ...

    def frame(self) -> dict[str, Any]: ...


def _json(doc: Any, status: int = 200) -> web.Response:
    return web.Response(
        body=json.dumps(doc, separators=(",", ":"), allow_nan=False).encode(),
        status=status,
        content_type="application/json",
        headers={"Cache-Control": "no-store"},
    )


def _policy(tiles: str | None) -> str:
    """The page's Content-Security-Policy: nothing but this server (and the tile server)."""
    img = "'self' data:"
    if tiles:
        parts = urlsplit(tiles.replace("{", "").replace("}", ""))
        img += f" {parts.scheme}://{parts.netloc}"
    return (
        f"default-src 'self'; img-src {img}; style-src 'self' 'unsafe-inline'; script-src 'self'; "
        "connect-src 'self'; frame-ancestors 'none'"
    )


Handler = Callable[[web.Request], Awaitable[web.StreamResponse]]


def make_app(
    source: Source,
    *,
    token: str | None = None,
    rate_hz: float = DEFAULT_RATE_HZ,
    recording: Callable[[], bytes] | None = None,
) -> web.Application:
    """The aiohttp application over ``source`` (see the module docstring for the routes)."""
    hub = _Hub(source, rate_hz)
    tiles = source.scene().get("tiles")
    csp = _policy(tiles)

    @web.middleware
    async def guard(request: web.Request, handler: Handler) -> web.StreamResponse:
        if request.method not in READ_METHODS:
            return web.Response(
                status=405,
                text="the web map is read-only: GET only\n",
                headers={"Allow": "GET, HEAD"},
            )
        if token is not None and not request.path.startswith("/static/"):
            # the page's code and style carry no data; the page and every /api/ need it
            given = request.query.get("token", "")
            auth = request.headers.get("Authorization", "")
            if auth.startswith("Bearer "):
                given = auth[len("Bearer ") :]
            if not hmac.compare_digest(given.encode(), token.encode()):
                return web.Response(status=401, text="a valid token is required (?token=...)\n")
        response = await handler(request)
        response.headers.setdefault("Content-Security-Policy", csp)
        response.headers.setdefault("X-Content-Type-Options", "nosniff")
        return response

    async def index(_request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def scene(_request: web.Request) -> web.StreamResponse:
        return _json(await asyncio.to_thread(source.scene))

    async def frame(_request: web.Request) -> web.StreamResponse:
        if recording is not None:
            return _json({"error": "a replay has no live frame: see /api/recording"}, 404)
        return _json(await asyncio.to_thread(source.frame))

    async def events(request: web.Request) -> web.StreamResponse:
        if recording is not None:
            return _json({"error": "a replay has no live frames: see /api/recording"}, 404)
        return await hub.stream(request)

    async def replay(_request: web.Request) -> web.StreamResponse:
        if recording is None:
            return _json({"error": "not a replay"}, 404)
        body = await asyncio.to_thread(recording)
        return web.Response(body=body, content_type="application/json")

    app = web.Application(middlewares=[guard])
    app.router.add_get("/", index)
    app.router.add_get("/api/scene", scene)
    app.router.add_get("/api/frame", frame)
    app.router.add_get("/api/events", events)
    app.router.add_get("/api/recording", replay)
    app.router.add_static("/static/", STATIC, show_index=False)
    app.on_startup.append(hub.start)
    app.on_shutdown.append(hub.stop)
    return app


class _Hub:
    """Builds one frame per period while anyone listens, and hands it to every stream."""

    def __init__(self, source: Source, rate_hz: float) -> None:
        self.source = source
        self.period_s = 1.0 / rate_hz
        self.clients: set[asyncio.Queue[bytes | None]] = set()
        self.frames = 0
        self._task: asyncio.Task[None] | None = None

    async def start(self, _app: web.Application) -> None:
        self._task = asyncio.create_task(self._run())

    async def stop(self, _app: web.Application) -> None:
        for q in list(self.clients):
            self._offer(q, None)
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task

    @staticmethod
    def _offer(q: asyncio.Queue[bytes | None], item: bytes | None) -> None:
        """Latest value wins: a slow page skips frames, it never queues them."""
        with contextlib.suppress(asyncio.QueueEmpty):
            while q.full():
                q.get_nowait()
        q.put_nowait(item)

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            next_t += self.period_s
            if self.clients:
                try:
                    doc = await asyncio.to_thread(self.source.frame)
                    data = json.dumps(doc, separators=(",", ":"), allow_nan=False)
                except Exception:  # a bad frame must not stop the map
                    log.exception("could not build a web-map frame")
                else:
                    message = f"event: frame\ndata: {data}\n\n".encode()
                    self.frames += 1
                    for q in list(self.clients):
                        self._offer(q, message)
            delay = next_t - loop.time()
            if delay < 0:  # late (a slow frame): skip, do not burst
                next_t = loop.time()
                delay = 0.0
            await asyncio.sleep(delay)

    async def stream(self, request: web.Request) -> web.StreamResponse:
        response = web.StreamResponse(
            headers={
                "Content-Type": "text/event-stream",
                "Cache-Control": "no-store",
                "X-Accel-Buffering": "no",
            }
        )
        await response.prepare(request)
        q: asyncio.Queue[bytes | None] = asyncio.Queue(maxsize=1)
        self.clients.add(q)
        try:
            await response.write(b"retry: 1000\n\n")
            while True:
                message = await q.get()
                if message is None:
                    break
                await response.write(message)
        except (ConnectionResetError, asyncio.CancelledError):
            pass
        finally:
            self.clients.discard(q)
        return response


class WebServer:
    """Serves :func:`make_app` on ``address`` from a thread with its own event loop.

    ``with WebServer(source, address) as server:`` binds (``server.url`` is where; port 0
    takes a free one) and serves until the block ends.

    Raises
    ------
    WebError
        The address cannot be bound (in use, not this machine's, ...).
    """

    def __init__(
        self,
        source: Source,
        address: WebAddress,
        *,
        token: str | None = None,
        rate_hz: float = DEFAULT_RATE_HZ,
        recording: Callable[[], bytes] | None = None,
    ) -> None:
        self.address = address
        self.port = address.port
        self._app = make_app(source, token=token, rate_hz=rate_hz, recording=recording)
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._main, name="web-map", daemon=True)

    @property
    def url(self) -> str:
        return self.address.url(self.port)

    def _main(self) -> None:
        async def main() -> None:
            self._loop = asyncio.get_running_loop()
            self._stop = asyncio.Event()
            runner = web.AppRunner(self._app, access_log=None, shutdown_timeout=1.0)
            await runner.setup()
            try:
                site = web.TCPSite(runner, self.address.host, self.address.port)
                await site.start()
                server = site._server
                sockets = getattr(server, "sockets", None) or []
                if sockets:
                    self.port = int(sockets[0].getsockname()[1])
                self._ready.set()
                await self._stop.wait()
            finally:
                await runner.cleanup()

        try:
            asyncio.run(main())
        except BaseException as exc:
            self._error = exc
            self._ready.set()

    def __enter__(self) -> WebServer:
        self._thread.start()
        self._ready.wait(30.0)
        if self._error is not None:
            where = f"{self.address.host}:{self.address.port}"
            reason = getattr(self._error, "strerror", None) or str(self._error)
            raise WebError(f"cannot serve the web map on {where}: {reason}") from None
        return self

    def __exit__(self, *_exc: object) -> None:
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None and loop.is_running():
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(stop.set)
        self._thread.join(10.0)
