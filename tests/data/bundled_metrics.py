"""Write bundled_metrics.json: the metrics (``metrics.json``) of every bundled scenario.

The file in the repository was generated with commit b743c4b (before the servo loop moved
into its own package and the sensing, estimation and control kernels were compiled), so
``tests/test_bundled_metrics.py`` shows those changes left every result as it was::

    git archive b743c4b | tar -x -C /tmp/old
    PYTHONPATH=/tmp/old/src python tests/data/bundled_metrics.py tests/data/bundled_metrics.json

Regenerate it only for a change that is meant to change results, and say so in its commit.
Changed since: ``paper-fig7-tuned`` (its estimator's ``q_xy`` retuned from a sweep, 20d14cf),
rewritten alone for that one scenario. A scenario added later (``plume-3``, the 3-D
``blimps-2``, ``drones-3`` and ``spacecraft-3``, the rigid-body ``boats-2``, ``kayaks-3`` and
``rovers-3-dynamic``, the composite ``triangles-12``, ``five-lose-one``, ``swarm-100``,
``swarm-1000``, ...) is added alone,
leaving the others as they are::

    PYTHONPATH=src python tests/data/bundled_metrics.py tests/data/bundled_metrics.json NAME...
"""

import json
import sys
from pathlib import Path

from clusterspace.sim import bundled_scenarios, simulate

path, only = Path(sys.argv[1]), sys.argv[2:]
out = json.loads(path.read_text()) if only and path.exists() else {}
for name in only or bundled_scenarios():
    _, metrics, _ = simulate(name)
    metrics.pop("compute_time")  # wall-clock time of this machine, not a result
    out[name] = metrics
with open(path, "w") as f:
    json.dump(out, f, indent=1, sort_keys=True, allow_nan=True)
    f.write("\n")
