"""The pilot station with 3-D clusters (``blimps-2``, ``drones-3``, ``spacecraft-3``).

The station itself (no browser) flies each bundled 3-D scenario on the simulated plant:
climb, pitch and roll demands move the true cluster, within the piloting limits (climb and
tilt rates, the floor, the tilt limit), and the same interlocks as planar stop it. The page, in
a real headless Chromium, shows the side view and flies ``zc`` by keyboard and a faked
gamepad; the gamepad mapping is checked as a function of a synthetic gamepad state, and the
station refuses the axes a cluster does not have.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import urllib.request
from pathlib import Path

import numpy as np
import pytest

import clusterspace
from clusterspace.pilot.motion import PilotedMotion, PilotLimits, check_setpoint, pilot_axes
from clusterspace.pilot.protocol import ProtocolError, parse_message
from clusterspace.pilot.station import PilotStation
from pilot_helpers import open_live, running_server, samples, var, wait_until

SRC = str(Path(__file__).resolve().parents[1] / "src")
SCENARIOS_3D = ("blimps-2", "drones-3", "spacecraft-3")


# ---------------------------------------------------------------------------- the station
class Flight:
    """A station on a scenario's live session, driven tick by tick on a manual clock: the
    page's messages as the page sends them (heartbeat and pilot input every tick)."""

    def __init__(self, scenario: str):
        self.now = 0.0
        self.live = open_live(scenario)
        self.st = PilotStation(self.live, clock=lambda: self.now)
        self.cl = self.st.cluster
        self.seq = 0
        self.st.connect(1)
        self.send({"type": "take_control"})
        self.send({"type": "mode", "mode": "pilot"})
        self.send({"type": "pilot", "deadman": False})  # seen released: the next press arms
        self.last = self.st.tick()

    def send(self, msg: dict):
        return self.st.handle(1, parse_message(json.dumps(msg)))

    def fly(self, seconds: float, deadman: bool = True, **axes: float) -> dict:
        for _ in range(round(seconds / self.live.dt)):
            self.now += self.live.dt
            self.seq += 1
            self.send({"type": "heartbeat", "seq": self.seq, "t": 0.0})
            self.send({"type": "pilot", "deadman": deadman, **axes})
            self.last = self.st.tick()
        return self.last

    def get(self, name: str, which: str = "C_true") -> float:
        return float(self.last[which][self.cl.index(name)])


@pytest.mark.parametrize("name", SCENARIOS_3D)
def test_piloting_climbs_and_tilts_the_simulated_3d_cluster(name):
    f = Flight(name)
    lim = f.st.limits
    assert f.st.pilot_axes == pilot_axes(f.cl)
    z0 = f.get("zc")
    f.fly(20.0, vz=1.0)
    assert not f.last["held"], f.last["reason"]
    # the setpoint climbed at no more than the climb rate, and the true cluster followed it
    dz_des = f.get("zc", "C_des") - z0
    assert 0.8 * lim.climb_rate * 20.0 < dz_des <= lim.climb_rate * 20.0 + 1e-9
    assert f.get("zc") - z0 > 0.8 * dz_des
    assert f.last["pilot_rates"]["vz"] == pytest.approx(lim.climb_rate)
    tilts = [("pitchc", "pitch", 1.0)] + ([("rollc", "roll", -1.0)]
                                          if "rollc" in f.cl.cluster_vars else [])
    for var_name, axis, sign in tilts:
        a0 = f.get(var_name)
        f.fly(3.0, **{axis: sign})
        f.fly(8.0)  # deadman held, sticks centred: the tilt settles
        moved = math.remainder(f.get(var_name) - a0, 2 * math.pi)
        assert sign * moved > math.radians(20.0), (var_name, math.degrees(moved))
        assert abs(f.get(var_name, "C_des")) <= lim.max_tilt + 1e-9
    # the shape holds while the pose is piloted
    for v in f.cl.cluster_vars:
        if f.cl.kinds[f.cl.index(v)] == "shape":
            assert f.get(v) == pytest.approx(f.get(v, "C_des"), abs=0.5)


