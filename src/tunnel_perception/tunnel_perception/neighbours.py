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
#: mean_normal(g, k) -> (the mean of the oriented normals of g's k nearest points of W_s, the
#: index of the nearest one): step 6's direction
MeanNormalFn = Callable[[np.ndarray, int], tuple[np.ndarray, int]]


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


def lazy_mean_normal(index: BruteForceIndex, normal_k: int, viewpoint: np.ndarray) -> MeanNormalFn:
    """Step 6's mean normal computed on demand, at the requested point only: the PCA normals
    (``normal_k`` nearest neighbours each) of its k nearest points of W_s, oriented toward the
    viewpoint, averaged (compiled: :func:`tunnel_perception.kernels.mean_normal_near`)."""
    view = np.asarray(viewpoint, dtype=np.float64).reshape(3)

    def mean_normal(g: np.ndarray, k: int) -> tuple[np.ndarray, int]:
        n, nearest = kernels.mean_normal_near(index.points, np.ascontiguousarray(g, dtype=np.float64).reshape(3),
                                              int(k), int(normal_k), view)
        return n, int(nearest)

    return mean_normal


def mean_normal_from(index: BruteForceIndex, normals: NormalsFn) -> MeanNormalFn:
    """Step 6's mean normal from normals given for every point of W_s (the reference pipeline's
    whole-cloud normals): the mean over the k nearest points, and the nearest one."""

    def mean_normal(g: np.ndarray, k: int) -> tuple[np.ndarray, int]:
        _, idx = index.nearest(g, k)
        return normals(idx).mean(axis=0), int(idx[0])

    return mean_normal
