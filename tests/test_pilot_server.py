"""Pilot station without a browser: protocol validation, piloting limits, security, CLI."""

from __future__ import annotations

import asyncio
import json
import math
import os
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

import clusterspace
from clusterspace.pilot.motion import PausableMotion, PilotedMotion, PilotLimits, check_setpoint
from clusterspace.pilot.protocol import ProtocolError, parse_message
from clusterspace.pilot.server import is_loopback
from pilot_helpers import CHROMIUM, CHROMIUM_ARGS, open_live, running_server, wait_until

SRC = str(Path(clusterspace.__file__).resolve().parents[1])


# ---------------------------------------------------------------------------- protocol
@pytest.mark.parametrize(
    ("raw", "field"),
    [
        ("{", "JSON"),
        ("[]", "object"),
        ('{"vx": 1}', "type"),
        ('{"type": "warp"}', "type"),
        ('{"type": "pilot", "vx": 1.5, "deadman": true}', "vx"),
        ('{"type": "pilot", "vx": NaN, "deadman": true}', "vx"),
        ('{"type": "pilot", "vx": 0.1}', "deadman"),
        ('{"type": "pilot", "vx": 0.1, "deadman": true, "warp": 9}', "warp"),
        ('{"type": "setpoint", "values": {}}', "values"),
        ('{"type": "setpoint", "values": {"d": Infinity}}', "values.d"),
        ('{"type": "trajectory", "action": "rewind"}', "action"),
        ('{"type": "heartbeat", "seq": "x", "t": 0}', "seq"),
    ],
)
def test_malformed_messages_are_refused_naming_the_field(raw, field):
    with pytest.raises(ProtocolError, match=field):
        parse_message(raw)


def test_oversized_message_is_refused():
    with pytest.raises(ProtocolError, match="larger"):
        parse_message('{"type": "estop", "x": "' + "a" * 20000 + '"}')


def test_valid_messages_parse():
    m = parse_message('{"type": "pilot", "vx": -1, "vy": 0.5, "deadman": true, '
                      '"source": "gamepad"}')
    assert (m.vx, m.vy, m.wz, m.grow, m.deadman, m.source) == (-1, 0.5, 0, 0, True, "gamepad")
    assert parse_message('{"type": "setpoint", "values": {"d": 3}}').values == {"d": 3.0}


# ---------------------------------------------------------------------------- motion sources
def test_piloted_motion_respects_rate_and_acceleration_limits():
    cl = clusterspace.cluster("triangle3")
    lim = PilotLimits(speed=0.5, accel=1.0, turn_rate=0.2, turn_accel=0.4, size_rate=0.5,
                      size_accel=2.0, min_size=2.0, max_size=12.0)
    C0 = np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 10.0, 5.0, 1.2])
    m = PilotedMotion(cl, C0, lim, t0=0.0)
    m.demand(1.0, 1.0, 1.0, 1.0)
    dt, speeds, prev = 0.05, [], np.zeros(2)
    for k in range(1, 121):
        C, dC = m(k * dt)
        v = dC[:2]
        speeds.append(np.hypot(*v))
        assert np.linalg.norm(v - prev) <= lim.accel * dt + 1e-12  # acceleration limit
        prev = v
        assert abs(dC[2]) <= lim.turn_rate + 1e-12
        assert max(C[6], C[7]) <= lim.max_size + 1e-9
    assert speeds[0] == pytest.approx(lim.accel * dt)  # ramps up, no jump
    assert max(speeds) == pytest.approx(lim.speed)  # diagonal stick capped at the speed limit
    assert np.allclose(dC[:2], [lim.speed / math.sqrt(2)] * 2)
    assert C[6] == pytest.approx(lim.max_size)  # resizing stopped at max_size
    assert C[6] / C[7] == pytest.approx(2.0)  # proportions kept
    assert C[8] == pytest.approx(1.2) and np.allclose(C[3:6], 0)  # others held
    m.stop()
    C1, dC1 = m(121 * dt)
    assert np.all(dC1 == 0) and np.allclose(C1, C)
    m.demand(-1, 0, 0, -1)
    for k in range(122, 700):
        C, _ = m(k * dt)
    assert max(C[6], C[7]) == pytest.approx(lim.min_size)


