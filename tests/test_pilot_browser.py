"""Pilot station acceptance tests in a real headless Chromium (Playwright, /usr/bin/chromium).

Each test starts its own station (the scenario's cluster on the simulated plant, run faster
than real time) on port 0 in a thread, opens the page, and checks what the robots did through
the station's tick samples (the true robot states of the simulator).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from pilot_helpers import (
    CHROMIUM,
    CHROMIUM_ARGS,
    events,
    running_server,
    samples,
    settled,
    var,
    wait_until,
)

playwright_sync = pytest.importorskip("playwright.sync_api")

DOCS_SHOT = Path(__file__).resolve().parents[1] / "docs" / "pilot.png"


@pytest.fixture(scope="module")
def browser():
    with playwright_sync.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        yield b
        b.close()


@pytest.fixture
def station():
    with running_server() as server:
        yield server


def open_page(browser, url, init_script: str | None = None):
    # bypass_csp: Playwright evaluates its string predicates with eval, which the page's CSP
    # (script-src 'self') forbids.
    page = browser.new_page(viewport={"width": 1280, "height": 900}, bypass_csp=True)
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.pilot_errors = errors  # type: ignore[attr-defined]
    if init_script:
        page.add_init_script(init_script)
    origin = url.split("?")[0].rstrip("/")
    outside: list[str] = []  # the page works offline: it asks nothing of any other host
    page.on("request", lambda r: None if r.url.startswith(origin) or r.url.startswith("data:")
            else outside.append(r.url))
    page.pilot_outside = outside  # type: ignore[attr-defined]
    page.goto(url)
    page.wait_for_function("window.__pilot && window.__pilot.drawn !== null", timeout=10000)
    return page


def robot_speeds(sample) -> np.ndarray:
    """Commanded planar speed of each robot at one tick, m/s."""
    d = np.asarray(sample.dR_cmd).reshape(-1, 3)
    return np.hypot(d[:, 0], d[:, 1])


def set_mode(page, mode: str) -> None:
    page.click(f"#mode-{mode}")
    page.wait_for_function(f"window.__pilot.state && window.__pilot.state.mode === '{mode}'")
    if mode == "pilot":
        # The page has sent its first pilot input (deadman released) since the switch: the
        # station arms the deadman only on a press that follows a release.
        page.wait_for_function("window.__pilot.lastInput !== null")


def repress_deadman(page) -> None:
    """Let go of Space until the page has told the station, then press it again."""
    page.keyboard.up("Space")
    page.wait_for_function("window.__pilot.lastInput && !window.__pilot.lastInput.deadman")
    page.keyboard.down("Space")


def test_page_loads_and_draws_the_robots(browser, station, tmp_path):
    page = open_page(browser, station.url)
    n = station.station.cluster.n
    page.wait_for_function(f"window.__pilot.drawn.robots.length === {n}")
    # Every robot is painted on the map canvas in its own colour where the page says it is.
    colours = page.evaluate("""() => {
        const c = document.getElementById('map'), ctx = c.getContext('2d');
        const dpr = window.devicePixelRatio || 1;
        return window.__pilot.drawn.robots.map(r => {
            const d = ctx.getImageData(Math.round(r.sx * dpr), Math.round(r.sy * dpr), 1, 1).data;
            return [r.color, d[0], d[1], d[2]];
        });
    }""")
    for hexcol, r, g, b in colours:
        want = [int(hexcol[k:k + 2], 16) for k in (1, 3, 5)]
        assert max(abs(r - want[0]), abs(g - want[1]), abs(b - want[2])) < 40, (hexcol, r, g, b)
    # One plot per cluster variable, one setpoint field per variable, angles in degrees.
    cl = station.station.cluster
    assert page.locator(".plot canvas").count() == cl.size
    controlled = station.live.controlled
    assert controlled is not None and "phi1" not in controlled and "p" in controlled
    for name in cl.cluster_vars:
        assert page.locator(f"#sp-{name}").count() == 1
        # Variables the scenario's controller leaves free cannot be set.
        assert page.locator(f"#sp-{name}").is_disabled() == (name not in controlled)
    thc = float(page.input_value("#sp-thc"))
    assert thc == pytest.approx(math.degrees(samples(station)[-1].C_des[cl.index("thc")]),
                                abs=0.5)
    page.wait_for_function("document.getElementById('link-text').textContent === 'connected'")
    page.wait_for_function("/[0-9.]+ Hz/.test(document.getElementById('rate').textContent)")
    page.wait_for_function("/[0-9]+ ms/.test(document.getElementById('latency').textContent)")
    # Trajectory mode: the scenario's trajectory runs, pauses and resumes where it stopped.
    page.click("#traj-start")
    page.wait_for_function("window.__pilot.state.trajectory_t > 12", timeout=15000)
    page.click("#traj-pause")
    page.wait_for_function("window.__pilot.state.paused")
    t_pause = page.evaluate("window.__pilot.state.trajectory_t")
    page.wait_for_function(f"window.__pilot.state.t > {samples(station)[-1].t + 1.0}")
    assert page.evaluate("window.__pilot.state.trajectory_t") == pytest.approx(t_pause)
    page.click("#traj-resume")
    page.wait_for_function(f"window.__pilot.state.trajectory_t > {t_pause + 1.0}")
    shot = tmp_path / "pilot.png"
    page.screenshot(path=str(shot), full_page=True)
    assert shot.stat().st_size > 10_000
    if os.environ.get("CS_PILOT_SAVE_DOCS_SHOT"):
        DOCS_SHOT.parent.mkdir(exist_ok=True)
        shutil.copy(shot, DOCS_SHOT)
    assert page.pilot_errors == []
    assert page.pilot_outside == []


def test_map_draws_obstacles_and_pans_and_zooms(browser):
    from pilot_helpers import open_live

    live = open_live()
    live.obstacles = [{"type": "circle", "x": -9.0, "y": 7.0, "r": 1.5},
                      {"type": "polygon", "points": [[9.0, -9.0], [12.0, -9.0], [12.0, -6.0]]}]
    with running_server(live=live) as station:
        page = open_page(browser, station.url)
        page.wait_for_function("window.__pilot.drawn.robots.length > 0")
        pixel = """([x, y]) => {
            const c = document.getElementById('map'), ctx = c.getContext('2d');
            const [sx, sy] = window.__pilot.toScreen(x, y), dpr = window.devicePixelRatio || 1;
            return Array.from(ctx.getImageData(Math.round(sx * dpr), Math.round(sy * dpr), 1, 1)
                              .data.slice(0, 3));
        }"""
        for point in ([-9.0, 7.0], [11.0, -8.0]):  # inside the circle, inside the triangle
            r, g, b = page.evaluate(pixel, point)
            assert 190 < r < 230 and 195 < g < 232 and 200 < b < 236, (point, r, g, b)
        assert min(page.evaluate(pixel, [-7.3, 9.3])) > 240  # outside: background (or grid)
        view = page.evaluate("({...window.__pilot.view})")
        bar = page.evaluate("window.__pilot.drawn.bar_m")
        box = page.locator("#map").bounding_box()
        page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        page.mouse.wheel(0, -600)  # zoom in about the cursor
        page.wait_for_function(f"window.__pilot.view.scale > {view['scale'] * 1.5}")
        page.wait_for_function(f"window.__pilot.drawn.bar_m < {bar}")  # the scale bar follows
        zoomed = page.evaluate("({...window.__pilot.view})")
        page.mouse.down()
        page.mouse.move(box["x"] + box["width"] / 2 + 100, box["y"] + box["height"] / 2 + 50)
        page.mouse.up()
        panned = page.evaluate("({...window.__pilot.view})")
        assert panned["cx"] == pytest.approx(zoomed["cx"] - 100 / zoomed["scale"], rel=0.05)
        assert panned["cy"] == pytest.approx(zoomed["cy"] + 50 / zoomed["scale"], rel=0.05)
        assert page.pilot_errors == []


def test_keyboard_piloting_moves_the_cluster_east_then_north(browser, station):
    page = open_page(browser, station.url)
    set_mode(page, "pilot")
    x0, y0 = var(station, "xc"), var(station, "yc")
    page.keyboard.down("Space")
    page.keyboard.down("ArrowRight")
    wait_until(lambda: var(station, "xc") > x0 + 1.5, timeout=15, what="cluster moving east")
    page.keyboard.up("ArrowRight")
    x1, y1 = var(station, "xc"), var(station, "yc")
    assert abs(y1 - y0) < 0.5 * (x1 - x0)
    page.keyboard.down("KeyW")
    wait_until(lambda: var(station, "yc") > y1 + 1.5, timeout=15, what="cluster moving north")
    page.keyboard.up("KeyW")
    # Q turns the cluster counter-clockwise; R grows it, keeping its proportions.
    th0 = var(station, "thc", "C_des")
    page.keyboard.down("KeyQ")
    wait_until(lambda: math.remainder(var(station, "thc", "C_des") - th0, 2 * math.pi) > 0.2,
               timeout=15, what="turning counter-clockwise")
    page.keyboard.up("KeyQ")
    cl = station.station.cluster
    lengths = [v for v, k, u in zip(cl.cluster_vars, cl.kinds, cl.units, strict=True)
               if k == "shape" and u == "m"]
    before = settled(station, lengths)
    page.keyboard.down("KeyR")
    wait_until(lambda: var(station, lengths[0], "C_des") > before[0] + 1.0, timeout=15,
               what="growing")
    page.keyboard.up("KeyR")
    # one consistent state once the key is up (p and q read ticks apart, while its last
    # commands still arrive, would be two different sizes)
    after = settled(station, lengths)
    assert all(a > b for a, b in zip(after, before, strict=True))
    assert after[-1] / after[0] == pytest.approx(before[-1] / before[0], rel=1e-6)
    wait_until(lambda: var(station, lengths[0]) > before[0] + 0.5, timeout=15,
               what="the simulated cluster to grow")
    page.keyboard.up("Space")
    # Releasing the deadman holds the robots at zero commands.
    wait_until(lambda: samples(station)[-1].reason == "deadman released", timeout=2,
               what="deadman hold")
    assert np.all(robot_speeds(samples(station)[-1]) == 0.0)
    assert page.pilot_errors == []


def test_editing_a_shape_setpoint_changes_the_cluster_shape(browser, station):
    page = open_page(browser, station.url)
    cl = station.station.cluster
    shape = next(v for v, k, u in zip(cl.cluster_vars, cl.kinds, cl.units, strict=True)
                 if k == "shape" and u == "m")
    start = var(station, shape)
    target = round(start * 0.6, 2)
    page.fill(f"#sp-{shape}", str(target))
    page.click("#sp-apply")
    page.wait_for_function("window.__pilot.state.mode === 'setpoint'")
    wait_until(lambda: abs(samples(station)[-1].C_des[cl.index(shape)] - target) < 1e-9,
               timeout=3, what="setpoint applied")
    wait_until(lambda: abs(var(station, shape) - target) < 0.15 * abs(start - target),
               timeout=30, what=f"{shape} to approach {target}")
    # An angle edited in degrees arrives in radians.
    ang = next((v for v, k, u in zip(cl.cluster_vars, cl.kinds, cl.units, strict=True)
                if k == "shape" and u == "rad"), None)
    if ang is not None:
        page.fill(f"#sp-{ang}", "75")
        page.press(f"#sp-{ang}", "Enter")
        wait_until(lambda: abs(samples(station)[-1].C_des[cl.index(ang)] - math.radians(75))
                   < 1e-9, timeout=3, what="angle setpoint in radians")
    assert page.pilot_errors == []


def test_estop_stops_every_robot_within_one_tick_until_reset(browser, station):
    page = open_page(browser, station.url)
    page.click("#traj-start")
    page.click("#traj-resume")
    wait_until(lambda: robot_speeds(samples(station)[-1]).max() > 0.05, timeout=10,
               what="robots moving on the trajectory")
    page.click("#estop")
    t_stop = wait_until(lambda: next((w for w, e in events(station) if e == "hold: e-stop"),
                                     None), timeout=2, what="e-stop received")
    after = wait_until(lambda: [s for s in samples(station) if s.wall >= t_stop][:30]
                       if len([s for s in samples(station) if s.wall >= t_stop]) >= 30 else None,
                       timeout=10, what="ticks after the e-stop")
    # The very first tick after the e-stop arrived commands zero to every robot, and so do all
    # later ones, with the hold latched.
    for s in after:
        assert s.held and s.reason == "e-stop"
        assert np.all(np.asarray(s.dR_cmd) == 0.0)
        assert np.all(s.commands == 0.0)  # (v, omega) sent to every robot
    # The robots come to rest and stay there (still latched).
    R_a = np.asarray(after[-1].R_true).reshape(-1, 3)[:, :2]
    time.sleep(0.5)
    last = samples(station)[-1]
    assert last.held and last.reason == "e-stop"
    assert np.abs(np.asarray(last.R_true).reshape(-1, 3)[:, :2] - R_a).max() < 0.02
    # Other controls do not clear the latch; only Reset does.
    page.click("#traj-resume")
    page.click("#mode-setpoint")
    time.sleep(0.3)
    assert samples(station)[-1].reason == "e-stop"
    page.click("#reset")
    wait_until(lambda: not samples(station)[-1].held, timeout=3, what="reset to clear the hold")
    # The e-stop key (Esc) latches too, even while typing in a setpoint field.
    page.focus("#sp-xc")
    page.keyboard.press("Escape")
    wait_until(lambda: samples(station)[-1].reason == "e-stop", timeout=3, what="Esc e-stop")
    assert page.pilot_errors == []


def test_closing_the_page_while_piloting_stops_the_robots_within_500ms(browser, station):
    page = open_page(browser, station.url)
    set_mode(page, "pilot")
    page.keyboard.down("Space")
    page.keyboard.down("KeyD")
    wait_until(lambda: robot_speeds(samples(station)[-1]).max() > 0.1, timeout=10,
               what="robots moving")
    t_close = time.monotonic()
    page.close()
    first = wait_until(lambda: next((s for s in samples(station)
                                     if s.wall >= t_close and s.held), None),
                       timeout=2, what="robots held after close")
    assert first.wall - t_close < 0.5
    assert np.all(robot_speeds(first) == 0.0) and np.all(first.commands == 0.0)
    time.sleep(0.3)
    later = [s for s in samples(station) if s.wall >= first.wall]
    assert all(s.held and np.all(robot_speeds(s) == 0.0) for s in later)


SET_VISIBILITY = """(state) => {
    Object.defineProperty(document, 'visibilityState', {configurable: true, get: () => state});
    document.dispatchEvent(new Event('visibilitychange'));
}"""


def test_hidden_page_and_silent_page_stop_the_robots(browser, station):
    page = open_page(browser, station.url)
    set_mode(page, "pilot")
    page.keyboard.down("Space")
    page.keyboard.down("KeyD")
    wait_until(lambda: robot_speeds(samples(station)[-1]).max() > 0.1, timeout=10,
               what="robots moving")
    # visibilitychange to hidden (the tab was switched away).
    page.evaluate(SET_VISIBILITY, "hidden")
    wait_until(lambda: samples(station)[-1].reason == "page hidden", timeout=2, what="hidden")
    assert np.all(robot_speeds(samples(station)[-1]) == 0.0)
    page.evaluate(SET_VISIBILITY, "visible")
    repress_deadman(page)
    wait_until(lambda: not samples(station)[-1].held, timeout=3, what="piloting again")
    # A page whose script hangs (a busy main thread: no timers run, the socket stays open)
    # stops sending heartbeats and pilot input: the station times it out.
    t_hang = time.monotonic()
    page.evaluate("setTimeout(() => { const t = performance.now(); "
                  "while (performance.now() - t < 1500) {} }, 0)")
    first = wait_until(lambda: next((s for s in samples(station)
                                     if s.wall >= t_hang and s.held), None),
                       timeout=3, what="heartbeat timeout")
    assert first.reason in ("deadman released", "pilot heartbeat lost")
    # Stopped on the first tick after 500 ms of silence (measured from the last message the
    # station heard, since the page's script hangs a little after evaluate() returns).
    last_heard = station.call(lambda: station.station.last_heard)
    assert 0.4 < first.wall - last_heard < 1.0
    # No tick ran unheld once the page had been silent for 500 ms.
    assert all(s.held and np.all(robot_speeds(s) == 0.0)
               for s in samples(station) if s.wall > last_heard + 0.5)
    assert np.all(robot_speeds(first) == 0.0)
    wait_until(lambda: samples(station)[-1].reason == "pilot heartbeat lost", timeout=2,
               what="heartbeat-lost hold")
    # Back alive, the deadman still held: the robots stay stopped until a fresh press.
    wait_until(lambda: samples(station)[-1].reason == "deadman released", timeout=5,
               what="page heard again")
    time.sleep(0.3)
    assert samples(station)[-1].reason == "deadman released"
    repress_deadman(page)
    wait_until(lambda: not samples(station)[-1].held, timeout=3, what="recovered after hang")


FAKE_GAMEPAD = """
(() => {
  const pad = { id: 'Fake Xbox pad (STANDARD GAMEPAD)', index: 0, connected: true,
                mapping: 'standard', timestamp: 0, axes: [0, 0, 0, 0],
                buttons: Array.from({length: 17},
                                    () => ({pressed: false, touched: false, value: 0})) };
  window.__fakePad = pad;
  window.__padPresent = true;
  navigator.getGamepads = () => (window.__padPresent ? [pad, null, null, null]
                                                    : [null, null, null, null]);
  window.__setPad = (axes, buttons) => {
    pad.axes = axes;
    for (const [i, v] of Object.entries(buttons))
      pad.buttons[i] = {pressed: v > 0.5, touched: v > 0, value: v};
    pad.timestamp = performance.now();
  };
})();
"""


def test_a_faked_gamepad_drives_the_cluster_and_the_deadman_stops_it(browser, station):
    page = open_page(browser, station.url, init_script=FAKE_GAMEPAD)
    page.wait_for_function("window.__pilot.pad.connected")
    set_mode(page, "pilot")
    x0, y0 = var(station, "xc"), var(station, "yc")
    # Left stick up (axis 1 negative = forward = north), deadman LB held.
    page.evaluate("window.__setPad([0, -1, 0, 0], {4: 1})")
    wait_until(lambda: var(station, "yc") > y0 + 1.5, timeout=15, what="moving north")
    assert abs(var(station, "xc") - x0) < 0.5 * (var(station, "yc") - y0)
    # Right stick right turns the cluster clockwise (thc decreases), with the deadman held.
    th0 = var(station, "thc")
    page.evaluate("window.__setPad([0, 0, 1, 0], {4: 1})")
    wait_until(lambda: math.remainder(var(station, "thc") - th0, 2 * math.pi) < -0.1,
               timeout=15, what="turning clockwise")
    # Releasing the deadman (stick still deflected) stops every robot.
    t_rel = time.monotonic()
    page.evaluate("window.__setPad([0, -1, 0, 0], {4: 0})")
    first = wait_until(lambda: next((s for s in samples(station)
                                     if s.wall >= t_rel and s.held), None),
                       timeout=2, what="deadman release hold")
    assert first.reason == "deadman released"
    assert first.wall - t_rel < 0.5
    assert np.all(robot_speeds(first) == 0.0)
    # Deadman again, then the gamepad disconnects: the robots stop.
    page.evaluate("window.__setPad([0, -1, 0, 0], {4: 1})")
    wait_until(lambda: not samples(station)[-1].held, timeout=3, what="piloting again")
    page.evaluate("window.__padPresent = false; "
                  "window.dispatchEvent(new Event('gamepaddisconnected'))")
    wait_until(lambda: samples(station)[-1].reason == "gamepad disconnected", timeout=2,
               what="gamepad-disconnected hold")
    assert np.all(robot_speeds(samples(station)[-1]) == 0.0)
    assert page.pilot_errors == []


def test_malformed_messages_get_errors_and_change_nothing(browser, station):
    page = open_page(browser, station.url)
    cl = station.station.cluster
    before = samples(station)[-1].C_des.copy()
    bad = [
        "not json",
        "[1, 2]",
        '{"type": "warp"}',
        '{"type": "pilot", "vx": 5, "deadman": true}',
        '{"type": "setpoint", "values": {"nope": 1}}',
        '{"type": "setpoint", "values": {"xc": 1e9}}',
        json.dumps({"type": "setpoint", "values": {next(
            v for v, k, u in zip(cl.cluster_vars, cl.kinds, cl.units, strict=True)
            if k == "shape" and u == "m"): -3}}),
        '{"type": "mode", "mode": "fly"}',
        '{"type": "estop", "extra": 1}',
        '{"type": "heartbeat", "seq": -1, "t": 0}',
        '{"type": "setpoint", "values": {"xc": NaN}}',
    ]
    page.evaluate("(msgs) => { window.__pilot.errors = []; "
                  "msgs.forEach(m => window.__pilot.ws.send(m)); }", bad)
    page.wait_for_function(f"window.__pilot.errors.length === {len(bad)}", timeout=5000)
    msgs = page.evaluate("window.__pilot.errors.map(e => e.message)")
    assert any("vx" in m for m in msgs)
    assert any("nope" in m for m in msgs)
    assert any("xc" in m for m in msgs)
    # Nothing changed: same mode, same setpoints, no e-stop; the server keeps serving.
    st = station.station
    assert st.mode == "trajectory" and not st.estop
    assert np.allclose(samples(station)[-1].C_des, before)
    n0 = page.evaluate("window.__pilot.state.tick")
    page.wait_for_function(f"window.__pilot.state.tick > {n0 + 3}")
    page.click("#estop")
    wait_until(lambda: st.estop, timeout=2, what="a valid message after the bad ones")
    assert page.pilot_errors == []
