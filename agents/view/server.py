"""The live view's web server (aiohttp): the page, ``/api/state``, ``/api/info`` and a WebSocket of frames.

aiohttp because it is one well-kept asyncio library that serves HTTP and WebSockets itself (no separate ASGI
server), and the view already lives on an asyncio loop beside its Zenoh session.

Routes:

==================  ====================================================================================
``GET /``           the page (``static/index.html``, package data)
``GET /static/*``   its script and style
``GET /api/info``   mode (``live``/``replay``), factory, the layout picture, a replay's span
``GET /api/state``  the fleet state now: couriers, poses, holdings, queues, missions, cycles, metrics, verdict
``GET /ws``         a WebSocket: one ``frame`` (the state JSON) every ``1/fps`` s; the page sends playback
                    commands on it (``{"cmd": "play"|"pause"|"seek"|"speed", ...}``)
==================  ====================================================================================

`ViewServer` owns the feed (a `LiveFeed` or `ReplayFeed`) and one ticker task that serialises the state once per
tick and sends it to every open socket, so the cost does not grow with the number of pages. It listens on
127.0.0.1 unless told otherwise.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from importlib import resources
from typing import Any

from aiohttp import WSMsgType, web

__all__ = ["DEFAULT_FPS", "DEFAULT_HOST", "DEFAULT_PORT", "ViewServer"]

log = logging.getLogger("minifab.agents.view.server")

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
DEFAULT_FPS = 20.0
STATIC = ("index.html", "view.js", "view.css")
CONTENT_TYPES = {".html": "text/html", ".js": "application/javascript", ".css": "text/css"}


def _static(name: str) -> bytes:
    return resources.files("minifab.agents.view").joinpath("static", name).read_bytes()


class ViewServer:
    """Serve one feed to any number of pages."""

    def __init__(self, feed: Any, *, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 fps: float = DEFAULT_FPS) -> None:
        self.feed = feed
        self.host = host
        self.port = port
        self.fps = fps
        self.sockets: set[web.WebSocketResponse] = set()
        self.frames_sent = 0
        self._runner: web.AppRunner | None = None
        self._ticker: asyncio.Task | None = None
        self.app = web.Application()
        self.app.add_routes([
            web.get("/", self._index), web.get("/static/{name}", self._file), web.get("/api/info", self._info),
            web.get("/api/state", self._state), web.get("/ws", self._socket),
        ])

    @property
    def url(self) -> str:
        """The page's address (the bound port once started)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    # --- routes -------------------------------------------------------------------------------------------
    async def _index(self, request: web.Request) -> web.Response:
        return web.Response(body=_static("index.html"), content_type="text/html")

    async def _file(self, request: web.Request) -> web.Response:
        name = request.match_info["name"]
        if name not in STATIC:
            raise web.HTTPNotFound()
        suffix = name[name.rfind("."):]
        return web.Response(body=_static(name), content_type=CONTENT_TYPES[suffix])

    async def _info(self, request: web.Request) -> web.Response:
        return web.json_response({**self.feed.info(), "fps": self.fps})

    async def _state(self, request: web.Request) -> web.Response:
        return web.Response(text=self.feed.frame(), content_type="application/json")

    async def _socket(self, request: web.Request) -> web.WebSocketResponse:
        socket = web.WebSocketResponse(heartbeat=10.0)
        await socket.prepare(request)
        self.sockets.add(socket)
        try:
            async for message in socket:
                if message.type == WSMsgType.TEXT:
                    with contextlib.suppress(ValueError, TypeError):
                        command = json.loads(message.data)
                        if isinstance(command, dict):
                            self.feed.control(command)
                            await self._send(socket, self.feed.frame())  # answer a command at once
        finally:
            self.sockets.discard(socket)
        return socket

    # --- frames -------------------------------------------------------------------------------------------
    async def _send(self, socket: web.WebSocketResponse, frame: str) -> None:
        if socket.closed:
            self.sockets.discard(socket)
            return
        try:
            await socket.send_str(frame)
        except (ConnectionError, RuntimeError):
            self.sockets.discard(socket)

    async def _tick(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.fps
        deadline = loop.time()
        while True:
            deadline += period
            if self.sockets:
                frame = self.feed.frame()
                await asyncio.gather(*(self._send(s, frame) for s in list(self.sockets)))
                self.frames_sent += 1
            await asyncio.sleep(max(0.0, deadline - loop.time()))  # the frame period
            if loop.time() - deadline > period:
                deadline = loop.time()  # fell behind: do not burst

    # --- life cycle ---------------------------------------------------------------------------------------
    async def start(self) -> str:
        """Start the feed and the HTTP server; the page's URL (the bound port if ``port`` was 0)."""
        await self.feed.start()
        self._runner = web.AppRunner(self.app, access_log=None)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        server = getattr(site, "_server", None)
        if server is not None and server.sockets:
            self.port = server.sockets[0].getsockname()[1]
        self._ticker = asyncio.get_running_loop().create_task(self._tick())
        return self.url

    async def stop(self) -> None:
        """Close the sockets, the server, then the feed."""
        if self._ticker is not None:
            self._ticker.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._ticker
        for socket in list(self.sockets):
            with contextlib.suppress(Exception):
                await socket.close()
        if self._runner is not None:
            await self._runner.cleanup()
        await self.feed.stop()

    async def serve(self, stop: asyncio.Event, on_ready: Any = None) -> None:
        """Start, call ``on_ready(url)``, run until ``stop`` is set, stop."""
        url = await self.start()
        try:
            if on_ready is not None:
                on_ready(url)
            await stop.wait()
        finally:
            await self.stop()
