"""The free-space way round clutter (tunnel_perception.free_space) and step 8's use of it."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from tunnel_perception import free_space
from tunnel_perception.pipeline import MODE_NONE, AxisEstimator
from tunnel_perception.voxel_cloud import voxel_downsample

D_SAFE = 0.45


def _polyline_clearance(points: np.ndarray, path: np.ndarray, step: float = 0.02) -> float:
    """The least distance from the points to the polyline, sampled every ``step``."""
    samples = [a + f * (b - a) for a, b in itertools.pairwise(path)
               for f in np.linspace(0.0, 1.0, max(2, int(np.linalg.norm(b - a) / step) + 1))]
    return float(cKDTree(points).query(np.array(samples))[0].min())


def _wall_with_hole(x: float, hole_y: tuple[float, float], hole_z: tuple[float, float], size: float = 8.0
                    ) -> np.ndarray:
    y, z = np.meshgrid(np.arange(-size, size, 0.05), np.arange(-size, size, 0.05))
    pts = np.stack([np.full(y.size, x), y.ravel(), z.ravel()], axis=1)
    inside = (pts[:, 1] > hole_y[0]) & (pts[:, 1] < hole_y[1]) & (pts[:, 2] > hole_z[0]) & (pts[:, 2] < hole_z[1])
    return pts[~inside]


def test_free_cells_keep_d_safe_from_every_point():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-2.0, 2.0, (300, 3))
    cell, n = 0.15, 30
    origin = np.full(3, -2.25)
    free = free_space.free_cells(pts, origin, (n, n, n), cell, D_SAFE)
    centres = origin + (np.argwhere(free) + 0.5) * cell
    assert len(centres) > 100
    # the moves between neighbouring centres too: the centre's clearance less half a diagonal
    d = cKDTree(pts).query(centres)[0]
    assert d.min() - 0.5 * math.sqrt(3.0) * cell > D_SAFE
    grid = origin + (np.argwhere(np.ones((n, n, n), dtype=bool)) + 0.5) * cell
    exact = cKDTree(pts).query(grid)[0] > D_SAFE + 0.5 * math.sqrt(3.0) * cell
    assert np.array_equal(exact.reshape(n, n, n), free)  # and every such cell is free


def test_a_point_just_outside_the_grid_still_blocks_the_cells_near_it():
    """The clearance test reads the points round the grid's box too: a wall just beyond the box
    blocks the border cells within d_safe of it, as it would the same cells of a larger grid."""
    cell, n = 0.2, 12
    origin = np.zeros(3)
    y, z = np.meshgrid(np.arange(-1.0, 3.4, 0.05), np.arange(-1.0, 3.4, 0.05))
    wall = np.stack([np.full(y.size, n * cell + 0.1), y.ravel(), z.ravel()], axis=1)  # 0.1 m past the box
    free = free_space.free_cells(wall, origin, (n, n, n), cell, D_SAFE)
    larger = free_space.free_cells(wall, origin, (n + 3, n, n), cell, D_SAFE)
    assert not free[-1].any() and np.array_equal(free, larger[:n])
    assert free[0].all()


def test_the_path_goes_through_the_hole_and_keeps_d_safe():
    """A wall 1.5 m ahead with a 1.6 m square hole off to the side: the path leads through it to the
    target beyond, d_safe from every point of the wall all the way."""
    wall = _wall_with_hole(1.5, (0.9, 2.5), (-0.8, 0.8))
    target = np.array([3.0, 0.0, 0.0])
    grid = free_space.FreeGrid.around(wall, np.zeros(3), target, 3.0, D_SAFE, 0.12)
    path = free_space.free_space_path(grid, np.zeros(3), target)
    assert path is not None and np.array_equal(path[0], np.zeros(3))
    assert np.linalg.norm(path[-1] - target) < 0.12
    assert _polyline_clearance(wall, path) > D_SAFE
    crossing = path[np.argmin(np.abs(path[:, 0] - 1.5))]
    assert 0.9 + D_SAFE - 0.1 < crossing[1] < 2.5 - D_SAFE + 0.1 and abs(crossing[2]) < 0.8 - D_SAFE + 0.1


def test_no_path_when_the_way_is_closed_or_the_target_is_where_the_vehicle_is():
    closed = _wall_with_hole(1.5, (0.0, 0.0), (0.0, 0.0))  # no hole, wider than the grid
    grid = free_space.FreeGrid.around(closed, np.zeros(3), np.array([3.0, 0.0, 0.0]), 3.0, D_SAFE, 0.12)
    assert free_space.free_space_path(grid, np.zeros(3), np.array([3.0, 0.0, 0.0])) is None
    assert free_space.goals_on_the_way(closed, np.zeros(3), np.array([3.0, 0.0, 0.0]), 1.0, 2.0, D_SAFE, 0.12,
                                       3.0) is None
    open_air = free_space.FreeGrid.around(np.array([[50.0, 0.0, 0.0]]), np.zeros(3), np.zeros(3), 3.0, D_SAFE, 0.12)
    assert open_air.free.all()
    assert free_space.free_space_path(open_air, np.zeros(3), np.zeros(3)) is None


def _shell(centre: np.ndarray, radius: float, spacing: float = 0.04) -> np.ndarray:
    n = int(4 * math.pi * radius * radius / spacing ** 2)
    k = np.arange(n) + 0.5
    polar, azimuth = np.arccos(1 - 2 * k / n), math.pi * (1 + 5 ** 0.5) * k
    return centre + radius * np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar),
                                       np.cos(polar)], axis=1)


@pytest.mark.parametrize(("radius", "flooded"), [(0.8, False), (1.5, True)])
def test_a_target_inside_a_closed_shell_has_no_way(radius, flooded):
    """The free cell nearest the target lies in a void the vehicle cannot reach. A small void (fewer
    free cells than kernels.POCKET_CELLS) is found closed from the goal at once; a larger one by A*
    meeting every free cell it can reach."""
    target = np.array([3.0, 0.0, 0.0])
    grid = free_space.FreeGrid.around(_shell(target, radius), np.zeros(3), target, 2.0, D_SAFE, 0.12)
    assert grid.nearest_free(target) is not None
    assert free_space.free_space_path(grid, np.zeros(3), target) is None
    classified = int(np.count_nonzero(grid.status))
    assert (classified > grid.status.size // 2) == flooded, (classified, grid.status.size)


def test_point_along_the_path():
    path = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 2.0, 0.0]])
    assert np.allclose(free_space.point_along(path, 0.5), [0.5, 0.0, 0.0])
    assert np.allclose(free_space.point_along(path, 2.0), [1.0, 1.0, 0.0])
    assert np.allclose(free_space.point_along(path, 9.0), [1.0, 2.0, 0.0])


@pytest.mark.parametrize("radius, cell", [(None, 0.125), (0.4, 0.08), (1.2, 0.15), (2.5, 0.2)])
def test_the_grid_cell_follows_the_tunnel_radius_within_bounds(radius, cell):
    assert free_space.grid_cell(radius, 0.05) == pytest.approx(cell)


def _pipe_with_curtain(radius: float = 1.5, curtain_x: float = 1.0, curtain_bottom: float = -0.2) -> np.ndarray:
    """A straight pipe along x (axis through the origin) and a curtain across it at ``curtain_x``,
    hanging from the roof down to ``curtain_bottom``: the way on is under it."""
    rng = np.random.default_rng(0)
    x = rng.uniform(-1.0, 6.0, 60000)
    a = rng.uniform(0, 2 * math.pi, x.size)
    pipe = np.stack([x, radius * np.cos(a), radius * np.sin(a)], axis=1)
    y, z = np.meshgrid(np.arange(-radius, radius, 0.03), np.arange(curtain_bottom, radius, 0.03))
    curtain = np.stack([np.full(y.size, curtain_x), y.ravel(), z.ravel()], axis=1)
    curtain = curtain[np.hypot(curtain[:, 1], curtain[:, 2]) < radius]
    return voxel_downsample(np.vstack([pipe, curtain]), 0.05)


def test_a_curtain_across_the_path_is_flown_under():
    """The sections 2-3 m ahead are clear and valid, the path to them crosses a curtain 1 m ahead:
    no sideways shift clears it (path_search_reach 0), and without the free-space path the cycle
    has no estimate. With it, G1 and G2 lie on a way under the curtain that keeps d_safe."""
    W = _pipe_with_curtain()
    X = np.array([1.0, 0.0, 0.0])
    params = {"distances": [2.0, 2.5, 3.0], "max_range": 6.0, "path_search_reach": 0.0}
    blocked = AxisEstimator({**params, "free_space_path": False}).estimate_cloud(W, X)
    assert blocked.mode == MODE_NONE and not blocked.free_space
    way = AxisEstimator(params).estimate_cloud(W, X)
    assert way.valid and way.free_space
    # the vehicle flies straight to G1: that line passes under the curtain's edge, d_safe clear
    assert way.g1[0] < 1.0 or way.g1[2] * 1.0 / way.g1[0] < -0.2 - D_SAFE
    assert _polyline_clearance(W, np.array([np.zeros(3), way.g1])) > D_SAFE
    assert _polyline_clearance(W, np.array([way.g1, way.g2])) > D_SAFE - 0.05
    assert 0.2 < np.linalg.norm(way.g1) <= 2.0 + 1e-9 and way.g2[0] > way.g1[0]


def _closed_pipe(end: float, radius: float = 1.2) -> np.ndarray:
    """A pipe along x (axis through the origin) closed by a wall at x = ``end``."""
    rng = np.random.default_rng(1)
    x = rng.uniform(-2.0, end, 40000)
    a = rng.uniform(0, 2 * math.pi, x.size)
    pipe = np.stack([x, radius * np.cos(a), radius * np.sin(a)], axis=1)
    y, z = np.meshgrid(np.arange(-radius, radius, 0.03), np.arange(-radius, radius, 0.03))
    wall = np.stack([np.full(y.size, end), y.ravel(), z.ravel()], axis=1)
    return voxel_downsample(np.vstack([pipe, wall[np.hypot(wall[:, 1], wall[:, 2]) < radius]]), 0.05)


def test_a_dead_end_gives_no_way_on():
    """A pipe closed ahead: no estimate leads past d_safe before the end wall, and once the
    sections lie beyond it there is none (step 9 then ends the flight, as without the path)."""
    X = np.array([1.0, 0.0, 0.0])
    for end in (2.2, 1.9, 1.6):
        r = AxisEstimator().estimate_cloud(_closed_pipe(end), X)
        if r.valid:
            assert max(r.g1[0], r.g2[0]) < end - D_SAFE
    assert not AxisEstimator().estimate_cloud(_closed_pipe(1.0), X).valid