def test_pausable_trajectory_pauses_and_resumes_where_it_stopped():
    traj = lambda t: (np.array([t, 0.0]), np.array([1.0, 0.0]))  # noqa: E731
    m = PausableMotion(traj, t_start=5.0)
    assert m(7.0)[0][0] == pytest.approx(2.0)
    m.pause(7.0)
    C, dC = m(9.0)
    assert C[0] == pytest.approx(2.0) and np.all(dC == 0)
    m.resume(9.0)
    assert m(10.0)[0][0] == pytest.approx(3.0)


def test_setpoint_checks_name_the_variable():
    cl = clusterspace.cluster("triangle3")
    lim = PilotLimits()
    good = np.array([1.0, 2.0, 7.0, 0.0, 0.0, 0.0, 10.0, 10.0, math.pi / 2])
    good[2] = 5.0
    assert check_setpoint(cl, good, lim)[2] == pytest.approx(5.0 - 2 * math.pi)  # wrapped
    for i, value, word in [(0, 1e6, "xc"), (6, -3.0, "p"), (7, 500.0, "q"), (6, 0.0, "singular"),
                           (8, math.pi, "singular|cannot|pose"), (2, 7.0, "thc.*360")]:
        bad = good.copy()
        bad[i] = value
        with pytest.raises(ValueError, match=word):
            check_setpoint(cl, bad, lim)


# ---------------------------------------------------------------------------- security
def _get(url: str, headers: dict | None = None) -> int:
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=5) as resp:
            return resp.status
    except urllib.error.HTTPError as exc:
        return exc.code


async def _ws_try(url: str, origin: str | None, send: list[str] | None = None):
    import aiohttp

    headers = {"Origin": origin} if origin else {}
    async with aiohttp.ClientSession() as s:
        try:
            async with s.ws_connect(url, headers=headers, timeout=aiohttp.ClientWSTimeout(5)) as ws:
                first = await ws.receive_json(timeout=5)
                replies = []
                for raw in send or []:
                    await ws.send_str(raw)
                    while True:  # skip the per-tick state messages
                        m = await ws.receive_json(timeout=5)
                        if m["type"] != "state":
                            replies.append(m)
                            break
                return first["type"], replies
        except aiohttp.WSServerHandshakeError as exc:
            return exc.status, []


def test_loopback_binding_by_default_and_host_header_checked():
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.4")
    with running_server() as srv:
        assert srv.host == "127.0.0.1" and srv.token is None
        base = f"http://127.0.0.1:{srv.port}"
        assert _get(base + "/") == 200
        assert _get(base + "/static/app.js") == 200
        # DNS rebinding: another site's name resolving to 127.0.0.1 is refused.
        assert _get(base + "/", {"Host": f"evil.example:{srv.port}"}) == 421
        ws = f"ws://127.0.0.1:{srv.port}/ws"
        assert asyncio.run(_ws_try(ws, f"http://127.0.0.1:{srv.port}"))[0] == "init"
        assert asyncio.run(_ws_try(ws, "http://evil.example"))[0] == 403  # Origin checked
        assert asyncio.run(_ws_try(ws, None))[0] == 403


