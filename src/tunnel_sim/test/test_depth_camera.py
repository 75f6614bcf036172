"""The simulated depth camera: pinhole geometry, range limits, noise, holes, mesh and splat worlds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tunnel_common.errors import InputError
from tunnel_common.geometry import quat_from_rpy, quat_to_matrix
from tunnel_sim import tunnel_mesh as tm
from tunnel_sim.depth_camera import (
    D435,
    L515,
    CameraModel,
    DepthCamera,
    camera_model,
    optical_pose,
    optical_rays,
)
from tunnel_sim.scoring import WallSurface
from tunnel_sim.worlds import World

#: optical frame (z forward, x right, y down) of a camera looking along base_link x.
R_BASE_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _wall(z: float, half: float = 50.0) -> np.ndarray:
    """A large square facing the camera at optical depth z (optical frame = world here)."""
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return v


def _plane_world(z: float) -> World:
    v = _wall(z)
    return World("plane", "plane", v, np.zeros(3), np.array([0.0, 0.0, 1.0]), vertices=v,
                 triangles=np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32))


def _pipe_world(radius: float = 1.5) -> World:
    axis = tm.densify([(0, 0, 0), (30, 0, 0)])
    v, t = tm.sweep(axis, tm.circle(radius, 64), up="gravity")
    return World("pipe", "pipe", tm.sample_surface(v, t, 400.0), np.array([2.0, 0, 0]), np.array([1.0, 0, 0]),
                 vertices=v, triangles=t, axis=axis)


def test_presets_and_intrinsics():
    assert (D435.width, D435.height, D435.hfov_deg, D435.vfov_deg) == (640, 480, 87.0, 58.0)
    assert (L515.width, L515.height, L515.hfov_deg, L515.vfov_deg) == (1024, 768, 70.0, 55.0)
    assert camera_model("d435") is D435
    with pytest.raises(InputError):
        camera_model("kinect")
    with pytest.raises(InputError):
        CameraModel("bad", 640, 480, 190.0, 58.0, 10.0, 0.0, 30.0)
    rays = optical_rays(D435)
    assert rays.shape == (480, 640, 3)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=2), 1.0, atol=1e-6)
    # the edge pixels see half the field of view (to within half a pixel)
    left = math.degrees(math.atan2(-rays[240, 0, 0], rays[240, 0, 2]))
    top = math.degrees(math.atan2(-rays[0, 320, 1], rays[0, 320, 2]))
    assert abs(left - 43.5) < 0.2 and abs(top - 29.0) < 0.2


def test_plane_depth_is_exact_without_noise_and_noisy_with_it():
    cam = DepthCamera(D435, _plane_world(2.0))
    img = cam.render(np.eye(3), np.zeros(3))
    assert img.shape == (480, 640, 3) and img.dtype == np.float32
    np.testing.assert_allclose(img[..., 2], 2.0, atol=1e-4)  # depth z is 2 m at every pixel
    noisy = cam.render(np.eye(3), np.zeros(3), rng=np.random.default_rng(1))
    ok = np.isfinite(noisy[..., 2])
    lost = 1.0 - ok.mean()
    assert 0.5 * D435.dropout < lost < 2.0 * D435.dropout  # clustered holes
    rng_err = np.linalg.norm(noisy[ok], axis=1) - np.linalg.norm(img[ok], axis=1)
    expected = D435.noise_sigma * np.linalg.norm(img[ok], axis=1) ** D435.noise_power
    assert abs(np.std(rng_err / expected) - 1.0) < 0.05  # range noise along the ray
    # points stay on their pixel rays
    dirs = noisy[ok] / np.linalg.norm(noisy[ok], axis=1, keepdims=True)
    np.testing.assert_allclose(dirs, cam.rays[ok], atol=1e-5)


def test_range_limits_give_nan():
    far = DepthCamera(D435, _plane_world(D435.max_range + 0.5)).render(np.eye(3), np.zeros(3))
    assert np.all(np.isnan(far))
    near = DepthCamera(D435, _plane_world(0.1)).render(np.eye(3), np.zeros(3))
    assert np.all(np.isnan(near))
    nothing = DepthCamera(D435, _plane_world(2.0)).render(quat_to_matrix(quat_from_rpy(math.pi, 0, 0)), np.zeros(3))
    assert np.all(np.isnan(nothing))  # looking away from the plane


def test_optical_pose_composes_body_and_mount():
    R_wb = quat_to_matrix(quat_from_rpy(0.0, 0.0, math.pi / 2))  # body yawed to +y
    R_wo, t_wo = optical_pose(R_wb, np.array([1.0, 2.0, 3.0]), R_BASE_OPTICAL, np.array([0.1, 0.0, 0.0]))
    np.testing.assert_allclose(R_wo[:, 2], [0, 1, 0], atol=1e-12)  # optical z = body x = world y
    np.testing.assert_allclose(R_wo[:, 1], [0, 0, -1], atol=1e-12)  # optical y = down
    np.testing.assert_allclose(t_wo, [1.0, 2.1, 3.0], atol=1e-12)


def test_mesh_and_splat_worlds_agree_inside_a_pipe():
    world = _pipe_world()
    surface = WallSurface(world)
    R_wo, t_wo = optical_pose(np.eye(3), world.start, R_BASE_OPTICAL, np.zeros(3))
    mesh_img = DepthCamera(D435, surface).render(R_wo, t_wo)
    splat_cam = DepthCamera(D435, world.points)
    splat_img = splat_cam.render(R_wo, t_wo)
    for img in (mesh_img, splat_img):
        ok = np.isfinite(img[..., 0])
        world_pts = img[ok] @ R_wo.T + t_wo
        assert np.percentile(surface.distance(world_pts), 99) < 0.01  # on the true wall
    mesh_ok, splat_ok = np.isfinite(mesh_img[..., 0]), np.isfinite(splat_img[..., 0])
    assert mesh_ok.mean() > 0.8
    assert splat_ok[mesh_ok].mean() > 0.995  # splats leave no holes in the walls
    both = mesh_ok & splat_ok
    err = np.abs(mesh_img[both, 2] - splat_img[both, 2])
    assert np.percentile(err, 99) < 0.02
    # a second camera can share the splat scene of the first
    other = DepthCamera(L515, splat_cam.scene).render(R_wo, t_wo)
    assert other.shape == (768, 1024, 3) and np.isfinite(other[..., 0]).mean() > 0.8


def test_bad_world_is_an_input_error():
    with pytest.raises(InputError):
        DepthCamera(D435, np.zeros((5, 2)))
    with pytest.raises(InputError):
        DepthCamera(D435, np.zeros((2, 3)))
