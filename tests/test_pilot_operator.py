"""Operator control and re-arming at the pilot station, without a browser.

The station runs the real scenario on the simulated plant with a fake wall clock; each test
speaks the page's protocol to it (validated by ``parse_message``) and checks the commands the
session sent to the robots on every tick.
"""

from __future__ import annotations

import asyncio
import json
import math
from typing import Any

import numpy as np
import pytest

from clusterspace.pilot.motion import PilotLimits
from clusterspace.pilot.protocol import parse_message
from clusterspace.pilot.station import PilotStation
from pilot_helpers import open_live, running_server


class Rig:
    """A station on paper-fig7 with a wall clock the test advances one servo period a tick."""

    def __init__(self, **kwargs: Any):
        self.now = 100.0
        self.st = PilotStation(open_live(), clock=lambda: self.now, **kwargs)
        self.dt = self.st.live.dt

    def send(self, client: int, **msg: Any) -> dict[str, Any] | None:
        return self.st.handle(client, parse_message(json.dumps(msg)))

    def run(self, ticks: int, pilot: dict[str, Any] | None = None,
            heard: tuple[int, ...] | None = None) -> list[dict[str, Any]]:
        """Step ``ticks`` servo ticks; before each, every client in ``heard`` (default: the
        one in control) sends a heartbeat, and the one in control sends ``pilot`` if given."""
        out = []
        for _ in range(ticks):
            self.now += self.dt
            for c in (heard if heard is not None else (self.st.controller,)):
                if c is not None:
                    self.send(c, type="heartbeat", seq=0, t=0.0)
            if pilot is not None and self.st.controller is not None:
                self.send(self.st.controller, type="pilot", **pilot)
            out.append(self.st.tick())
        return out

    def kinds(self, kind: str) -> list[dict[str, Any]]:
        return [ev for ev in self.st.events if ev["kind"] == kind]


def top_speed(states: list[dict[str, Any]]) -> float:
    """The largest commanded robot speed over some ticks, m/s."""
    d = np.array([s["dR_cmd"] for s in states], dtype=float).reshape(len(states), -1, 3)
    return float(np.hypot(d[..., 0], d[..., 1]).max())


GO = {"vx": 1.0, "deadman": True}
LET_GO = {"deadman": False}


def start_motion(rig: Rig, mode: str) -> dict[str, Any] | None:
    """The start action of each mode; the pilot's deadman press needs a release first."""
    if mode == "setpoint":
        xc = rig.st.cluster.index("xc")
        return rig.send(1, type="setpoint", values={"xc": float(rig.st._C_des[xc]) + 4.0})
    if mode == "trajectory":
        return rig.send(1, type="trajectory", action="start")
    rig.run(2, pilot=LET_GO)
    return None


def moving(rig: Rig, mode: str, ticks: int = 40) -> list[dict[str, Any]]:
    return rig.run(ticks, pilot=GO if mode == "pilot" else None)


# ---------------------------------------------------------------------------- one operator
def test_connecting_does_not_take_control_and_viewers_are_refused_with_a_reason():
    rig = Rig()
    st = rig.st
    st.connect(1, "laptop")
    st.connect(2, "wall screen")
    state = rig.run(1)[-1]
    assert state["controller"] is None and state["clients"] == 2
    assert state["held"] and state["reason"] == "no pilot"
    assert "Take control" in state["hint"]
    with pytest.raises(ValueError, match="mode: refused: no page is in control"):
        rig.send(2, type="mode", mode="setpoint")
    ack = rig.send(1, type="take_control")
    assert ack == {"type": "ack", "of": "take_control", "controller": 1, "previous": None}
    ev = rig.kinds("takeover")[-1]
    assert (ev["client"], ev["previous"]) == (1, None)
    state = rig.run(1, heard=(1, 2))[-1]
    assert state["controller"] == 1 and state["controller_label"] == "laptop"
    assert state["clients"] == 2
    assert st.init_message(2)["client"] == 2 and st.init_message(2)["label"] == "wall screen"
    before = (st.mode, st._C_des.copy(), st.estop)
    viewer_inputs = [dict(type="pilot", vx=1.0, deadman=True),
                     dict(type="mode", mode="pilot"),
                     dict(type="setpoint", values={"xc": 3.0}),
                     dict(type="trajectory", action="start"),
                     dict(type="reset")]
    for msg in viewer_inputs:
        with pytest.raises(ValueError, match=r"refused: this page is a viewer \(laptop is in "
                                             r"control\); take control first"):
            rig.send(2, **msg)
    assert (st.mode, st.estop) == before[::2] and np.array_equal(st._C_des, before[1])
    assert st.controller == 1
    refused = rig.kinds("refused")
    assert [ev["of"] for ev in refused] == ["mode", "pilot", "mode", "setpoint", "trajectory",
                                            "reset"]
    assert all(ev["client"] == 2 and "viewer" in ev["reason"] for ev in refused[1:])
    # A flood of refused input is answered every time but recorded once a second.
    for _ in range(20):
        with pytest.raises(ValueError, match="viewer"):
            rig.send(2, type="pilot", deadman=False)
    assert len(rig.kinds("refused")) == len(refused)
    rig.now += 1.0
    with pytest.raises(ValueError, match="viewer"):
        rig.send(2, type="pilot", deadman=False)
    assert len(rig.kinds("refused")) == len(refused) + 1
    # A viewer's gamepad coming and going is no action and no error.
    assert rig.send(2, type="gamepad", connected=True, id="pad") is None