def test_non_loopback_binding_requires_the_token_on_every_request():
    with running_server(host="0.0.0.0") as srv:
        token = srv.token
        assert token and len(token) >= 16  # generated
        base = f"http://127.0.0.1:{srv.port}"
        for path in ("/", "/static/app.js", "/static/style.css", "/api/state", "/ws"):
            assert _get(base + path) == 401, path
            assert _get(base + path + "?token=wrong-token") == 401, path
        assert _get(f"{base}/?token={token}") == 200
        assert _get(f"{base}/static/app.js", {"Authorization": f"Bearer {token}"}) == 200
        origin = f"http://127.0.0.1:{srv.port}"
        assert asyncio.run(_ws_try(f"ws://127.0.0.1:{srv.port}/ws", origin))[0] == 401
        assert asyncio.run(_ws_try(f"ws://127.0.0.1:{srv.port}/ws?token={token}",
                                   "http://evil.example"))[0] == 403
        kind, replies = asyncio.run(_ws_try(
            f"ws://127.0.0.1:{srv.port}/ws?token={token}", origin,
            ['{"type": "pilot", "vx": 7, "deadman": true}', "\x00garbage",
             '{"type": "heartbeat", "seq": 1, "t": 2.5}']))
        assert kind == "init"
        assert replies[0]["type"] == "error" and "vx" in replies[0]["message"]
        assert replies[1]["type"] == "error"
        assert replies[2] == {"type": "pong", "seq": 1, "t": 2.5,
                              "server_t": replies[2]["server_t"]}
        # The page itself, opened from the printed URL, loads its assets and connects.
        from playwright.sync_api import sync_playwright

        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
            page = b.new_page(bypass_csp=True)
            page.goto(srv.url)
            page.wait_for_function("window.__pilot && window.__pilot.state !== null")
            b.close()
        # The station kept serving through all of it.
        assert _get(f"{base}/api/state?token={token}") == 200


