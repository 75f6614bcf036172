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
        self._cols = np.ascontiguousarray(self.points.T)  # (3, N): column-wise scans are fastest

    def __len__(self) -> int:
        return self.points.shape[0]

    def sq_distances(self, q: np.ndarray) -> np.ndarray:
        """(N,) squared distances from one query point to every point."""
        d = self._cols - np.asarray(q, dtype=np.float64).reshape(3, 1)
        d *= d
        return d.sum(axis=0)

    def nearest(self, q: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Distances and indices of the k points nearest to q, nearest first."""
        d2 = self.sq_distances(q)
        return _k_smallest(d2, k)

    def clearance(self, queries: np.ndarray) -> np.ndarray:
        """Distance from each query to its nearest point (inf for an empty cloud): d_g,i of step 5."""
        q = np.atleast_2d(queries)
        if len(self) == 0:
            return np.full(q.shape[0], np.inf)
        return np.sqrt(np.array([self.sq_distances(x).min() for x in q]))


def _k_smallest(d2: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    k = min(k, d2.size)
    if k <= 0:
        return np.empty(0), np.empty(0, dtype=np.int64)
    idx = np.argpartition(d2, k - 1)[:k] if k < d2.size else np.arange(d2.size)
    idx = idx[np.argsort(d2[idx])]
    return np.sqrt(d2[idx]), idx


def pca_normals(neighbourhoods: np.ndarray) -> np.ndarray:
    """Unit normal of each (k, 3) neighbourhood of an (n, k, 3) array: the eigenvector of the
    smallest eigenvalue of its covariance (the estimate of PCL and Open3D)."""
    centred = neighbourhoods - neighbourhoods.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred)
    _, vecs = np.linalg.eigh(cov)
    return vecs[:, :, 0]


def orient_toward(normals: np.ndarray, at: np.ndarray, viewpoint: np.ndarray) -> np.ndarray:
    """Normals flipped to point toward the viewpoint (the sensor saw the surface from there, so
    that side is free space)."""
    flip = np.einsum("ij,ij->i", normals, viewpoint - at) < 0
    out = normals.copy()
    out[flip] *= -1.0
    return out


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
    ``normal_k`` nearest neighbours in W_s, oriented toward the viewpoint."""

    def normals(idx: np.ndarray) -> np.ndarray:
        idx = np.asarray(idx, dtype=np.int64)
        if idx.size == 0:
            return np.empty((0, 3))
        at = index.points[idx]
        nb = local_knn(index, at[0], at, normal_k)
        return orient_toward(pca_normals(index.points[nb]), at, viewpoint)

    return normals
