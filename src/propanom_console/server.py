"""The console's web server: the page, its assets, and a WebSocket per browser (aiohttp).

aiohttp serves HTTP and WebSocket from one asyncio server, is maintained by the aio-libs
project and is already how Python speaks asyncio HTTP; the server runs on its own thread and
event loop, so nothing the browser does (slow, closed, gone) can hold the ROS executor: the
graph's side only appends to :meth:`ConsoleModel.submit`.

Every ``poll_s`` (20 ms) the server decodes what came in (:meth:`ConsoleModel.process`) and
wakes the clients that have news; past ``batch_messages`` waiting (a graph faster than real
time) it gathers them for up to ``batch_s`` (250 ms) and decodes them as one batch.

Each client has one sender task holding only its cursor: it sends everything since the cursor
as one message, waits for the socket to take it, then sends what came meanwhile as the next
one. A slow client gets fewer, larger messages (skip to the
latest); one that takes nothing for ``send_timeout_s`` is closed. Nothing queues up per client.

Security: binds 127.0.0.1 by default and then only answers requests whose Host is a loopback
name (DNS rebinding); WebSocket upgrades must come from the page's own origin; with a token
(required to bind beyond loopback, see :func:`needs_token`) every request must carry it (query
``token=``, the cookie the page sets, or ``Authorization: Bearer``), else 401. The page is
read-only: what a client sends on its WebSocket is read and dropped. Only GET/HEAD on the
known paths are served; anything else is a 4xx, and an unexpected error a plain 500 with no
traceback.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import ipaddress
import json
import logging
import secrets
import sys
import threading
import time
from importlib import resources
from typing import Any

from aiohttp import WSMsgType, web

from propanom_console.model import ConsoleModel

LOG = logging.getLogger("propanom_console")
ASSETS = {
    "console.js": "application/javascript",
    "console.css": "text/css",
}
COOKIE = "propanom_console_token"
HEADERS = {
    "Content-Security-Policy": (
        "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
        "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
    ),
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-store",
}
LOOPBACK_NAMES = {"localhost", "127.0.0.1", "::1", "[::1]"}


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a bind address or a name) stays on this machine."""
    host = host.strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def host_name(host: str) -> str:
    """The name of a Host header, without its port (``[::1]:8080`` -> ``[::1]``)."""
    host = host.strip().lower()
    if host.startswith("["):
        return host[: host.find("]") + 1]
    return host.split(":", 1)[0] if host.count(":") == 1 else host


def needs_token(host: str) -> bool:
    """Serving beyond this machine takes a token."""
    return not is_loopback(host)


def new_token() -> str:
    return secrets.token_urlsafe(24)


class _OneLine(logging.LoggerAdapter):
    """aiohttp's request logger, one line per bad request instead of a traceback."""

    def exception(self, msg, *args, exc_info=True, **kwargs) -> None:
        error = exc_info if isinstance(exc_info, BaseException) else sys.exc_info()[1]
        text = str(error).splitlines()[0] if error is not None and str(error) else ""
        self.logger.warning("%s: %s", msg % args if args else msg, text or type(error).__name__)


def _static(name: str) -> bytes:
    return resources.files("propanom_console").joinpath("static", name).read_bytes()


