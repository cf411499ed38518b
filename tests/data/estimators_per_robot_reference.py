"""Write estimators_per_robot_reference.json: what the per-robot (scalar, pre-vectorisation)
estimators gave on ``_random_stream`` of tests/test_models.py.

Generated with the estimators of commit 995af16 (before they held their state as arrays)::

    git archive 995af16 | tar -x -C /tmp/old
    PYTHONPATH=/tmp/old/src python tests/data/estimators_per_robot_reference.py \
        tests/data/estimators_per_robot_reference.json
"""

import ast
import json
import sys
from pathlib import Path

import numpy as np

from clusterspace.models import (
    CompassReading,
    FusedEstimator,
    GPSFix,
    OdometryReading,
    PoseReading,
    RawEstimator,
)

src = (Path(__file__).parents[1] / "test_models.py").read_text()
fn = next(n for n in ast.parse(src).body
          if isinstance(n, ast.FunctionDef) and n.name == "_random_stream")
g = {"np": np, "GPSFix": GPSFix, "CompassReading": CompassReading,
     "OdometryReading": OdometryReading, "PoseReading": PoseReading}
exec(ast.get_source_segment(src, fn), g)
out = {}
n = 7
for name, make in (("fused", lambda: FusedEstimator(n, history_s=1.0, coast_after=0.3)),
                   ("raw", lambda: RawEstimator(n, position_timeout=0.5))):
    est = make()
    cmd_rng = np.random.default_rng(11)
    rows = []
    for k, (t, recs) in enumerate(g["_random_stream"](n, 120, seed=5)):
        R = est.update(t, recs)
        row = {"t": t, "R": [None if np.isnan(x) else x for x in R.tolist()],
               "fault": est.fault(t),
               "age": [None if not np.isfinite(a) else a for a in est.age(t).tolist()]}
        if name == "fused":
            if k % 5 == 0:
                row["cov"] = np.nan_to_num(est.covariance(), nan=-1.0).reshape(n, 9).tolist()
            est.command(t, cmd_rng.normal(0, 0.3, (n, 3)))
        rows.append(row)
    out[name] = rows
Path(sys.argv[1]).write_text(json.dumps(out))
