"""The pilot station's web server (aiohttp): the page, its WebSocket, and the servo loop.

Security
--------
- Binds to 127.0.0.1 unless told otherwise. Binding to any other address requires a token (the
  one given, or a random one generated and printed in the URL).
- When a token is set, every HTTP and WebSocket request must carry it: the ``token`` query
  parameter (the printed URL has it; the page passes it on to its WebSocket), an
  ``Authorization: Bearer`` header, or the ``clusterspace_pilot_<port>`` cookie (HttpOnly,
  SameSite=Strict) set when the page loads with a good token. Anything else gets 401.
- Without a token (loopback only) the ``Host`` header must name the loopback address, so a page
  on another site cannot reach the station through DNS rebinding.
- The WebSocket refuses a handshake whose ``Origin`` is not this server's own origin (403),
  which stops other sites' pages from driving the robots from the operator's browser.
- ``GET /api/state`` answers a small JSON health record (time, ticks, mode, hold reason).
- Frames are size-limited; a malformed or out-of-range message gets ``{"type": "error"}`` and
  changes nothing; an exception inside a handler never stops the server.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import ipaddress
import itertools
import json
import logging
import secrets
import threading
from importlib import resources
from pathlib import Path
from typing import Any
from urllib.parse import quote, urlsplit

from aiohttp import WSMsgType, web

from clusterspace.pilot.live import LiveSession
from clusterspace.pilot.protocol import MAX_MESSAGE_BYTES, ProtocolError, parse_message
from clusterspace.pilot.station import PilotStation

__all__ = ["PilotServer", "is_loopback"]

log = logging.getLogger("clusterspace.pilot")

COOKIE = "clusterspace_pilot"  # + "_<port>": cookies are per host, not per port
_LOOPBACK_NAMES = {"localhost", "localhost.", "ip6-localhost"}
_STATIC_TYPES = {".html": "text/html", ".js": "text/javascript", ".css": "text/css",
                 ".svg": "image/svg+xml", ".png": "image/png", ".ico": "image/x-icon"}


def is_loopback(host: str) -> bool:
    """True if ``host`` (an address or name) is the loopback interface."""
    h = host.strip("[]").lower()
    if h in _LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def _static_dir() -> Path:
    return Path(str(resources.files("clusterspace.pilot") / "static"))


class PilotServer:
    """Serve one live session to the browser.

    Parameters
    ----------
    live : LiveSession
        The session to drive (see :func:`clusterspace.pilot.live.open_scenario`).
    host : str
        Address to bind; ``127.0.0.1`` by default.
    port : int
        TCP port; 0 picks a free one (see :attr:`port` after :meth:`start`).
    token : str or None
        Access token. Required for a non-loopback ``host``: when None there, one is generated.
    speed : float
        Simulated seconds per wall-clock second (1 = real time; the tests run faster).
    station_kwargs
        Passed to :class:`~clusterspace.pilot.station.PilotStation` (limits, heartbeat timeout).
    """

    def __init__(self, live: LiveSession, *, host: str = "127.0.0.1", port: int = 0,
                 token: str | None = None, speed: float = 1.0, **station_kwargs: Any):
        if not (speed > 0 and speed < 1e3):
            raise ValueError(f"speed: expected a positive factor below 1000, got {speed!r}")
        if token is not None and (len(token) < 8 or not token.isprintable() or " " in token):
            raise ValueError("token: expected at least 8 printable characters without spaces")
        if token is None and not is_loopback(host):
            token = secrets.token_urlsafe(18)
        self.live = live
        self.host = host
        self.port = int(port)
        self.token = token
        self.speed = float(speed)
        self.station = PilotStation(live, **station_kwargs)
        self._clients: dict[int, web.WebSocketResponse] = {}
        self._ids = itertools.count(1)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._runner: web.AppRunner | None = None
        self._servo: asyncio.Task | None = None
        self._thread: threading.Thread | None = None
        self.errors = 0  # servo-loop exceptions survived

    # ------------------------------------------------------------------ URLs
    @property
    def url(self) -> str:
        """The page's URL, with the token if one is set."""
        host = self.host if self.host not in ("0.0.0.0", "::") else "127.0.0.1"
        if ":" in host:
            host = f"[{host}]"
        q = f"?token={quote(self.token)}" if self.token else ""
        return f"http://{host}:{self.port}/{q}"

    # ------------------------------------------------------------------ checks
    def _token_ok(self, request: web.Request) -> bool:
        if self.token is None:
            return True
        given = request.query.get("token")
        if given is None:
            auth = request.headers.get("Authorization", "")
            if auth.startswith("Bearer "):
                given = auth[7:]
        if given is None:
            given = request.cookies.get(f"{COOKIE}_{self.port}")
        return given is not None and hmac.compare_digest(given.encode(), self.token.encode())

    def _host_ok(self, request: web.Request) -> bool:
        if self.token is not None:
            return True
        host = urlsplit("//" + request.host).hostname or ""
        return is_loopback(host)

    def _origin_ok(self, request: web.Request) -> bool:
        origin = request.headers.get("Origin")
        if not origin:
            return False
        parts = urlsplit(origin)
        return parts.scheme == "http" and parts.netloc.lower() == request.host.lower()

    @web.middleware
    async def _guard(self, request: web.Request, handler: Any) -> web.StreamResponse:
        if not self._host_ok(request):
            return web.Response(status=421, text="misdirected request: unexpected Host\n")
        if not self._token_ok(request):
            return web.Response(status=401, text="unauthorized: a valid token is required\n")
        resp = await handler(request)
        resp.headers.setdefault("Cache-Control", "no-store")
        resp.headers.setdefault("X-Content-Type-Options", "nosniff")
        resp.headers.setdefault("X-Frame-Options", "DENY")
        resp.headers.setdefault("Referrer-Policy", "no-referrer")
        return resp

    # ------------------------------------------------------------------ handlers
    async def _index(self, request: web.Request) -> web.StreamResponse:
        resp = self._file("index.html")
        resp.headers["Content-Security-Policy"] = (
            "default-src 'self'; connect-src 'self' ws: ; img-src 'self' data:; "
            "style-src 'self'; script-src 'self'; frame-ancestors 'none'")
        if self.token and request.query.get("token"):
            resp.set_cookie(f"{COOKIE}_{self.port}", self.token, httponly=True,
                            samesite="Strict")
        return resp

    def _file(self, name: str) -> web.Response:
        base = _static_dir()
        path = (base / name).resolve()
        if base.resolve() not in path.parents or not path.is_file():
            raise web.HTTPNotFound()
        ctype = _STATIC_TYPES.get(path.suffix, "application/octet-stream")
        return web.Response(body=path.read_bytes(), content_type=ctype)

    async def _static(self, request: web.Request) -> web.StreamResponse:
        return self._file(request.match_info["name"])

    async def _state(self, request: web.Request) -> web.StreamResponse:
        st = self.station
        return web.json_response({"t": st.t, "ticks": st.ticks, "mode": st.mode,
                                  "held": st.hold_reason(), "estop": st.estop,
                                  "clients": len(self._clients)})

    async def _ws(self, request: web.Request) -> web.StreamResponse:
        if not self._origin_ok(request):
            return web.Response(status=403, text="forbidden: WebSocket Origin mismatch\n")
        ws = web.WebSocketResponse(max_msg_size=MAX_MESSAGE_BYTES * 4, heartbeat=None)
        await ws.prepare(request)
        cid = next(self._ids)
        self._clients[cid] = ws
        try:
            self.station.connect(cid, f"page {cid} ({request.remote or 'unknown'})")
            await ws.send_json(self.station.init_message(cid))
            async for frame in ws:
                if frame.type == WSMsgType.TEXT:
                    reply = self._dispatch(cid, frame.data)
                elif frame.type == WSMsgType.BINARY:
                    reply = {"type": "error", "message": "message: expected a JSON text frame"}
                else:
                    break
                if reply is not None:
                    await ws.send_json(reply)
        finally:
            self._clients.pop(cid, None)
            self.station.disconnect(cid)
        return ws

    def _dispatch(self, cid: int, raw: str) -> dict[str, Any] | None:
        try:
            msg = parse_message(raw)
        except ProtocolError as exc:
            return {"type": "error", "message": str(exc)}
        try:
            return self.station.handle(cid, msg)
        except ValueError as exc:
            return {"type": "error", "message": str(exc), "of": msg.type}
        except Exception as exc:  # never let one message stop the station
            log.exception("pilot message failed")
            return {"type": "error", "message": f"internal error: {exc}", "of": msg.type}

    # ------------------------------------------------------------------ servo loop
    async def _servo_loop(self) -> None:
        loop = asyncio.get_running_loop()
        period = self.live.dt / self.speed
        next_t = loop.time()
        while True:
            # Let messages already in the sockets reach the station before it judges the
            # heartbeat: a tick that follows a stall must not time out a page that did speak.
            for _ in range(3):
                await asyncio.sleep(0)
            try:
                state = self.station.tick()
            except Exception:  # the loop survives a failed tick; the robots are held
                self.errors += 1
                log.exception("servo tick failed")
                with contextlib.suppress(Exception):
                    self.live.session.hold("tick failed")
                state = None
            if state is not None and self._clients:
                text = json.dumps(state)
                for ws in list(self._clients.values()):
                    if not ws.closed:
                        with contextlib.suppress(Exception):
                            await ws.send_str(text)
            next_t += period
            delay = next_t - loop.time()
            if delay < -period:  # fell behind (a slow tick): do not try to catch up in a burst
                next_t = loop.time()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))

    # ------------------------------------------------------------------ lifecycle
    def _app(self) -> web.Application:
        app = web.Application(middlewares=[self._guard], client_max_size=MAX_MESSAGE_BYTES)
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._ws)
        app.router.add_get("/api/state", self._state)
        app.router.add_get("/static/{name}", self._static)
        return app

    async def start(self) -> str:
        """Bind, start the servo loop, return the URL (call on the event loop)."""
        self._loop = asyncio.get_running_loop()
        self._runner = web.AppRunner(self._app(), access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        server = site._server
        if server is not None and server.sockets:
            self.port = int(server.sockets[0].getsockname()[1])
        self._servo = asyncio.create_task(self._servo_loop())
        return self.url

    async def close(self) -> None:
        """Stop the servo loop, close every page, hold the robots, release the plant."""
        if self._servo is not None:
            self._servo.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._servo
        for ws in list(self._clients.values()):
            with contextlib.suppress(Exception):
                await ws.close()
        with contextlib.suppress(Exception):
            self.live.session.hold("station stopped")
        if self._runner is not None:
            await self._runner.cleanup()
        self.live.close()

    async def serve_forever(self) -> None:
        """Start and run until cancelled (Ctrl-C)."""
        await self.start()
        try:
            await asyncio.Event().wait()
        finally:
            await self.close()

    # ------------------------------------------------------------------ threads (tests, embedding)
    def start_in_thread(self, timeout: float = 10.0) -> str:
        """Run the server on its own event loop in a daemon thread; return the URL."""
        ready = threading.Event()
        box: dict[str, Any] = {}

        def run() -> None:
            loop = asyncio.new_event_loop()
            self._loop = loop
            asyncio.set_event_loop(loop)
            try:
                box["url"] = loop.run_until_complete(self.start())
            except BaseException as exc:  # report bind errors to the caller
                box["error"] = exc
                ready.set()
                return
            ready.set()
            loop.run_forever()
            loop.run_until_complete(self.close())
            loop.close()

        self._thread = threading.Thread(target=run, name="clusterspace-pilot", daemon=True)
        self._thread.start()
        if not ready.wait(timeout):
            raise TimeoutError("pilot server did not start")
        if "error" in box:
            raise box["error"]
        return box["url"]

    def call(self, fn: Any, *args: Any) -> Any:
        """Run ``fn(*args)`` on the server's loop thread and return its result."""
        assert self._loop is not None
        fut: asyncio.Future = asyncio.run_coroutine_threadsafe(_acall(fn, *args), self._loop)
        return fut.result(5.0)

    def stop_thread(self) -> None:
        """Stop a server started with :meth:`start_in_thread`."""
        if self._loop is not None and self._thread is not None:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(10.0)


async def _acall(fn: Any, *args: Any) -> Any:
    return fn(*args)
