"""Pilot station under stalled, vanished and hostile clients, over real loopback sockets.

Each test runs a real :class:`PilotServer` (aiohttp, its own event loop in a thread) and talks
to it with real sockets: a raw socket that completes the WebSocket handshake and never reads,
a WebSocket client in a child process that is frozen with SIGSTOP (its kernel keeps the
connection open and acknowledges data, but nothing answers pings), an aiohttp client sending
generated hostile messages, and raw HTTP requests with malformed headers.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import logging
import math
import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import clusterspace
from clusterspace.pilot.protocol import MAX_MESSAGE_BYTES, ProtocolError, parse_message
from pilot_helpers import running_server, samples, wait_until

SRC = str(Path(clusterspace.__file__).resolve().parents[1])


# ---------------------------------------------------------------------------- helpers
def raw_ws_handshake(port: int, rcvbuf: int | None = None, path: str = "/ws") -> socket.socket:
    """A TCP socket that has completed the WebSocket handshake and read nothing after it."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    if rcvbuf is not None:  # before connect, so the window stays small
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.settimeout(10)
    s.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall((f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
               f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
               f"Sec-WebSocket-Version: 13\r\nOrigin: http://127.0.0.1:{port}\r\n\r\n").encode())
    head = b""
    while b"\r\n\r\n" not in head:  # one byte at a time: leave every frame unread
        b = s.recv(1)
        if not b:
            raise AssertionError(f"handshake failed: {head!r}")
        head += b
    assert head.startswith(b"HTTP/1.1 101"), head
    return s


def raw_http(port: int, request: bytes) -> int:
    """Send one raw HTTP request; return the response's status code (0: connection closed)."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(request)
        data = b""
        try:
            while b"\r\n" not in data:
                chunk = s.recv(4096)
                if not chunk:
                    break
                data += chunk
        except ConnectionResetError:
            pass
    if not data:
        return 0
    return int(data.split(b" ", 2)[1])


def disconnects(server) -> list[dict]:
    return [ev for ev in server.call(lambda: list(server.station.events))
            if ev["kind"] == "disconnect"]


def connects(server) -> list[dict]:
    return [ev for ev in server.call(lambda: list(server.station.events))
            if ev["kind"] == "connect"]


def tick_gaps(walls: list[float]) -> np.ndarray:
    return np.diff(np.asarray(walls, dtype=float))


def has_nan(x) -> bool:
    if isinstance(x, float):
        return math.isnan(x) or math.isinf(x)
    if isinstance(x, dict):
        return any(has_nan(v) for v in x.values())
    if isinstance(x, list):
        return any(has_nan(v) for v in x)
    return False


_FROZEN_CLIENT = r"""
import asyncio, sys, aiohttp
async def main(url, origin):
    async with aiohttp.ClientSession() as s:
        async with s.ws_connect(url, headers={"Origin": origin}, autoping=True) as ws:
            print("ready", flush=True)
            async for _ in ws:
                pass
