"""Long runs stream their logs and keep memory bounded by a compact recording."""

from __future__ import annotations

import os
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from clusterspace.loop.record import Recording, RecordingBuffer
from clusterspace.results.outputs import write_csv
from clusterspace.sim import build_session, load_scenario
from clusterspace.sim.runner import simulate

SRC = str(Path(__file__).resolve().parents[1] / "src")


def fig7(duration: float):
    return load_scenario("paper-fig7").model_copy(update={"duration": duration})


def test_the_buffer_records_what_the_tick_list_does():
    sc = fig7(20.0)
    session = build_session(sc)
    ticks = [session.step() for _ in range(sc.n_ticks)]
    buf = RecordingBuffer(session.cluster.size, capacity=3)  # grows past its first size
    for tick in ticks:
        buf.append(tick)
    a, b = Recording.from_ticks(ticks, session.cluster.size), buf.recording()
    for name in ("t", "R_true", "R_hat", "C_true", "C_hat", "C_des", "dC_des", "dR_cmd",
                 "commands", "condition", "held", "compute_time", "saturated"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.reasons == b.reasons


def test_streamed_logs_equal_the_logs_of_the_whole_recording(tmp_path):
    rec, _, session = simulate(fig7(12.0), logs=tmp_path)
    write_csv(tmp_path / "again.csv", rec, session.cluster, session.command_names)
    streamed, whole = ((tmp_path / f).read_text().splitlines()
                       for f in ("timeseries.csv", "again.csv"))
    assert streamed[0] == whole[0] and len(streamed) == len(whole) == len(rec) + 1

    def values(lines):
        return np.array([[float(x) if x else np.nan for x in ln.split(",")] for ln in lines[1:]])

    # true cluster states: one KIN per tick while streaming, one batched KIN afterwards
    np.testing.assert_allclose(values(streamed), values(whole), rtol=1e-12, atol=1e-12)
    from mcap.reader import make_reader

    with open(tmp_path / "log.mcap", "rb") as fh:
        topics = [ch.topic for _, ch, _ in make_reader(fh).iter_messages()]
    assert topics.count("/scene") == len(rec)
    assert topics.count("/cluster/state") == len(rec) == 120


def _peak_bytes(duration: float, folder: Path) -> int:
    folder.mkdir()
    tracemalloc.start()
    try:
        simulate(fig7(duration), logs=folder)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_memory_grows_by_the_compact_recording_only(tmp_path):
    simulate(fig7(1.0))  # compile and import first: only the run's own memory is compared
    short, long_ = _peak_bytes(30.0, tmp_path / "a"), _peak_bytes(90.0, tmp_path / "b")
    per_tick = (long_ - short) / (900 - 300)
    # the recording's arrays take ~0.6 KB a tick for three robots; tick objects took ~5 KB
    assert per_tick < 1500, f"{per_tick:.0f} bytes a tick"


def test_the_csv_grows_while_the_run_goes(tmp_path):
    env = dict(os.environ, PYTHONPATH=SRC)
    scen = tmp_path / "long.toml"
    text = (Path(SRC) / "clusterspace" / "scenario" / "scenarios" / "paper-fig7.toml").read_text()
    scen.write_text(text.replace("duration = 105.0", "duration = 3000.0"))
    proc = subprocess.Popen([sys.executable, "-m", "clusterspace", "run", str(scen), "--out",
                             str(tmp_path / "res"), "-q"], env=env)
    try:
        deadline = time.monotonic() + 180
        grown = False
        while not grown and proc.poll() is None and time.monotonic() < deadline:
            for csv in tmp_path.glob(".res.partial-*/timeseries.csv"):
                grown = csv.stat().st_size > 200_000
            time.sleep(0.05)
        assert grown, "timeseries.csv did not grow during the run"
    finally:
        proc.kill()
        proc.wait(30)


@pytest.mark.parametrize("n", [1, 7, 5000, 5001, 12345])
def test_thinned_keeps_at_most_max_rows_with_the_first_and_last(n):
    rec = Recording(t=np.arange(n, dtype=float), R_true=np.zeros((n, 3)), R_hat=np.zeros((n, 3)),
                    C_true=np.zeros((n, 3)), C_hat=np.zeros((n, 3)), C_des=np.zeros((n, 3)),
                    dC_des=np.zeros((n, 3)), dR_cmd=np.zeros((n, 3)),
                    commands=np.zeros((n, 1, 3)), condition=np.ones(n), held=np.zeros(n, bool),
                    reasons=[""] * n)
    th = rec.thinned(5000)
    assert len(th) <= 5000 + 1 and th.t[0] == 0 and th.t[-1] == n - 1
    assert len(th.reasons) == len(th) and np.all(np.diff(th.t) > 0)
