"""Pilot station acceptance tests in a real headless Chromium (Playwright, /usr/bin/chromium).

Each test starts its own station (the scenario's cluster on the simulated plant, run faster
than real time) on port 0 in a thread, opens the page, takes control from it, and checks what
the robots did through the station's tick samples (the true robot states of the simulator).

Loaded machines: every wait polls observed state against a generous deadline. The heartbeat
timeout is wall-clock, and a page starved of CPU can miss it (the station then stops the robots
and, correctly, wants a fresh deadman press); tests that are not about the heartbeat give the
station a longer one (``RELAXED_HEARTBEAT``) so that a slow machine cannot fail them.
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

from clusterspace.pilot.protocol import parse_message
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
#: Heartbeat timeout (s) for stations in tests that are not about the heartbeat.
RELAXED_HEARTBEAT = 3.0
#: Deadline (s) for anything the page or the station should do "at once".
SOON = 20.0
#: Deadline (s) for the cluster to get somewhere.
FAR = 60.0


@pytest.fixture(scope="module")
def browser():
    with playwright_sync.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        yield b
        b.close()


_PAGES: list = []


@pytest.fixture(autouse=True)
def close_pages():
    """Close every page a test opened: pages left open keep reconnecting and drawing, and load
    the browser the later tests share."""
    yield
    while _PAGES:
        page = _PAGES.pop()
        if not page.is_closed():
            page.close()


@pytest.fixture
def station():
    with running_server(heartbeat_timeout=RELAXED_HEARTBEAT) as server:
        yield server


@pytest.fixture
def strict_station():
    """A station with the default 500 ms heartbeat timeout (for the tests about it)."""
    with running_server() as server:
        yield server


def take_control(page) -> None:
    """Press Take control (confirming if another page holds it) and wait until it has it."""
    page.click("#take-control")
    if page.is_visible("#take-yes"):
        page.click("#take-yes")
    page.wait_for_function("window.__pilot.inControl", timeout=SOON * 1000)


def open_page(browser, url, init_script: str | None = None, control: bool = True,
              viewport: tuple[int, int] = (1280, 900)):
    # bypass_csp: Playwright evaluates its string predicates with eval, which the page's CSP
    # (script-src 'self') forbids.
    page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]},
                            bypass_csp=True)
    errors: list[str] = []
    _PAGES.append(page)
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
    page.wait_for_function("window.__pilot && window.__pilot.drawn !== null",
                           timeout=SOON * 1000)
    if control:
        take_control(page)
    return page


def robot_speeds(sample) -> np.ndarray:
    """Commanded planar speed of each robot at one tick, m/s."""
    d = np.asarray(sample.dR_cmd).reshape(-1, 3)
    return np.hypot(d[:, 0], d[:, 1])


def set_mode(page, mode: str) -> None:
    page.click(f"#mode-{mode}")
    page.wait_for_function(f"window.__pilot.state && window.__pilot.state.mode === '{mode}'",
                           timeout=SOON * 1000)
    if mode == "pilot":
        # The page has sent its first pilot input (deadman released) since the switch: the
        # station arms the deadman only on a press that follows a release.
        page.wait_for_function("window.__pilot.lastInput !== null", timeout=SOON * 1000)


def repress_deadman(page) -> None:
    """Let go of Space until the page has told the station, then press it again."""
    page.keyboard.up("Space")
    page.wait_for_function("window.__pilot.lastInput && !window.__pilot.lastInput.deadman",
                           timeout=SOON * 1000)
    page.keyboard.down("Space")


def repress_pad(page, axes: str = "[0, -1, 0, 0]") -> None:
    """Let go of the faked gamepad's LB until the page has told the station, then press it."""
    page.evaluate(f"window.__setPad({axes}, {{4: 0}})")
    page.wait_for_function("window.__pilot.lastInput && !window.__pilot.lastInput.deadman",
                           timeout=SOON * 1000)
    page.evaluate(f"window.__setPad({axes}, {{4: 1}})")