class ConsoleServer:
    """The page and its WebSocket for one :class:`ConsoleModel`, on a thread of its own.

    ``port`` 0 takes a free port (:attr:`port` says which once :meth:`start` returned).
    ``token`` None serves without one; :func:`needs_token` hosts must be given one.
    """

    def __init__(
        self,
        model: ConsoleModel,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        token: str | None = None,
        poll_s: float = 0.02,
        batch_s: float = 0.25,
        batch_messages: int = 8,
        send_timeout_s: float = 10.0,
        max_clients: int = 16,
        title: str = "propanom console",
    ) -> None:
        if needs_token(host) and not token:
            raise ValueError(f"serving on {host} (beyond this machine) needs a token")
        self.model = model
        self.host = host
        self.port = port
        self.token = token or None
        self.poll_s = poll_s
        self.batch_s = batch_s
        self.batch_messages = batch_messages
        self.send_timeout_s = send_timeout_s
        self.max_clients = max_clients
        self.title = title
        self.clients = 0
        self.sent = 0  # WebSocket messages sent, all clients
        self.closed_slow = 0  # clients closed for taking nothing within send_timeout_s
        self.process_s = 0.0  # time spent decoding (model.process), for diagnostics
        self._index = _static("index.html")
        self._assets = {name: _static(name) for name in ASSETS}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._stop: asyncio.Event | None = None
        self._news: asyncio.Condition | None = None
        self._sockets: set[web.WebSocketResponse] = set()

    # -- life cycle -----------------------------------------------------------------------
    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        if host in ("0.0.0.0", "[::]"):
            host = "127.0.0.1"
        url = f"http://{host}:{self.port}/"
        return url + (f"?token={self.token}" if self.token else "")

    def start(self, timeout_s: float = 10.0) -> str:
        """Bind and serve on a new thread; the page's URL. OSError if the port is taken."""
        self._thread = threading.Thread(target=self._main, name="propanom-console", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise TimeoutError(f"console server did not start within {timeout_s:.0f} s")
        if self._error is not None:
            raise self._error
        return self.url

    def stop(self, timeout_s: float = 5.0) -> None:
        loop, thread = self._loop, self._thread
        if loop is None or thread is None:
            return
        if self._stop is not None:
            with contextlib.suppress(RuntimeError):  # the loop already closed
                loop.call_soon_threadsafe(self._stop.set)
        thread.join(timeout_s)
        self._thread = None

    def _main(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._serve())
        except BaseException as exc:  # reported to start(), or logged once running
            if not self._ready.is_set():
                self._error = exc
                self._ready.set()
            else:
                LOG.error("console server stopped: %s", exc)
        finally:
            loop.close()

    async def _serve(self) -> None:
        self._stop = asyncio.Event()
        self._news = asyncio.Condition()
        app = web.Application(middlewares=[self._guard], client_max_size=64 * 1024)
        app.router.add_get("/", self._page)
        app.router.add_get("/index.html", self._page)
        app.router.add_get("/static/{name}", self._asset)
        app.router.add_get("/ws", self._websocket)
        app.router.add_get("/api/state", self._state)
        runner = web.AppRunner(
            app,
            access_log=None,
            handle_signals=False,
            logger=_OneLine(logging.getLogger("aiohttp.server"), {}),
        )
        await runner.setup()
        try:
            site = web.TCPSite(runner, self.host, self.port, reuse_address=True)
            await site.start()
            server = site._server
            if self.port == 0 and server is not None and server.sockets:
                self.port = server.sockets[0].getsockname()[1]
            self._ready.set()
            poller = asyncio.create_task(self._poll())
            await self._stop.wait()
            poller.cancel()
            for ws in list(self._sockets):
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(ws.close(), 1.0)
        finally:
            await runner.cleanup()

    async def _poll(self) -> None:
        """Decode what came in and wake the clients, every ``poll_s``; status once a second."""
        assert self._news is not None
        last_status = last_process = 0.0
        while True:
            await asyncio.sleep(self.poll_s)
            now = time.monotonic()
            n = 0
            # A few messages (a sample or two: 1x, a replay at its rate) are decoded at once;
            # a fast graph's are gathered for up to batch_s, so that decoding costs per
            # batch, not per sample (the page then updates 4 times a second).
            if self.model.pending < self.batch_messages or now - last_process >= self.batch_s:
                last_process = now
                start = time.perf_counter()
                try:
                    n = self.model.process()
                except Exception:  # a model bug must not stop the server
                    LOG.exception("console model: decoding failed")
                self.process_s += time.perf_counter() - start
            if n or now - last_status >= 1.0:
                last_status = now
                async with self._news:
                    self._news.notify_all()

    # -- requests -------------------------------------------------------------------------
    @web.middleware
    async def _guard(self, request: web.Request, handler) -> web.StreamResponse:
        try:
            self._check(request)
            response = await handler(request)
        except web.HTTPException as exc:
            if exc.status >= 400:
                exc.text = exc.text or exc.reason
            for key, value in HEADERS.items():
                exc.headers.setdefault(key, value)
            raise
        except (asyncio.CancelledError, ConnectionResetError):
            raise
        except Exception:
            LOG.exception("console: error serving %s", request.path)
            response = web.Response(status=500, text="internal error")
        if not isinstance(response, web.WebSocketResponse):
            for key, value in HEADERS.items():
                response.headers.setdefault(key, value)
        return response

    def _check(self, request: web.Request) -> None:
        if request.method not in ("GET", "HEAD"):
            raise web.HTTPMethodNotAllowed(request.method, ["GET", "HEAD"])
        if is_loopback(self.host):
            if host_name(request.headers.get("Host", "")) not in LOOPBACK_NAMES:
                raise web.HTTPForbidden(text="forbidden: not a loopback host name")
        if self.token is not None and not self._authorized(request):
            raise web.HTTPUnauthorized(text="unauthorized: this console needs its token")

    def _authorized(self, request: web.Request) -> bool:
        given = [request.query.get("token", ""), request.cookies.get(COOKIE, "")]
        auth = request.headers.get("Authorization", "")
        if auth.startswith("Bearer "):
            given.append(auth[len("Bearer ") :])
        want = self.token.encode()
        return any(g and hmac.compare_digest(g.encode(), want) for g in given)

    async def _page(self, request: web.Request) -> web.Response:
        response = web.Response(body=self._index, content_type="text/html", charset="utf-8")
        if self.token is not None:
            response.set_cookie(COOKIE, self.token, httponly=True, samesite="Strict", path="/")
        return response

    async def _asset(self, request: web.Request) -> web.Response:
        name = request.match_info["name"]
        if name not in self._assets:
            raise web.HTTPNotFound(text="not found")
        return web.Response(body=self._assets[name], content_type=ASSETS[name], charset="utf-8")

    async def _state(self, request: web.Request) -> web.Response:
        text, _ = self.model.message(None)
        return web.Response(text=text, content_type="application/json")

    async def _websocket(self, request: web.Request) -> web.StreamResponse:
        origin = request.headers.get("Origin")
        if origin is not None and origin.split("://", 1)[-1].lower() != request.host.lower():
            raise web.HTTPForbidden(text="forbidden: cross-origin WebSocket")
        if self.clients >= self.max_clients:
            raise web.HTTPServiceUnavailable(text="too many console clients")
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=4096)
        if not ws.can_prepare(request).ok:
            raise web.HTTPBadRequest(text="bad request: expected a WebSocket upgrade")
        await ws.prepare(request)
        self.clients += 1
        self._sockets.add(ws)
        sender = asyncio.create_task(self._send_loop(ws))
        try:
            async for msg in ws:  # read-only: whatever a client sends is dropped
                if msg.type in (WSMsgType.ERROR, WSMsgType.CLOSE):
                    break
        finally:
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await sender
            self._sockets.discard(ws)
            self.clients -= 1
        return ws

    async def _send_loop(self, ws: web.WebSocketResponse) -> None:
        assert self._news is not None
        cursor: Any = None
        hello = {"type": "hello", "title": self.title, "poll_s": self.poll_s}
        await ws.send_str(json.dumps(hello))
        while not ws.closed:
            async with self._news:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._news.wait(), 1.0)
            text, cursor = self.model.message(cursor)
            try:
                await asyncio.wait_for(ws.send_str(text), self.send_timeout_s)
            except TimeoutError:
                self.closed_slow += 1
                await ws.close(code=1008, message=b"too slow")
                return
            except (ConnectionResetError, RuntimeError):  # closed meanwhile
                return
            self.sent += 1