def test_a_3d_cluster_stops_on_release_estop_and_silence_with_zero_commands():
    f = Flight("drones-3")
    f.fly(3.0, vz=1.0)
    assert not f.last["held"]
    f.fly(0.2, deadman=False, vz=1.0)  # the deadman let go, stick still up
    assert f.last["held"] and f.last["reason"] == "deadman released"
    assert all(v == 0.0 for v in f.last["dR_cmd"])
    f.send({"type": "pilot", "deadman": False})
    f.fly(1.0, vz=1.0)  # a fresh press moves again
    assert not f.last["held"]
    f.send({"type": "estop"})
    f.fly(0.5, vz=1.0)
    assert f.last["reason"] == "e-stop" and all(v == 0.0 for v in f.last["dR_cmd"])
    f.send({"type": "reset"})
    f.fly(0.5, vz=1.0)  # a reset starts nothing: still held until a fresh press
    assert f.last["held"]
    f.send({"type": "pilot", "deadman": False})
    f.fly(0.5, vz=1.0)
    assert not f.last["held"]
    f.now += 1.0  # the page falls silent for twice the heartbeat timeout
    d = f.st.tick()
    assert d["reason"] == "pilot heartbeat lost" and all(v == 0.0 for v in d["dR_cmd"])


def test_the_station_refuses_pilot_axes_a_cluster_does_not_have():
    planar = Flight("paper-fig7")
    assert planar.st.pilot_axes == ("vx", "vy", "wz", "grow")
    zc_free = planar.last["C_des"]
    for axis in ("vz", "pitch", "roll"):
        with pytest.raises(ValueError, match=rf"pilot {axis}: this cluster \(triangle3\) cannot "
                                             rf"be piloted along {axis}; expected 0"):
            planar.send({"type": "pilot", "deadman": True, axis: 0.5})
    assert planar.st.tick()["C_des"] == zc_free  # nothing changed
    planar.send({"type": "pilot", "deadman": True, "vz": 0.0})  # a zero is no demand: fine
    line = Flight("blimps-2")
    assert line.st.pilot_axes == ("vx", "vy", "wz", "grow", "vz", "pitch")  # a line: no roll
    with pytest.raises(ValueError, match="pilot roll: this cluster"):
        line.send({"type": "pilot", "deadman": True, "roll": -1.0})
    line.send({"type": "pilot", "deadman": True, "vz": -1.0, "pitch": 1.0})
    # the protocol bounds and types every axis, naming it
    for bad, field in (({"vz": 1.5}, "vz"), ({"pitch": "1"}, "pitch"), ({"roll": None}, "roll"),
                       ({"vz": float("nan")}, "vz")):
        with pytest.raises(ProtocolError, match=field):
            parse_message(json.dumps({"type": "pilot", "deadman": True, **bad}))


def test_piloted_climb_and_tilt_keep_their_rate_floor_and_tilt_limits():
    cl = clusterspace.cluster("triangle3_4dof")
    lim = PilotLimits(climb_rate=0.5, climb_accel=1.0, tilt_rate=math.radians(20),
                      tilt_accel=math.radians(40), max_tilt=math.radians(45), min_altitude=0.5)
    C0 = cl.vector({"zc": 2.0, "p": 6.0, "q": 6.0, "beta": math.radians(60)})
    m = PilotedMotion(cl, C0, lim, t0=0.0)
    m.demand(0, 0, 0, 0, vz=-1.0, pitch=1.0, roll=-1.0)
    dt, prev = 0.05, np.zeros(cl.size)
    iz, ip, ir = cl.index("zc"), cl.index("pitchc"), cl.index("rollc")
    for k in range(1, 400):
        C, dC = m(k * dt)
        assert abs(dC[iz]) <= lim.climb_rate + 1e-12
        assert abs(dC[ip]) <= lim.tilt_rate + 1e-12 and abs(dC[ir]) <= lim.tilt_rate + 1e-12
        # it brakes ahead of the floor and the tilt limit: no jump in rate, even there
        assert abs(dC[iz] - prev[iz]) <= lim.climb_accel * dt + 1e-9, k
        assert abs(dC[ip] - prev[ip]) <= lim.tilt_accel * dt + 1e-9, k
        assert C[iz] >= lim.min_altitude - 1e-12
        assert abs(C[ip]) <= lim.max_tilt + 1e-12 and abs(C[ir]) <= lim.max_tilt + 1e-12
        prev = dC
    assert C[iz] == pytest.approx(lim.min_altitude)  # descended to the floor, and no further
    assert C[ip] == pytest.approx(lim.max_tilt) and C[ir] == pytest.approx(-lim.max_tilt)
    assert np.all(dC == 0.0)  # stopped at the bounds
    assert np.allclose(C[[0, 1, 3]], 0.0) and np.allclose(C[9:], C0[9:])  # the rest held
    m.demand(0, 0, 0, 0, vz=1.0, pitch=-1.0)  # away from the bounds moves at once
    _, dC2 = m(400 * dt)
    assert dC2[iz] > 0 and dC2[ip] < 0
    # re-anchoring takes the whole 3-D pose from the estimate, never the shape
    est = C0.copy()
    est[[iz, ip, ir]] = 7.0, 0.1, -0.2
    est[cl.index("p")] = 3.0
    m.reanchor(est)
    assert m.C[iz] == 7.0 and m.C[ip] == 0.1 and m.C[ir] == -0.2 and m.C[cl.index("p")] == 6
    with pytest.raises(ValueError, match="max_tilt"):
        PilotLimits(max_tilt=math.radians(90))
    with pytest.raises(ValueError, match="climb_rate"):
        PilotLimits(climb_rate=0.0)


