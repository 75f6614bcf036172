"""Free space as a distance field and its wall by surface nets: closed, accurate, open where asked."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tunnel_sim import tunnel_mesh as tm
from tunnel_sim.scoring import WallSurface
from tunnel_sim.sdf_mesh import (
    FreeSpace,
    Roughness,
    Section,
    Tube,
    free_space_field,
    free_space_mesh,
    grid_voxel,
)
from tunnel_sim.world import Box, Cylinder, World


def _surface(v: np.ndarray, t: np.ndarray) -> WallSurface:
    return WallSurface(World("t", "t", v[:4], np.zeros(3), np.array([1.0, 0, 0]), vertices=v, triangles=t))


def _edge_uses(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e = np.sort(np.vstack([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0, return_counts=True)


def test_a_closed_room_is_a_closed_surface_facing_inward():
    room = Box(np.array([1.0, 2.0, 1.0]), np.array([4.0, 3.0, 2.0]), yaw=0.4)
    # a zero-length stub tube inside the room: the field needs a tube; it adds nothing
    stub = Tube(np.array([[1.0, 2.0, 1.0], [1.2, 2.0, 1.0]]), Section.circle(0.3), open_start=False, open_end=False)
    v, t, voxel = free_space_mesh(FreeSpace((stub,), rooms=(room,)), 0.1)
    assert voxel == 0.1
    _, uses = _edge_uses(t)
    assert np.all(uses == 2)  # no hole, no fin
    s = _surface(v, t)
    assert s.is_inside(room.centre) and not s.is_inside(room.centre + np.array([0, 0, 1.2]))
    assert float(s.distance(room.centre[None])[0]) == pytest.approx(1.0, abs=0.01)  # half the height
    a, b, c = (v[t[:, i]] for i in range(3))
    normals = np.cross(b - a, c - a)
    assert np.all(np.einsum("ij,ij->i", normals, room.centre - (a + b + c) / 3) > 0)  # toward free space


@pytest.mark.parametrize("corner_radius", [0.0, 4.0])
def test_a_bent_pipe_keeps_its_radius_and_is_open_only_at_its_ends(corner_radius):
    corners = [(0, 0, 0), (12, 0, 0), (12, 10, 3)]
    axis = tm.rounded_polyline(corners, [corner_radius])
    r, voxel = 1.0, 0.08
    v, t, _ = free_space_mesh(FreeSpace((Tube(axis, Section.circle(r), up="transport"),)), voxel)
    s = _surface(v, t)
    inner = axis[(tm.arc_lengths(axis) > 1.0) & (tm.arc_lengths(axis) < tm.arc_lengths(axis)[-1] - 1.0)]
    np.testing.assert_allclose(s.distance(inner), r, atol=0.05 * voxel + 0.01)
    assert all(s.is_inside(p) for p in inner[::8])
    edges, uses = _edge_uses(t)
    rim = v[edges[uses == 1].ravel()]
    assert rim.shape[0] > 0
    near_an_end = np.minimum(np.linalg.norm(rim - axis[0], axis=1), np.linalg.norm(rim - axis[-1], axis=1))
    assert near_an_end.max() < r + 2 * voxel  # the only holes are the two open ends
    assert np.all(uses <= 2)


def test_rect_and_arch_sections_have_their_size():
    axis = np.array([[0.0, 0, 2.0], [20.0, 0, 2.0]])
    for kind in ("rect", "arch"):
        sec = Section(kind, 2.25, 4.0, 2.0)
        v, t, _ = free_space_mesh(FreeSpace((Tube(axis, sec),)), 0.1)
        s = _surface(v, t)
        import open3d as o3d

        o = np.tile([10.0, 0.0, 2.0], (4, 1))
        d = np.array([[0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, -1.0]])
        hit = s.scene.cast_rays(o3d.core.Tensor(np.hstack([o, d]).astype(np.float32)))["t_hit"].numpy()
        np.testing.assert_allclose(hit, [2.25, 2.25, 2.0, 2.0], atol=0.02)
        assert sec.roof_above_floor(0.0) == pytest.approx(4.0)
        off = np.array([[10.0, 1.5, 2.0]])
        up = s.scene.cast_rays(o3d.core.Tensor(np.hstack([off, [[0, 0, 1.0]]]).astype(np.float32)))["t_hit"]
        assert 2.0 + float(up.numpy()[0]) == pytest.approx(sec.roof_above_floor(1.5), abs=0.03)


def test_a_solid_cylinder_is_carved_out_at_its_radius():
    axis = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    duct = Cylinder(np.array([1.0, 0.5, 0.6]), np.array([9.0, 0.5, 0.6]), 0.25)
    voxel = 0.05
    v, t, _ = free_space_mesh(FreeSpace((Tube(axis, Section.circle(1.5)),), solids=(duct,)), voxel)
    s = _surface(v, t)
    on_axis = np.linspace(duct.p0 + np.array([1, 0, 0]), duct.p1 - np.array([1, 0, 0]), 20)
    np.testing.assert_allclose(s.distance(on_axis), duct.radius, atol=0.25 * voxel)
    assert not s.is_inside(on_axis[5])  # inside the solid is not free space
    assert s.is_inside(on_axis[5] - [0, 0, 0.4])


def test_roughness_moves_the_wall_within_its_amplitude_and_is_seeded():
    axis = np.array([[0.0, 0, 0], [20.0, 0, 0]])

    def mesh(seed):
        return free_space_mesh(FreeSpace((Tube(axis, Section.circle(1.5)),), roughness=Roughness(0.1, 1.0, seed)), 0.06)

    v1, t1, _ = mesh(3)
    v2, t2, _ = mesh(3)
    v3, _, _ = mesh(4)
    assert np.array_equal(v1, v2) and np.array_equal(t1, t2)
    assert v3.shape != v1.shape or not np.allclose(v3, v1)
    rows = (v1[:, 0] > 1) & (v1[:, 0] < 19)
    radial = np.hypot(v1[rows, 1], v1[rows, 2]) - 1.5
    assert np.abs(radial).max() <= 0.1 + 0.02
    assert np.abs(radial).max() > 0.05 and radial.std() > 0.015  # it does move


def test_large_grids_get_a_coarser_voxel():
    space = FreeSpace((Tube(np.array([[0.0, 0, 0], [40.0, 0, 0]]), Section.circle(2.0)),))
    assert grid_voxel(space, 0.1, max_voxels=10**9) == 0.1
    coarse = grid_voxel(space, 0.1, max_voxels=100_000)
    f, grid = free_space_field(space, coarse)
    assert coarse > 0.1 and f.size <= 100_000
    assert math.isclose(grid.voxel, coarse)
