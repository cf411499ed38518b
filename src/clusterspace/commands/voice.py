"""``clusterspace say``: send a typed command to a running pilot station."""

from __future__ import annotations

import argparse

DEFAULT_URL = "http://127.0.0.1:8765/"


async def _say(url: str, text: str, take_control: bool, wait: float) -> int:
    import asyncio
    import sys
    import time
    from urllib.parse import parse_qs, urlsplit

    import aiohttp

    parts = urlsplit(url if "://" in url else "http://" + url)
    if parts.scheme not in ("http", "https") or not parts.netloc:
        print(f"clusterspace say: error: --url: expected http://HOST:PORT/, got {url!r}",
              file=sys.stderr)
        return 2
    token = parse_qs(parts.query).get("token", [None])[0]
    ws_url = ("wss" if parts.scheme == "https" else "ws") + f"://{parts.netloc}/ws"
    params = {"token": token} if token else None
    origin = f"{parts.scheme}://{parts.netloc}"

    async def next_reply(ws: aiohttp.ClientWebSocketResponse, kinds: tuple[str, ...],
                         timeout: float = 10.0) -> dict:
        deadline = time.monotonic() + timeout
        while True:
            msg = await ws.receive(timeout=max(0.1, deadline - time.monotonic()))
            if msg.type != aiohttp.WSMsgType.TEXT:
                raise ConnectionError(f"station closed the connection ({msg.type.name})")
            m = msg.json()
            if m.get("type") in kinds:
                return m

    try:
        async with aiohttp.ClientSession() as session, session.ws_connect(
                ws_url, params=params, headers={"Origin": origin}, heartbeat=1.0) as ws:
            init = await next_reply(ws, ("init",))
            seq = 0
            if take_control:
                await ws.send_json({"type": "take_control"})
                await next_reply(ws, ("ack", "error"))
            await ws.send_json({"type": "command", "text": text, "source": "typed"})
            reply = await next_reply(ws, ("command", "error"))
            if reply["type"] == "error":
                print(f"clusterspace say: refused: {reply['message']}", file=sys.stderr)
                return 1
            print(f"{init['scenario']} ({init['cluster']}): {reply['readback']}", flush=True)
            if reply.get("applied") or (reply.get("preview") and not take_control):
                if reply.get("preview"):
                    print("not applied: another page is in control or none is; --take-control "
                          "applies it from here", flush=True)
                return 0
            await ws.send_json({"type": "confirm", "id": reply["id"], "accept": True})
            done = await next_reply(ws, ("command", "error"))
            if done["type"] == "error":
                print(f"clusterspace say: refused: {done['message']}", file=sys.stderr)
                return 1
            print(done["readback"], flush=True)
            # In control: stay (heartbeats) while the cluster moves; leaving holds the robots.
            deadline = time.monotonic() + wait
            names = init["vars"]
            while time.monotonic() < deadline:
                await ws.send_json({"type": "heartbeat", "seq": seq, "t": 0.0, "visible": True})
                seq += 1
                st = await next_reply(ws, ("state",))
                hat, des = st.get("C_hat"), st.get("C_des")
                settled_in = time.monotonic() - (deadline - wait) > 1.0  # past the old ticks
                if settled_in and st.get("held") and st.get("reason") not in ("", None):
                    print(f"held: {st['reason']}", flush=True)
                    break
                if hat and des and all(
                        h is not None and d is not None and abs(h - d) < 0.05
                        for h, d, c in zip(hat, des, init["controlled"], strict=True) if c):
                    print("reached: " + ", ".join(f"{n}={h:.3g}" for n, h, c in
                                                  zip(names, hat, init["controlled"],
                                                      strict=True) if c), flush=True)
                    break
                await asyncio.sleep(0.1)
            print("leaving control: the station holds the robots", flush=True)
            return 0
    except (aiohttp.ClientError, ConnectionError, OSError, TimeoutError) as exc:
        print(f"clusterspace say: error: cannot talk to the station at {url}: {exc}",
              file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    import asyncio

    return asyncio.run(_say(args.url, args.text, args.take_control, args.wait))


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``say`` subcommand."""
    p = sub.add_parser(
        "say",
        help="send a typed command to a running pilot station ('move north five meters')",
        description=(
            "Send one command in the pilot station's command language (docs/voice.md) to a "
            "running station and print its read-back, or the reason it was refused. Without "
            "--take-control the command is only checked (the operator in control applies "
            "commands); 'stop' latches the e-stop at once from anywhere. With --take-control "
            "this command takes control, applies the command and stays in control (sending "
            "heartbeats) until the cluster gets there or --wait runs out; the station then "
            "holds the robots."),
    )
    p.add_argument("text", help="the command, e.g. \"move north five meters\" or \"stop\"")
    p.add_argument("--url", default=DEFAULT_URL,
                   help=f"the station's URL as `clusterspace pilot` printed it (default "
                        f"{DEFAULT_URL}; include ?token=... if it has one)")
    p.add_argument("--take-control", action="store_true",
                   help="take control from the page and apply the command (no confirmation "
                        "prompt: typing it here is the confirmation)")
    p.add_argument("--wait", type=float, default=60.0,
                   help="with --take-control: seconds to stay in control while the cluster "
                        "moves (default 60)")
    p.set_defaults(func=_run)