def test_3d_setpoints_are_checked_for_the_floor_and_the_robots_3d_separation():
    cl = clusterspace.cluster("triangle3_4dof")
    lim = PilotLimits()
    C = cl.vector({"zc": 10.0, "p": 6.0, "q": 6.0, "beta": math.radians(60)})
    check_setpoint(cl, C, lim, min_separation=0.5)
    low = C.copy()
    low[cl.index("zc")] = -1.0
    with pytest.raises(ValueError, match=r"setpoint zc: expected at least 0 m \(the minimum "
                                         r"altitude of the cluster centre\), got -1"):
        check_setpoint(cl, low, lim)
    # robots 2 and 3 0.3 m apart in 3-D (beta small): refused, naming them
    close = C.copy()
    close[cl.index("beta")] = 2 * math.asin(0.15 / 6)
    with pytest.raises(ValueError, match=r"robots 2 and 3 would be 0\.3 m apart"):
        check_setpoint(cl, close, lim, min_separation=0.5)
    spacecraft = clusterspace.cluster("triangle3_6dof")
    S = spacecraft.vector({"zc": 20.0, "p": 8.0, "q": 8.0, "beta": math.radians(60)})
    check_setpoint(spacecraft, S, lim, min_separation=0.5)


# ---------------------------------------------------------------------------- the page
playwright_sync = pytest.importorskip("playwright.sync_api")
from test_pilot_browser import (  # noqa: E402  (the page tests' fixtures and helpers)
    FAKE_GAMEPAD,
    RELAXED_HEARTBEAT,
    SOON,
    browser,  # noqa: F401
    close_pages,  # noqa: F401
    drive_until,
    open_page,
    repress_pad,
    set_mode,
)

FAR = 90.0


@pytest.fixture
def drones():
    with running_server("drones-3", heartbeat_timeout=RELAXED_HEARTBEAT) as server:
        yield server


def side_pixels(page) -> list:
    """The colour the side-view canvas has at each robot the page says it drew there."""
    return page.evaluate("""() => {
        const c = document.getElementById('side'), ctx = c.getContext('2d');
        const dpr = window.devicePixelRatio || 1;
        return window.__pilot.side.robots.map(r => {
            const d = ctx.getImageData(Math.round(r.sx * dpr), Math.round(r.sy * dpr), 1, 1).data;
            return [r.color, d[0], d[1], d[2]];
        });
    }""")


