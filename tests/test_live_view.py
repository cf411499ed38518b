"""The live Foxglove view: a real Foxglove WebSocket client subscribes and gets each tick."""

from __future__ import annotations

import asyncio
import json
import struct
import threading
import time

import aiohttp
import pytest

from clusterspace.sim import Session, load_scenario
from clusterspace.sim.outputs import LiveView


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
    session = Session.from_scenario(load_scenario("paper-fig6"))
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
    session = Session.from_scenario(load_scenario("paper-fig6"))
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
