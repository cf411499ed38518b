"""Offline analyses of cluster definitions (sits with ``sim``/``io``: no control math).

:mod:`clusterspace.analysis.noise` maps how robot-space sensor noise is amplified in the
cluster-space estimate across a cluster's shape space (paper Sec. VIII-B and its ref. [40]).
Import the submodules directly; matplotlib loads only when a figure is drawn.
"""

__all__: list[str] = []