def test_any_page_may_press_estop_but_only_the_page_in_control_resets_it():
    rig = Rig()
    rig.st.connect(1)
    rig.st.connect(2)
    rig.send(1, type="take_control")
    start_motion(rig, "trajectory")
    assert top_speed(moving(rig, "trajectory")) > 0.05
    assert rig.send(2, type="estop") == {"type": "ack", "of": "estop"}
    assert rig.kinds("estop")[-1]["client"] == 2
    after = rig.run(5, heard=(1, 2))
    assert all(s["held"] and s["reason"] == "e-stop" for s in after)
    assert top_speed(after) == 0.0
    with pytest.raises(ValueError, match="reset: refused: this page is a viewer"):
        rig.send(2, type="reset")
    assert rig.st.estop
    assert rig.send(1, type="reset") == {"type": "ack", "of": "reset"}
    assert not rig.st.estop and rig.kinds("reset")[-1]["client"] == 1


# ---------------------------------------------------------------------------- re-arming
@pytest.mark.parametrize("mode", ["setpoint", "trajectory", "pilot"])
def test_reset_holds_the_robots_until_a_fresh_start_action(mode):
    rig = Rig()
    rig.st.connect(1)
    rig.send(1, type="take_control")
    rig.send(1, type="mode", mode=mode)
    # Taking control and entering the mode start nothing.
    idle = rig.run(30, pilot=GO if mode == "pilot" else None)
    assert top_speed(idle) == 0.0 and all(s["held"] for s in idle)
    start_motion(rig, mode)
    assert top_speed(moving(rig, mode)) > 0.1
    rig.send(1, type="estop")
    assert top_speed(rig.run(3, pilot=GO if mode == "pilot" else None)) == 0.0
    rig.send(1, type="reset")
    # 5 s after the reset (the deadman held throughout in pilot mode): still nothing moves.
    after = rig.run(50, pilot=GO if mode == "pilot" else None)
    assert top_speed(after) == 0.0
    want = {"setpoint": ("awaiting start", "press Apply"),
            "trajectory": ("awaiting start", "press Start or Resume"),
            "pilot": ("deadman released", "release and press the deadman")}[mode]
    assert all(s["held"] and s["reason"] == want[0] for s in after)
    assert want[1] in after[-1]["hint"]
    assert not after[-1]["estop"]
    # Other actions are no start: a pause, a mode round trip.
    if mode == "trajectory":
        rig.send(1, type="trajectory", action="pause")
        rig.send(1, type="mode", mode="setpoint")
        rig.send(1, type="mode", mode="trajectory")
        assert top_speed(rig.run(10)) == 0.0
    # The fresh start action moves the robots again.
    if mode == "trajectory":
        ack = rig.send(1, type="trajectory", action="resume")
        assert ack is not None and not ack["paused"]
    else:
        start_motion(rig, mode)
    assert top_speed(moving(rig, mode)) > 0.1


def test_a_start_action_during_the_estop_does_not_count_after_the_reset():
    rig = Rig()
    rig.st.connect(1)
    rig.send(1, type="take_control")
    rig.send(1, type="estop")
    ack = start_motion(rig, "setpoint")  # Apply while latched: stored, not started
    assert ack is not None and ack["started"] is False
    assert rig.send(1, type="trajectory", action="start")["paused"]  # starts paused
    with pytest.raises(ValueError, match="cannot resume while held"):
        rig.send(1, type="trajectory", action="resume")
    rig.send(1, type="reset")
    assert top_speed(rig.run(30)) == 0.0
    assert rig.st.hold_reason() == "awaiting start"


