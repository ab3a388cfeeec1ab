"""The view's web server (docs/view.md): the page over HTTP and frames over a WebSocket,
on one port, in a thread of its own with its own asyncio loop.

`websockets` serves both: its `process_request` hook answers the page's two files, and
`/ws` is the WebSocket. Every browser tab is a `Tab`: a slot for the newest frame (a
newer one replaces a frame the tab has not taken yet, so a slow browser loses frames,
never holds anything up) and a queue of JSON messages (never dropped).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import threading
from collections import deque
from http import HTTPStatus
from importlib.resources import files
from typing import Any

from websockets.asyncio.server import Request, ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Response

from fluidswarm.common.errors import EmulationError
from fluidswarm.common.wire import MalformedMessage
from fluidswarm.orchestrator.view.address import DEFAULT_PORT, LOOPBACK
from fluidswarm.orchestrator.view.frame import DEFAULT_HZ, MAX_HZ, MIN_HZ
from fluidswarm.orchestrator.view.sources import Source

PAGE_FILES = {"/": ("index.html", "text/html"), "/index.html": ("index.html", "text/html"),
              "/view.js": ("view.js", "text/javascript")}  # fmt: skip
MAX_TAB_MESSAGE = 4096
"""The largest message a tab may send (its rate requests are ~30 bytes)."""


def decode_tab_message(text: str | bytes) -> float:
    """The rate in a tab's `{"type": "rate", "hz": H}`, or MalformedMessage."""
    if isinstance(text, bytes) or len(text) > MAX_TAB_MESSAGE:
        raise MalformedMessage("a tab sends short JSON texts only")
    try:
        message = json.loads(text)
    except ValueError as err:
        raise MalformedMessage(f"not JSON: {err}") from None
    hz = message.get("hz") if isinstance(message, dict) else None
    if message.get("type") != "rate" or isinstance(hz, bool) or not isinstance(hz, int | float):
        raise MalformedMessage(f"expected a rate request, got {text[:80]!r}")
    if not hz > 0:
        raise MalformedMessage(f"rate {hz} must be > 0")
    return min(max(float(hz), MIN_HZ), MAX_HZ)


class Tab:
    """One browser tab: the newest frame, queued JSON texts, and the rate it asks for."""

    def __init__(self, ws: ServerConnection) -> None:
        self.ws = ws
        self.hz = DEFAULT_HZ
        self.dropped = 0  # frames replaced before this tab took them
        self.malformed = 0  # messages from the tab that were not a rate request
        self._frame: bytes | None = None
        self._texts: deque[str] = deque()
        self._wake = asyncio.Event()
        self._sending = asyncio.Lock()
        self.rate_changed = asyncio.Event()  # the source asks the run again at once

    def offer(self, frame: bytes) -> None:
        if self._frame is not None:
            self.dropped += 1
        self._frame = frame
        self._wake.set()

    def say(self, message: dict[str, Any]) -> None:
        self._texts.append(json.dumps(message))
        self._wake.set()

    async def send_now(self, message: bytes | str) -> None:
        async with self._sending:
            await self.ws.send(message)

    def hear(self, text: str | bytes) -> None:
        try:
            hz = decode_tab_message(text)
        except MalformedMessage:
            self.malformed += 1
            return
        if hz != self.hz:
            self.hz = hz
            self.rate_changed.set()

    async def pump(self) -> None:
        """Send what is queued and the newest frame, whenever there is something."""
        while True:
            await self._wake.wait()
            self._wake.clear()
            async with self._sending:
                while self._texts:
                    await self.ws.send(self._texts.popleft())
                frame, self._frame = self._frame, None
                if frame is not None:
                    await self.ws.send(frame)


class ViewServer:
    """Serves `source` on http://host:port/ from a thread (port 0: any free port)."""

    def __init__(self, source: Source, host: str = LOOPBACK, port: int = DEFAULT_PORT) -> None:
        self.source, self.host, self.port = source, host, port
        self.tabs: set[Tab] = set()
        self._ready = threading.Event()
        self._error: OSError | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Future[None] | None = None
        self._thread: threading.Thread | None = None
        page = files("fluidswarm.orchestrator.view") / "page"
        self._pages = {
            path: ((page / name).read_bytes(), kind) for path, (name, kind) in PAGE_FILES.items()
        }

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def start(self) -> str:
        """Start serving; the URL. EmulationError if the port cannot be had."""
        self._thread = threading.Thread(target=self._serve, name="view-server", daemon=True)
        self._thread.start()
        self._ready.wait()
        if self._error is not None:
            raise EmulationError(
                f"the view cannot listen on {self.host} port {self.port}: {self._error.strerror} "
                "(choose another port, or 0 for any free one)"
            )
        return self.url

    def _serve(self) -> None:
        with contextlib.suppress(asyncio.CancelledError):
            asyncio.run(self._main())

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = self._loop.create_future()
        try:
            server = await serve(
                self._handle, self.host, self.port, process_request=self._http,
                compression=None, max_size=MAX_TAB_MESSAGE,
            )  # fmt: skip
        except OSError as err:
            self._error = err
            self._ready.set()
            return
        self.port = server.sockets[0].getsockname()[1]
        self._ready.set()
        async with server:
            await self._stop

    def _http(self, connection: ServerConnection, request: Request) -> Response | None:
        path = request.path.split("?", 1)[0]
        if path == "/ws":
            return None  # the WebSocket handshake goes on
        if path not in self._pages:
            return connection.respond(HTTPStatus.NOT_FOUND, f"{path}: not found\n")
        body, kind = self._pages[path]
        headers = Headers(
            [("Content-Type", f"{kind}; charset=utf-8"), ("Content-Length", str(len(body))),
             ("Cache-Control", "no-store")]
        )  # fmt: skip
        return Response(HTTPStatus.OK, "OK", headers, body)

    async def _handle(self, ws: ServerConnection) -> None:
        tab = Tab(ws)
        self.tabs.add(tab)
        tasks: list[asyncio.Task[None]] = []
        try:
            await tab.send_now(json.dumps(self.source.scene))
            tasks = [asyncio.create_task(tab.pump()), asyncio.create_task(self.source.feed(tab))]
            async for message in ws:
                tab.hear(message)
        except ConnectionClosed:
            pass
        finally:
            self.tabs.discard(tab)
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

    def stop(self) -> None:
        """Close every tab and stop serving (waits for the thread)."""
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(lambda: stop.done() or stop.set_result(None))
        if self._thread is not None:
            self._thread.join(timeout=10)