def drive_until(page, server, pred, what: str, timeout: float = FAR, repress=None) -> None:
    """Keep the deadman held until ``pred``; press it afresh whenever the station asks for it.

    A page starved of CPU on a loaded machine can miss its heartbeat; the station then rightly
    stops the robots and wants the deadman let go and pressed again, as an operator would.
    ``repress`` does that (default: Space on the keyboard).
    """
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        if server.call(lambda: server.station.hint()).startswith("release and press"):
            (repress or (lambda: repress_deadman(page)))()
        time.sleep(0.05)


def ticks_after(server, wall: float, n: int) -> list:
    """The first ``n`` tick samples stepped at or after monotonic time ``wall`` (waits)."""
    def got():
        after = [s for s in samples(server) if s.wall >= wall]
        return after[:n] if len(after) >= n else None

    return wait_until(got, timeout=30, what=f"{n} ticks")


def still(server, n: int = 40) -> list:
    """The next ``n`` ticks, asserted held with zero commands to every robot."""
    after = ticks_after(server, time.monotonic(), n)
    for s in after:
        assert s.held and np.all(np.asarray(s.dR_cmd) == 0.0), (s.reason, s.dR_cmd)
    return after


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
    page.wait_for_function("window.__pilot.state.trajectory_t > 12", timeout=FAR * 1000)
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
    x0 = var(station, "xc")
    page.keyboard.down("Space")
    page.keyboard.down("ArrowRight")
    drive_until(page, station, lambda: var(station, "xc") > x0 + 1.5, "cluster moving east")

    # The direction from the piloted velocity: the true centroid wanders with the GPS noise
    # the loop follows (about 0.5 m in xc and yc with the paper's sensors), and a re-pressed
    # deadman re-anchors the setpoint at the (noisy) estimate.
    def east() -> bool:
        vx, vy, _, _ = station.call(lambda: station.station.live.session.desired.velocity)
        return vx > 0.0 and vy == 0.0

    wait_until(east, timeout=SOON, what="an eastward piloted velocity")
    page.keyboard.up("ArrowRight")
    y1 = var(station, "yc")
    page.keyboard.down("KeyW")
    drive_until(page, station, lambda: var(station, "yc") > y1 + 1.5, "cluster moving north")
    page.keyboard.up("KeyW")
    # Q turns the cluster counter-clockwise; R grows it, keeping its proportions.
    th0 = var(station, "thc", "C_des")
    page.keyboard.down("KeyQ")
    drive_until(page, station,
                lambda: math.remainder(var(station, "thc", "C_des") - th0, 2 * math.pi) > 0.2,
                "turning counter-clockwise")
    page.keyboard.up("KeyQ")
    cl = station.station.cluster
    lengths = [v for v, k, u in zip(cl.cluster_vars, cl.kinds, cl.units, strict=True)
               if k == "shape" and u == "m"]
    before = settled(station, lengths)
    page.keyboard.down("KeyR")
    drive_until(page, station, lambda: var(station, lengths[0], "C_des") > before[0] + 1.0,
                "growing")
    page.keyboard.up("KeyR")
    # one consistent state once the key is up (p and q read ticks apart, while its last
    # commands still arrive, would be two different sizes)
    after = settled(station, lengths)
    assert all(a > b for a, b in zip(after, before, strict=True))
    assert after[-1] / after[0] == pytest.approx(before[-1] / before[0], rel=1e-6)
    wait_until(lambda: var(station, lengths[0]) > before[0] + 0.5, timeout=FAR,
               what="the simulated cluster to grow")
    page.keyboard.up("Space")
    # Releasing the deadman holds the robots at zero commands.
    wait_until(lambda: samples(station)[-1].reason == "deadman released", timeout=SOON,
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
               timeout=SOON, what="setpoint applied")
    wait_until(lambda: abs(var(station, shape) - target) < 0.15 * abs(start - target),
               timeout=FAR, what=f"{shape} to approach {target}")
    # An angle edited in degrees arrives in radians.
    ang = next((v for v, k, u in zip(cl.cluster_vars, cl.kinds, cl.units, strict=True)
                if k == "shape" and u == "rad"), None)
    if ang is not None:
        page.fill(f"#sp-{ang}", "75")
        page.press(f"#sp-{ang}", "Enter")
        wait_until(lambda: abs(samples(station)[-1].C_des[cl.index(ang)] - math.radians(75))
                   < 1e-9, timeout=SOON, what="angle setpoint in radians")
    # While the operator is in one field, a setpoint applied elsewhere (here handed to the
    # station as the page in control would send it) shows in every other field.
    page.focus(f"#sp-{shape}")
    xc_new = round(var(station, "xc", "C_des") + 2.0, 3)
    st = station.station
    msg = parse_message(json.dumps({"type": "setpoint", "values": {"xc": xc_new}}))
    station.call(lambda: st.handle(st.controller, msg))
    page.wait_for_function(
        f"Math.abs(Number(document.getElementById('sp-xc').value) - {xc_new}) < 1e-3",
        timeout=SOON * 1000)
    assert page.evaluate("document.activeElement.id") == f"sp-{shape}"
    assert page.pilot_errors == []


