"""Cluster space kinematics: cluster definitions, KIN/INVKIN, Jacobians, DOF accounting.

This layer holds no time and no state: a cluster is a fixed model evaluated by pure functions.
"""

from clusterspace.kinematics.builtins import cluster, cluster_names, cluster_summaries
from clusterspace.kinematics.cluster import Cluster, Variable
from clusterspace.kinematics.composite import CompositeCluster, compose
from clusterspace.kinematics.dof import DOF, KINDS, TABLE_I, dof
from clusterspace.kinematics.planar import PlanarCluster
from clusterspace.kinematics.spatial import SpatialCluster
from clusterspace.kinematics.symbolic import (
    ClusterVariable,
    ConvergenceError,
    GeneratedCluster,
    define_cluster,
)

__all__ = [
    "DOF",
    "KINDS",
    "TABLE_I",
    "Cluster",
    "ClusterVariable",
    "CompositeCluster",
    "ConvergenceError",
    "GeneratedCluster",
    "PlanarCluster",
    "SpatialCluster",
    "Variable",
    "cluster",
    "cluster_names",
    "cluster_summaries",
    "compose",
    "define_cluster",
    "dof",
]
