"""Sweeps on a Ray cluster: a real Ray head on loopback, started (and stopped) by the tests."""

from __future__ import annotations

import json
import math
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from clusterspace.sim.ray_engine import RayAddressError
from clusterspace.sim.sweep import run_sweep

SRC = Path(__file__).resolve().parents[1] / "src"


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    return {**env, "PYTHONPATH": str(SRC), **extra}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(proc: subprocess.Popen) -> None:
    """The head and every process it started (one process group): TERM, then KILL."""
    for sig, wait in ((signal.SIGTERM, 10), (signal.SIGKILL, 20)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(wait)
        except subprocess.TimeoutExpired:
            continue
    try:  # (its children may outlive the head by a moment)
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _start_head(tmp: Path, env: dict[str, str]) -> tuple[subprocess.Popen, int]:
    """``ray start --head --block`` on 127.0.0.1 with 2 CPUs and ports of its own, in its own
    process group, once it says it started; tried again on fresh ports when it gives up
    (Ray waits a fixed 30 s for its raylet to register, which a loaded machine can miss)."""
    ray_bin = Path(sys.executable).with_name("ray")  # (this python's, as in a venv)
    ray_bin = str(ray_bin) if ray_bin.exists() else shutil.which("ray")
    logs = []
    for attempt in range(3):
        port = _free_port()
        cmd = [ray_bin, "start", "--head", "--block", "--node-ip-address=127.0.0.1",
               f"--port={port}", "--num-cpus=2", "--include-dashboard=false",
               "--disable-usage-stats", f"--temp-dir={tmp / f'ray{attempt}'}",
               f"--node-manager-port={_free_port()}", f"--object-manager-port={_free_port()}",
               f"--dashboard-agent-listen-port={_free_port()}",
               f"--dashboard-agent-grpc-port={_free_port()}",
               f"--metrics-export-port={_free_port()}", f"--runtime-env-agent-port={_free_port()}",
               "--object-store-memory=200000000"]
        log_path = tmp / f"head{attempt}.log"
        with open(log_path, "w") as log:
            proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT,
                                    start_new_session=True, cwd=tmp)
        deadline = time.monotonic() + 180
        try:
            while "Ray runtime started" not in log_path.read_text():
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(log_path.read_text()[-2000:])
                time.sleep(0.5)
        except RuntimeError as exc:
            _stop(proc)
            logs.append(str(exc))
            continue
        except BaseException:
            _stop(proc)
            raise
        return proc, port
    raise AssertionError("the Ray head did not start in 3 attempts:\n" + "\n---\n".join(logs))


@pytest.fixture(scope="module")
def ray_head() -> Iterator[dict[str, str]]:
    """A Ray head with 2 CPUs on 127.0.0.1: its own ports, temp dir and auth token, so heads of
    other test workers (or other users of the machine) do not meet it. Yields the environment
    a driver needs (RAY_AUTH_TOKEN, loopback) with ``address``; stops the head after."""
    tmp = Path(tempfile.mkdtemp(prefix="cs-ray-", dir="/tmp"))  # (short: Ray's unix sockets)
    env = _env(RAY_AUTH_TOKEN=secrets.token_hex(32), RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")
    proc = None
    try:
        proc, port = _start_head(tmp, env)
        yield {**env, "address": f"127.0.0.1:{port}"}
    finally:
        if proc is not None:
            _stop(proc)
        shutil.rmtree(tmp, ignore_errors=True)


def _sweep(out: Path, env: dict[str, str], *args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "clusterspace", "sweep", "paper-fig7", "--out", str(out),
           "--seeds", "0:50", "--set", "duration=20", "-q", *args]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)


def test_ray_engine_without_an_address_is_refused_and_writes_nothing(tmp_path):
    out = tmp_path / "sw"
    done = _sweep(out, _env(), "--engine", "ray")
    assert done.returncode == 2, done.stderr
    assert "--ray-address" in done.stderr and "RAY_ADDRESS" in done.stderr
    assert "ray start --head --node-ip-address 127.0.0.1" in done.stderr
    assert "Traceback" not in done.stderr
    assert not out.exists() and not list(tmp_path.iterdir())
    old = os.environ.pop("RAY_ADDRESS", None)
    try:
        with pytest.raises(RayAddressError, match="never starts a cluster"):
            run_sweep("paper-fig7", [0], engine="ray")
    finally:
        if old is not None:
            os.environ["RAY_ADDRESS"] = old


