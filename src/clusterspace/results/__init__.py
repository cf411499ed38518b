"""The results of a run: its metrics (:mod:`~clusterspace.results.metrics`), its plots
(:mod:`~clusterspace.results.plots`), its logs and live views (:mod:`~clusterspace.results.
outputs`: CSV, MCAP, Foxglove), and the results folder they are written into
(:mod:`~clusterspace.results.folder`, :mod:`~clusterspace.results.run`).

Used alike by simulated runs (``clusterspace run``), runs on robots over ROS 2
(``clusterspace control``) and the pilot station. Names load on first use (matplotlib and
foxglove-sdk load only when a plot or a log is written).
"""

from __future__ import annotations

from clusterspace.base import lazy_exports

_EXPORTS = {
    "compute_metrics": "clusterspace.results.metrics",
    "safety_metrics": "clusterspace.results.metrics",
    "field_metrics": "clusterspace.results.metrics",
    "write_csv": "clusterspace.results.outputs",
    "write_mcap": "clusterspace.results.outputs",
    "LiveView": "clusterspace.results.outputs",
    "write_run_plots": "clusterspace.results.plots",
    "score": "clusterspace.results.run",
    "write_results": "clusterspace.results.run",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
