"""Noise amplification: first order through J against Monte Carlo; the CLI."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import clusterspace as cs
from clusterspace.analysis.noise import (
    Axis,
    cluster_covariance_first_order,
    cluster_covariance_monte_carlo,
    noise_map,
    robot_covariance,
)

TRI = cs.cluster("triangle3")


def tri(beta_deg, p=10.0, q=10.0):
    return np.array([1.0, -2.0, 0.3, 0, 0, 0, p, q, math.radians(beta_deg)])


@pytest.mark.parametrize(("beta", "ratio"), [(90, 1.0), (60, 0.5), (130, 1.6)])
def test_first_order_matches_monte_carlo_away_from_singularities(beta, ratio):
    S = robot_covariance(TRI, gps_sigma=0.1, compass_sigma=math.radians(1.0))
    C = tri(beta, q=10.0 * ratio)
    lin = np.sqrt(np.diag(cluster_covariance_first_order(TRI, C, S)))
    mc = np.sqrt(np.diag(cluster_covariance_monte_carlo(TRI, C, S, samples=40000, rng=3)))
    np.testing.assert_allclose(mc, lin, rtol=0.03)
    # and the full covariance, not only its diagonal (correlations of p, q, beta, thc)
    full_lin = cluster_covariance_first_order(TRI, C, S)
    full_mc = cluster_covariance_monte_carlo(TRI, C, S, samples=40000, rng=4)
    scale = np.sqrt(np.outer(np.diag(full_lin), np.diag(full_lin)))
    assert np.abs((full_mc - full_lin) / scale).max() < 0.05


def test_first_order_fails_near_the_singularity():
    # at the paper's GPS noise, robot 1 within ~0.2 m of the centroid: thc is nearly uniform,
    # far from what the first-order formula claims
    S = robot_covariance(TRI, gps_sigma=0.81, compass_sigma=math.radians(5.0))
    C = tri(178.0)
    lin = np.sqrt(np.diag(cluster_covariance_first_order(TRI, C, S)))
    mc = np.sqrt(np.diag(cluster_covariance_monte_carlo(TRI, C, S, samples=4000, rng=0)))
    k = TRI.index("thc")
    assert lin[k] > 3 * mc[k]
    assert mc[k] > math.radians(60)  # and the estimate of thc is useless there


def test_noise_map_grid_and_amplification():
    nm = noise_map(TRI, Axis("beta", math.radians(30), math.radians(178), 5),
                   Axis("q/p", 0.5, 1.0, 2), samples=500, seed=1)
    assert nm.std_monte_carlo.shape == (2, 5, 9)
    k = TRI.index("thc")
    # thc noise grows toward beta = pi at q = p (the singular line), monotonically in beta
    assert np.all(np.diff(nm.std_first_order[1, :, k]) > 0)
    assert nm.condition[1, -1] > 10 * nm.condition[1, 0]
    rows = nm.rows()
    assert len(rows) == 10 and rows[0]["beta"] == pytest.approx(30.0)
    with pytest.raises(ValueError, match="unknown cluster variable"):
        Axis.parse("zeta:0:1:3", TRI)
    with pytest.raises(ValueError, match="NAME:LO:HI:NUM"):
        Axis.parse("beta:0:1", TRI)


def test_analyze_cli_writes_heat_map_and_table(tmp_path: Path):
    src = Path(cs.__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(src))
    out = tmp_path / "noise"
    proc = subprocess.run(
        [sys.executable, "-m", "clusterspace", "analyze", "triangle3", "--out", str(out),
         "--x", "beta:20:175:6", "--y", "q/p:0.5:1.5:3", "--samples", "300", "--seed", "2"],
        env=env, capture_output=True, text=True, timeout=120, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    png = (out / "noise_map.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10000
    lines = (out / "noise_map.csv").read_text().splitlines()
    assert len(lines) == 1 + 18 and lines[0].startswith("beta,q/p,condition,xc_std_lin")
    data = json.loads((out / "noise_map.json").read_text())
    assert data["samples"] == 300 and len(data["rows"]) == 18
    assert data["gps_sigma_m"] == pytest.approx(0.81)
    bad = subprocess.run(
        [sys.executable, "-m", "clusterspace", "analyze", "triangle3", "--out", str(out),
         "--x", "gamma:0:1:3"], env=env, capture_output=True, text=True, timeout=60,
        check=False,
    )
    assert bad.returncode == 2 and "gamma" in bad.stderr


def test_the_line_template_does_not_amplify_noise_on_a_straight_line():

    lin = cs.cluster("line3")
    nm = noise_map(lin, Axis("b", -1.0, 1.0, 5), Axis("L", 8.0, 8.0, 1), samples=2000, seed=0)
    k = lin.index("thc")
    # the straight line (b = 0) is an ordinary shape here: thc noise about 2 GPS sigmas / L
    assert nm.condition.max() < 50
    assert np.degrees(nm.std_monte_carlo[0, :, k]).max() < 10
    # the same line in triangle3, robot 1 in the middle: heading noise is uniform
    tri = np.array([0, 0, 0, 0, 0, 0, 4.0, 4.0, math.pi - 1e-3])
    S = robot_covariance(TRI, 0.81, math.radians(5))
    mc = np.sqrt(np.diag(cluster_covariance_monte_carlo(TRI, tri, S, 2000, 0)))
    assert math.degrees(mc[TRI.index("thc")]) > 60
