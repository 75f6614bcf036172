"""Cloud preparation for Section 5.4: camera views merged in base_link, range crop, voxel grid.

The paper (Section 6.1) voxel-downsamples each cloud (PCL VoxelGrid), keeps the points within
5 m, and assembles the clouds of all cameras in the body frame. Done literally on two 640x480
clouds that is ~600k points through three full passes. Here:

- :func:`lattice_sample` takes an organized cloud on a regular pixel lattice (every
  ``stride``-th row and column) *before* voxelisation. Voxel downsampling only needs samples
  denser than the voxels: at 160 columns over the D435's 87 deg the lattice is 1.7 cm apart
  on a wall 1.75 m away (3 cm at grazing incidence), below the default 5 cm voxel, so the
  voxel grid gets the same occupied cells and centroids within millimetres (the bench and
  the tests check G1/G2 against the full-resolution Open3D pipeline). ``stride`` 1 disables it.
- :func:`merge_views` transforms only those samples into base_link and concatenates the
  cameras; non-finite points fall out there.
- the voxel grid itself is :func:`tunnel_perception.voxel_cloud.voxel_downsample` (one sort of
  int64 keys, sums by ``np.bincount``): the PCL/Open3D VoxelGrid result (centroid of the points of
  each occupied voxel) without building a cloud object.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CloudView:
    """One camera's cloud in its own frame and the static transform of that frame in base_link
    (``p_base = R @ p_cam + t``). ``points`` is (H, W, 3) organized or (N, 3); it may contain
    NaN/Inf (the decoder's zero-copy view)."""

    points: np.ndarray
    R: np.ndarray
    t: np.ndarray

    @staticmethod
    def identity(points: np.ndarray) -> CloudView:
        return CloudView(points, np.eye(3), np.zeros(3))


def auto_stride(width: int, sample_columns: int) -> int:
    """Pixel stride giving about ``sample_columns`` lattice columns across the image."""
    return max(1, int(round(width / max(1, sample_columns))))


def lattice_sample(points: np.ndarray, stride: int) -> np.ndarray:
    """(M, 3) float32 samples of an organized (H, W, 3) cloud on every ``stride``-th row and
    column (centred in each stride x stride cell); an (N, 3) cloud is returned as it is."""
    if points.ndim == 2 or points.shape[0] == 1 or stride <= 1:  # unorganized (1 x N): every point
        return points.reshape(-1, 3)
    off = stride // 2
    sub = points[off::stride, off::stride]
    return np.ascontiguousarray(sub, dtype=np.float32).reshape(-1, 3)


def _view_columns(view: CloudView, stride: int, sample_columns: int | None) -> tuple[np.ndarray, ...]:
    """x, y, z columns (1-D float64, NaN kept) of a view's lattice samples in base_link."""
    pts = view.points
    s = stride
    if pts.ndim == 3 and s <= 0:
        s = auto_stride(pts.shape[1], sample_columns or pts.shape[1])
    sample = lattice_sample(pts, s)
    x, y, z = sample[:, 0], sample[:, 1], sample[:, 2]
    R = np.asarray(view.R, dtype=np.float64)
    t = np.asarray(view.t, dtype=np.float64).reshape(3)
    if np.array_equal(R, np.eye(3)) and not np.any(t):
        return x.astype(np.float64), y.astype(np.float64), z.astype(np.float64)
    with np.errstate(invalid="ignore"):  # Inf * 0 in points without a return: NaN, dropped later
        return tuple(R[i, 0] * x + R[i, 1] * y + R[i, 2] * z + t[i] for i in range(3))


def select_points(views: Sequence[CloudView], c: np.ndarray, max_range: float, stride: int = 1,
                  sample_columns: int | None = None, F: np.ndarray | None = None,
                  band: tuple[float, float] | None = None) -> np.ndarray:
    """(N, 3) float64 points of all views in base_link: lattice samples of organized views
    (``stride``; 0 = :func:`auto_stride` for ``sample_columns``), within ``max_range`` of c
    (the range crop, which also drops NaN/Inf) and, with F and band = (lo, hi), with a
    distance (p - c) . F ahead of c in [lo, hi]. Column-wise arithmetic: no pass builds an
    (N, 3) temporary before the selection."""
    cols: list[tuple[np.ndarray, ...]] = []
    c = np.asarray(c, dtype=np.float64)
    for v in views:
        x, y, z = _view_columns(v, stride, sample_columns)
        dx, dy, dz = x - c[0], y - c[1], z - c[2]
        keep = dx * dx + dy * dy + dz * dz <= max_range * max_range
        if F is not None and band is not None:
            s = dx * F[0] + dy * F[1] + dz * F[2]
            keep &= (s >= band[0]) & (s <= band[1])
        idx = np.flatnonzero(keep)
        cols.append((x[idx], y[idx], z[idx]))
    n = sum(col[0].size for col in cols)
    out = np.empty((n, 3))
    at = 0
    for x, y, z in cols:
        m = x.size
        out[at:at + m, 0], out[at:at + m, 1], out[at:at + m, 2] = x, y, z
        at += m
    return out


def merge_views(views: Sequence[CloudView], stride: int = 1, sample_columns: int | None = None) -> np.ndarray:
    """(N, 3) float64 finite points of all views in base_link (lattice sampled as in
    :func:`select_points`, no range limit)."""
    return select_points(views, np.zeros(3), np.inf, stride, sample_columns)


def sq_norms(a: np.ndarray) -> np.ndarray:
    """Squared length of every row of an (N, 3) array (a matrix-vector product: several times
    faster than einsum or sum(axis=1) on rows of three)."""
    return np.square(a) @ np.ones(3, dtype=a.dtype)


def range_crop(points: np.ndarray, c: np.ndarray, max_range: float) -> np.ndarray:
    """The points within ``max_range`` of c (paper Section 6.1: within 5 m); NaN rows drop out."""
    rel = points - c
    return points.take(np.flatnonzero(sq_norms(rel) <= max_range * max_range), axis=0)
