"""``clusterspace run`` / ``demo`` as a user runs them: real files, real subprocesses."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

import clusterspace
from clusterspace.sim.runner import demo_table
from plot_checks import (
    assert_every_series_in_legend,
    assert_labels_do_not_collide,
    assert_real_picture,
)
from signals_helpers import sigint_default

SRC = Path(clusterspace.__file__).resolve().parents[1]


def _cli(*args: str, **kw) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(SRC))
    return subprocess.run([sys.executable, "-m", "clusterspace", *args], env=env,
                          capture_output=True, text=True, timeout=120, **kw)


def _fig7_toml(tmp_path: Path, **edits) -> Path:
    text = (resources.files("clusterspace.scenario") / "scenarios" / "paper-fig7.toml").read_text()
    for old, new in edits.items():
        assert old in text
        text = text.replace(old, new)
    p = tmp_path / "scenario.toml"
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def fig7_out(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run") / "fig7"
    r = _cli("run", "paper-fig7", "--out", str(out), "-q")
    assert r.returncode == 0, r.stderr
    return out


def test_run_writes_every_output(fig7_out: Path):
    names = sorted(p.name for p in fig7_out.iterdir())
    assert names == [".clusterspace-results", "history.png", "log.mcap", "metrics.json",
                     "overhead.png", "scenario.json",
                     "timeseries.csv"]
    # no temporary folder left beside it
    assert [p.name for p in fig7_out.parent.iterdir()] == ["fig7"]


def test_metrics_json_has_every_documented_figure(fig7_out: Path):
    m = json.loads((fig7_out / "metrics.json").read_text())
    assert set(m["variables"]) == {"xc", "yc", "thc", "p", "q", "beta"}
    for name, v in m["variables"].items():
        assert v["unit"] == ("rad" if name in ("thc", "beta") else "m")
        assert v["mse_true"] > 0 and v["mse_estimated"] > v["mse_true"]
    assert 0 < m["max_robot_speed_commanded"] <= 1.0 + 1e-9
    ct = m["compute_time"]
    assert 0 < ct["median"] <= ct["p99"] < 0.1
    assert m["scoring_window"] == [5.0, pytest.approx(104.9)]


def test_metrics_has_settling_for_step_changes(tmp_path: Path):
    out = tmp_path / "fig6"
    r = _cli("run", "paper-fig6", "--out", str(out), "-q")
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["variables"]) == {"thc", "d"}
    d = m["variables"]["d"]
    assert d["step_time"] == 10.0 and 0 < d["settling_time"] < 30
    assert abs(d["steady_state_error"]) < 0.5
    thc = m["variables"]["thc"]
    assert 0 < thc["settling_time"] < 30 and abs(thc["steady_state_error"]) < math.radians(5)


def test_csv_time_series_matches_the_metrics(fig7_out: Path):
    with open(fig7_out / "timeseries.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 1050
    cols = rows[0].keys()
    for c in ("t", "true_x1", "est_th3", "true_xc", "est_p", "des_beta", "des_rate_thc",
              "cmd_y2", "robot3_v", "robot3_omega", "held", "condition"):
        assert c in cols
    t = np.array([float(r["t"]) for r in rows])
    assert np.allclose(np.diff(t), 0.1)
    # mse_estimated of p recomputed from the CSV equals metrics.json's
    win = t >= 5.0
    # (an empty cell is a robot not yet seen: NaN)
    e = np.array([float(r["est_p"] or "nan") - float(r["des_p"]) for r in rows])[win]
    assert np.isfinite(e).all()
    m = json.loads((fig7_out / "metrics.json").read_text())
    assert np.mean(e**2) == pytest.approx(m["variables"]["p"]["mse_estimated"], rel=1e-9)


def test_mcap_log_reads_back_with_foxglove_schemas(fig7_out: Path):
    from mcap.decoder import DecoderFactory as McapDecoderFactory
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    class JsonDecoders(McapDecoderFactory):
        def decoder_for(self, message_encoding, schema):
            return json.loads if message_encoding == "json" else None

    with open(fig7_out / "log.mcap", "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory(), JsonDecoders()])
        summary = reader.get_summary()
        topics = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        # Foxglove's own message types, with their complete published (protobuf) schemas
        assert topics["/scene"].name == "foxglove.SceneUpdate"
        assert topics["/robots/poses"].name == "foxglove.PosesInFrame"
        assert topics["/scene"].encoding == topics["/robots/poses"].encoding == "protobuf"
        assert topics["/cluster/state"].encoding == "jsonschema"
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["scenario"]["name"] == "paper-fig7"
        counts: dict[str, int] = {}
        states = []
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/cluster/state":
                states.append((message.log_time, decoded))
            if channel.topic == "/scene" and counts["/scene"] == 100:
                ent = decoded.entities[0]
                assert len(ent.arrows) == 3 and len(ent.lines[0].points) == 3
                assert ent.frame_id == "world" and ent.id in ("true", "estimated")
    assert counts["/cluster/state"] == counts["/robots/command"] == 1050
    assert counts["/scene"] == 1050
    t0, first = states[0]
    assert t0 == 0 and first["desired"]["p"] == pytest.approx(10.0)
    t_last, last = states[-1]
    assert t_last == pytest.approx(104.9e9, abs=1e3)
    assert set(last["true"]) == {"xc", "yc", "thc", "phi1", "phi2", "phi3", "p", "q", "beta"}


def test_plots_are_real_pngs(fig7_out: Path):
    for name in ("overhead.png", "history.png"):
        assert_real_picture(fig7_out / name)


def test_fig7_overhead_labels_apart_and_every_series_in_the_legend(fig7_out: Path):
    import matplotlib.pyplot as plt

    from clusterspace.results import plots

    sc, cl, rec = plots.read_results(fig7_out)
    fig = plots.overhead_figure(rec, cl, title=sc.name)
    labels = assert_labels_do_not_collide(fig)
    assert len(labels) == len(fig.time_labels)  # room for every one on this path
    assert_every_series_in_legend(fig)
    plt.close(fig)
    fig = plots.history_figure(rec, cl, sc.controlled, sc.heading_convention, sc.name)
    assert_every_series_in_legend(fig)
    plt.close(fig)


def test_comparison_history_shares_y_scales_per_row(fig7_out: Path, tmp_path: Path):
    import matplotlib.pyplot as plt

    from clusterspace.results import plots

    # a second run whose p swings three times as far (a real file, edited)
    other = tmp_path / "wide"
    other.mkdir()
    (other / "scenario.json").write_text((fig7_out / "scenario.json").read_text())
    with open(fig7_out / "timeseries.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    k = rows[0].index("est_p")
    for row in rows[1:]:
        row[k] = repr(10 + 3 * (float(row[k]) - 10)) if row[k] else ""
    with open(other / "timeseries.csv", "w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    fig = plots.comparison_history_figure([fig7_out, other], ["faithful", "wide"])
    sc, _, _ = plots.read_results(fig7_out)
    grid = np.array(fig.axes).reshape(6, 2)
    for left, right in grid:
        assert left.get_ylim() == right.get_ylim()
    p_row = grid[list(sc.controlled).index("p")]
    lo, hi = p_row[0].get_ylim()
    est = np.array([float(r[k]) for r in rows[1:] if r[k]])
    assert lo <= est.min() and est.max() <= hi  # the wide run fits in the faithful's column
    assert_every_series_in_legend(fig)
    path = plots.write_comparison_history(tmp_path / "history.png", [fig7_out, other],
                                          ["faithful", "wide"])
    assert_real_picture(path)
    plt.close(fig)


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        ({"[robots]\n": "[robots]\nwheels = 4\n"}, "robots.wheels: unknown key"),
        ({"servo_rate_hz = 10.0": 'servo_rate_hz = "fast"'}, "servo_rate_hz"),
        ({'cluster = "triangle3"': 'cluster = "hexagon"'}, "cluster: unknown cluster"),
        ({"rate_hz = 5.0": "rate_hz = -5.0"}, "sensors.gps.rate_hz"),
        ({"duration = 105.0": "duration = -1.0"}, "duration"),
    ],
)
def test_malformed_scenario_fails_naming_the_field_and_leaves_nothing(tmp_path, edit, field):
    scen = _fig7_toml(tmp_path, **edit)
    out = tmp_path / "results" / "bad"
    r = _cli("run", str(scen), "--out", str(out))
    assert r.returncode == 2
    assert field in r.stderr
    assert not out.exists() and not (tmp_path / "results").exists()


def test_existing_results_are_not_overwritten_without_force(fig7_out: Path, tmp_path: Path):
    scen = _fig7_toml(tmp_path, **{"duration = 105.0": "duration = 8.0"})
    before = (fig7_out / "metrics.json").read_text()
    r = _cli("run", str(scen), "--out", str(fig7_out), "-q")
    assert r.returncode == 2 and "--force" in r.stderr
    assert (fig7_out / "metrics.json").read_text() == before
    out = tmp_path / "short"
    assert _cli("run", str(scen), "--out", str(out), "-q").returncode == 0
    assert _cli("run", str(scen), "--out", str(out), "-q", "--force", "--seed", "3").returncode == 0
    assert json.loads((out / "metrics.json").read_text())["seed"] == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scenario.toml", "short"]


def test_interrupted_run_leaves_no_result(tmp_path: Path):
    # A long run, interrupted (Ctrl-C) once it has started writing into its temporary folder.
    scen = _fig7_toml(tmp_path, **{"duration = 105.0": "duration = 100000.0"})
    out = tmp_path / "results" / "long"
    env = dict(os.environ, PYTHONPATH=str(SRC))
    proc = subprocess.Popen([sys.executable, "-m", "clusterspace", "run", str(scen), "--out",
                             str(out), "-q"], env=env, stderr=subprocess.PIPE, text=True,
                            preexec_fn=sigint_default)
    try:
        deadline = time.monotonic() + 60
        while not list((tmp_path / "results").glob(".long.partial-*")):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    # Interrupted either way: 130 from the command line, or death by SIGINT, which CPython
    # chooses at exit when the interrupt escaped code a C extension ran (numba compiling)
    assert proc.returncode in (130, -2), err
    assert "interrupted" in err.strip().splitlines()[-1], err
    assert not out.exists()
    assert list((tmp_path / "results").iterdir()) == []


def test_demo_table_lists_paper_and_ours():
    raw = {"controller": "P", "estimator": "raw", "variables": {
        v: {"unit": "rad" if v in ("thc", "beta") else "m", "mse_estimated": 0.5,
            "mse_true": 0.2} for v in ("xc", "yc", "thc", "p", "q", "beta")}}
    tuned = {"controller": "PD+FF", "estimator": "fused", "variables": {
        v: {"unit": m["unit"], "mse_estimated": 0.001, "mse_true": 0.05}
        for v, m in raw["variables"].items()}}
    table = demo_table(raw, tuned)
    lines = table.splitlines()
    row = next(ln for ln in lines if ln.startswith("xc")).split()
    # like for like: paper vs faithful sensed, faithful true vs tuned true
    assert row == ["xc", "m^2", "0.504", "0.5000", "0.9921", "|", "0.2000", "0.0500", "4.0x"]
    assert "0.0010" not in table  # the tuned filter's estimate error is not a sensed error
    assert any(ln.startswith("beta") and "rad^2" in ln for ln in lines)


def test_bundled_scenarios_are_package_data():
    names = [p.name for p in (resources.files("clusterspace.scenario") / "scenarios").iterdir()]
    for n in ("paper-fig6", "paper-fig7", "paper-fig6-tuned", "paper-fig7-tuned"):
        assert f"{n}.toml" in names
        tomllib.loads((resources.files("clusterspace.scenario") / "scenarios" / f"{n}.toml")
                      .read_text())
