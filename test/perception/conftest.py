"""Scenes for the perception tests: swept tunnels of known geometry seen by the simulated depth
cameras of tunnel_sim, in the paper's rigs."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest

from tunnel_common.geometry import quat_from_rpy, quat_to_matrix, unit
from tunnel_perception.cloud_ops import CloudView
from tunnel_perception.rig import CameraMount, make_mount
from tunnel_sim import tunnel_mesh as tm
from tunnel_sim.depth_camera import D435, CameraModel, DepthCamera, optical_pose
from tunnel_sim.scoring import AxisTrack, WallSurface
from tunnel_sim.worlds import World


def ellipse(a: float, b: float, k: int = 64) -> np.ndarray:
    t = np.linspace(0, 2 * math.pi, k, endpoint=False)
    return np.stack([a * np.cos(t), b * np.sin(t)], axis=1)


def centred(profile: np.ndarray) -> np.ndarray:
    """The profile moved so that the gravity centre of its outline (the centroid of uniformly
    spread wall points, the paper's G) is the origin: then the sweep axis is the true axis."""
    closed = np.vstack([profile, profile[:1]])
    mid = 0.5 * (closed[1:] + closed[:-1])
    length = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    return profile - (mid * length[:, None]).sum(axis=0) / length.sum()


PROFILES = {
    "circular": lambda: tm.circle(1.2, 64),
    "elliptic": lambda: ellipse(1.35, 0.95),
    "rectangular": lambda: tm.rectangle(2.4, 2.0),  # the paper's lab tunnel: 2.4 m wide, 2 m high
    "arched": lambda: centred(tm.arch(2.4, 1.1)),
}
#: Axes, shifted off the voxel grid (a wall exactly on voxel boundaries, which no real tunnel has,
#: would fall into one or two voxel layers at random and bias the centroids).
_OFF_GRID = np.array([0.0, 0.0137, 0.0211])
AXES = {
    "straight": lambda: tm.densify([(0, 0, 0), (20, 0, 0)]) + _OFF_GRID,
    "bending": lambda: tm.rounded_polyline([(0, 0, 0), (6, 0, 0), (14, 6, 0), (20, 6, 0)], [10.0, 10.0]) + _OFF_GRID,
}


@dataclass
class Tunnel:
    world: World
    surface: WallSurface
    track: AxisTrack

    def pose_on_axis(self, s: float, lateral: float = 0.0, vertical: float = 0.0,
                     yaw_offset: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Body pose (R_world_base, position) at arc length s, offset left/up, heading along
        the axis tangent (plus a yaw offset)."""
        axis = self.world.axis
        cum = tm.arc_lengths(axis)
        i = min(int(np.searchsorted(cum, s)), axis.shape[0] - 2)
        tangent = unit(axis[i + 1] - axis[i])
        left = unit(np.cross([0.0, 0.0, 1.0], tangent))
        p = axis[i] + (s - cum[i]) * tangent + lateral * left + vertical * np.array([0.0, 0.0, 1.0])
        yaw = math.atan2(tangent[1], tangent[0]) + yaw_offset
        pitch = -math.asin(max(-1.0, min(1.0, tangent[2])))
        return quat_to_matrix(quat_from_rpy(0.0, pitch, yaw)), p

    def axis_distance(self, points_world: np.ndarray) -> np.ndarray:
        return self.track.project(np.atleast_2d(points_world))[1]


@functools.cache
def tunnel(profile: str, axis: str) -> Tunnel:
    line = AXES[axis]()
    v, t = tm.sweep(line, PROFILES[profile](), up="gravity")
    world = World(f"{profile}-{axis}", "test tunnel", tm.sample_surface(v, t, 50.0), line[0], unit(line[1] - line[0]),
                  vertices=v, triangles=t, axis=line)
    return Tunnel(world, WallSurface(world), AxisTrack(line))


@functools.cache
def camera(model: CameraModel, profile: str, axis: str) -> DepthCamera:
    return DepthCamera(model, tunnel(profile, axis).surface)


def front_mount(name: str = "front", rpy: tuple[float, float, float] = (0.0, 0.0, 0.0),
                translation: tuple[float, float, float] = (0.1, 0.0, 0.0), model: str = "D435") -> CameraMount:
    return make_mount(name, model, translation=list(translation), rotation=list(rpy))


def render_views(cam: DepthCamera, pose: tuple[np.ndarray, np.ndarray], mounts: list[CameraMount],
                 rng: np.random.Generator | None, cams: list[DepthCamera] | None = None) -> list[CloudView]:
    """The organized cloud of each mounted camera (its own frame) with its transform."""
    R_wb, p = pose
    views = []
    for i, m in enumerate(mounts):
        c = cams[i] if cams else cam
        R_wo, t_wo = optical_pose(R_wb, p, m.R_base_optical, m.t_base_optical)
        views.append(CloudView(c.render(R_wo, t_wo, rng), m.R_base_optical, m.t_base_optical))
    return views


def to_world(pose: tuple[np.ndarray, np.ndarray], points_base: np.ndarray) -> np.ndarray:
    R_wb, p = pose
    return np.atleast_2d(points_base) @ R_wb.T + p


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(7)


@pytest.fixture(scope="session")
def scenes() -> SimpleNamespace:
    """The helpers above, for the test modules (conftest modules cannot be imported by name)."""
    return SimpleNamespace(tunnel=tunnel, camera=camera, front_mount=front_mount, render_views=render_views,
                           to_world=to_world, PROFILES=PROFILES, AXES=AXES, D435=D435)