def test_estop_stops_every_robot_within_one_tick_until_reset(browser, station):
    page = open_page(browser, station.url)
    page.click("#traj-start")
    wait_until(lambda: robot_speeds(samples(station)[-1]).max() > 0.05, timeout=SOON,
               what="robots moving on the trajectory")
    page.click("#estop")
    t_stop = wait_until(lambda: next((w for w, e in events(station) if e == "hold: e-stop"),
                                     None), timeout=SOON, what="e-stop received")
    after = ticks_after(station, t_stop, 30)
    # The very first tick after the e-stop arrived commands zero to every robot, and so do all
    # later ones, with the hold latched.
    for s in after:
        assert s.held and s.reason == "e-stop"
        assert np.all(np.asarray(s.dR_cmd) == 0.0)
        assert np.all(s.commands == 0.0)  # (v, omega) sent to every robot
    # The latch is unmistakable: a full-width banner.
    page.wait_for_selector("#estop-banner", state="visible", timeout=SOON * 1000)
    assert page.locator("#estop-banner").bounding_box()["width"] >= 1279
    # The robots come to rest and stay there (still latched).
    wait_until(lambda: np.abs(np.asarray(samples(station)[-1].R_true)
                              - np.asarray(samples(station)[-5].R_true)).max() < 1e-4,
               timeout=30, what="robots at rest")
    R_a = np.asarray(samples(station)[-1].R_true).reshape(-1, 3)[:, :2]
    # Other controls do not clear the latch; only Reset does.
    page.click("#traj-resume")
    page.wait_for_function("window.__pilot.errors.some(e => /resume while held/.test(e.message))",
                           timeout=SOON * 1000)
    page.click("#mode-setpoint")
    page.wait_for_function("window.__pilot.state.mode === 'setpoint'", timeout=SOON * 1000)
    assert all(s.reason == "e-stop" for s in still(station, 20))
    page.click("#banner-reset")
    page.wait_for_selector("#estop-banner", state="hidden", timeout=SOON * 1000)
    # A reset starts nothing: held (and saying what to do next) until Apply.
    for s in still(station, 40):
        assert s.reason == "awaiting start"
    last = samples(station)[-1]
    assert np.abs(np.asarray(last.R_true).reshape(-1, 3)[:, :2] - R_a).max() < 0.02
    page.wait_for_function("/awaiting start — press Apply/.test("
                           "document.getElementById('hold').textContent)", timeout=SOON * 1000)
    page.click("#sp-apply")
    wait_until(lambda: not samples(station)[-1].held, timeout=SOON, what="Apply to start")
    # The e-stop key (Esc) latches too, even while typing in a setpoint field.
    page.focus("#sp-xc")
    page.keyboard.press("Escape")
    wait_until(lambda: samples(station)[-1].reason == "e-stop", timeout=SOON, what="Esc e-stop")
    assert page.pilot_errors == []


