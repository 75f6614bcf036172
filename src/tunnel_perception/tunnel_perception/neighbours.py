"""Nearest-neighbour queries and surface normals, computed only where the robust algorithm
needs them (steps 5-7 of 5.4.2).

Steps 5-7 query a handful of points (the N section centroids and their adjustments) against
the downsampled cloud W_s, and need normals at the nearest neighbours of the invalid ones
only. For a few queries against a few thousand points a brute-force scan (~20 us each) is
cheaper than building any tree (~1 ms), and the normals of ~10 points by PCA of their
neighbourhoods cost a fraction of a millisecond, where estimating normals on the whole
cloud (as the paper's experiments did: < 70 ms with normals) dominates the cycle.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from tunnel_perception import kernels

#: normals(indices into W_s) -> (len, 3) unit normals oriented toward the vehicle (free space)
NormalsFn = Callable[[np.ndarray], np.ndarray]


class BruteForceIndex:
    """Exact nearest-neighbour queries by scanning all points (few queries, small clouds)."""

    def __init__(self, points: np.ndarray):
        self.points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)

    def __len__(self) -> int:
        return self.points.shape[0]

    def nearest(self, q: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Distances and indices of the k points nearest to q, nearest first (compiled:
        :func:`tunnel_perception.kernels.knn_in_ball`)."""
        if len(self) == 0 or k <= 0:
            return np.empty(0), np.empty(0, dtype=np.int64)
        q = np.asarray(q, dtype=np.float64).reshape(1, 3)
        idx = kernels.knn_in_ball(self.points, q[0], q, int(k))[0]
        return np.linalg.norm(self.points[idx] - q, axis=1), idx

    def clearance(self, queries: np.ndarray) -> np.ndarray:
        """Distance from each query to its nearest point (inf for an empty cloud): d_g,i of step 5
        (compiled: :func:`tunnel_perception.kernels.nearest_distances`)."""
        return kernels.nearest_distances(self.points, np.ascontiguousarray(np.atleast_2d(queries), dtype=np.float64))


def local_knn(index: BruteForceIndex, around: np.ndarray, at: np.ndarray, k: int) -> np.ndarray:
    """(len(at), k) indices of the k nearest points of W_s to each point of ``at`` (points near
    ``around``), nearest first, found in a ball around ``around`` only: exact, because the ball
    is grown until it contains every query's k-nearest ball (compiled:
    :func:`tunnel_perception.kernels.knn_in_ball`)."""
    at = np.ascontiguousarray(np.atleast_2d(at), dtype=np.float64)
    if len(index) == 0 or k <= 0:
        return np.empty((at.shape[0], 0), dtype=np.int64)
    return kernels.knn_in_ball(index.points, np.ascontiguousarray(around, dtype=np.float64).reshape(3), at, int(k))


def lazy_normals(index: BruteForceIndex, normal_k: int, viewpoint: np.ndarray) -> NormalsFn:
    """Normals computed on demand for the requested points only, by PCA of their
    ``normal_k`` nearest neighbours in W_s, oriented toward the viewpoint (compiled:
    :func:`tunnel_perception.kernels.oriented_normals`)."""

    def normals(idx: np.ndarray) -> np.ndarray:
        idx = np.asarray(idx, dtype=np.int64)
        if idx.size == 0:
            return np.empty((0, 3))
        at = index.points[idx]
        nb = local_knn(index, at[0], at, normal_k)
        return kernels.oriented_normals(index.points, nb, np.asarray(viewpoint, dtype=np.float64))

    return normals
