"""The live Foxglove view: a real Foxglove WebSocket client subscribes and gets each tick."""

from __future__ import annotations

import asyncio
import json
import struct
import threading
import time

import aiohttp
import pytest

from clusterspace.results.outputs import LiveView
from clusterspace.sim import build_session, load_scenario


async def _subscribe_and_read(url: str, topic: str, want: int) -> list[dict]:
    async with aiohttp.ClientSession() as http, http.ws_connect(
            url, protocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
        channels: dict[str, int] = {}
        deadline = time.monotonic() + 30
        while topic not in channels:
            msg = await ws.receive(timeout=max(0.1, deadline - time.monotonic()))
            if msg.type == aiohttp.WSMsgType.TEXT:
                data = json.loads(msg.data)
                if data.get("op") == "advertise":
                    channels.update({c["topic"]: c["id"] for c in data["channels"]})
        await ws.send_str(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 7, "channelId": channels[topic]}]}))
        got: list[dict] = []
        while len(got) < want:
            msg = await ws.receive(timeout=max(0.1, deadline - time.monotonic()))
            if msg.type == aiohttp.WSMsgType.BINARY and msg.data[0] == 0x01:
                sub, _log_time = struct.unpack_from("<IQ", msg.data, 1)
                assert sub == 7
                got.append(json.loads(msg.data[13:]))
        return got


def test_a_foxglove_client_receives_the_cluster_state_live():
    session = build_session(load_scenario("paper-fig6"))
    view = LiveView(session.cluster, session.command_names, port=0)
    stop = threading.Event()

    def ticks() -> None:  # the servo loop: logs whether or not anyone listens
        while not stop.is_set():
            view.write(session.step())
            time.sleep(0.01)

    th = threading.Thread(target=ticks, daemon=True)
    th.start()
    try:
        states = asyncio.run(_subscribe_and_read(view.url, "/cluster/state", 5))
    finally:
        stop.set()
        th.join(10)
        view.close()
        session.close()
    assert all(set(s["desired"]) == set(session.cluster.cluster_vars) for s in states)
    assert [s["t"] for s in states] == sorted(s["t"] for s in states)


@pytest.mark.parametrize("host", ["0.0.0.0", "192.0.2.1", "example.org"])
def test_a_live_view_binds_loopback_only(host):
    session = build_session(load_scenario("paper-fig6"))
    with pytest.raises(ValueError, match="loopback"):
        LiveView(session.cluster, session.command_names, host=host, port=0)


def test_the_pilot_station_streams_its_ticks_and_events_to_foxglove():
    from pilot_helpers import running_server

    with running_server(foxglove=0) as srv:
        assert srv.live_view is not None and srv.live_view.port > 0
        states = asyncio.run(_subscribe_and_read(srv.live_view.url, "/cluster/state", 3))
        assert all(s["held"] for s in states)  # nobody in control: held
        assert {s["reason"] for s in states} == {"no pilot"}
        events = asyncio.run(_subscribe_until(srv, "/events", "estop"))
        assert events["kind"] == "estop"
    assert srv.live_view is None  # closed with the station


async def _subscribe_until(srv, topic: str, kind: str) -> dict:
    async def again() -> None:  # events are sparse: log one now and then until one is read
        while True:
            await asyncio.to_thread(srv.call, lambda: srv.station.record_event(kind, client=0))
            await asyncio.sleep(0.3)

    task = asyncio.create_task(again())
    try:
        got = await _subscribe_and_read(srv.live_view.url, topic, 1)
    finally:
        task.cancel()
    return got[0]


async def _first_message(url: str, topic: str, timeout: float = 90.0) -> bytes:
    """The payload of the first message on ``topic`` (any encoding)."""
    async with aiohttp.ClientSession() as http, http.ws_connect(
            url, protocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
        deadline = time.monotonic() + timeout
        subscribed = False
        while True:
            msg = await ws.receive(timeout=max(0.1, deadline - time.monotonic()))
            if msg.type == aiohttp.WSMsgType.TEXT and not subscribed:
                data = json.loads(msg.data)
                ids = {c["topic"]: c["id"] for c in data.get("channels", [])}
                if data.get("op") == "advertise" and topic in ids:
                    await ws.send_str(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": 1, "channelId": ids[topic]}]}))
                    subscribed = True
            elif msg.type == aiohttp.WSMsgType.BINARY and msg.data[0] == 0x01:
                return bytes(msg.data[13:])


def _printed_url(log, what: str) -> str:
    import re

    from ros2_support import wait_for

    found: list[str] = []

    def printed() -> bool:
        m = re.search(rf"{what}: foxglove live view on (ws://127\.0\.0\.1:\d+)",
                      log.read_text())
        if m:
            found.append(m.group(1))
        return bool(m)

    assert wait_for(printed, 120), log.read_text()
    return found[0]


def test_fleet_and_control_stream_live_to_foxglove(tmp_path):
    from pathlib import Path

    from ros2_support import Procs, fresh_domain

    scenario = Path(__file__).parent / "data" / "ros2-triangle.toml"
    procs = Procs()
    try:
        domain = fresh_domain()
        procs.start(["-m", "clusterspace", "fleet", str(scenario), "--duration", "120",
                     "--domain-id", str(domain), "--foxglove", "0"], tmp_path / "fleet.log")
        procs.start(["-m", "clusterspace", "control", str(scenario), "--wait", "90",
                     "--duration", "60", "--domain-id", str(domain), "--out",
                     str(tmp_path / "out"), "--no-stdin", "--timeout", "1.0", "--auto-resume",
                     "--foxglove", "0"], tmp_path / "control.log")
        fleet_url = _printed_url(tmp_path / "fleet.log", "fleet")
        control_url = _printed_url(tmp_path / "control.log", "control")
        poses = asyncio.run(_first_message(fleet_url, "/robots/poses"))
        assert len(poses) > 20  # a protobuf PosesInFrame with three poses
        state = json.loads(asyncio.run(_first_message(control_url, "/cluster/state")))
        assert set(state["desired"]) >= {"xc", "yc", "thc", "p", "q", "beta"}
    finally:
        procs.close()