def test_closing_the_page_while_piloting_stops_the_robots_on_the_next_tick(browser, station):
    page = open_page(browser, station.url)
    set_mode(page, "pilot")
    page.keyboard.down("Space")
    page.keyboard.down("KeyD")
    drive_until(page, station, lambda: robot_speeds(samples(station)[-1]).max() > 0.1,
                "robots moving")
    t_close = time.monotonic()
    page.close()

    def stopped():
        evs = station.call(lambda: list(station.station.events))
        return next((e for e in evs if e["kind"] == "hold" and e["mono"] >= t_close), None)

    ev = wait_until(stopped, timeout=SOON, what="the station to hold after the close")
    # pagehide ("page hidden"), then the socket closes: nobody is in control any more.
    wait_until(lambda: samples(station)[-1].reason == "no pilot", timeout=SOON,
               what="the disconnect")
    # Every tick from the moment the station heard of it commands zero to every robot.
    later = ticks_after(station, ev["mono"], 20)
    assert all(s.held and np.all(robot_speeds(s) == 0.0) and np.all(s.commands == 0.0)
               for s in later)
    print(f"close -> hold: {ev['mono'] - t_close:.3f} s wall")


SET_VISIBILITY = """(state) => {
    Object.defineProperty(document, 'visibilityState', {configurable: true, get: () => state});
    document.dispatchEvent(new Event('visibilitychange'));
}"""


