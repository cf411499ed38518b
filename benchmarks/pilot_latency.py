"""How fast the pilot station stops the robots, measured in a real headless Chromium.

Runs ``paper-fig7`` live (real time), drives it from the page, and measures in wall-clock time
from the operator's action to the first servo tick that commands zero to every robot:

- e-stop click, deadman release (keyboard), page close while piloting, page hang (heartbeat
  timeout, the 500 ms watchdog);
- the WebSocket round trip the page shows as its latency.

Baseline in the same run: the servo period (a stop can never land sooner than the next tick).
Prints a table and writes ``pilot_latency.json`` (or the path given).

    PYTHONPATH=src python benchmarks/pilot_latency.py [--repeat 5] [--out pilot_latency.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from pilot_helpers import CHROMIUM, CHROMIUM_ARGS, running_server, samples, wait_until


def first_hold_after(server, t0: float) -> float:
    s = wait_until(lambda: next((s for s in samples(server) if s.wall >= t0 and s.held), None),
                   timeout=5, what="hold")
    return s.wall - t0


def moving(server) -> bool:
    import numpy as np

    d = np.asarray(samples(server)[-1].dR_cmd).reshape(-1, 3)
    return bool(np.hypot(d[:, 0], d[:, 1]).max() > 0.05)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--out", default="pilot_latency.json")
    args = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    res: dict[str, list[float]] = {"estop": [], "deadman": [], "close": [], "hang": [],
                                   "ws_rtt": []}
    with sync_playwright() as p, running_server(speed=1.0) as srv:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        period = srv.live.dt
        for _ in range(args.repeat):
            page = b.new_page(bypass_csp=True)
            page.goto(srv.url)
            page.wait_for_function("window.__pilot && window.__pilot.state")
            page.click("#take-control")  # nobody holds control: no confirmation
            page.wait_for_function("window.__pilot.inControl")
            page.click("#mode-pilot")
            page.wait_for_function("window.__pilot.lastInput !== null")
            for key in ("deadman", "estop", "hang", "close"):
                page.keyboard.up("Space")
                page.wait_for_function("window.__pilot.lastInput && "
                                       "!window.__pilot.lastInput.deadman")
                page.keyboard.down("Space")
                page.keyboard.down("KeyD")
                wait_until(lambda: moving(srv), timeout=10, what="moving")
                t0 = time.monotonic()
                if key == "deadman":
                    page.keyboard.up("Space")
                elif key == "estop":
                    page.click("#estop")
                elif key == "hang":
                    page.evaluate("setTimeout(() => { const t = performance.now(); "
                                  "while (performance.now() - t < 1200) {} }, 0)")
                else:
                    page.close()
                res[key].append(first_hold_after(srv, t0))
                if key != "close":
                    page.keyboard.up("KeyD")
                if key == "estop":
                    page.click("#reset")
                if key == "hang":
                    time.sleep(1.3)
            page = b.new_page(bypass_csp=True)
            page.goto(srv.url)
            page.wait_for_function("window.__pilot && window.__pilot.latency !== null")
            time.sleep(1.0)
            res["ws_rtt"].append(page.evaluate("window.__pilot.latency") / 1000.0)
            page.close()
        b.close()
    out = {k: {"median_ms": 1e3 * statistics.median(v), "max_ms": 1e3 * max(v), "n": len(v)}
           for k, v in res.items()}
    out["baseline_servo_period_ms"] = 1e3 * period
    print(f"{'action -> zero commands':<28}{'median ms':>10}{'max ms':>10}")
    for k, v in out.items():
        if isinstance(v, dict):
            print(f"{k:<28}{v['median_ms']:>10.1f}{v['max_ms']:>10.1f}")
    print(f"{'baseline: servo period':<28}{1e3 * period:>10.1f}")
    Path(args.out).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
