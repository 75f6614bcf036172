"""The way round clutter the sections cannot see past: the shortest path through free space.

The sections may show that the tunnel goes on while step 8 has no clear path to their points:
the centroids fall beside or behind clutter that straight shifts of the path cannot clear (a
curtain hanging from the roof with a machine beside it, a pile at a cross-cut's mouth), or too
few of them are valid. Then :class:`FreeGrid` grids the space around the vehicle and the target
point: a cell is free when its centre keeps d_safe and half a cell's diagonal from every point
of W_s (so the moves between neighbouring centres keep d_safe), and :func:`free_space_path`
finds the shortest 26-connected path from the vehicle to the free cell nearest the target (A*,
:func:`tunnel_perception.kernels.free_shortest_path`). Cells are classified only when the
searches meet them, on the points sorted by cell (a tenth of the grid in a mine drift: the
section comment of :mod:`tunnel_perception.kernels`). Cells that no camera has seen count as
free, as everywhere in W_s: the path runs forward, where the camera looks, and every cycle plans
again from what it has seen since.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tunnel_perception import kernels

#: Grid cells: about an eighth of the tunnel radius, within these bounds (metres). Finer costs
#: time (cells grow with the cube), coarser loses passages: the clearance test is conservative by
#: half a cell's diagonal.
CELL_MIN, CELL_MAX = 0.08, 0.2


def grid_cell(tunnel_radius: float | None, voxel: float) -> float:
    """The grid's cell size for a tunnel of this radius (1 m when not measured yet)."""
    r = tunnel_radius if tunnel_radius and tunnel_radius > 0 else 1.0
    return float(min(CELL_MAX, max(CELL_MIN, voxel, r / 8.0)))


def free_cells(points: np.ndarray, origin: np.ndarray, shape: tuple[int, int, int], cell: float,
               d_safe: float) -> np.ndarray:
    """(X, Y, Z) bool: cells whose centre is farther than d_safe plus half a cell's diagonal from
    every point of ``points``, so the straight moves between neighbouring free centres keep d_safe."""
    return FreeGrid.over(points, origin, shape, cell, d_safe).free


@dataclass(frozen=True)
class PointBuckets:
    """The points near a grid, sorted by cell of the grid padded by ``pad`` cells
    (:func:`tunnel_perception.kernels.bucket_points`): a test looks only in the cells around it."""

    points: np.ndarray
    start: np.ndarray
    pad: int

    @classmethod
    def of(cls, points: np.ndarray, origin: np.ndarray, shape: np.ndarray, cell: float, reach: float) -> PointBuckets:
        """The points within ``reach`` of the grid's box."""
        pts = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        sorted_points, start, pad = kernels.bucket_points(pts, origin, shape, float(cell), float(reach))
        return cls(sorted_points, start, int(pad))

    @property
    def arrays(self) -> tuple[np.ndarray, np.ndarray, int]:
        return self.points, self.start, self.pad