def test_a_3d_page_shows_the_side_view_and_a_keyboard_climb_raises_zc(browser, drones):  # noqa: F811
    """The side view, the keyboard's climb and pitch, then the setpoint fields of zc, rollc and
    the shape."""
    page = open_page(browser, drones.url)
    n = drones.station.cluster.n
    page.wait_for_function(f"window.__pilot.side && window.__pilot.side.robots.length === {n}",
                           timeout=SOON * 1000)
    assert page.is_visible("#side") and page.is_visible("#map")
    for hexcol, r, g, b in side_pixels(page):  # every robot painted in its colour
        want = [int(hexcol[k:k + 2], 16) for k in (1, 3, 5)]
        assert max(abs(r - want[0]), abs(g - want[1]), abs(b - want[2])) < 40, (hexcol, r, g, b)
    # up on the side view is up: the screen heights order the robots as their true heights
    side = page.evaluate("window.__pilot.side")
    for a in side["robots"]:
        for b in side["robots"]:
            if a["z"] > b["z"] + 0.5:
                assert a["sy"] < b["sy"], (a, b)
    # the 3-D keys are in the page's help; the view can be seen from the east
    for row in ("vz", "pitch", "roll"):
        assert page.is_visible(f"tr.only3d[data-axis={row}]")
    page.select_option("#side-from", "east")
    page.wait_for_function("window.__pilot.side.from === 'east' && "
                           "Math.abs(window.__pilot.side.azimuth - Math.PI / 2) < 1e-9")
    # climb with T (deadman Space held): the simulated cluster's zc rises, the page sees it
    set_mode(page, "pilot")
    z0 = var(drones, "zc")
    page.keyboard.down("Space")
    page.keyboard.down("KeyT")
    drive_until(page, drones, lambda: var(drones, "zc") > z0 + 1.5, "the cluster climbing",
                timeout=FAR)
    assert page.evaluate("window.__pilot.lastInput.vz") == 1
    page.wait_for_function(f"window.__pilot.side.zc > {z0 + 1.0}", timeout=SOON * 1000)
    page.keyboard.up("KeyT")
    # I tips the nose down: pitchc's setpoint grows
    p0 = var(drones, "pitchc", "C_des")
    page.keyboard.down("KeyI")
    drive_until(page, drones, lambda: var(drones, "pitchc", "C_des") > p0 + 0.15,
                "pitching nose down", timeout=FAR)
    page.keyboard.up("KeyI")
    page.keyboard.up("Space")
    wait_until(lambda: samples(drones)[-1].reason == "deadman released", timeout=SOON,
               what="deadman hold")
    assert np.all(np.asarray(samples(drones)[-1].dR_cmd) == 0.0)
    # the setpoint fields set zc, a tilt and the 3-D shape (degrees on the page)
    z1, p1 = var(drones, "zc"), var(drones, "p")
    page.fill("#sp-zc", f"{z1 - 1.0:.3f}")
    page.fill("#sp-rollc", "10")
    page.fill("#sp-p", f"{p1 + 1.0:.3f}")
    page.click("#sp-apply")
    page.wait_for_function("window.__pilot.state.mode === 'setpoint'", timeout=SOON * 1000)
    wait_until(lambda: abs(var(drones, "rollc", "C_des") - math.radians(10)) < 1e-6,
               timeout=SOON, what="the setpoints applied")
    wait_until(lambda: abs(var(drones, "zc") - (z1 - 1.0)) < 0.3
               and abs(var(drones, "p") - (p1 + 1.0)) < 0.3
               and abs(var(drones, "rollc") - math.radians(10)) < math.radians(4),
               timeout=FAR, what="the simulated cluster at the new zc, rollc and p")
    assert page.pilot_errors == [] and page.pilot_outside == []


def test_the_gamepad_mapping_of_the_3d_axes_and_its_checks(browser, drones):  # noqa: F811
    page = open_page(browser, drones.url)
    mapped = page.evaluate("""() => {
        const pad = (axes, pressed) => ({ axes, buttons: Array.from({ length: 17 }, (_, i) =>
            ({ pressed: pressed.includes(i), value: pressed.includes(i) ? 1 : 0 })) });
        const m = window.__pilot.mapping;
        return {
            climb: m.gamepadInput(pad([0, 0, 0, -1], [4, 12, 15])),
            descend: m.gamepadInput(pad([0, 0, 0.2, 1], [5, 13, 14])),
            still: m.gamepadInput(pad([0.05, -0.05, 0.05, 0.08], [])),
            planar: m.forCluster(m.gamepadInput(pad([1, 0, 0, -1], [4, 12, 15]))),
        };
    }""")
    c = mapped["climb"]  # right stick up, D-pad up and right, LB
    assert (c["vz"], c["pitch"], c["roll"], c["deadman"]) == (1, 1, 1, True)
    assert c["vx"] == c["vy"] == c["wz"] == c["grow"] == 0
    d = mapped["descend"]  # right stick down (a little right), D-pad down and left, RB
    assert d["vz"] < -0.9 and d["wz"] < 0 and (d["pitch"], d["roll"], d["deadman"]) == (-1, -1,
                                                                                         True)
    s = mapped["still"]  # inside the dead zone: no demand, no deadman
    assert all(s[a] == 0 for a in ("vx", "vy", "wz", "grow", "vz", "pitch", "roll"))
    assert not s["deadman"]
    # drones-3 has every axis: forCluster keeps them
    assert (mapped["planar"]["vz"], mapped["planar"]["roll"]) == (1, 1)
    # The faked gamepad flies the cluster: right stick up climbs, D-pad up pitches.
    page.close()
    page = open_page(browser, drones.url, init_script=FAKE_GAMEPAD)
    page.wait_for_function("window.__pilot.pad.connected", timeout=SOON * 1000)
    set_mode(page, "pilot")
    z0 = var(drones, "zc")
    page.evaluate("window.__setPad([0, 0, 0, -1], {4: 1})")
    drive_until(page, drones, lambda: var(drones, "zc") > z0 + 1.5, "climbing on the pad",
                timeout=FAR, repress=lambda: repress_pad(page, "[0, 0, 0, -1]"))
    p0 = var(drones, "pitchc", "C_des")
    page.evaluate("window.__setPad([0, 0, 0, 0], {4: 1, 12: 1})")
    drive_until(page, drones, lambda: var(drones, "pitchc", "C_des") > p0 + 0.1,
                "pitching on the D-pad", timeout=FAR,
                repress=lambda: repress_pad(page, "[0, 0, 0, 0]"))
    page.evaluate("window.__setPad([0, 0, 0, 0], {4: 1, 12: 0})")
    # E-STOP (Esc) holds every robot at zero commands, whatever the pad says
    page.evaluate("window.__setPad([0, 0, 0, -1], {4: 1})")
    page.keyboard.press("Escape")
    wait_until(lambda: samples(drones)[-1].reason == "e-stop", timeout=SOON, what="e-stop")
    assert np.all(np.asarray(samples(drones)[-1].dR_cmd) == 0.0)
    assert page.pilot_errors == []


