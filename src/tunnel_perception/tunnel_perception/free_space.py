"""The way round clutter the sections cannot see past: the shortest path through free space.

The sections may show that the tunnel goes on while step 8 has no clear path to their points:
the centroids fall beside or behind clutter that straight shifts of the path cannot clear (a
curtain hanging from the roof with a machine beside it, a pile at a cross-cut's mouth), or too
few of them are valid. Then :class:`FreeGrid` grids the space around the vehicle and the target
point, marking every cell whose centre keeps d_safe and half a cell's diagonal from every point
of W_s (so the moves between neighbouring centres keep d_safe), and :func:`free_space_path`
finds the shortest 26-connected path from the vehicle to the free cell nearest the target (A*,
:func:`tunnel_perception.kernels.grid_shortest_path`). Cells that no camera has seen count as
free, as everywhere in W_s: the path runs forward, where the camera looks, and every cycle plans
again from what it has seen since.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt
from scipy.spatial import cKDTree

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
               d_safe: float, tree: cKDTree | None = None) -> np.ndarray:
    """(X, Y, Z) bool: cells whose centre is farther than d_safe plus half a cell's diagonal from
    every point of ``points``, so the straight moves between neighbouring free centres keep d_safe.
    The distance transform of the occupied cells bounds each centre's clearance within half a
    diagonal; only the centres it leaves undecided are measured to the points (``tree``: a k-d
    tree of them, when built already)."""
    occ = np.zeros(shape, dtype=bool)
    idx = np.floor((points - origin) / cell).astype(np.int64)
    inside = np.all((idx >= 0) & (idx < np.array(shape)), axis=1)
    occ[tuple(idx[inside].T)] = True
    if not occ.any():
        return np.ones(shape, dtype=bool)
    half_diagonal = 0.5 * math.sqrt(3.0) * cell
    need = d_safe + half_diagonal
    dist = distance_transform_edt(~occ) * cell  # centre to the nearest occupied cell's centre
    free = dist - half_diagonal > need
    undecided = np.argwhere(~free & (dist + half_diagonal > need))
    if len(undecided):
        centres = origin + (undecided + 0.5) * cell
        d, _ = (tree or cKDTree(points)).query(centres, distance_upper_bound=need + 1e-9)
        free[tuple(undecided[d > need].T)] = True
    return free


@dataclass(frozen=True)
class FreeGrid:
    """The cells around the vehicle (the vehicle's cell centred on it) and which are free."""

    origin: np.ndarray
    cell: float
    free: np.ndarray
    tree: cKDTree | None  # the points near the grid (None: none)
    d_safe: float
    start: np.ndarray  # the vehicle's cell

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
        shape = tuple(int(x) for x in n_lo + n_hi + 1)
        origin = c - (n_lo + 0.5) * cell
        reach = d_safe + 2.0 * cell
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        pts = pts[np.all((pts >= origin - reach) & (pts <= origin + np.array(shape) * cell + reach), axis=1)]
        # unbalanced, uncompacted: a third faster to build and to query on these clouds (measured)
        tree = cKDTree(pts, balanced_tree=False, compact_nodes=False) if len(pts) else None
        free = free_cells(pts, origin, shape, cell, d_safe, tree)
        free[tuple(n_lo)] = True
        return cls(origin, cell, free, tree, d_safe, n_lo)

    def centres(self, cells: np.ndarray) -> np.ndarray:
        return self.origin + (np.asarray(cells) + 0.5) * self.cell

    def line_clear(self, a: np.ndarray, b: np.ndarray) -> bool:
        """The straight line a-b keeps d_safe from every point (or, near a vehicle already closer, its
        clearance at a): samples d_safe / 3 apart, each clear by sqrt(d_safe^2 + (spacing/2)^2)
        so that the line is clear between them too (as step 8's path check)."""
        if self.tree is None:
            return True
        spacing = self.d_safe / 3.0
        need = math.hypot(self.d_safe, 0.5 * spacing)
        n = max(2, int(math.ceil(float(np.linalg.norm(b - a)) / spacing)) + 1)
        samples = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
        d, _ = self.tree.query(samples, distance_upper_bound=need + 1e-9)
        return bool(np.all(d > min(need, float(d[0]))))


def free_space_path(grid: FreeGrid, c: np.ndarray, target: np.ndarray) -> np.ndarray | None:
    """The path (M, 3) from the vehicle ``c`` through the free cells of ``grid`` to the free cell
    nearest ``target`` (where the sections say the tunnel goes on). None: that cell cannot be
    reached, or it is the vehicle's own."""
    cells = np.argwhere(grid.free)
    goal = cells[int(np.argmin(np.linalg.norm(grid.centres(cells) - target, axis=1)))]
    if np.array_equal(goal, grid.start):
        return None
    way = kernels.grid_shortest_path(grid.free, grid.start, goal.astype(np.int64))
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