def test_hidden_page_and_silent_page_stop_the_robots(browser, strict_station):
    station = strict_station  # the default 500 ms heartbeat timeout: this test is about it
    timeout = station.station.heartbeat_timeout
    page = open_page(browser, station.url)
    set_mode(page, "pilot")
    page.keyboard.down("Space")
    page.keyboard.down("KeyD")
    drive_until(page, station, lambda: robot_speeds(samples(station)[-1]).max() > 0.1,
                "robots moving")
    # visibilitychange to hidden (the tab was switched away).
    t_hide = time.monotonic()
    page.evaluate(SET_VISIBILITY, "hidden")
    first = wait_until(lambda: next((s for s in samples(station)
                                     if s.wall >= t_hide and s.reason == "page hidden"), None),
                       timeout=SOON, what="hidden")
    assert np.all(robot_speeds(first) == 0.0)
    page.evaluate(SET_VISIBILITY, "visible")
    repress_deadman(page)
    drive_until(page, station, lambda: not samples(station)[-1].held, "piloting again")
    # A page whose script hangs (a busy main thread: no timers run, the socket stays open)
    # stops sending heartbeats and pilot input: the station times it out. The hang (1.1 s) is
    # over twice the heartbeat timeout and under the WebSocket ping interval, so the station
    # holds the robots without dropping the connection (a dropped page would reconnect as a
    # viewer).
    t_hang = time.monotonic()
    page.evaluate("setTimeout(() => { const t = performance.now(); "
                  "while (performance.now() - t < 1100) {} }, 0)")

    def lost():
        evs = station.call(lambda: list(station.station.events))
        return next((e for e in evs if e["kind"] == "hold" and e["mono"] >= t_hang
                     and e["reason"] == "pilot heartbeat lost"), None)

    ev = wait_until(lost, timeout=SOON, what="heartbeat-lost hold")
    last_heard = ev["last_heard"]
    assert ev["mono"] - last_heard > timeout  # not before the timeout
    # The page is heard again (the deadman still held): held until a fresh press.
    wait_until(lambda: samples(station)[-1].wall > ev["mono"] + 0.5
               and samples(station)[-1].reason == "deadman released", timeout=SOON,
               what="page heard again")
    held = still(station, 20)
    # No tick ran unheld once the page had been silent for the timeout, and the first tick
    # after it already commanded zero to every robot.
    silent = [s for s in samples(station) if last_heard + timeout < s.wall <= held[-1].wall]
    assert silent and all(s.held and np.all(robot_speeds(s) == 0.0) for s in silent)
    repress_deadman(page)
    drive_until(page, station, lambda: not samples(station)[-1].held, "recovered after hang")
    assert page.pilot_errors == []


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
    page.wait_for_function("window.__pilot.pad.connected", timeout=SOON * 1000)
    set_mode(page, "pilot")
    x0, y0 = var(station, "xc"), var(station, "yc")
    # Left stick up (axis 1 negative = forward = north), deadman LB held.
    page.evaluate("window.__setPad([0, -1, 0, 0], {4: 1})")
    # 3 m, so that the check of direction is not at the mercy of the GPS noise in xc (a
    # 0.5 m sigma of the estimated centroid moves the true one sideways by as much)
    drive_until(page, station, lambda: var(station, "yc") > y0 + 3.0, "moving north",
                repress=lambda: repress_pad(page))
    assert abs(var(station, "xc") - x0) < 0.5 * (var(station, "yc") - y0)
    # Right stick right turns the cluster clockwise (thc decreases), with the deadman held.
    th0 = var(station, "thc")
    page.evaluate("window.__setPad([0, 0, 1, 0], {4: 1})")
    drive_until(page, station,
                lambda: math.remainder(var(station, "thc") - th0, 2 * math.pi) < -0.1,
                "turning clockwise", repress=lambda: repress_pad(page, "[0, 0, 1, 0]"))
    # Releasing the deadman (stick still deflected) stops every robot.
    t_rel = time.monotonic()
    page.evaluate("window.__setPad([0, -1, 0, 0], {4: 0})")
    first = wait_until(lambda: next((s for s in samples(station)
                                     if s.wall >= t_rel and s.held), None),
                       timeout=SOON, what="deadman release hold")
    assert first.reason == "deadman released"
    assert np.all(robot_speeds(first) == 0.0)
    # Deadman again, then the gamepad disconnects: the robots stop.
    page.evaluate("window.__setPad([0, -1, 0, 0], {4: 1})")
    drive_until(page, station, lambda: not samples(station)[-1].held, "piloting again",
                repress=lambda: repress_pad(page))
    page.evaluate("window.__padPresent = false; "
                  "window.dispatchEvent(new Event('gamepaddisconnected'))")
    wait_until(lambda: samples(station)[-1].reason == "gamepad disconnected", timeout=SOON,
               what="gamepad-disconnected hold")
    assert np.all(robot_speeds(samples(station)[-1]) == 0.0)
    assert page.pilot_errors == []


def test_a_faked_gamepad_that_reconnects_with_the_deadman_held_leaves_the_robots_held(
        browser, station):
    page = open_page(browser, station.url, init_script=FAKE_GAMEPAD)
    page.wait_for_function("window.__pilot.pad.connected", timeout=SOON * 1000)
    set_mode(page, "pilot")
    page.evaluate("window.__setPad([0, -1, 0, 0], {4: 1})")
    drive_until(page, station, lambda: robot_speeds(samples(station)[-1]).max() > 0.1,
                "driving with the pad", repress=lambda: repress_pad(page))
    # The pad drops out with LB held; meanwhile the page sends the keyboard's input
    # (deadman released).
    page.evaluate("window.__padPresent = false")
    wait_until(lambda: samples(station)[-1].reason == "gamepad disconnected", timeout=SOON,
               what="gamepad-disconnected hold")
    page.wait_for_function("window.__pilot.lastInput && window.__pilot.lastInput.source === "
                           "'keyboard' && !window.__pilot.lastInput.deadman",
                           timeout=SOON * 1000)
    still(station, 10)
    # It comes back, LB still held and the stick up: the robots stay held.
    page.evaluate("window.__padPresent = true")
    page.wait_for_function("window.__pilot.pad.connected && window.__pilot.lastInput && "
                           "window.__pilot.lastInput.source === 'gamepad'", timeout=SOON * 1000)
    held = still(station, 60)  # 1.5 s of wall time at the test's speed
    assert {s.reason for s in held} <= {"gamepad disconnected", "deadman released"}
    page.wait_for_function("/release and press the deadman/.test("
                           "document.getElementById('hold').textContent)", timeout=SOON * 1000)
    # Released and pressed again: it drives.
    page.evaluate("window.__setPad([0, -1, 0, 0], {4: 0})")
    page.wait_for_function("window.__pilot.lastInput && !window.__pilot.lastInput.deadman",
                           timeout=SOON * 1000)
    page.evaluate("window.__setPad([0, -1, 0, 0], {4: 1})")
    drive_until(page, station, lambda: robot_speeds(samples(station)[-1]).max() > 0.1,
                "driving after a fresh press", repress=lambda: repress_pad(page))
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