asyncio.run(main(sys.argv[1], sys.argv[2]))
"""


# ---------------------------------------------------------------------------- stalled clients
def test_stalled_and_vanished_clients_never_stall_the_servo_loop_and_estop_stops_at_once():
    """A client that never reads plus one frozen without closing: the servo loop keeps its
    rate for 30 s, both are dropped (the frozen one for missed pings), and an E-STOP from a
    healthy client zeroes every robot command on the next tick."""
    speed = 8.0
    with running_server(speed=speed) as srv:
        port = srv.port
        origin = f"http://127.0.0.1:{port}"
        url = f"ws://127.0.0.1:{port}/ws"
        nominal = speed / srv.live.dt  # ticks per wall-clock second
        wait_until(lambda: srv.station.ticks > 20, timeout=60, what="warm-up ticks")
        env = dict(os.environ, PYTHONPATH=SRC)
        frozen = subprocess.Popen([sys.executable, "-c", _FROZEN_CLIENT, url, origin], env=env,
                                  stdout=subprocess.PIPE, text=True)
        try:
            assert frozen.stdout.readline().strip() == "ready"
            wait_until(lambda: len(connects(srv)) >= 1, what="the frozen client connected")
            os.kill(frozen.pid, signal.SIGSTOP)
            t_frozen = time.monotonic()
            non_reader = raw_ws_handshake(port, rcvbuf=2048)
            wait_until(lambda: len(connects(srv)) >= 2, what="the non-reading client connected")
            frozen_cid, reader_cid = connects(srv)[0]["client"], connects(srv)[1]["client"]
            result = asyncio.run(_healthy_client_run(srv, url, origin, duration=30.0))
            non_reader.close()
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.kill(frozen.pid, signal.SIGCONT)
            frozen.kill()
            frozen.wait(10)
        gone = {ev["client"]: ev for ev in disconnects(srv)}
        # Both stalled clients were dropped, each with its reason, while the healthy one stayed.
        assert frozen_cid in gone and "heartbeat" in gone[frozen_cid]["reason"], gone
        assert reader_cid in gone, gone
        assert gone[reader_cid]["reason"].startswith(("heartbeat", "send stalled")), gone
        assert gone[result["healthy_cid"]]["reason"] == "closed"  # it left only at the end
        assert gone[result["healthy_cid"]]["mono"] > result["t_stop"]
        # The frozen client answered its last ping before SIGSTOP: it is dropped within
        # PING_INTERVAL * 1.5 = 1.8 s of going silent (2 s more allowed for a loaded machine).
        silent = gone[frozen_cid]["mono"] - t_frozen
        print(f"frozen client dropped {silent:.2f} s after SIGSTOP")
        assert silent < 2.0 + 2.0, silent
        # The servo loop kept its schedule for the whole 30 s: no freeze, about the nominal rate.
        walls = [w for w in result["walls"] if result["t_start"] <= w <= result["t_stop"]]
        gaps = tick_gaps(walls)
        span = result["t_stop"] - result["t_start"]
        assert span >= 30.0
        print(f"{len(walls)} ticks in {span:.1f} s (nominal {nominal:g}/s), longest gap "
              f"{gaps.max() * 1e3:.1f} ms")
        # (before, the non-reading client froze the loop for good once ~3 MB had queued)
        assert gaps.max() < 2.0, f"the servo loop stalled for {gaps.max():.2f} s"
        assert len(walls) >= 0.5 * nominal * span, (len(walls), nominal * span)
        # Robots were moving before the E-STOP; the first tick after it commanded zero to all.
        before, after = result["before_estop"], result["after_estop"]
        assert any(np.abs(s.commands).max() > 1e-3 for s in before[-20:])
        assert after, "no tick after the e-stop"
        for s in after:
            assert s.held and np.all(s.commands == 0) and np.all(s.dR_cmd == 0), s
        assert result["estop_state"]["estop"] and result["estop_state"]["held"]


async def _healthy_client_run(srv, url: str, origin: str, duration: float) -> dict:
    """A well-behaved page: heartbeats every 100 ms, runs the trajectory, then E-STOPs."""
    import aiohttp

    out: dict = {}
    async with aiohttp.ClientSession() as s, s.ws_connect(url, headers={"Origin": origin}) as ws:
        init = await ws.receive_json(timeout=10)
        assert init["type"] == "init"
        states: list[dict] = []
        replies: list[dict] = []

        async def reader() -> None:
            async for m in ws:
                if m.type != aiohttp.WSMsgType.TEXT:
                    break
                d = json.loads(m.data)
                (states if d["type"] == "state" else replies).append(d)

        rtask = asyncio.create_task(reader())
        seq = 0

        async def heartbeat() -> None:
            nonlocal seq
            await ws.send_json({"type": "heartbeat", "seq": seq, "t": float(seq)})
            seq += 1

        mine = await asyncio.to_thread(lambda: connects(srv)[-1]["client"])
        out["healthy_cid"] = mine
        await heartbeat()
        await ws.send_json({"type": "take_control"})  # nobody gets control by connecting
        await ws.send_json({"type": "trajectory", "action": "start"})
        out["t_start"] = time.monotonic()
        while time.monotonic() - out["t_start"] < duration:
            await heartbeat()
            await asyncio.sleep(0.1)
        out["t_stop"] = time.monotonic()
        t_send = time.monotonic()
        await ws.send_json({"type": "estop"})
        deadline = time.monotonic() + 20
        while not any(r.get("of") == "estop" for r in replies):
            assert time.monotonic() < deadline, "no e-stop ack"
            await heartbeat()
            await asyncio.sleep(0.05)
        # Let a few ticks run after the e-stop, then read what the station did.
        n0 = len(states)
        while len(states) < n0 + 5:
            assert time.monotonic() < deadline, "no states after the e-stop"
            await asyncio.sleep(0.05)
        out["estop_state"] = states[-1]
        evs = await asyncio.to_thread(lambda: srv.call(lambda: list(srv.station.events)))
        t_estop = min(ev["mono"] for ev in evs if ev["mono"] >= t_send and (
            ev["kind"] == "estop" or (ev["kind"] == "hold" and ev.get("reason") == "e-stop")))
        smp = await asyncio.to_thread(samples, srv)
        out["walls"] = [x.wall for x in smp]
        out["before_estop"] = [x for x in smp if x.wall < t_estop]
        out["after_estop"] = [x for x in smp if x.wall >= t_estop]
        rtask.cancel()
    return out


def test_a_client_that_stops_reading_is_dropped_when_its_send_stalls():
    """With pings far apart, the send-stall limit alone drops a client whose buffers fill."""
    with running_server(speed=50.0, ping_interval=10.0) as srv:
        s = raw_ws_handshake(srv.port, rcvbuf=2048)
        try:
            cid = wait_until(lambda: connects(srv), what="connected")[-1]["client"]
            ev = wait_until(lambda: next((e for e in disconnects(srv) if e["client"] == cid),
                                         None), timeout=30, what="the stalled client dropped")
            assert ev["reason"].startswith("send stalled"), ev
            assert ev["skipped"] > 0  # state frames were replaced, not queued without bound
            n = srv.station.ticks
            wait_until(lambda: srv.station.ticks > n + 10, what="ticks after the drop")
        finally:
            s.close()


# ---------------------------------------------------------------------------- hostile input
def _hostile_messages(rng: random.Random, n: int) -> list[tuple[list[str | bytes], str]]:
    """``n`` generated messages in units ``(frames, expect)``; ``expect`` is ``"error"`` (each
    frame gets an error reply), ``"any"`` (a reply or none), or ``"close"`` (the station
    closes the connection: a frame beyond the WebSocket size limit)."""
    fields = {
        "heartbeat": {"seq": 1, "t": 0.5, "visible": True},
        "pilot": {"vx": 0.1, "vy": 0.0, "wz": 0.0, "grow": 0.0, "deadman": True,
                  "source": "keyboard"},
        "mode": {"mode": "pilot"},
        "setpoint": {"values": {"xc": 1.0}},
        "trajectory": {"action": "start"},
        "visibility": {"visible": True},
        "gamepad": {"connected": True, "id": "pad"},
    }
    bad_values = [float("nan"), float("inf"), -float("inf"), 1e308, -1e308, 1e12, 10**400,
                  "1", "", "true", None, [], {}, [1, 2], {"a": 1}, True, -1, 2**64,
                  "\ud800", "x" * 5000]
    units: list[tuple[list[str | bytes], str]] = []
    count = 0

    def dumps(obj) -> str:
        return json.dumps(obj, allow_nan=True)  # NaN/Infinity literals on purpose

    while count < n:
        kind = rng.randrange(12)
        if kind == 0:  # deep nesting, arrays or objects, inside or beyond the size limit
            depth = rng.choice([9, 20, 100, 980, 5000, 20000])
            raw = rng.choice(["[" * depth, '{"a":' * depth, '{"type": "setpoint", "values": '
                              + "[" * depth + "]" * depth + "}"])
            frames, expect = [raw[:60000]], "error"
        elif kind == 1:  # huge and non-finite numbers in every numeric field
            t = rng.choice(["heartbeat", "pilot", "setpoint"])
            msg = {"type": t, **json.loads(json.dumps(fields[t]))}
            v = rng.choice([float("nan"), float("inf"), -float("inf"), 1e308, 1e300, 1e10,
                            10**400, -10**30])
            if t == "setpoint":
                msg["values"] = {rng.choice(["xc", "yc", "thc", "p", "q", "beta"]): v}
            else:
                msg[rng.choice(["t", "seq"] if t == "heartbeat" else ["vx", "vy", "wz",
                                                                        "grow"])] = v
            frames, expect = [dumps(msg) if not isinstance(v, int) or abs(v) < 10**300
                              else dumps(msg).replace(str(v), "9" * 400)], "error"
        elif kind == 2:  # wrong types for one field
            t = rng.choice(list(fields))
            msg = {"type": t, **json.loads(json.dumps(fields[t]))}
            key = rng.choice(list(fields[t]))
            good = fields[t][key]
            v = rng.choice([b for b in bad_values if type(b) is not type(good)
                            and not (isinstance(good, float) and type(b) is int
                                     and abs(b) < 1e9)])
            msg[key] = v
            frames, expect = [dumps(msg)], "error"
        elif kind == 3:  # oversize frames: refused with an error, or closed beyond the limit
            if rng.random() < 0.9:
                frames = ['{"type": "estop", "pad": "' + "a" * rng.randrange(
                    MAX_MESSAGE_BYTES, 4 * MAX_MESSAGE_BYTES - 100) + '"}']
                expect = "error"
            else:
                frames, expect = ["[" + "0," * (4 * MAX_MESSAGE_BYTES) + "0]"], "close"
        elif kind == 4:  # a flood of e-stops and resets
            k = rng.randrange(20, 200)
            frames = [dumps({"type": rng.choice(["estop", "reset"])}) for _ in range(k)]
            expect = "any"
        elif kind == 5:  # not an object, no type, unknown type, extra field
            frames = [rng.choice(["null", "1", '"estop"', "[]", "{}", '{"type": null}',
                                  '{"type": "warp"}', '{"type": "estop", "x": 1}',
                                  '{"type": ["estop"]}', "\x00", "", "{" * 3, "NaN",
                                  '{"type": "estop"} trailing'])]
            expect = "error"
        elif kind == 6:  # binary frames
            frames, expect = [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 64)))], \
                "error"
        elif kind == 7:  # setpoint with random (often out of range) values and names
            vals = {rng.choice(["xc", "yc", "thc", "p", "q", "beta", "phi1", "nope", "\u00e9"]):
                    rng.uniform(-1e6, 1e6) if rng.random() < 0.5 else rng.uniform(-20, 20)
                    for _ in range(rng.randrange(1, 5))}
            frames, expect = [dumps({"type": "setpoint", "values": vals})], "any"
        else:  # valid messages of every kind, in random order (modes change under them)
            t = rng.choice(list(fields))
            msg = {"type": t, **json.loads(json.dumps(fields[t]))}
            if t == "pilot":
                msg.update(vx=rng.uniform(-1, 1), deadman=rng.random() < 0.5)
            elif t == "mode":
                msg["mode"] = rng.choice(["pilot", "setpoint", "trajectory"])
            elif t == "trajectory":
                msg["action"] = rng.choice(["start", "pause", "resume"])
            frames, expect = [dumps(msg)], "any"
        units.append((frames, expect))
        count += len(frames)
    return units


async def _connect_reading(session, url: str, origin: str):
    """A WebSocket and a task reading it all the time into a queue (as a page's network stack
    does: a client that stops reading for 2 s is rightly dropped by the station)."""
    import aiohttp

    ws = await session.ws_connect(url, headers={"Origin": origin}, max_msg_size=0)
    inbox: asyncio.Queue = asyncio.Queue()

    async def pump() -> None:
        while True:
            m = await ws.receive()
            await inbox.put(m)
            if m.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED,
                          aiohttp.WSMsgType.CLOSING, aiohttp.WSMsgType.ERROR):
                return

    task = asyncio.create_task(pump())
    first = await asyncio.wait_for(inbox.get(), 10)
    assert json.loads(first.data)["type"] == "init"
    return ws, inbox, task


async def _hostile_client(url: str, origin: str, units) -> dict:
    """Send every unit followed by a sentinel heartbeat; match replies to units."""
    import aiohttp

    stats = {"answered": 0, "closed": 0, "states": 0, "nan_states": 0, "sent": 0}
    seq = 10**6
    async with aiohttp.ClientSession() as session:
        ws, inbox, pump = await _connect_reading(session, url, origin)
        i = 0
        while i < len(units):
            batch = units[i:i + 20]
            sentinels = []
            closing = any(expect == "close" for _, expect in batch)
            try:
                for frames, _ in batch:
                    for f in frames:
                        if isinstance(f, bytes):
                            await ws.send_bytes(f)
                        else:
                            await ws.send_str(f)
                        stats["sent"] += 1
                    seq += 1
                    sentinels.append(seq)
                    await ws.send_json({"type": "heartbeat", "seq": seq, "t": 0.0})
            except ConnectionResetError:  # the station's close arrived while still sending
                assert closing, "connection reset unexpectedly"
            replies: list[list[dict]] = [[] for _ in batch]
            k = 0
            deadline = time.monotonic() + 30
            while k < len(batch):
                assert time.monotonic() < deadline, "no reply within 30 s"
                m = await asyncio.wait_for(inbox.get(), 30)
                if m.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED,
                              aiohttp.WSMsgType.CLOSING, aiohttp.WSMsgType.ERROR):
                    assert closing, f"closed unexpectedly: {m}"
                    # 1009 "message too big"; 1006 when the station's close frame was lost to
                    # the TCP reset of a client still sending (a race on the client's side)
                    assert ws.close_code in (1009, 1006), ws.close_code
                    stats["closed"] += 1
                    break
                d = json.loads(m.data)
                if d["type"] == "state":
                    stats["states"] += 1
                    stats["nan_states"] += has_nan(d)
                    continue
                if d["type"] == "pong" and d["seq"] == sentinels[k]:
                    k += 1
                    continue
                replies[k].append(d)
            else:
                for (frames, expect), got in zip(batch, replies, strict=True):
                    if expect == "error":
                        assert len(got) == len(frames) and all(
                            r["type"] == "error" and r["message"] for r in got), (frames, got)
                    else:
                        assert len(got) <= len(frames), (frames, got)
                        assert all(r["type"] in ("ack", "error", "pong") for r in got), got
                    stats["answered"] += len(frames)
                i += len(batch)
                continue
            # The station closed the connection (an over-limit frame): reconnect and go on
            # from the unit after the one that closed it.
            await ws.close()
            pump.cancel()
            close_at = next(j for j, (_, e) in enumerate(batch) if e == "close")
            stats["answered"] += sum(len(f) for f, _ in batch[:close_at + 1])
            i += close_at + 1
            ws, inbox, pump = await _connect_reading(session, url, origin)
        await ws.close()
        pump.cancel()
    return stats


def test_generated_hostile_messages_are_all_answered_and_change_nothing_unsafe(caplog):
    """10^4 generated hostile messages: each answered (or the connection closed cleanly),
    no traceback logged, the servo loop at its rate, no NaN in any state or command."""
    caplog.set_level(logging.INFO)
    rng = random.Random(20091210)
    units = _hostile_messages(rng, 10_000)
    n_frames = sum(len(f) for f, _ in units)
    assert n_frames >= 10_000
    # The generator's "error" units really are refused by the protocol (not by luck).
    for frames, expect in units[:400]:
        if expect == "error":
            for f in frames:
                if isinstance(f, str):
                    with pytest.raises(ProtocolError):
                        parse_message(f)
    with running_server() as srv:
        origin = f"http://127.0.0.1:{srv.port}"
        wait_until(lambda: srv.station.ticks > 20, timeout=60, what="warm-up ticks")
        t0 = time.monotonic()
        stats = asyncio.run(_hostile_client(f"ws://127.0.0.1:{srv.port}/ws", origin, units))
        t1 = time.monotonic()
        smp = samples(srv)
        rate = srv.call(srv.station.tick_rate)
        ticks = srv.station.ticks
        wait_until(lambda: srv.station.ticks > ticks + 5, what="ticks after the hostile run")
        nominal = srv.speed / srv.live.dt
    assert stats["answered"] == n_frames and stats["sent"] >= n_frames  # resent after a close
    assert stats["states"] > 0 and stats["nan_states"] == 0
    start = max(t0, smp[0].wall)  # the station keeps the last 4000 ticks
    walls = [s.wall for s in smp if start <= s.wall <= t1]
    gaps = tick_gaps(walls)
    assert len(walls) >= 0.5 * nominal * (t1 - start)
    print(f"{n_frames} frames in {t1 - t0:.1f} s; {len(walls)} ticks (nominal "
          f"{nominal * (t1 - start):.0f}), longest gap {gaps.max() * 1e3:.0f} ms, last rate "
          f"{rate:.1f}/s, {stats}")
    # (before, one flooding client froze the loop: 0.3 ticks/s, gaps of 6 s)
    assert gaps.max() < 2.0, f"the servo loop stalled for {gaps.max():.2f} s"
    for s in smp:
        assert s.commands is None or np.isfinite(s.commands).all()
        assert np.isfinite(s.dR_cmd).all() and np.isfinite(s.C_des).all()
    tracebacks = [r for r in caplog.records if r.exc_info or "Traceback" in r.getMessage()]
    assert not tracebacks, tracebacks[0].getMessage()


def test_nesting_and_number_limits_are_checked_before_parsing():
    for raw in ["[" * 980, '{"a":' * 100 + "1" + "}" * 100, "[" * 200000]:
        with pytest.raises(ProtocolError, match=r"nested deeper|larger"):
            parse_message(raw)
    # brackets inside strings are not nesting
    m = parse_message('{"type": "gamepad", "connected": true, "id": "[[[[[[[[[[[[{{{{{{"}')
    assert m.id.startswith("[[[")
    for raw, field in [('{"type": "heartbeat", "seq": 1, "t": 1e999}', "t"),
                       ('{"type": "setpoint", "values": {"p": 1e300}}', "values.p"),
                       ('{"type": "heartbeat", "seq": ' + "9" * 400 + ', "t": 0}', "seq"),
                       ('{"type": "pilot", "deadman": 1}', "deadman"),
                       ('{"type": "pilot", "deadman": true, "vx": "0.5"}', "vx"),
                       ('{"type": "visibility", "visible": "false"}', "visible")]:
        with pytest.raises(ProtocolError, match=field):
            parse_message(raw)


# ---------------------------------------------------------------------------- headers
def test_malformed_headers_get_400_or_401_never_a_server_error(caplog):
    caplog.set_level(logging.INFO)
    token = "correct-horse-battery"
    with running_server(host="0.0.0.0", token=token) as srv:
        port = srv.port

        def req(*headers: bytes, path: bytes = b"/api/state") -> int:
            return raw_http(port, b"GET " + path + b" HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                            + b"".join(h + b"\r\n" for h in headers) + b"\r\n")

        assert req(b"Authorization: Bearer " + token.encode()) == 200
        cases = {
            "latin-1 bearer": req(b"Authorization: Bearer \xff\xfe" + b"\xff" * 30),
            "utf-8 bearer": req("Authorization: Bearer j\u00e9\u20ac\U0001f600".encode()),
            "empty bearer": req(b"Authorization: Bearer "),
            "bearer only": req(b"Authorization: Bearer"),
            "bad cookie": req(b"Cookie: ===;;;\"\\; =" + b"\xff" * 8),
            "unterminated cookie": req(f'Cookie: clusterspace_pilot_{port}="abc'.encode()),
            "non-ascii cookie": req(f"Cookie: clusterspace_pilot_{port}=".encode() + b"\xff\xfe"),
            "huge header": req(b"X-Big: " + b"a" * 100_000),
            "many headers": req(*[b"X-%d: 1" % i for i in range(500)]),
            "bad token query": req(path=b"/api/state?token=%ff%fe%00"),
            "non-ascii query": req(path=b"/api/state?token=\xff\xfe"),
            "bad request line": raw_http(port, b"GET /\x00 HTTP/1.1\r\nHost: x\r\n\r\n"),
        }
        bad = {k: v for k, v in cases.items() if v not in (400, 401)}
        assert not bad, bad
        assert req(b"Authorization: Bearer " + token.encode()) == 200  # still serving
    with running_server() as srv:  # loopback, no token: the Host header is checked
        port = srv.port

        def host(value: bytes) -> int:
            return raw_http(port, b"GET /api/state HTTP/1.1\r\nHost: " + value + b"\r\n\r\n")

        assert host(b"127.0.0.1:%d" % port) == 200
        cases = {v: host(v) for v in [b"[::1", b"[", b"127.0.0.1:99999", b"127.0.0.1:x",
                                      b"\xff\xfe", b"", b"a" * 5000, b"[::1]]", b"::::"]}
        bad = {k: v for k, v in cases.items() if v not in (400, 421)}
        assert not bad, bad
        assert host(b"evil.example") == 421
        ws = raw_http(port, (f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket"
                             "\r\nConnection: Upgrade\r\nSec-WebSocket-Key: "
                             "dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
                             "Origin: http://[\r\n\r\n").encode())
        assert ws == 403
        assert host(b"127.0.0.1:%d" % port) == 200
    errors = [r for r in caplog.records if r.exc_info or r.levelno >= logging.ERROR]
    assert not errors, errors[0].getMessage()


# ---------------------------------------------------------------------------- audit trail
async def _session(url: str, origin: str) -> list[dict]:
    import aiohttp

    async with aiohttp.ClientSession() as s, s.ws_connect(url, headers={"Origin": origin}) as ws:
        assert (await ws.receive_json(timeout=10))["type"] == "init"
        got = []
        for msg in ({"type": "heartbeat", "seq": 1, "t": 0.0}, {"type": "take_control"},
                    {"type": "estop"},
                    {"type": "reset"}, {"type": "pilot", "vx": 9, "deadman": True}):
            await ws.send_json(msg)
            while True:
                d = await ws.receive_json(timeout=10)
                if d["type"] != "state":
                    got.append(d)
                    break
    return got


def test_events_and_ticks_are_recorded_to_events_jsonl_and_log_mcap(tmp_path):
    from mcap.reader import make_reader

    out = tmp_path / "session"
    with running_server(out=out) as srv:
        origin = f"http://127.0.0.1:{srv.port}"
        replies = asyncio.run(_session(f"ws://127.0.0.1:{srv.port}/ws", origin))
        assert [r["type"] for r in replies] == ["pong", "ack", "ack", "ack", "error"]
        wait_until(lambda: disconnects(srv), what="the disconnect event")
        n = srv.station.ticks
        wait_until(lambda: srv.station.ticks > n + 20, timeout=30, what="ticks recorded")
        # Written as it happens (not only at the end): the disconnect is already on disk.
        wait_until(lambda: '"disconnect"' in (out / "events.jsonl").read_text(),
                   what="events.jsonl written while running")
    lines = (out / "events.jsonl").read_text().splitlines()
    events = [json.loads(ln) for ln in lines]
    kinds = [e["kind"] for e in events]
    for k in ("connect", "takeover", "estop", "reset", "refused", "disconnect", "stopped"):
        assert k in kinds, kinds
    assert (kinds.index("connect") < kinds.index("takeover") < kinds.index("estop")
            < kinds.index("reset"))
    assert any(e["kind"] == "hold" and e.get("reason") == "e-stop" for e in events)
    assert kinds.index("connect") < kinds.index("refused") < kinds.index("disconnect")
    refused = next(e for e in events if e["kind"] == "refused")
    assert "vx" in refused["message"] and refused["client"] == events[kinds.index("connect")][
        "client"]
    gone = next(e for e in events if e["kind"] == "disconnect")
    assert gone["reason"] == "closed" and gone["refused"] == 1
    for e in events:
        assert isinstance(e["wall"], float) and abs(e["wall"] - time.time()) < 3600
        assert isinstance(e["t"], float) and e["t"] >= 0
    walls = [e["wall"] for e in events]
    assert walls == sorted(walls)
    with open(out / "log.mcap", "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_summary() is not None  # finished cleanly
        mcap_events, states = [], []
        for _schema, channel, message in reader.iter_messages():
            d = json.loads(message.data)
            if channel.topic == "/events":
                mcap_events.append(d)
                assert message.log_time == round(d["wall"] * 1e9)
            elif channel.topic == "/pilot/state":
                states.append(d)
    assert [e["kind"] for e in mcap_events] == kinds
    assert mcap_events == events
    assert len(states) > 10 and all(d["type"] == "state" for d in states)
    ticks = [d["tick"] for d in states]
    assert ticks == sorted(ticks) and len(set(ticks)) == len(ticks)


def test_an_output_folder_holding_files_is_refused(tmp_path):
    from clusterspace.pilot.audit import default_out_dir
    from clusterspace.pilot.server import PilotServer
    from pilot_helpers import open_live

    full = tmp_path / "mine"
    full.mkdir()
    (full / "notes.txt").write_text("keep me")
    env = dict(os.environ, PYTHONPATH=SRC)
    r = subprocess.run([sys.executable, "-m", "clusterspace", "pilot", "--port", "0", "--out",
                        str(full)], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "did not make and it is not empty" in r.stderr
    assert str(full) in r.stderr and r.stderr.startswith("clusterspace pilot: error: --out ")
    assert (full / "notes.txt").read_text() == "keep me" and len(list(full.iterdir())) == 1
    srv = PilotServer(open_live(), port=0, out=full)
    with pytest.raises(ValueError, match=r"--out .* did not make and it is not empty"):
        asyncio.run(srv.start())
    # The default is a fresh folder under out/pilot/, never an existing one.
    a = default_out_dir("paper-fig7", root=tmp_path)
    a.mkdir()
    b = default_out_dir("paper-fig7", root=tmp_path)
    assert a != b and not b.exists() and b.parent == tmp_path and "paper-fig7" in b.name
