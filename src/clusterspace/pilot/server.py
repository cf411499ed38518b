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
- A malformed header (a non-ASCII token, an unparsable ``Host`` or ``Origin``) gets 400 or
  401, never a server error.
- Frames are size- and depth-limited before parsing; a malformed or out-of-range message gets
  ``{"type": "error"}`` naming the field and changes nothing; an exception inside a handler is
  logged once, answered, and never stops the server.

Clients never slow the servo loop
---------------------------------
The servo loop ticks on its own schedule and never awaits a client. Each client has a sender
task: the loop drops each tick's ``state`` into the client's one-frame slot (latest state
wins: a slow client skips stale frames) and replies (``pong``, ``ack``, ``error``) into a
small bounded queue, both without waiting. A client whose send does not complete within
:data:`SEND_STALL` seconds (its socket buffers are full: it stopped reading), or that answers
no WebSocket ping for :data:`PING_INTERVAL` + :data:`PING_INTERVAL`/2 seconds, is disconnected
and the reason recorded. A client flooding messages is read one message per event-loop turn,
so the servo loop keeps its turn; one whose replies back up is no longer read until its
replies drain (TCP pushes back on it, not on the station).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import hmac
import itertools
import json
import logging
import math
import re
import secrets
import socket
import threading
import time
from collections import deque
from importlib import resources
from pathlib import Path
from typing import Any
from urllib.parse import quote, urlsplit

from aiohttp import WSMsgType, web
from aiohttp.http_exceptions import HttpProcessingError

from clusterspace.base import is_loopback
from clusterspace.pilot.audit import json_safe
from clusterspace.pilot.language import VerbalCommander, parse_verbal_message
from clusterspace.pilot.live import LiveSession
from clusterspace.pilot.protocol import MAX_MESSAGE_BYTES, ProtocolError, parse_message
from clusterspace.pilot.station import PilotStation

__all__ = ["PING_INTERVAL", "SEND_STALL", "PilotServer", "is_loopback"]

log = logging.getLogger("clusterspace.pilot")

COOKIE = "clusterspace_pilot"  # + "_<port>": cookies are per host, not per port
#: Seconds between WebSocket pings to a client that sent nothing; a ping unanswered for half
#: this closes the connection, so a vanished peer is dropped within 1.5x this (1.8 s) of going
#: silent, and a page has 0.6 s to answer a ping on a loaded machine.
PING_INTERVAL = 1.2
#: Seconds a send to one client may take before that client is disconnected.
SEND_STALL = 2.0
#: Replies (pong, ack, error) queued for one client before its messages stop being read.
MAX_PENDING_REPLIES = 32
#: Per-client socket buffering, bytes: small, so a slow client gets recent frames, not a
#: backlog of stale ones, and a stalled one is noticed within SEND_STALL.
SEND_BUFFER = 64 * 1024
#: Refused messages recorded one by one per client per second (the rest are counted).
MAX_REFUSALS_RECORDED = 20
_STATIC_TYPES = {".html": "text/html", ".js": "text/javascript", ".css": "text/css",
                 ".svg": "image/svg+xml", ".png": "image/png", ".ico": "image/x-icon"}


#: A well-formed Host header: a name or an address (IPv6 in brackets), an optional port.
_HOST_HEADER = re.compile(r"(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+)(:[0-9]{1,5})?")