def test_ray_engine_rows_equal_the_local_engine_for_50_seeds(ray_head, tmp_path):
    env = {k: v for k, v in ray_head.items() if k != "address"}
    t0 = time.perf_counter()
    on_ray = _sweep(tmp_path / "ray", env, "--engine", "ray", "--ray-address",
                    ray_head["address"])
    t_ray = time.perf_counter() - t0
    assert on_ray.returncode == 0, on_ray.stderr
    assert f"on the Ray cluster at {ray_head['address']}" in on_ray.stdout
    t0 = time.perf_counter()
    local = _sweep(tmp_path / "local", _env(), "--workers", "2")
    t_local = time.perf_counter() - t0
    assert local.returncode == 0, local.stderr
    print(f"\n50-seed sweep: ray {t_ray:.1f} s, local {t_local:.1f} s (whole commands)")
    a = pq.read_table(tmp_path / "ray" / "runs.parquet").to_pydict()
    b = pq.read_table(tmp_path / "local" / "runs.parquet").to_pydict()
    assert list(a) == list(b)
    assert a["seed"] == list(range(50)) and set(a["error"]) == {""}
    compared = 0
    for col in a:
        if col.startswith("compute_time."):  # (wall-clock time per tick, not a result)
            continue
        for x, y in zip(a[col], b[col], strict=True):  # exactly the same numbers
            assert x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y)), col
        compared += 1
    assert compared >= 15 and "variables.xc.mse_true" in a
    summary = json.loads((tmp_path / "ray" / "summary.json").read_text())
    assert summary["engine"] == "batched" and summary["ray_address"] == ray_head["address"]
    assert summary["workers"] == 2 and summary["runs"] == 50


_FAULTY_SWEEP = textwrap.dedent("""
    import json, sys
    import ray
    from clusterspace.sim.sweep import run_sweep

    def faults():  # in each Ray worker process as it starts
        import clusterspace.sim.runner as runner
        import clusterspace.sim.sweep as sweep

        real_simulate, real_chunk = runner.simulate, sweep._run_chunk

        def no_batch(*a, **k):
            raise RuntimeError("the batch is off")

        def flaky(sc, seed=None, **kw):
            if seed == 1:
                raise RuntimeError("robot 2 fell over")
            return real_simulate(sc, seed=seed, **kw)

        def chunk(scenario_json, point, seeds, engine="auto"):
            if point == 1:
                raise OSError("the node lost its disk")
            return real_chunk(scenario_json, point, seeds, engine)

        runner.simulate_batch, runner.simulate, sweep._run_chunk = no_batch, flaky, chunk

    ray.init(address=sys.argv[1], _node_ip_address="127.0.0.1", log_to_driver=False,
             runtime_env={"worker_process_setup_hook": faults})
    res = run_sweep("paper-fig7", [0, 1, 2], {"duration": [6.0, 7.0]}, engine="ray")
    print(json.dumps({"rows": res.rows, "engines": res.engines}))
""")


def test_runs_failing_on_ray_workers_are_recorded_and_the_others_go_on(ray_head, tmp_path):
    env = {k: v for k, v in ray_head.items() if k != "address"}
    script = tmp_path / "faulty_sweep.py"
    script.write_text(_FAULTY_SWEEP)
    done = subprocess.run([sys.executable, str(script), ray_head["address"]], env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    got = json.loads(done.stdout.strip().splitlines()[-1])
    rows = got["rows"]
    assert [(r["point"], r["seed"]) for r in rows] == [(p, s) for p in (0, 1) for s in (0, 1, 2)]
    # a run that raises on the node: recorded by the local engine's own code, run by run
    assert [r["error"] for r in rows[:3]] == ["", "RuntimeError: robot 2 fell over", ""]
    assert "variables.xc.mse_true" in rows[0] and "variables.xc.mse_true" not in rows[1]
    assert got["engines"]["0"].startswith("per-run: the batch failed")
    # a task that fails as a whole: each of its runs carries the error, the others went on
    assert [r["error"] for r in rows[3:]] == ["OSError: the node lost its disk"] * 3
    assert all(r["duration"] == 7.0 for r in rows[3:])