def control_text(page) -> str:
    return page.text_content("#control-text") or ""


def test_two_pages_one_operator_viewer_estop_and_reset_needs_a_fresh_start(browser, station):
    a = open_page(browser, station.url, control=False)
    page_b = None
    try:
        a.wait_for_function("/nobody is in control · 1 page connected/.test("
                            "document.getElementById('control-text').textContent)",
                            timeout=SOON * 1000)
        take_control(a)  # nobody held it: no confirmation needed
        a_label = a.evaluate("window.__pilot.init.label")
        page_b = open_page(browser, station.url, control=False)
        b = page_b
        # Both always show who controls and how many pages are connected.
        b.wait_for_function(f"document.getElementById('control-text').textContent === "
                            f"'viewer: {a_label} is in control · 2 pages connected'",
                            timeout=SOON * 1000)
        a.wait_for_function("document.getElementById('control-text').textContent === "
                            "'you are in control · 1 viewer · 2 pages connected'",
                            timeout=SOON * 1000)
        assert station.station.controller == a.evaluate("window.__pilot.me")
        # The viewer's keys move nothing: in pilot mode, Space and D held on the viewer.
        set_mode(a, "pilot")
        b.wait_for_function("window.__pilot.state.mode === 'pilot'", timeout=SOON * 1000)
        b.keyboard.down("Space")
        b.keyboard.down("KeyD")
        b.wait_for_function("/viewer: your input moves nothing/.test("
                            "document.getElementById('pilot-state').textContent)",
                            timeout=SOON * 1000)
        still(station, 40)
        b.keyboard.up("KeyD")
        b.keyboard.up("Space")
        # A viewer's buttons change nothing and get an error saying why.
        b.click("#mode-setpoint")
        b.wait_for_function("window.__pilot.errors.some(e => e.of === 'mode' && "
                            "/viewer/.test(e.message))", timeout=SOON * 1000)
        assert station.station.mode == "pilot"
        # The operator runs the trajectory; the viewer presses E-STOP.
        a.click("#traj-start")
        wait_until(lambda: robot_speeds(samples(station)[-1]).max() > 0.05, timeout=SOON,
                   what="robots moving on the trajectory")
        b.click("#estop")
        wait_until(lambda: samples(station)[-1].reason == "e-stop", timeout=SOON,
                   what="the viewer's e-stop")
        for pg in (a, b):  # the latch is a full-width banner on every page
            pg.wait_for_selector("#estop-banner", state="visible", timeout=SOON * 1000)
        assert b.is_hidden("#banner-reset") and a.is_visible("#banner-reset")
        assert "Only the page in control" in b.text_content("#estop-banner")
        # ... but cannot reset it.
        b.click("#reset")
        b.wait_for_function("window.__pilot.errors.some(e => e.of === 'reset' && "
                            "/refused: this page is a viewer/.test(e.message))",
                            timeout=SOON * 1000)
        assert all(s.reason == "e-stop" for s in still(station, 20))
        # The operator resets: nothing moves until a fresh start action (Resume).
        a.click("#banner-reset")
        a.wait_for_selector("#estop-banner", state="hidden", timeout=SOON * 1000)
        assert all(s.reason == "awaiting start" for s in still(station, 60))
        a.wait_for_function("/awaiting start — press Start or Resume/.test("
                            "document.getElementById('hold').textContent)", timeout=SOON * 1000)
        a.click("#traj-resume")
        wait_until(lambda: robot_speeds(samples(station)[-1]).max() > 0.05, timeout=SOON,
                   what="robots moving after Resume")
        # The viewer takes control, with a confirmation; the holder is told and is a viewer.
        b.click("#take-control")
        b.wait_for_selector("#take-yes", state="visible", timeout=SOON * 1000)
        assert a_label in b.text_content("#take-confirm-text")
        assert station.station.controller == a.evaluate("window.__pilot.me")
        b.click("#take-yes")
        b.wait_for_function("window.__pilot.inControl", timeout=SOON * 1000)
        a.wait_for_function("!window.__pilot.inControl && /took control: this page is now a "
                            "viewer/.test(document.getElementById('messages').textContent)",
                            timeout=SOON * 1000)
        assert all(s.reason == "awaiting start" for s in still(station, 40))
        a.click("#traj-resume")  # the old holder's buttons now change nothing
        a.wait_for_function("window.__pilot.errors.some(e => e.of === 'trajectory' && "
                            "/viewer/.test(e.message))", timeout=SOON * 1000)
        still(station, 20)
        kinds = [(e["kind"], e.get("client"), e.get("previous"))
                 for e in station.call(lambda: list(station.station.events))]
        me_a, me_b = a.evaluate("window.__pilot.me"), b.evaluate("window.__pilot.me")
        assert ("takeover", me_a, None) in kinds and ("takeover", me_b, me_a) in kinds
        assert ("estop", me_b, None) in kinds and ("reset", me_a, None) in kinds
        assert ("refused", me_b, None) in kinds and ("refused", me_a, None) in kinds
        assert a.pilot_errors == [] and b.pilot_errors == []
    finally:
        if page_b is not None:
            page_b.close()
        a.close()