class _OneLineBadRequests(logging.Filter):
    """aiohttp logs a malformed HTTP request (answered 400) with a traceback; make it one line.

    Anyone who can reach the port can send one, so a traceback per request would let them
    fill the log with noise; the 400 itself is aiohttp's.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        if isinstance(exc, HttpProcessingError) and (exc.code or 400) < 500:
            peer = record.args[0] if isinstance(record.args, tuple) and record.args else "?"
            first = str(exc.message or exc).strip().splitlines()[0][:120]
            record.msg = "refused a malformed HTTP request from %s: %s %s"
            record.args = (peer, exc.code, first)
            record.exc_info = None
            record.exc_text = None
            record.levelno, record.levelname = logging.WARNING, "WARNING"
        return True


_http_log = logging.getLogger("clusterspace.pilot.http")
_http_log.addFilter(_OneLineBadRequests())


def _text_bytes(text: str) -> bytes:
    """A header value as bytes for a constant-time compare, whatever characters it holds."""
    return text.encode("utf-8", "surrogateescape")


class ClientLink:
    """One connected page: its WebSocket, its send slot and reply queue, and its sender task.

    The servo loop calls :meth:`offer_state` (never waits); the sender task writes the
    pending replies, oldest first, then the newest state, and disconnects the client when a
    send stalls.
    """

    def __init__(self, cid: int, ws: web.WebSocketResponse, transport: Any,
                 peer: str) -> None:
        self.cid = cid
        self.ws = ws
        self.transport = transport
        self.peer = peer
        self.connected_at = time.monotonic()
        self.state: str | None = None  # the latest state frame not yet sent
        self.replies: deque[str] = deque()
        self.wake = asyncio.Event()
        self.room = asyncio.Event()
        self.room.set()
        self.send_started: float | None = None  # monotonic time the current send began
        self.sent = 0
        self.skipped = 0  # state frames replaced before they could be sent (latest wins)
        self.received = 0
        self.refused = 0
        self.refusal_window = -math.inf  # start of the current one-second recording window
        self.refusals_in_window = 0
        self.refusals_suppressed = 0  # refusals not recorded one by one since the last record
        self.drop_reason: str | None = None
        self.task: asyncio.Task | None = None
        self.voice: Any = None  # this page's StreamingRecognizer while its microphone streams

    def offer_state(self, text: str) -> None:
        """Make ``text`` the next state frame to send, replacing one not yet sent."""
        if self.state is not None:
            self.skipped += 1
        self.state = text
        self.wake.set()

    async def put_reply(self, reply: dict[str, Any]) -> None:
        """Queue a reply; wait (this client's reader only) while its queue is full."""
        while len(self.replies) >= MAX_PENDING_REPLIES and self.drop_reason is None:
            self.room.clear()
            await self.room.wait()
        self.replies.append(json.dumps(json_safe(reply), allow_nan=False))
        self.wake.set()

    def post_reply(self, reply: dict[str, Any]) -> bool:
        """Queue a reply without waiting (from the event loop); False if the queue is full."""
        if len(self.replies) >= MAX_PENDING_REPLIES or self.drop_reason is not None:
            return False
        self.replies.append(json.dumps(json_safe(reply), allow_nan=False))
        self.wake.set()
        return True

    def stalled_for(self, now: float) -> float:
        """Seconds the current send has been waiting (0 when not sending)."""
        return 0.0 if self.send_started is None else now - self.send_started

    def drop(self, reason: str) -> None:
        """Disconnect at once, without a closing handshake (the peer may not be reading)."""
        if self.drop_reason is None:
            self.drop_reason = reason
        self.room.set()
        with contextlib.suppress(Exception):
            if self.transport is not None:
                self.transport.abort()

    async def run_sender(self) -> None:
        """Write replies and the latest state until the connection ends."""
        ws = self.ws
        try:
            while not ws.closed and self.drop_reason is None:
                await self.wake.wait()
                self.wake.clear()
                while self.drop_reason is None:
                    if self.replies:
                        text = self.replies.popleft()
                        self.room.set()
                    elif self.state is not None:
                        text, self.state = self.state, None
                    else:
                        break
                    self.send_started = time.monotonic()
                    try:
                        await asyncio.wait_for(ws.send_str(text), SEND_STALL)
                    except TimeoutError:
                        self.drop(f"send stalled for {SEND_STALL:g} s (client not reading)")
                        return
                    finally:
                        self.send_started = None
                    self.sent += 1
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # a closing transport: the reader sees why
            if not ws.closed:
                self.drop(f"send failed ({type(exc).__name__})")


def _static_dir() -> Path:
    return Path(str(resources.files("clusterspace.pilot") / "static"))


class PilotServer:
    """Serve one live session to the browser.

    Parameters
    ----------
    live : LiveSession
        The session to drive (see :func:`clusterspace.pilot.live.live_session`).
    host : str
        Address to bind; ``127.0.0.1`` by default.
    port : int
        TCP port; 0 picks a free one (see :attr:`port` after :meth:`start`).
    token : str or None
        Access token. Required for a non-loopback ``host``: when None there, one is generated.
    speed : float
        Simulated seconds per wall-clock second (1 = real time; the tests run faster).
    out : Path, str or None
        Output folder for the audit trail (``events.jsonl``, ``log.mcap``; see
        :mod:`clusterspace.pilot.audit`); must be new or empty. None records nothing to disk.
    ping_interval : float
        Seconds between WebSocket pings to a silent client (see :data:`PING_INTERVAL`).
    recognizer : dict, optional
        Settings of each page's speech recognizer
        (:class:`~clusterspace.pilot.speech.StreamingRecognizer`'s ``settings``, e.g.
        :data:`~clusterspace.pilot.speech.ADAPTED_SETTINGS`); default PocketSphinx's stock
        English model with its defaults.
    station_kwargs
        Passed to :class:`~clusterspace.pilot.station.PilotStation` (limits, heartbeat timeout).
    """

    def __init__(self, live: LiveSession, *, host: str = "127.0.0.1", port: int = 0,
                 token: str | None = None, speed: float = 1.0, out: Path | str | None = None,
                 ping_interval: float = PING_INTERVAL, foxglove: int | None = None,
                 recognizer: dict[str, Any] | None = None, **station_kwargs: Any):
        if not (ping_interval > 0 and ping_interval <= 10):
            raise ValueError(f"ping_interval: expected seconds in (0, 10], got {ping_interval!r}")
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
        #: Typed and spoken commands (read back, confirmed, applied through the station).
        self.commander = VerbalCommander(self.station)
        self.ping_interval = float(ping_interval)
        self.out = None if out is None else Path(out)
        self.recorder: Any = None  # the AuditRecorder once started with an output folder
        self.foxglove_port = foxglove  # serve a live Foxglove view on this loopback port
        #: Settings of each page's speech recognizer (empty: the stock model's defaults).
        self.recognizer = dict(recognizer or {})
        self.live_view: Any = None  # the LiveView once started
        self._clients: dict[int, ClientLink] = {}
        self._ids = itertools.count(1)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._runner: web.AppRunner | None = None
        self._servo: asyncio.Task | None = None
        self._thread: threading.Thread | None = None
        self.errors = 0  # servo-loop exceptions survived
        self._first_tick: asyncio.Event | None = None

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
            try:
                given = request.cookies.get(f"{COOKIE}_{self.port}")
            except Exception:  # an unparsable Cookie header carries no token
                given = None
        # Any characters at all (a non-ASCII header is decoded with surrogates): compare bytes.
        return given is not None and hmac.compare_digest(_text_bytes(given),
                                                         _text_bytes(self.token))

    def _host_ok(self, request: web.Request) -> bool:
        """True for a loopback ``Host``; raises ValueError for a malformed one."""
        if self.token is not None:
            return True
        raw = request.headers.get("Host", "")
        if not _HOST_HEADER.fullmatch(raw):
            raise ValueError(f"Host: malformed ({raw[:40]!r})")
        parts = urlsplit("//" + raw)
        if parts.port is not None and parts.port == 0:
            raise ValueError("Host: port 0")
        return is_loopback(parts.hostname or "")

    def _origin_ok(self, request: web.Request) -> bool:
        origin = request.headers.get("Origin")
        if not origin:
            return False
        try:
            parts = urlsplit(origin)
        except ValueError:
            return False
        return parts.scheme == "http" and parts.netloc.lower() == request.host.lower()

    @web.middleware
    async def _guard(self, request: web.Request, handler: Any) -> web.StreamResponse:
        try:
            host_ok = self._host_ok(request)
        except ValueError:  # e.g. "Host: [::1" (urlsplit: invalid IPv6 URL)
            return web.Response(status=400, text="bad request: malformed Host header\n")
        if not host_ok:
            return web.Response(status=421, text="misdirected request: unexpected Host\n")
        try:
            token_ok = self._token_ok(request)
        except (ValueError, UnicodeError):
            token_ok = False
        if not token_ok:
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
                                  "clients": len(self._clients),
                                  "tick_rate": st.tick_rate()})

    async def _ws(self, request: web.Request) -> web.StreamResponse:
        if not self._origin_ok(request):
            return web.Response(status=403, text="forbidden: WebSocket Origin mismatch\n")
        # autoping answers the peer's pings; heartbeat pings a silent peer and closes the
        # connection when no pong comes within half the interval.
        ws = web.WebSocketResponse(max_msg_size=MAX_MESSAGE_BYTES * 4,
                                   heartbeat=self.ping_interval)
        await ws.prepare(request)
        transport = request.transport
        peer = str(request.remote or "?")
        if transport is not None:
            # Small buffers between the station and the page: a slow page gets recent frames,
            # and one that stopped reading is noticed within SEND_STALL.
            with contextlib.suppress(Exception):
                transport.set_write_buffer_limits(high=SEND_BUFFER // 2)
            sock = transport.get_extra_info("socket")
            if sock is not None:
                with contextlib.suppress(OSError):
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER)
        cid = next(self._ids)
        link = ClientLink(cid, ws, transport, peer)
        self._clients[cid] = link
        link.task = asyncio.create_task(link.run_sender(), name=f"pilot-send-{cid}")
        reason = "closed"
        try:
            # Recorded before the station acts on it, so the trail reads cause then effect.
            self.station.record_event("connect", client=cid, peer=peer,
                                      clients=len(self._clients))
            self.station.connect(cid, f"page {cid} ({peer})")
            await link.put_reply(self.station.init_message(cid))
            async for frame in ws:
                link.received += 1
                if frame.type == WSMsgType.TEXT:
                    reply = self._dispatch(link, frame.data)
                elif frame.type == WSMsgType.BINARY and link.voice is not None:
                    reply = self._audio(link, frame.data)
                else:
                    reply = self._refuse(link, "message: expected a JSON text frame", None)
                if reply is not None:
                    await link.put_reply(reply)
                # A flood of buffered frames would otherwise be read without yielding: give
                # the servo loop (and every other client) its turn after each message.
                await asyncio.sleep(0)
        except asyncio.CancelledError:
            reason = "station stopped"
            raise
        except Exception:  # never let one connection's failure reach aiohttp as a traceback
            log.exception("pilot connection %d failed", cid)
            reason = "internal error"
        finally:
            self._clients.pop(cid, None)
            self._stop_voice(link)
            self.commander.pending.pop(cid, None)
            reason = self._close_reason(link, reason)
            if link.task is not None:
                link.task.cancel()
            if reason != "closed" and transport is not None:
                with contextlib.suppress(Exception):
                    transport.abort()  # a dead or stalled peer gets no closing handshake
            self.station.record_event(
                "disconnect", client=cid, reason=reason, code=ws.close_code,
                seconds=round(time.monotonic() - link.connected_at, 3), received=link.received,
                sent=link.sent, skipped=link.skipped, refused=link.refused)
            self.station.disconnect(cid)
            level = logging.INFO if reason == "closed" else logging.WARNING
            log.log(level, "pilot client %d (%s) disconnected: %s", cid, peer, reason)
        return ws

    @staticmethod
    def _close_reason(link: ClientLink, default: str) -> str:
        """Why a connection ended, in an operator's words."""
        if link.drop_reason is not None:
            return link.drop_reason
        exc = link.ws.exception()
        if isinstance(exc, asyncio.TimeoutError) or "PONG" in str(exc):
            return "heartbeat timeout (no pong)"
        if exc is not None:
            return f"protocol error ({type(exc).__name__}: {str(exc)[:120]})"
        code = link.ws.close_code
        if code is None or code == 1006:
            return "connection lost" if default == "closed" else default
        if code in (1000, 1001):
            return default
        return f"closed with code {code}"

    def _dispatch(self, link: ClientLink, raw: str) -> dict[str, Any] | None:
        cid = link.cid
        try:
            verbal = parse_verbal_message(raw) if len(raw) <= MAX_MESSAGE_BYTES else None
        except ValueError as exc:
            return self._refuse(link, str(exc), None)
        if verbal is not None:
            return self._verbal(link, verbal)
        try:
            msg = parse_message(raw)
        except ProtocolError as exc:
            return self._refuse(link, str(exc), None)
        try:
            return self.station.handle(cid, msg)
        except ValueError as exc:
            return self._refuse(link, str(exc), msg.type)
        except Exception as exc:  # never let one message stop the station
            log.exception("pilot message %r from client %d failed", msg.type, cid)
            return self._refuse(link, f"internal error: {type(exc).__name__}", msg.type)

    # ------------------------------------------------------------------ verbal commands
    def _verbal(self, link: ClientLink, msg: Any) -> dict[str, Any] | None:
        """A ``command``, ``confirm`` or ``voice`` message (see :mod:`.language`)."""
        try:
            if msg.type == "command":
                return self.commander.command(link.cid, msg.text, msg.source)
            if msg.type == "confirm":
                return self.commander.confirm(link.cid, msg.id, msg.accept)
            if msg.action == "stop":
                self._stop_voice(link)
                return {"type": "voice", "listening": False}
            return self._start_voice(link, msg.rate)
        except ValueError as exc:
            return self._refuse(link, str(exc), msg.type)
        except Exception as exc:  # never let one message stop the station
            log.exception("pilot %s message from client %d failed", msg.type, link.cid)
            return self._refuse(link, f"internal error: {type(exc).__name__}", msg.type)

    def _start_voice(self, link: ClientLink, rate: int) -> dict[str, Any]:
        from clusterspace.pilot.speech import SAMPLE_RATE, StreamingRecognizer

        if rate != SAMPLE_RATE:
            raise ValueError(f"voice rate: expected {SAMPLE_RATE} Hz audio, got {rate}")
        if link.voice is None:
            import importlib.util

            if importlib.util.find_spec("pocketsphinx") is None:
                raise ValueError("voice: speech recognition needs PocketSphinx (pip install "
                                 "'clusterspace[voice]')")
            loop = asyncio.get_running_loop()
            link.voice = StreamingRecognizer(
                self.station.cluster,
                lambda words: loop.call_soon_threadsafe(self._heard, link, words),
                settings=self.recognizer)
            self.station.record_event("voice", client=link.cid, listening=True)
        return {"type": "voice", "listening": True, "rate": SAMPLE_RATE}

    def _stop_voice(self, link: ClientLink) -> None:
        voice, link.voice = link.voice, None
        if voice is not None:
            threading.Thread(target=voice.close, daemon=True).start()  # never wait here
            self.station.record_event("voice", client=link.cid, listening=False)

    def _audio(self, link: ClientLink, data: bytes) -> dict[str, Any] | None:
        if len(data) % 2:
            return self._refuse(link, "voice audio: expected 16-bit PCM (an even number of "
                                "bytes)", "voice")
        link.voice.feed(data)
        return None

    def _heard(self, link: ClientLink, words: str) -> None:
        """An utterance recognized from ``link``'s microphone (on the event loop)."""
        if link.cid not in self._clients:
            return
        self.station.record_event("heard", client=link.cid, words=words)
        try:
            reply = self.commander.command(link.cid, words, "spoken")
        except ValueError as exc:
            reply = self._refuse(link, str(exc), "command")
            reply["heard"] = words
        except Exception as exc:
            log.exception("spoken command from client %d failed", link.cid)
            reply = self._refuse(link, f"internal error: {type(exc).__name__}", "command")
        link.post_reply(reply)

    def _refuse(self, link: ClientLink, message: str, of: str | None) -> dict[str, Any]:
        """The error reply to a refused message, recorded in the audit trail.

        At most :data:`MAX_REFUSALS_RECORDED` refusals per client per second are recorded one
        by one (a flood must not fill the disk); the rest are counted in the next record's
        ``suppressed`` and in the client's ``disconnect`` event.
        """
        link.refused += 1
        message = message[:300]
        now = time.monotonic()
        if now - link.refusal_window >= 1.0:
            link.refusal_window, link.refusals_in_window = now, 0
        link.refusals_in_window += 1
        if link.refusals_in_window <= MAX_REFUSALS_RECORDED:
            extra = {"suppressed": link.refusals_suppressed} if link.refusals_suppressed else {}
            link.refusals_suppressed = 0
            self.station.record_event("refused", client=link.cid, message=message, of=of,
                                      **extra)
        else:
            link.refusals_suppressed += 1
        reply: dict[str, Any] = {"type": "error", "message": message}
        if of is not None:
            reply["of"] = of
        return reply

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
            if self._first_tick is not None:
                self._first_tick.set()
            if state is not None and (self._clients or self.recorder is not None):
                self._publish(state)
            if state is not None and self.live_view is not None:
                try:  # the SDK queues per viewer on its own threads: this never waits
                    self.live_view.write(self.station._last_record)
                except Exception:
                    self.errors += 1
                    log.exception("foxglove live view failed; closing it")
                    self._close_view()
            self._drop_stalled()
            next_t += period
            delay = next_t - loop.time()
            if delay < -period:  # fell behind (a slow tick): do not try to catch up in a burst
                next_t = loop.time()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))

    def _publish(self, state: dict[str, Any]) -> None:
        """Hand one tick's state to every client and the log, without waiting on any."""
        try:
            text = json.dumps(state, allow_nan=False)
        except ValueError:  # a non-finite number slipped through: send it as null
            text = json.dumps(json_safe(state), allow_nan=False)
        for link in list(self._clients.values()):
            link.offer_state(text)
        if self.recorder is not None:
            self.recorder.state(time.time_ns(), text)

    def _drop_stalled(self) -> None:
        """Backstop to the sender's own timeout: drop any client stuck in one send too long."""
        now = time.monotonic()
        for link in list(self._clients.values()):
            if link.stalled_for(now) > SEND_STALL + 0.5:
                link.drop(f"send stalled for {SEND_STALL:g} s (client not reading)")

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
        if self.out is not None and self.recorder is None:
            from clusterspace.pilot.audit import AuditRecorder

            self.recorder = AuditRecorder(self.out, {
                "scenario": self.live.name, "cluster": self.live.cluster.name,
                "dt": self.live.dt, "speed": self.speed, "host": self.host,
                "limits": dataclasses.asdict(self.station.limits)})
            self.station.event_sinks.append(self.recorder.event)
        if self.foxglove_port is not None and self.live_view is None:
            from clusterspace.results.outputs import LiveView

            session = self.live.session
            self.live_view = LiveView(self.live.cluster,
                                      tuple(getattr(session, "command_names", ())),
                                      port=self.foxglove_port,
                                      name=f"clusterspace pilot: {self.live.name}")
            self.station.event_sinks.append(self._view_event)
        self._runner = web.AppRunner(self._app(), access_log=None, handle_signals=False,
                                     logger=_http_log)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        server = site._server
        if server is not None and server.sockets:
            self.port = int(server.sockets[0].getsockname()[1])
        self._first_tick = asyncio.Event()
        self._servo = asyncio.create_task(self._servo_loop())
        # The first tick may compile the loop's kernels (seconds on a loaded machine) and
        # holds the event loop meanwhile: the station is ready once it has run.
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._first_tick.wait(), 120.0)
        return self.url

    async def close(self) -> None:
        """Stop the servo loop, close every page, hold the robots, release the plant."""
        if self._servo is not None:
            self._servo.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._servo
        for link in list(self._clients.values()):
            link.drop_reason = link.drop_reason or "station stopped"
            with contextlib.suppress(Exception):
                await asyncio.wait_for(link.ws.close(), 1.0)
            link.drop("station stopped")
        with contextlib.suppress(Exception):
            self.live.session.hold("station stopped")
        if self._runner is not None:
            await self._runner.cleanup()
        self.station.record_event("stopped")
        self.live.close()
        if self.recorder is not None:
            with contextlib.suppress(ValueError):
                self.station.event_sinks.remove(self.recorder.event)
            self.recorder.close()
        self._close_view()

    def _view_event(self, ev: dict[str, Any]) -> None:
        if self.live_view is not None:
            self.live_view.event(float(ev.get("t", 0.0)), json_safe(ev))

    def _close_view(self) -> None:
        view, self.live_view = self.live_view, None
        if view is not None:
            with contextlib.suppress(ValueError):
                self.station.event_sinks.remove(self._view_event)
            with contextlib.suppress(Exception):
                view.close()

    async def serve_forever(self) -> None:
        """Start and run until cancelled (Ctrl-C)."""
        await self.start()
        try:
            await asyncio.Event().wait()
        finally:
            await self.close()

    # ------------------------------------------------------------------ threads (tests, embedding)
    def start_in_thread(self, timeout: float = 150.0) -> str:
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
