"""What the simulated vehicle senses of the wall in the kinematic simulation (Section 4).

``visible`` (default) is the realistic model: W_s is the wall points within d_sensing that
are in line of sight of the vehicle. It matters in loops and bends, where a section plane also
cuts a far part of the tunnel that the near wall hides (a torus's far side). Line of sight is
a ray cast against the wall mesh, or a march through a voxel occupancy grid for worlds that are
only a point cloud. ``range`` is the paper's literal definition: every wall point within
d_sensing, seen through walls.

:class:`SlabIndex` makes the per-cycle slab query (eq. 10) cost what the slabs hold, not the
size of the world.
"""

from __future__ import annotations

import math

import numpy as np

from tunnel_sim.scoring import WallSurface

SENSING_MODES = ("visible", "range")


class SlabIndex:
    """Points bucketed in cubic cells; a slab query only tests the points of cells that the slab
    can reach."""

    def __init__(self, points: np.ndarray, cell: float = 0.75):
        self.cell = cell
        keys = np.floor((points - points.min(axis=0)) / cell).astype(np.int64)
        dims = keys.max(axis=0) + 1
        flat = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
        order = np.argsort(flat, kind="stable")
        flat_sorted = flat[order]
        first = np.flatnonzero(np.concatenate([[True], flat_sorted[1:] != flat_sorted[:-1]]))
        self.order = order
        self.points = points[order]
        self.starts = first
        self.counts = np.diff(np.concatenate([first, [flat.size]]))
        self.centres = (keys[order[first]] + 0.5) * cell + points.min(axis=0)
        self.half_diag = cell * math.sqrt(3) / 2

    def candidates(self, c: np.ndarray, F: np.ndarray, distances: list[float], margin: float,
                   d_sensing: float | None) -> np.ndarray:
        """Indices (into the original point array) of the points within ``margin`` of a section
        plane and within d_sensing + margin of c: the same set as
        :func:`tunnel_perception.sections.slab_candidates`."""
        rel = self.centres - c
        s = rel @ F
        reach = margin + 0.5 * self.cell * float(np.abs(F).sum())  # the cube's extent along F
        keep = np.zeros(s.shape[0], dtype=bool)
        for D in distances:
            keep |= np.abs(s - D) <= reach
        if d_sensing is not None:
            keep &= np.einsum("ij,ij->i", rel, rel) <= (d_sensing + margin + self.half_diag) ** 2
        cells = np.flatnonzero(keep)
        if cells.size == 0:
            return np.empty(0, dtype=np.int64)
        lengths = self.counts[cells]
        starts = self.starts[cells]
        offsets = np.repeat(starts - np.concatenate([[0], np.cumsum(lengths)[:-1]]), lengths)
        local = np.arange(int(lengths.sum())) + offsets
        prel = np.take(self.points, local, axis=0)  # np.take: ~2x faster than fancy indexing here
        prel -= c
        ps = prel @ F
        sel = np.zeros(local.size, dtype=bool)
        for D in distances:
            sel |= np.abs(ps - D) <= margin
        if d_sensing is not None:
            sel &= np.einsum("ij,ij->i", prel, prel) <= (d_sensing + margin) ** 2
        return np.take(self.order, local[sel])


class LineOfSight:
    """Which wall points the vehicle at c can see."""

    def __init__(self, surface: WallSurface, grid_voxel: float = 0.2):
        self.surface = surface
        self._grid = None if surface.scene is not None else _OccupancyGrid(surface.world.points, grid_voxel)
        if self._grid is None:  # Open3D builds its BVH on the first query: do it now, not mid-flight
            self.visible(surface.world.start, surface.world.points[:1])

    def visible(self, c: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Boolean mask of the points in line of sight from c."""
        if points.shape[0] == 0:
            return np.zeros(0, dtype=bool)
        if self._grid is not None:
            return self._grid.visible(c, points)
        import open3d as o3d

        d = points - c
        dist = np.linalg.norm(d, axis=1)
        ok = dist > 1e-9
        dirs = np.zeros_like(d)
        dirs[ok] = d[ok] / dist[ok, None]
        rays = np.hstack([np.broadcast_to(c, d.shape), dirs]).astype(np.float32)
        t_hit = self.surface.scene.cast_rays(o3d.core.Tensor(rays), nthreads=1)["t_hit"].numpy()
        # the point lies on the wall, so the first hit is the point itself when it is visible
        return ok & (t_hit >= dist - (0.02 + 1e-3 * dist))


class _OccupancyGrid:
    """Voxel occupancy of a wall cloud; a ray is blocked when it passes through an occupied voxel
    before the last ``2 voxels`` of its length (the target point's own wall)."""

    def __init__(self, points: np.ndarray, voxel: float):
        self.voxel = voxel
        self.lo = points.min(axis=0) - voxel
        idx = np.floor((points - self.lo) / voxel).astype(np.int64)
        self.shape = idx.max(axis=0) + 2
        self.occ = np.zeros(tuple(self.shape), dtype=bool)
        self.occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True

    def visible(self, c: np.ndarray, points: np.ndarray) -> np.ndarray:
        d = points - c
        dist = np.linalg.norm(d, axis=1)
        step = self.voxel / 2
        n = int(math.ceil(float(dist.max()) / step)) if dist.size else 0
        if n == 0:
            return np.ones(points.shape[0], dtype=bool)
        ts = np.arange(1, n + 1) * step  # sample distances along each ray
        frac = ts[None, :] / np.maximum(dist[:, None], 1e-9)
        active = ts[None, :] < (dist[:, None] - 2 * self.voxel)
        samples = c + frac[..., None] * d[:, None, :]
        idx = np.floor((samples - self.lo) / self.voxel).astype(np.int64)
        inside = np.all((idx >= 0) & (idx < self.shape), axis=2)
        np.clip(idx, 0, self.shape - 1, out=idx)
        hit = self.occ[idx[..., 0], idx[..., 1], idx[..., 2]] & inside & active
        return ~np.any(hit, axis=1)
