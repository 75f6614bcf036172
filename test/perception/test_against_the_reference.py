"""Perception on frames rendered by the simulator's depth camera, against the Open3D reference:
the fast pipeline's G1/G2 and its lazily built W_s equal the reference's (Section 5.4.2)."""

from __future__ import annotations

import numpy as np
import pytest

from tunnel_perception.pipeline import AxisEstimator
from tunnel_perception.pointcloud2 import encode
from tunnel_perception.reference import reference_downsample, reference_estimate
from tunnel_perception.voxel_cloud import LazyVoxelCloud


def test_fast_pipeline_agrees_with_the_open3d_reference(scenes, rng):
    """Rendered D435 frames (narrow view, steps 6-7 active): G1/G2 within 2 cm of the
    straightforward Open3D pipeline (whole-cloud voxel grid and normals) on the same frames."""
    compared = 0
    for profile, axis, s in (("rectangular", "straight", 3.0), ("arched", "bending", 4.0),
                             ("circular", "bending", 3.5), ("elliptic", "straight", 4.5)):
        tun = scenes.tunnel(profile, axis)
        cam = scenes.camera(scenes.D435, profile, axis)
        pose = tun.pose_on_axis(s, 0.17, 0.05, yaw_offset=0.07)
        mount = scenes.front_mount()
        view = scenes.render_views(cam, pose, [mount], rng)[0]
        msg = encode(view.points, "front_optical")
        est = AxisEstimator()
        fast = est.estimate_views([view], np.array([1.0, 0.0, 0.0]))
        ref = reference_estimate([(msg, mount.R_base_optical, mount.t_base_optical)], np.array([1.0, 0.0, 0.0]),
                                 AxisEstimator())
        assert fast.valid == ref.valid, (profile, fast.mode, ref.mode)
        if fast.valid:
            compared += 1
            assert np.linalg.norm(fast.g1 - ref.g1) < 0.02 and np.linalg.norm(fast.g2 - ref.g2) < 0.02
    assert compared >= 3


@pytest.mark.parametrize(("block", "profile", "yaw"), [(4, "circular", 0.0), (8, "circular", 0.0),
                                                     (8, "rectangular", 0.6), (13, "elliptic", -0.4),
                                                     (16, "arched", 0.3)])
def test_lazy_voxel_cloud_is_exact_inside_its_regions(scenes, rng, block, profile, yaw):
    """W_s built around the slabs and balls equals the whole-cloud W_s there, for any block
    size, with the camera looking along the tunnel or yawed toward a wall (grazing views)."""
    tun = scenes.tunnel(profile, "straight")
    cam = scenes.camera(scenes.D435, profile, "straight")
    mount = scenes.front_mount()
    view = scenes.render_views(cam, tun.pose_on_axis(3.0, 0.2, 0.1, yaw), [mount], rng)[0]
    est = AxisEstimator()
    full, _ = reference_downsample([(encode(view.points, "f"), mount.R_base_optical, mount.t_base_optical)], est)
    lazy = LazyVoxelCloud([view], 0.05, np.zeros(3), 5.0, block)
    F, D = np.array([1.0, 0.0, 0.0]), np.array([1.25, 1.5, 1.75])
    lazy.add_slabs(F, D, 0.1)
    ball = np.array([[1.5, 0.5, 0.0]])
    lazy.add_balls(ball, 0.45)
    assert lazy.n_added < np.isfinite(view.points[..., 0]).sum() / 2  # far from the whole cloud

    def inside(W):
        s = W @ F
        in_slab = np.min(np.abs(s[:, None] - D[None, :]), axis=1) <= 0.1
        return W[in_slab | (np.linalg.norm(W - ball, axis=1) <= 0.45)]

    a, b = inside(lazy.points), inside(full)
    assert a.shape == b.shape
    np.testing.assert_allclose(a[np.lexsort(a.T)], b[np.lexsort(b.T)], atol=1e-5)