def test_heartbeat_loss_needs_a_fresh_start_once_the_page_is_heard_again():
    rig = Rig()
    rig.st.connect(1)
    rig.send(1, type="take_control")
    start_motion(rig, "setpoint")
    assert top_speed(moving(rig, "setpoint")) > 0.1
    silent = rig.run(10, heard=())  # 1 s without a message
    assert silent[-1]["reason"] == "pilot heartbeat lost" and top_speed(silent[5:]) == 0.0
    back = rig.run(30)
    assert all(s["reason"] == "awaiting start" for s in back) and top_speed(back) == 0.0
    start_motion(rig, "setpoint")
    assert top_speed(moving(rig, "setpoint")) > 0.1


def test_a_takeover_tells_the_holder_and_holds_until_a_fresh_deadman_press():
    rig = Rig()
    rig.st.connect(1)
    rig.st.connect(2)
    rig.send(1, type="take_control")
    rig.send(1, type="mode", mode="pilot")
    start_motion(rig, "pilot")
    assert top_speed(moving(rig, "pilot")) > 0.1
    ack = rig.send(2, type="take_control")
    assert ack is not None and ack["controller"] == 2 and ack["previous"] == 1
    ev = rig.kinds("takeover")[-1]
    assert ev["client"] == 2 and ev["previous"] == 1
    # Held from the very next tick; the previous holder reads who controls now.
    first = rig.run(1, heard=(1, 2))[0]
    assert first["held"] and top_speed([first]) == 0.0
    assert first["controller"] == 2
    assert rig.st.init_message(1)["client"] == 1  # page 1 compares this with "controller"
    with pytest.raises(ValueError, match=r"viewer \(page 2 is in control\)"):
        rig.send(1, type="pilot", **GO)
    # The new operator's deadman, held since before the takeover, does not move the robots.
    held = rig.run(30, pilot=GO, heard=(1, 2))
    assert top_speed(held) == 0.0 and held[-1]["reason"] == "deadman released"
    rig.run(2, pilot=LET_GO)
    assert top_speed(moving(rig, "pilot")) > 0.1
    # Taking control again is a no-op for the holder.
    assert rig.send(2, type="take_control")["previous"] == 2


def test_a_gamepad_that_reconnects_with_the_deadman_held_leaves_the_robots_held():
    rig = Rig()
    rig.st.connect(1)
    rig.send(1, type="take_control")
    rig.send(1, type="gamepad", connected=True, id="pad")
    rig.send(1, type="mode", mode="pilot")
    pad = {"vx": 1.0, "deadman": True, "source": "gamepad"}
    rig.run(2, pilot={"deadman": False, "source": "gamepad"})
    assert top_speed(rig.run(30, pilot=pad)) > 0.1
    rig.send(1, type="gamepad", connected=False)
    # No pad: the page sends the keyboard's input, deadman released.
    gone = rig.run(5, pilot={"deadman": False, "source": "keyboard"})
    assert all(s["reason"] == "gamepad disconnected" for s in gone)
    rig.send(1, type="gamepad", connected=True, id="pad")
    back = rig.run(30, pilot=pad)  # the pad is back, its deadman still held
    assert top_speed(back) == 0.0 and all(s["held"] for s in back)
    assert "release and press the deadman" in back[-1]["hint"]
    rig.run(2, pilot={"deadman": False, "source": "gamepad"})
    assert top_speed(rig.run(30, pilot=pad)) > 0.1


def test_a_fresh_deadman_press_starts_from_the_current_estimate():
    rig = Rig()
    rig.st.connect(1)
    rig.send(1, type="take_control")
    rig.send(1, type="mode", mode="pilot")
    start_motion(rig, "pilot")
    moving(rig, "pilot", 60)
    rig.run(20, pilot=LET_GO)  # held: the robots stop behind the piloted setpoint
    ix, iy = rig.st.cluster.index("xc"), rig.st.cluster.index("yc")
    last = rig.st.samples[-1]
    lag = math.hypot(*(last.C_des[[ix, iy]] - last.C_hat[[ix, iy]]))
    first = rig.run(1, pilot={"deadman": True})[0]  # pressed, stick centred
    assert not first["held"]
    C_des, C_hat = np.array(first["C_des"]), np.array(last.C_hat)
    assert math.hypot(*(C_des[[ix, iy]] - C_hat[[ix, iy]])) < 1e-9 < lag