def test_at_1400x900_every_plot_is_above_the_fold_and_free_variables_have_no_setpoint(browser,
                                                                                  station):
    page = open_page(browser, station.url, viewport=(1400, 900))
    page.click("#estop")  # with the banner showing, too
    page.wait_for_selector("#estop-banner", state="visible", timeout=SOON * 1000)
    page.wait_for_function("window.__pilot.plots.every(p => p.drawn)", timeout=SOON * 1000)
    boxes = page.evaluate("""() => [...document.querySelectorAll('.plot')].map(el => {
        const r = el.getBoundingClientRect();
        return [r.top, r.bottom, r.width, r.height]; })""")
    cl = station.station.cluster
    assert len(boxes) == cl.size
    for top, bottom, width, height in boxes:
        assert 0 <= top and bottom <= 900 and width > 120 and height > 50
    banner = page.locator("#estop-banner").bounding_box()
    assert banner["width"] >= 1399 and banner["height"] >= 30
    for sel in ("#control-text", "#hold", "#estop", "#map"):
        box = page.locator(sel).bounding_box()
        assert box["y"] >= 0 and box["y"] + box["height"] <= 900, sel
    assert page.locator("#map").bounding_box()["height"] > 300
    # A variable the controller leaves free (diff-drive phi_i) is drawn without a setpoint.
    drawn = dict(page.evaluate("window.__pilot.plots.map(p => [p.name, p.drawn])"))
    controlled = station.live.controlled
    for name in cl.cluster_vars:
        assert ("des" in drawn[name]) == (name in controlled), name
        assert "hat" in drawn[name]
    assert page.pilot_errors == []
