"""Servo-tick jitter of the pilot station with healthy, stalled and flooding clients.

Runs ``paper-fig7`` live (``--speed`` times real time) in a real :class:`PilotServer` on
loopback and, for each case, measures the servo period from the station's own tick samples
over ``--seconds`` of wall-clock time: deviation of each period from the nominal one (p50,
p99, max), the longest gap (including a freeze still running at the end of the window), and
the tick rate.

Cases (each with one healthy client sending heartbeats every 100 ms and reading everything):

- ``healthy``: that client alone (the baseline of this run);
- ``stalled``: plus a raw socket that completed the WebSocket handshake and never reads
  (2 KiB receive buffer) and a WebSocket client in a child process frozen with SIGSTOP;
- ``flood``: plus a client sending messages as fast as it can (half of them malformed) while
  reading its replies.

Prints a table and writes ``pilot_jitter.json`` (or ``--out``). To compare with an older
version of the station, run the same script with that version's ``src`` first on the path::

    PYTHONPATH=src python benchmarks/pilot_jitter.py [--seconds 15] [--speed 10]
    git archive <commit> src | tar -x -C /tmp/before
    PYTHONPATH=/tmp/before/src python benchmarks/pilot_jitter.py --out before.json
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from pilot_helpers import running_server, samples, wait_until

_FROZEN_CLIENT = r"""
import asyncio, sys, aiohttp
async def main(url, origin):
    async with aiohttp.ClientSession() as s:
        async with s.ws_connect(url, headers={"Origin": origin}) as ws:
            print("ready", flush=True)
            async for _ in ws:
                pass
asyncio.run(main(sys.argv[1], sys.argv[2]))
"""


def non_reader(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
    s.settimeout(10)
    s.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall((f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
               f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
               f"Sec-WebSocket-Version: 13\r\nOrigin: http://127.0.0.1:{port}\r\n\r\n").encode())
    head = b""
    while b"\r\n\r\n" not in head:
        head += s.recv(1)
    return s


class ClientThread(threading.Thread):
    """An aiohttp client on its own loop: heartbeats (healthy) or a message flood."""

    def __init__(self, url: str, origin: str, flood: bool = False):
        super().__init__(daemon=True)
        self.url, self.origin, self.flood = url, origin, flood
        self.stop = threading.Event()
        self.sent = 0
        self.received = 0
        self.error: str | None = None

    def run(self) -> None:
        try:
            asyncio.run(self._main())
        except Exception as exc:  # the station closed the connection when it stopped
            self.error = repr(exc)

    async def _main(self) -> None:
        import aiohttp

        async with aiohttp.ClientSession() as s, s.ws_connect(
                self.url, headers={"Origin": self.origin}) as ws:

            async def reader() -> None:
                async for _ in ws:
                    self.received += 1

            task = asyncio.create_task(reader())
            junk = ["[" * 500, '{"type": "pilot", "vx": NaN, "deadman": true}',
                    '{"type": "heartbeat", "seq": 1, "t": 0}', '{"type": "estop"}']
            seq = 0
            while not self.stop.is_set():
                if self.flood:
                    for k in range(50):
                        await ws.send_str(junk[(seq + k) % len(junk)])
                    self.sent += 50
                    await asyncio.sleep(0)
                else:
                    await ws.send_json({"type": "heartbeat", "seq": seq, "t": 0.0})
                    self.sent += 1
                    await asyncio.sleep(0.1)
                seq += 1
            task.cancel()


def measure(case: str, seconds: float, speed: float) -> dict:
    with running_server(speed=speed) as srv:
        port = srv.port
        url, origin = f"ws://127.0.0.1:{port}/ws", f"http://127.0.0.1:{port}"
        period = srv.live.dt / speed
        wait_until(lambda: srv.station.ticks > 20, timeout=60, what="warm-up ticks")
        healthy = ClientThread(url, origin)
        healthy.start()
        extra: list = []
        frozen = None
        if case == "stalled":
            env = dict(os.environ)
            frozen = subprocess.Popen([sys.executable, "-c", _FROZEN_CLIENT, url, origin],
                                      env=env, stdout=subprocess.PIPE, text=True)
            frozen.stdout.readline()
            os.kill(frozen.pid, signal.SIGSTOP)
            extra.append(non_reader(port))
        elif case == "flood":
            flood = ClientThread(url, origin, flood=True)
            flood.start()
            extra.append(flood)
        t0 = time.monotonic()
        time.sleep(seconds)
        t1 = time.monotonic()
        try:
            smp = samples(srv)
        except Exception:  # the station's loop is frozen: read the deque directly
            smp = list(srv.station.samples)
        walls = np.array([s.wall for s in smp if t0 <= s.wall <= t1])
        healthy.stop.set()
        for x in extra:
            if isinstance(x, socket.socket):
                x.close()
            else:
                x.stop.set()
                x.join(10)
                extra_sent = x.sent
        if frozen is not None:
            os.kill(frozen.pid, signal.SIGCONT)
            frozen.kill()
            frozen.wait(10)
        healthy.join(10)
    gaps = np.diff(np.concatenate([[t0], walls, [t1]])) if len(walls) else np.array([t1 - t0])
    dev = np.abs(np.diff(walls) - period) if len(walls) > 2 else np.array([t1 - t0])
    out = {
        "case": case, "seconds": seconds, "speed": speed, "period_ms": period * 1e3,
        "ticks": len(walls), "rate_hz": len(walls) / (t1 - t0),
        "nominal_hz": 1 / period,
        "dev_p50_ms": float(np.percentile(dev, 50) * 1e3),
        "dev_p99_ms": float(np.percentile(dev, 99) * 1e3),
        "dev_max_ms": float(dev.max() * 1e3),
        "longest_gap_ms": float(gaps.max() * 1e3),
    }
    if case == "flood":
        out["flood_messages_per_s"] = extra_sent / (t1 - t0)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--speed", type=float, default=10.0)
    ap.add_argument("--cases", default="healthy,stalled,flood")
    ap.add_argument("--repeat", type=int, default=2, help="rounds over the cases (interleaved)")
    ap.add_argument("--out", default="pilot_jitter.json")
    args = ap.parse_args(argv)
    rows = [measure(c, args.seconds, args.speed) for _ in range(args.repeat)
            for c in args.cases.split(",")]
    print(f"{'case':<9} {'ticks':>6} {'rate Hz':>8} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>8} "
          f"{'gap ms':>8}")
    for r in rows:
        print(f"{r['case']:<9} {r['ticks']:>6} {r['rate_hz']:>8.1f} {r['dev_p50_ms']:>7.2f} "
              f"{r['dev_p99_ms']:>7.2f} {r['dev_max_ms']:>8.1f} {r['longest_gap_ms']:>8.1f}"
              + (f"  ({r['flood_messages_per_s']:.0f} msg/s)" if "flood_messages_per_s" in r
                 else ""))
    Path(args.out).write_text(json.dumps({"python": sys.version.split()[0], "rows": rows},
                                         indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