def test_a_planar_page_has_no_side_view_and_its_station_refuses_3d_axes(browser):  # noqa: F811
    with running_server("paper-fig7", heartbeat_timeout=RELAXED_HEARTBEAT) as station:
        page = open_page(browser, station.url)
        assert not page.is_visible("#sidewrap")
        assert page.evaluate("window.__pilot.side") is None
        assert not page.is_visible("tr.only3d[data-axis=vz]")
        set_mode(page, "pilot")
        # the page itself sends 0 on the axes the cluster does not have ...
        zeroed = page.evaluate("""() => window.__pilot.mapping.forCluster(
            { vx: 0.5, vy: 0, wz: 0, grow: 0, vz: 1, pitch: 1, roll: -1, deadman: true })""")
        assert (zeroed["vx"], zeroed["vz"], zeroed["pitch"], zeroed["roll"]) == (0.5, 0, 0, 0)
        # ... and a page that sends them anyway is refused, naming the axis; nothing moves
        page.evaluate("""() => window.__pilot.ws.send(JSON.stringify(
            { type: 'pilot', vx: 0, vy: 0, wz: 0, grow: 0, vz: 1, deadman: true,
              source: 'gamepad' }))""")
        page.wait_for_function("window.__pilot.errors.some(e => /pilot vz: this cluster/"
                               ".test(e.message))", timeout=SOON * 1000)
        assert samples(station)[-1].held


# ---------------------------------------------------------------------------- the command
def test_cli_serves_a_3d_scenario_and_its_help_gives_the_3d_keys(tmp_path):
    env = dict(os.environ, PYTHONPATH=SRC)
    help_text = subprocess.run([sys.executable, "-m", "clusterspace", "pilot", "--help"],
                               env=env, capture_output=True, text=True, timeout=60,
                               check=True).stdout
    for key in ("T/G", "I/K", "J/L", "right stick", "D-pad", "docs/pilot-safety.md"):
        assert key in help_text, key
    proc = subprocess.Popen([sys.executable, "-m", "clusterspace", "pilot", "blimps-2",
                             "--port", "0", "--out", str(tmp_path / "session")], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines: list[str] = []

        def url() -> str | None:
            line = proc.stdout.readline()
            if not line and proc.poll() is not None:
                raise AssertionError("pilot exited: " + proc.stderr.read())
            lines.append(line)
            return line.split()[1] if line.startswith("open ") else None

        address = wait_until(url, timeout=60, what="the URL on stdout")
        assert any("line2_4dof" in ln for ln in lines)
        state = json.loads(urllib.request.urlopen(address + "api/state", timeout=10).read())
        wait_until(lambda: json.loads(urllib.request.urlopen(address + "api/state", timeout=10)
                                      .read())["ticks"] > state["ticks"], timeout=30,
                   what="servo ticks")
        proc.terminate()
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0 and "robots held" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
