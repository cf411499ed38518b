"""Write bundled_metrics.json: the metrics (``metrics.json``) of every bundled scenario.

The file in the repository was generated with commit b743c4b (before the servo loop moved
into its own package and the sensing, estimation and control kernels were compiled), so
``tests/test_bundled_metrics.py`` shows those changes left every result as it was::

    git archive b743c4b | tar -x -C /tmp/old
    PYTHONPATH=/tmp/old/src python tests/data/bundled_metrics.py tests/data/bundled_metrics.json

Regenerate it only for a change that is meant to change results, and say so in its commit.
Changed since: ``paper-fig7-tuned`` (its estimator's ``q_xy`` retuned from a sweep, 20d14cf),
rewritten alone with this script's loop body for that one scenario; ``swarm-100`` and
``swarm-1000`` added the same way when they were bundled.
"""

import json
import sys

from clusterspace.sim import bundled_scenarios, simulate

out = {}
for name in bundled_scenarios():
    _, metrics, _ = simulate(name)
    metrics.pop("compute_time")  # wall-clock time of this machine, not a result
    out[name] = metrics
with open(sys.argv[1], "w") as f:
    json.dump(out, f, indent=1, sort_keys=True, allow_nan=True)
    f.write("\n")
