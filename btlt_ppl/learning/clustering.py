"""Clustering library tasks by their BTLT distance (similarity discovery, SPEC section 7).

Hierarchical clustering with scipy of a distance matrix such as
:func:`btlt_ppl.inference.similarity.distance_matrix`.
"""

from __future__ import annotations

import numpy as np
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial.distance import squareform

from btlt_ppl.inference.checks import check_count

__all__ = ["LINKAGES", "cluster_tasks"]

LINKAGES = ("average", "complete", "single", "weighted")


def cluster_tasks(distances, num_clusters: int, method: str = "average"):
    """Hierarchical clustering of tasks from a symmetric distance matrix (scipy).

    Parameters
    ----------
    distances : array [n, n]
        Symmetric, non-negative, zero diagonal (e.g. :func:`distance_matrix`).
    num_clusters : int
        Clusters to cut the tree into, in ``[1, n]``.
    method : {"average", "complete", "single", "weighted"}
        The linkage.

    Returns
    -------
    labels : ndarray [n]
        Cluster labels ``1..num_clusters``.
    tree : ndarray
        The scipy linkage matrix, for a dendrogram.
    """
    d = np.array(distances, dtype=float)
    if d.ndim != 2 or d.shape[0] != d.shape[1] or not np.allclose(d, d.T) or (d < 0).any():
        raise ValueError(f"distances must be a symmetric non-negative square matrix; got shape {d.shape}")
    if method not in LINKAGES:
        raise ValueError(f"method must be one of {LINKAGES}; got {method!r}")
    n = d.shape[0]
    check_count("num_clusters", num_clusters, 1, n)
    np.fill_diagonal(d, 0.0)
    tree = linkage(squareform(d, checks=False), method=method)
    return fcluster(tree, num_clusters, criterion="maxclust"), tree