@dataclass(frozen=True)
class FreeGrid:
    """The cells of a box and which are free, classified as the searches meet them (``status``: 0
    not yet, 1 free, 2 blocked)."""

    origin: np.ndarray
    shape: np.ndarray  # (3,) int64
    cell: float
    d_safe: float
    start: np.ndarray  # the vehicle's cell
    buckets: PointBuckets
    offsets: tuple[np.ndarray, np.ndarray]  # the cells a clearance test looks in, and their distances
    status: np.ndarray

    @classmethod
    def over(cls, points: np.ndarray, origin: np.ndarray, shape: tuple[int, ...], cell: float, d_safe: float,
             start: np.ndarray | None = None) -> FreeGrid:
        """The grid of ``shape`` cells from ``origin``; ``start`` (a cell) is free whatever is near."""
        origin = np.asarray(origin, dtype=np.float64).reshape(3)
        dims = np.asarray(shape, dtype=np.int64).reshape(3)
        buckets = PointBuckets.of(points, origin, dims, cell, d_safe + 2.0 * cell)
        status = np.zeros(tuple(int(x) for x in dims), dtype=np.int8)
        first = np.full(3, -1, dtype=np.int64) if start is None else np.asarray(start, dtype=np.int64)
        if start is not None:
            status[tuple(first)] = 1  # the vehicle is where it is
        return cls(origin, dims, float(cell), float(d_safe), first, buckets,
                   kernels.free_offsets(float(cell), float(d_safe), buckets.pad), status)

    @classmethod
    def around(cls, points: np.ndarray, c: np.ndarray, target: np.ndarray, margin: float, d_safe: float,
               cell: float) -> FreeGrid:
        """The grid over the box around the vehicle c and the target, ``margin`` beyond both in each
        axis, the vehicle's cell centred on c and free (it is where it is); the points within the
        clearance test's reach of the box decide which cells are free."""
        c = np.asarray(c, dtype=np.float64)
        t = np.asarray(target, dtype=np.float64)
        n_lo = np.ceil((c - np.minimum(c, t) + margin) / cell).astype(np.int64)
        n_hi = np.ceil((np.maximum(c, t) - c + margin) / cell).astype(np.int64)
        return cls.over(points, c - (n_lo + 0.5) * cell, n_lo + n_hi + 1, cell, d_safe, start=n_lo)

    @property
    def _kernel_args(self) -> tuple:
        return (self.status, *self.buckets.arrays, self.origin, self.shape, self.cell, self.d_safe, *self.offsets)

    @property
    def free(self) -> np.ndarray:
        """Every cell classified: (X, Y, Z) bool."""
        kernels.classify_cells(*self._kernel_args)
        return self.status == 1

    def nearest_free(self, target: np.ndarray) -> np.ndarray | None:
        """The free cell whose centre is nearest ``target`` (ties: the first in C order), None if none."""
        cell = kernels.nearest_free_cell(*self._kernel_args, np.asarray(target, dtype=np.float64).reshape(3))
        return None if cell[0] < 0 else cell

    def shortest_path(self, goal: np.ndarray) -> np.ndarray:
        """The cells from the vehicle's to ``goal`` through free cells ((M, 3); empty: none)."""
        return kernels.free_shortest_path(*self._kernel_args, self.start, np.asarray(goal, dtype=np.int64))

    def centres(self, cells: np.ndarray) -> np.ndarray:
        return self.origin + (np.asarray(cells) + 0.5) * self.cell

    def line_clear(self, a: np.ndarray, b: np.ndarray) -> bool:
        """The straight line a-b keeps d_safe from every point (or, near a vehicle already closer, its
        clearance at a): samples d_safe / 3 apart, each clear by sqrt(d_safe^2 + (spacing/2)^2)
        so that the line is clear between them too (as step 8's path check)."""
        if len(self.buckets.points) == 0:
            return True
        spacing = self.d_safe / 3.0
        need = math.hypot(self.d_safe, 0.5 * spacing)
        n = max(2, int(math.ceil(float(np.linalg.norm(b - a)) / spacing)) + 1)
        samples = np.ascontiguousarray(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
        d = kernels.bucket_nearest(*self.buckets.arrays, self.origin, self.shape, self.cell, samples, need + 1e-9)
        return bool(np.all(d > min(need, float(d[0]))))


def free_space_path(grid: FreeGrid, c: np.ndarray, target: np.ndarray) -> np.ndarray | None:
    """The path (M, 3) from the vehicle ``c`` through the free cells of ``grid`` to the free cell
    nearest ``target`` (where the sections say the tunnel goes on). None: that cell cannot be
    reached, or it is the vehicle's own."""
    goal = grid.nearest_free(target)
    if goal is None or np.array_equal(goal, grid.start):
        return None
    way = grid.shortest_path(goal)
    if not len(way):
        return None
    path = grid.centres(way)
    path[0] = c
    return path


def goals_on_the_way(points: np.ndarray, c: np.ndarray, target: np.ndarray, d1: float, d2: float, d_safe: float,
                     cell: float, margin: float) -> tuple[np.ndarray, np.ndarray] | None:
    """G1 and G2 on the free-space path toward ``target``, its start pulled straight: from the
    vehicle to the farthest vertex it reaches in a straight line that keeps d_safe
    (:meth:`FreeGrid.line_clear`), then on along the path. G1 lies ``d1`` along it but never past
    that first corner (the vehicle flies toward G1 in a straight line, and would cut it), G2 ``d2``
    along it (at least a cell past G1). The grid spans ``margin`` around the vehicle and the
    target (and D_N from the vehicle). None: no path."""
    grid = FreeGrid.around(points, c, target, max(margin, d2 - float(np.linalg.norm(np.asarray(target) - c))),
                           d_safe, cell)
    path = free_space_path(grid, c, np.asarray(target, dtype=np.float64))
    if path is None:
        return None
    corner = next((i for i in range(len(path) - 1, 1, -1) if grid.line_clear(path[0], path[i])), 1)
    pulled = np.vstack([path[:1], path[corner:]])
    s1 = min(d1, float(np.linalg.norm(pulled[1] - pulled[0])))  # never past the first corner
    g1 = point_along(pulled, s1)
    g2 = point_along(pulled, max(d2, s1 + cell))
    if float(np.linalg.norm(g2 - g1)) < 0.5 * cell:
        return None
    return g1, g2


def point_along(path: np.ndarray, s: float) -> np.ndarray:
    """The point at arc length ``s`` along the polyline (its end when shorter)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if s >= cum[-1]:
        return path[-1].copy()
    i = int(np.searchsorted(cum, s, side="right")) - 1
    f = (s - cum[i]) / max(seg[i], 1e-12)
    return path[i] + f * (path[i + 1] - path[i])