def _own_address() -> str:
    """This machine's own non-loopback IPv4 address (no packet is sent), else 0.0.0.0."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("192.0.2.1", 9))  # TEST-NET-1: routing lookup only
            ip = s.getsockname()[0]
        except OSError:
            return "0.0.0.0"
    return ip if not is_loopback(ip) and ip != "0.0.0.0" else "0.0.0.0"


def test_own_address_binding_requires_the_token():
    host = _own_address()
    with running_server(host=host) as srv:
        reach = "127.0.0.1" if host == "0.0.0.0" else host
        base = f"http://{reach}:{srv.port}"
        assert srv.token
        assert _get(base + "/") == 401
        assert _get(base + "/static/app.js") == 401
        assert _get(base + "/", {"Cookie": "clusterspace_pilot=" + srv.token}) == 401
        assert _get(base + "/", {"Cookie": f"clusterspace_pilot_{srv.port}=" + srv.token}) == 200
        assert _get(f"{base}/?token={srv.token}") == 200
        assert asyncio.run(_ws_try(f"ws://{reach}:{srv.port}/ws", base))[0] == 401
        assert asyncio.run(_ws_try(f"ws://{reach}:{srv.port}/ws?token={srv.token}",
                                   base))[0] == "init"


def test_a_given_token_is_used_and_a_weak_one_refused():
    with running_server(host="0.0.0.0", token="correct-horse-battery") as srv:
        assert srv.token == "correct-horse-battery"
        assert "token=correct-horse-battery" in srv.url
    from clusterspace.pilot.server import PilotServer

    with pytest.raises(ValueError, match="token"):
        PilotServer(open_live(), host="0.0.0.0", token="short")


# ---------------------------------------------------------------------------- station safety
def test_station_heartbeat_watchdog_holds_without_a_browser():
    now = [100.0]
    from clusterspace.pilot.protocol import parse_message as pm
    from clusterspace.pilot.station import PilotStation

    st = PilotStation(open_live(), clock=lambda: now[0])
    assert st.hold_reason() == "no pilot"
    st.connect(1)
    assert st.hold_reason() == "no pilot"  # connecting is not taking control
    st.handle(1, pm('{"type": "take_control"}'))
    assert st.hold_reason() == "awaiting start"  # in control; nothing started yet
    st.handle(1, pm('{"type": "mode", "mode": "pilot"}'))
    assert st.hold_reason() == "deadman released"
    st.handle(1, pm('{"type": "pilot", "vx": 1, "deadman": false}'))
    st.handle(1, pm('{"type": "pilot", "vx": 1, "deadman": true}'))
    assert st.hold_reason() is None
    now[0] += 0.3
    st.handle(1, pm('{"type": "heartbeat", "seq": 0, "t": 0}'))
    assert st.hold_reason() is None
    now[0] += 0.3
    st.handle(1, pm('{"type": "heartbeat", "seq": 1, "t": 0}'))
    assert st.hold_reason() == "deadman released"  # pilot input stale (> 0.5 s)
    st.handle(1, pm('{"type": "pilot", "vx": 1, "deadman": true}'))
    now[0] += 0.51
    rec = st.tick()
    assert rec["held"] and rec["reason"] == "pilot heartbeat lost"
    assert all(v == 0 for v in rec["dR_cmd"])
    st.handle(1, pm('{"type": "pilot", "vx": 1, "deadman": true}'))
    assert st.hold_reason() == "deadman released"  # still held: needs a fresh press
    st.handle(1, pm('{"type": "pilot", "deadman": false}'))
    st.handle(1, pm('{"type": "pilot", "vx": 1, "deadman": true}'))
    assert st.hold_reason() is None
    # E-stop latches through a fresh press; reset, then a fresh press, resumes.
    st.handle(1, pm('{"type": "estop"}'))
    st.handle(1, pm('{"type": "pilot", "deadman": false}'))
    st.handle(1, pm('{"type": "pilot", "vx": 1, "deadman": true}'))
    assert st.hold_reason() == "e-stop"
    st.handle(1, pm('{"type": "reset"}'))
    assert st.hold_reason() == "deadman released"
    st.handle(1, pm('{"type": "pilot", "deadman": false}'))
    st.handle(1, pm('{"type": "pilot", "vx": 1, "deadman": true}'))
    assert st.hold_reason() is None
    st.disconnect(1)
    assert st.hold_reason() == "no pilot"
    # A setpoint for a variable the scenario leaves uncontrolled is refused, naming it.
    st.connect(1)
    st.handle(1, pm('{"type": "take_control"}'))
    with pytest.raises(ValueError, match="phi1: not controlled"):
        st.handle(1, pm('{"type": "setpoint", "values": {"phi1": 0.5}}'))


# ---------------------------------------------------------------------------- CLI
def test_cli_help_documents_every_option():
    env = dict(os.environ, PYTHONPATH=SRC)
    out = subprocess.run([sys.executable, "-m", "clusterspace", "pilot", "--help"], env=env,
                         capture_output=True, text=True, timeout=30, check=True).stdout
    for opt in ("SCENARIO", "--host", "--port", "--token", "--speed", "--out", "--limit",
                "--acoustic-model",
                "127.0.0.1",
                "Space"):
        assert opt in out


def test_cli_serves_on_port_zero_and_prints_the_url(tmp_path):
    env = dict(os.environ, PYTHONPATH=SRC)
    out_dir = tmp_path / "session"
    proc = subprocess.Popen([sys.executable, "-m", "clusterspace", "pilot", "--port", "0",
                             "--out", str(out_dir), "--limit", "speed=0.3",
                             "--limit", "min_altitude=-30"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines: list[str] = []
        url = wait_until(lambda: next((ln.split()[1] for ln in
                                       iter_lines(proc, lines) if ln.startswith("open ")), None),
                         timeout=30, what="the URL on stdout")
        assert url.startswith("http://127.0.0.1:") and not url.endswith(":0/")
        assert _get(url) == 200
        state = json.loads(urllib.request.urlopen(url + "api/state", timeout=5).read())
        wait_until(lambda: json.loads(urllib.request.urlopen(url + "api/state", timeout=5)
                                      .read())["ticks"] > state["ticks"], timeout=5,
                   what="servo ticks")
        proc.terminate()  # SIGTERM: a clean stop, robots held
        out, _ = proc.communicate(timeout=10)
        assert proc.returncode == 0
        assert "robots held" in out
        kinds = [json.loads(ln)["kind"] for ln in (out_dir / "events.jsonl").read_text()
                 .splitlines()]
        assert kinds[-1] == "stopped" and (out_dir / "log.mcap").stat().st_size > 0
        with open(out_dir / "log.mcap", "rb") as fh:  # the session's limits are on record
            meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}["session"]
        limits = json.loads(meta["limits"])
        assert limits["speed"] == 0.3 and limits["min_altitude"] == -30.0
        assert limits["turn_rate"] == PilotLimits().turn_rate  # the others keep their defaults
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


@pytest.mark.parametrize("item, says", [
    ("speed", "expected NAME=VALUE"),
    ("top_speed=1", "unknown limit 'top_speed'"),
    ("speed=fast", "expected a number for speed"),
    ("speed=-1", "PilotLimits.speed: expected a positive finite number"),
])
def test_a_bad_pilot_limit_is_refused_in_one_line_naming_it(tmp_path, item, says):
    out_dir = tmp_path / "session"
    res = subprocess.run([sys.executable, "-m", "clusterspace", "pilot", "--port", "0",
                          "--out", str(out_dir), "--limit", item],
                         env=dict(os.environ, PYTHONPATH=SRC), capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 2
    assert len([ln for ln in res.stderr.splitlines() if ln.strip()]) == 1
    assert "--limit" in res.stderr and says in res.stderr and "Traceback" not in res.stderr
    assert not out_dir.exists()  # nothing started, nothing written


def iter_lines(proc, lines):
    line = proc.stdout.readline()
    if line:
        lines.append(line.strip())
    if proc.poll() is not None and not line:
        raise AssertionError("pilot exited: " + proc.stderr.read())
    return lines


# ---------------------------------------------------------------------------- layering
def test_pilot_layer_holds_no_control_math_and_imports_light():
    """docs/design.md §5: the pilot drives the session; it never imports control or models."""
    import ast

    root = Path(clusterspace.__file__).resolve().parent / "pilot"
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module] if isinstance(node, ast.ImportFrom) and node.module else [])
            for nm in names:
                parts = nm.split(".")
                if parts[0] == "clusterspace" and len(parts) > 1:
                    # the station stands on the loop, not on the simulator or the controller
                    # (docs/architecture.md)
                    assert parts[1] in {"base", "arguments", "kinematics", "loop", "results",
                                        "pilot"}, (path.name, nm)
    env = dict(os.environ, PYTHONPATH=SRC)
    code = ("import sys, clusterspace.pilot, clusterspace.cli; clusterspace.cli.build_parser(); "
            "heavy = {'aiohttp', 'pydantic', 'playwright'} & set(sys.modules); "
            "assert not heavy, heavy")
    subprocess.run([sys.executable, "-c", code], env=env, check=True, timeout=30)
    # The page ships inside the package and asks for nothing outside this server.
    static = root / "static"
    assert {p.name for p in static.iterdir()} >= {"index.html", "app.js", "style.css"}
    for p in static.iterdir():
        text = p.read_text()
        assert "http://" not in text and "https://" not in text and "//cdn" not in text, p.name


def test_each_page_s_recognizer_takes_the_station_s_acoustic_model_settings():
    """``PilotServer(recognizer=...)`` (``clusterspace pilot --acoustic-model``): the recognizer
    a page starts by turning its microphone on has those settings; without them, the stock
    model's defaults."""
    import aiohttp

    from clusterspace.commands.pilot import pilot_recognizer
    from clusterspace.pilot.speech import ADAPTED_SETTINGS

    async def start_voice(server):
        url = server.url
        async with aiohttp.ClientSession() as s, s.ws_connect(
                url.replace("http", "ws", 1).split("?")[0] + "ws",
                headers={"Origin": url.split("?")[0].rstrip("/")}) as ws:
            while (await asyncio.wait_for(ws.receive_json(), 60))["type"] != "init":
                pass
            await ws.send_json({"type": "voice", "action": "start", "rate": 16000})
            while True:
                m = await asyncio.wait_for(ws.receive_json(), 60)
                if m["type"] in ("voice", "error"):
                    break
            voices = [link.voice for link in server._clients.values()]
            await ws.send_json({"type": "voice", "action": "stop"})
            return m, voices

    assert pilot_recognizer("stock") == {}
    assert pilot_recognizer("adapted") == dict(ADAPTED_SETTINGS)
    for given, want in (({}, {}), (pilot_recognizer("adapted"), dict(ADAPTED_SETTINGS))):
        with running_server(recognizer=given) as server:
            reply, voices = asyncio.run(start_voice(server))
        assert reply == {"type": "voice", "listening": True, "rate": 16000}, reply
        assert len(voices) == 1 and voices[0] is not None
        assert voices[0].settings == want