# ---------------------------------------------------------------------------- setpoints
def test_setpoints_too_close_or_with_huge_angles_are_refused_with_a_reason():
    rig = Rig()
    st = rig.st
    st.connect(1)
    rig.send(1, type="take_control")
    assert st.min_separation == pytest.approx(2 * st.live.robot_radius) == 0.5
    assert st.init_message(1)["min_separation"] == 0.5
    before = st._C_des.copy()
    with pytest.raises(ValueError, match=r"robots 2 and 3 would be 0 m apart; expected at "
                                         r"least 0.5 m"):
        rig.send(1, type="setpoint", values={"p": 10.0, "q": 10.0, "beta": 0.0})
    with pytest.raises(ValueError, match=r"setpoint beta: expected an angle within \+-360 deg, "
                                         r"got 5.72958e\+07 deg"):
        rig.send(1, type="setpoint", values={"beta": 1e6})
    with pytest.raises(ValueError, match="setpoint thc: expected an angle within"):
        rig.send(1, type="setpoint", values={"thc": 1e9})
    assert np.array_equal(st._C_des, before) and st.mode == "trajectory"
    # Within range: accepted, and an angle in (180, 360] deg is wrapped.
    ack = rig.send(1, type="setpoint", values={"thc": math.radians(350), "beta": 1.0})
    assert ack["values"]["thc"] == pytest.approx(math.radians(-10))
    # The minimum separation is configurable.
    wide = Rig(limits=PilotLimits(min_separation=8.0))
    wide.st.connect(1)
    wide.send(1, type="take_control")
    with pytest.raises(ValueError, match="robots 1 and 2 would be 6 m apart; expected at "
                                         "least 8 m"):
        wide.send(1, type="setpoint", values={"p": 6.0})
    with pytest.raises(ValueError, match="min_separation"):
        PilotLimits(min_separation=-1.0)


# ---------------------------------------------------------------------------- over the wire
async def _two_pages(url: str, origin: str) -> tuple[list[dict], list[dict]]:
    import aiohttp

    async def until(ws, pred):
        while True:
            m = await ws.receive_json(timeout=10)
            if pred(m):
                return m

    async with aiohttp.ClientSession() as s:
        async with s.ws_connect(url, headers={"Origin": origin}) as a, \
                s.ws_connect(url, headers={"Origin": origin}) as b:
            ia = await until(a, lambda m: m["type"] == "init")
            ib = await until(b, lambda m: m["type"] == "init")
            got_a, got_b = [ia], [ib]
            got_b.append(await until(b, lambda m: m["type"] == "state" and m["clients"] == 2))
            await a.send_str('{"type": "take_control"}')
            got_a.append(await until(a, lambda m: m["type"] == "ack"))
            got_b.append(await until(b, lambda m: m["type"] == "state"
                                     and m["controller"] == ia["client"]))
            for raw in ('{"type": "reset"}', '{"type": "mode", "mode": "pilot"}',
                        '{"type": "estop"}'):
                await b.send_str(raw)
                got_b.append(await until(b, lambda m: m["type"] in ("ack", "error")))
            return got_a, got_b


def test_two_connections_get_their_ids_and_a_viewer_gets_error_replies():
    with running_server() as srv:
        origin = f"http://127.0.0.1:{srv.port}"
        got_a, got_b = asyncio.run(_two_pages(f"ws://127.0.0.1:{srv.port}/ws", origin))
        ia, ib = got_a[0], got_b[0]
        assert isinstance(ia["client"], int) and ia["client"] != ib["client"]
        assert ia["label"].startswith(f"page {ia['client']} (127.0.0.1")
        assert got_b[1]["controller"] is None and got_b[1]["reason"] == "no pilot"
        assert got_a[1]["of"] == "take_control"
        assert got_b[2]["controller_label"] == ia["label"]
        reset, mode, estop = got_b[3:]
        assert reset["type"] == "error" and reset["of"] == "reset"
        assert "viewer" in reset["message"] and ia["label"] in reset["message"]
        assert mode["type"] == "error" and "viewer" in mode["message"]
        assert estop == {"type": "ack", "of": "estop"}
        assert srv.station.estop and srv.station.mode == "trajectory"


def test_a_start_action_from_another_mode_starts_at_once():
    rig = Rig()
    rig.st.connect(1)
    rig.send(1, type="take_control")
    rig.send(1, type="mode", mode="pilot")
    rig.run(5, pilot=LET_GO)  # piloting, deadman released: held
    ack = rig.send(1, type="trajectory", action="start")
    assert ack is not None and not ack["paused"]
    assert top_speed(moving(rig, "trajectory")) > 0.05
    # The start message itself shows the page is alive: after a silence longer than the
    # timeout (no tick noticed it yet), the start still counts.
    rig.send(1, type="mode", mode="setpoint")
    rig.now += 1.5 * rig.st.heartbeat_timeout
    assert start_motion(rig, "setpoint")["started"] is True
